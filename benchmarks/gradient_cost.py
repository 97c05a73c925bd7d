"""Benchmark: the tuning gradient's cost against the primal's, and its memory.

Run:  python benchmarks/gradient_cost.py [--samples 1000] [--horizon 1300]

The default objective over N vehicles, 1300 s at dt = 0.05 (26,000 steps), float32,
robust-margin penalties included: time of the jitted cost, and of its value and
gradient in (log lambda, log lambda-bar) by forward mode (the tuner's default),
best of three after compile. Each mode runs in its own process for its peak RSS, on the
default engine (the native kernel, `remus_jax.native`, where it is built) and, at the full
horizon, on the `lax.scan` reference (`REMUS_JAX_ENGINE=scan`).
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


def measure(mode: str, samples: int, horizon: float) -> dict:
    os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
    import jax
    import jax.numpy as jnp

    from remus_jax.fleet import fleet_delay_line, shard_fleet
    from remus_jax.plant import REMUS_NOMINAL
    from remus_jax.scenario import Scenario
    from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles
    from tuning.objective import Objective, value_and_forward_grad
    from tuning.problem import H2Problem, fleet_cost_function

    scenario = Scenario(dt=0.05, horizon=horizon, pitch_disturbance_time=horizon * 500 / 1300,
                        depth_disturbance_time=horizon * 900 / 1300)
    # Spread over one host device per core, as the tuner does.
    vehicles = shard_fleet(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), samples))
    cost = fleet_cost_function(H2Problem(REMUS_NOMINAL), vehicles, scenario, fleet_delay_line(vehicles, scenario),
                               Objective(), omega=jnp.logspace(-4, 1.5, 200))
    function = jax.jit(cost) if mode == "primal" else jax.jit(lambda p: value_and_forward_grad(cost, p))
    point = jnp.log(jnp.array([10.2, 15.8]))
    jax.block_until_ready(function(point))
    timings = []
    for _ in range(3):
        start = time.perf_counter()
        jax.block_until_ready(function(point))
        timings.append(time.perf_counter() - start)
    return {"seconds": min(timings), "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--horizon", type=float, default=1300.0)
    parser.add_argument("--mode", choices=("primal", "forward"), help=argparse.SUPPRESS)
    parser.add_argument("--engine", choices=("auto", "scan"), default="auto", help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/gradient_cost.json"))
    args = parser.parse_args()
    if args.mode:
        if args.engine == "scan":
            os.environ["REMUS_JAX_ENGINE"] = "scan"
        print(json.dumps(measure(args.mode, args.samples, args.horizon)))
        return
    results = {"samples": args.samples, "dt": 0.05}
    for horizon, engine, key in ((args.horizon / 2, "auto", f"horizon_{args.horizon / 2:g}s"),
                                 (args.horizon, "auto", f"horizon_{args.horizon:g}s"),
                                 (args.horizon, "scan", f"scan_horizon_{args.horizon:g}s")):
        row = {}
        for mode in ("primal", "forward"):
            command = [sys.executable, __file__, "--mode", mode, "--samples", str(args.samples), "--horizon",
                       str(horizon), "--engine", engine]
            row[mode] = json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
        row["gradient_over_primal"] = row["forward"]["seconds"] / row["primal"]["seconds"]
        results[key] = row
        print(key, row, flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
