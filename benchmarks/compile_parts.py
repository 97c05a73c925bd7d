"""What each part of the default tune's search objective costs to compile: the cascade's design, the training fleet's
simulation, the robust tests and the classical margins, each alone (with the design inside) and with its forward-mode
gradient in the two knobs, as the search's `value_and_gradient` program carries them.

    python benchmarks/compile_parts.py               # about a minute on 2 cores, from an empty compilation cache

Each part is lowered and compiled on its own (`jax.jit(f).lower(theta).compile()`), with the persistent
compilation cache pointed at a new empty folder, so every figure is a compile, not a load. Per part: the seconds to
trace and lower, the seconds to compile, the size of its StableHLO text (characters) and one call's seconds. Run it
on another tree with `cd TREE && PYTHONPATH=TREE python PATH/benchmarks/compile_parts.py --label NAME` to compare
two versions. Writes the run under its label (default "this tree") in benchmarks/results/compile_parts.json, beside
the runs already there (with the CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ["REMUS_JAX_CACHE"] = tempfile.mkdtemp(prefix="compile-parts-")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from machine import cpu  # noqa: E402

from experiments.tune.config import TuneConfig  # noqa: E402
from experiments.tune.fleet import sample_fleet  # noqa: E402
from remus_jax.analysis.frequency import tuning_omega  # noqa: E402
from remus_jax.analysis.margins import fleet_margins  # noqa: E402
from remus_jax.analysis.robust import robust_margins, uncertainty_responses  # noqa: E402
from remus_jax.costs import cost_fold  # noqa: E402
from remus_jax.fleet import _fleet, fleet_delay_line  # noqa: E402
from tuning.objective import value_and_forward_grad  # noqa: E402

RESULT = Path(__file__).resolve().parent / "results" / "compile_parts.json"


def _total(tree) -> jax.Array:
    """One number of every float leaf of `tree`, so a part's gradient is of all its outputs."""
    leaves = [leaf for leaf in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(leaf.dtype, jnp.inexact)]
    return sum(jnp.sum(leaf) for leaf in leaves)


def timed(function, theta) -> dict:
    started = time.perf_counter()
    lowered = jax.jit(function).lower(theta)
    traced = time.perf_counter()
    compiled = lowered.compile()
    done = time.perf_counter()
    jax.block_until_ready(compiled(theta))
    called = time.perf_counter()
    jax.block_until_ready(compiled(theta))
    return {"trace_and_lower_s": round(traced - started, 3), "compile_s": round(done - traced, 3),
            "hlo_characters": len(lowered.as_text()), "call_s": round(time.perf_counter() - called, 4)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--label", default="this tree", help="the run's name in the record")
    args = parser.parse_args()
    config = TuneConfig()
    train = sample_fleet(config, config.seed, config.training_samples)
    problem, scenario = config.problem, config.run.scenario
    dt, theta = scenario.dt, config.problem.encode(config.initial)
    models = train.margin_vehicles.vehicles

    def cascade(t):
        return problem.cascade(t, dt)

    parts = {
        "design": cascade,
        "simulation": lambda t: _fleet(train.simulated, cascade(t), scenario, fleet_delay_line(train.vehicles, scenario),
                                       cost_fold(scenario), config.run.engine),
        "robust tests": lambda t: robust_margins(uncertainty_responses(problem.design, models, cascade(t), dt,
                                                                       tuning_omega())),
        "classical margins": lambda t: fleet_margins(models, cascade(t), dt),
    }
    record = {"cpu": cpu(), "what": f"the default tune's search objective in parts: {config.training_samples} "
                                    f"training vehicles, {int(models.tau.shape[0])} margin vehicles, H2",
              "parts": {}}
    for name, part in parts.items():
        record["parts"][name] = {
            "value": timed(part, theta),
            "value_and_gradient": timed(lambda t, part=part: value_and_forward_grad(lambda q: _total(part(q)), t), theta)}
        print(name, record["parts"][name], flush=True)
    runs = json.loads(RESULT.read_text())["runs"] if RESULT.exists() else {}
    RESULT.write_text(json.dumps({"runs": runs | {args.label: record}}, indent=2) + "\n")
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
