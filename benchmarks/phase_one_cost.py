"""What one step of the 6-DOF tune's phase one costs (`tuning.start.toward_the_goals`, most of its start stage).

    python benchmarks/phase_one_cost.py        # about a minute on 2 cores

On the default 6-DOF tune's 272 margin plants (256 training vehicles' full linearisations and the box's 16 corners)
at its recorded point (benchmarks/results/tuning/sixdof-dynamic/result.json): the compile time and the time per call
of the goals' values and of the phase one's gradient, for the classical goals alone ("cheap", the steps' own until the
decay floor binds) and with the decay rate's eigenvalues ("full"). The phase one takes up to 3000 such steps.

Writes benchmarks/results/phase_one_cost.json (with the CPU).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from machine import cpu  # noqa: E402

from sixdof_point import ROOT, TUNED, tuned_point  # noqa: E402

from experiments import outputs  # noqa: E402
from tuning.problem import vehicle_goal_function  # noqa: E402
from tuning.start import PHASE_ONE_ITERATIONS  # noqa: E402

RESULT = ROOT / "benchmarks" / "results" / "phase_one_cost.json"
CALLS = 10


def timed(function, theta) -> dict:
    started = time.perf_counter()
    jax.block_until_ready(function(theta))
    first = time.perf_counter() - started
    started = time.perf_counter()
    for _ in range(CALLS):
        jax.block_until_ready(function(theta))
    return {"compile_and_first_s": round(first, 3), "per_call_s": round((time.perf_counter() - started) / CALLS, 4)}


def main() -> None:
    started = time.perf_counter()
    _, config, start, plants = tuned_point()
    problem, dt, goals = config.problem, config.run.scenario.dt, config.goals_in_use
    record = {"cpu": cpu(), "point": str(TUNED.relative_to(ROOT)), "margin_plants": int(plants.taus.shape[0]),
              "fleet_and_margin_plants_s": round(time.perf_counter() - started, 2),
              "phase_one_steps_at_most": PHASE_ONE_ITERATIONS}
    theta = problem.encode(start)

    def loss(g):
        return jnp.sum(jnp.maximum(g + goals.slack, 0.0) ** 2) + 0.5 * jnp.max(g)

    for name, chosen in (("cheap", goals.without("decay")), ("full", goals)):
        violations = vehicle_goal_function(problem, plants, dt, chosen)
        record[name] = {"goals": list(chosen.active), "values": timed(jax.jit(violations), theta),
                        "gradient": timed(jax.jit(jax.grad(lambda t, v=violations: loss(v(t)))), theta)}
        print(f"{name}: values {record[name]['values']['per_call_s'] * 1e3:.1f} ms, gradient "
              f"{record[name]['gradient']['per_call_s'] * 1e3:.1f} ms a call")
    outputs.write_json(RESULT, record)
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
