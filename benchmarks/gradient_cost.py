"""Benchmark: the tuning gradient's cost against the primal's, and its memory.

Run:  python benchmarks/gradient_cost.py [--samples 1000] [--horizon 1300]

The default objective over N vehicles, 1300 s at dt = 0.05 (26,000 steps), float32,
robust-margin penalties included: time of the jitted cost, and of its value and
gradient in (log lambda, log lambda-bar) by forward mode (the tuner's default),
best of three after compile. Each mode runs in its own process for its peak RSS, on the
default engine (the native kernel, `remus_jax.native`, where it is built) and, at the full
horizon, on the `lax.scan` reference (engine "scan").

Two breakdowns go with it:
- the fleet simulation alone (its running costs, no margins or objective) and its jvp
  along one and along both knobs: on the kernel, one pass with 0, 1 or 2 tangent
  directions, so the cost of the shared work and of each direction;
- the arithmetic: operations per vehicle-step of one vehicle's costs and of JAX's own
  forward-mode derivative of them along 1 and 2 knobs, counted in their jaxprs
  (`roofline.operations_per_step`). The ratio is what the derivative costs at equal
  efficiency, whatever runs it.
Targets: gradient <= 2x the primal; memory <= 1 GB and not growing with the horizon.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path


def _problem(samples: int, horizon: float):
    """(H2 problem, sharded vehicles, scenario, delay line, point) of the benchmark."""
    import jax
    import jax.numpy as jnp

    from remus_jax.fleet import fleet_delay_line
    from remus_jax.sharding import shard_fleet
    from remus_jax.plants.depth_plane import REMUS_NOMINAL
    from remus_jax.scenario import Scenario
    from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles
    from tuning.problem import tuning_problem

    scenario = Scenario(dt=0.05, horizon=horizon, pitch_disturbance_time=horizon * 500 / 1300,
                        depth_disturbance_time=horizon * 900 / 1300)
    # Spread over one host device per core, as the tuner does.
    vehicles = shard_fleet(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), samples))
    return (tuning_problem("h2", REMUS_NOMINAL), vehicles, scenario, fleet_delay_line(vehicles, scenario),
            jnp.log(jnp.array([10.2, 15.8])))


def measure(mode: str, samples: int, horizon: float, engine: str = "auto") -> dict:
    os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
    import jax
    import jax.numpy as jnp

    from remus_jax.costs import cost_fold
    from remus_jax.fleet import _fleet
    from tuning.objective import Objective, value_and_forward_grad
    from tuning.problem import fleet_cost_function

    problem, vehicles, scenario, delay, point = _problem(samples, horizon)
    if mode in ("primal", "forward"):
        cost = fleet_cost_function(problem, vehicles, scenario, delay, Objective(), omega=jnp.logspace(-4, 1.5, 200),
                                   engine=engine)
        function = jax.jit(cost) if mode == "primal" else jax.jit(lambda p: value_and_forward_grad(cost, p))
    else:
        fold = cost_fold(scenario)

        def costs(log_params):
            return jnp.stack(_fleet(vehicles, problem.cascade(log_params, scenario.dt), scenario, delay, fold, engine))

        directions = int(mode[-1])
        function = jax.jit(costs) if directions == 0 else jax.jit(lambda p: jax.vmap(
            lambda e: jax.jvp(costs, (p,), (e,)), out_axes=(None, 0))(jnp.eye(2, dtype=p.dtype)[:directions]))
    jax.block_until_ready(function(point))
    timings = []
    for _ in range(3):
        start = time.perf_counter()
        jax.block_until_ready(function(point))
        timings.append(time.perf_counter() - start)
    return {"seconds": min(timings), "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def operation_counts() -> dict:
    """Operations per vehicle-step of one vehicle's running costs and of their forward-mode derivative
    (JAX's jvp, vmapped over 1 and 2 knob directions as the tuner does), from their jaxprs."""
    import jax
    import jax.numpy as jnp

    sys.path.insert(0, str(Path(__file__).parent))
    from roofline import operations_per_step

    from remus_jax.costs import cost_fold
    from remus_jax.simulate import rollout
    from remus_jax.uncertainty import take

    counts = {}
    for directions in (0, 1, 2):
        def program(horizon, directions=directions):
            problem, vehicles, scenario, delay, point = _problem(4, horizon)
            one = take(vehicles, 0)

            def costs(log_params):
                return jnp.stack(rollout(one, problem.cascade(log_params, scenario.dt), scenario, delay,
                                              cost_fold(scenario)))

            traced = costs if directions == 0 else (lambda p: jax.vmap(
                lambda e: jax.jvp(costs, (p,), (e,)), out_axes=(None, 0))(jnp.eye(2, dtype=p.dtype)[:directions]))
            return scenario.num_steps, jax.make_jaxpr(traced)(point)

        counts[f"directions_{directions}"] = operations_per_step(program)
    counts["two_directions_over_primal"] = counts["directions_2"] / counts["directions_0"]
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--horizon", type=float, default=1300.0)
    parser.add_argument("--mode", choices=("primal", "forward", "fleet_0", "fleet_1", "fleet_2"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--engine", choices=("auto", "scan"), default="auto", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/gradient_cost.json"))
    args = parser.parse_args()
    if args.mode:
        print(json.dumps(measure(args.mode, args.samples, args.horizon, args.engine)))
        return

    def run(mode: str, horizon: float, engine: str) -> dict:
        command = [sys.executable, __file__, "--mode", mode, "--samples", str(args.samples), "--horizon",
                   str(horizon), "--engine", engine]
        return json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout.splitlines()[-1])

    results = {"samples": args.samples, "dt": 0.05}
    for horizon, engine, key in ((args.horizon / 2, "auto", f"horizon_{args.horizon / 2:g}s"),
                                 (args.horizon, "auto", f"horizon_{args.horizon:g}s"),
                                 (args.horizon, "scan", f"scan_horizon_{args.horizon:g}s")):
        row = {mode: run(mode, horizon, engine) for mode in ("primal", "forward")}
        row["gradient_over_primal"] = row["forward"]["seconds"] / row["primal"]["seconds"]
        results[key] = row
        print(key, row, flush=True)
    fleet = {f"directions_{k}": run(f"fleet_{k}", args.horizon, "auto") for k in (0, 1, 2)}
    for k in (1, 2):
        fleet[f"directions_{k}_over_primal"] = fleet[f"directions_{k}"]["seconds"] / fleet["directions_0"]["seconds"]
    results[f"fleet_only_horizon_{args.horizon:g}s"] = fleet
    print("fleet only", fleet, flush=True)
    results["operations_per_vehicle_step"] = operation_counts()
    print("operations per vehicle-step", results["operations_per_vehicle_step"], flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
