"""Benchmark: fleet throughput of the nonlinear 6-DOF REMUS (12 states, RK4, the full cascade).

Run:  python benchmarks/nonlinear_throughput.py [--samples 10000] [--horizon 260]

N trimmed 6-DOF vehicles of the paper's uncertainty set, H2 at the paper's values,
dt = 0.05 (one RK4 step per control step), fin limited to 13.6 deg, float32, all
running costs folded in the scan, sharded over one host device per core. Best of
three after compile, beside the same fleet with every 6-DOF value per vehicle (no shared
constants, as before `remus_jax.nonlinear.share_constants`). Target: >= 1e7 vehicle-steps/s
at N = 10,000.
Writes benchmarks/results/nonlinear_throughput.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402

from remus_jax.controllers import h2_cascade  # noqa: E402
from remus_jax.fleet import evaluate_fleet  # noqa: E402
from remus_jax.nonlinear import fly  # noqa: E402
from remus_jax.plant import REMUS_NOMINAL  # noqa: E402
from remus_jax.scenario import REMUS_FIN_LIMIT, Scenario  # noqa: E402
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "nonlinear_throughput.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--horizon", type=float, default=260.0)
    args = parser.parse_args()
    scenario = Scenario(dt=0.05, horizon=args.horizon, pitch_disturbance_time=args.horizon * 5 / 13,
                        depth_disturbance_time=args.horizon * 9 / 13, fin_limit=REMUS_FIN_LIMIT)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), args.samples)
    started = time.perf_counter()
    flying = fly(vehicles)
    trim_s = time.perf_counter() - started
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    # The same fleet without its shared data as constants: the loop as it was before them.
    fleets = {"shared constants": flying, "every value per vehicle": dataclasses.replace(flying, shared=())}
    first_s = {}
    for name, fleet in fleets.items():
        started = time.perf_counter()
        evaluate_fleet(fleet, cascade, scenario, chunk_size=args.samples)
        first_s[name] = time.perf_counter() - started
    timings = {name: [] for name in fleets}
    for _ in range(3):  # interleaved, so that the machine's load falls on both alike
        for name, fleet in fleets.items():
            started = time.perf_counter()
            evaluate_fleet(fleet, cascade, scenario, chunk_size=args.samples)
            timings[name].append(time.perf_counter() - started)
    best = {name: min(values) for name, values in timings.items()}
    rate = {name: args.samples * scenario.num_steps / value for name, value in best.items()}
    result = {
        "samples": args.samples, "steps": scenario.num_steps, "dt": scenario.dt, "devices": jax.device_count(),
        "trim_s": trim_s, "compile_and_first_run_s": first_s["shared constants"],
        "run_s": best["shared constants"], "vehicle_steps_per_s": rate["shared constants"],
        "without_shared_constants": {"run_s": best["every value per vehicle"],
                                     "vehicle_steps_per_s": rate["every value per vehicle"]},
        "shared": len(flying.shared),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
