"""Benchmark: fleet throughput of the nonlinear 6-DOF REMUS (12 states, RK4, the full cascade).

Run:  python benchmarks/nonlinear_throughput.py [--samples 10000] [--horizon 260]

N trimmed 6-DOF vehicles of the paper's uncertainty set, H2 at the paper's values,
dt = 0.05 (one RK4 step per control step), fin limited to 13.6 deg, float32, all
running costs folded in, sharded over one host device per core. Best of three after
compile, on the default engine (the native 6-DOF kernel, `remus_jax.native`, where it is
built) and, in the same run, on the `lax.scan` path, with the 6-DOF values every vehicle
shares as compile-time constants and without them (every value per vehicle, as before
`remus_jax.plants.flying.share_constants`). Target: >= 1e7 vehicle-steps/s at N = 10,000,
aim 3e7.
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

from remus_jax import native  # noqa: E402
from remus_jax.controllers.h2 import h2_cascade  # noqa: E402
from remus_jax.costs import cost_fold  # noqa: E402
from remus_jax.fleet import evaluate_fleet, fleet_delay_line  # noqa: E402
from remus_jax.plants.flying import fly  # noqa: E402
from remus_jax.plants.depth_plane import REMUS_NOMINAL  # noqa: E402
from remus_jax.scenario import REMUS_FIN_LIMIT, Scenario  # noqa: E402
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "nonlinear_throughput.json"


def measure(fleets: dict, cascade, scenario: Scenario, samples: int, engine: str = "auto") -> dict:
    """name -> {"first_s": compile and first run, "best_s": best of three} for each fleet, the runs
    interleaved so that the machine's load falls on all alike."""
    first = {}
    for name, fleet in fleets.items():
        started = time.perf_counter()
        evaluate_fleet(fleet, cascade, scenario, chunk_size=samples, engine=engine)
        first[name] = time.perf_counter() - started
    timings = {name: [] for name in fleets}
    for _ in range(3):
        for name, fleet in fleets.items():
            started = time.perf_counter()
            evaluate_fleet(fleet, cascade, scenario, chunk_size=samples, engine=engine)
            timings[name].append(time.perf_counter() - started)
    return {name: {"first_s": first[name], "best_s": min(timings[name])} for name in fleets}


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
    default = measure({"default": flying}, cascade, scenario, args.samples)["default"]
    engine = "native" if native.why_not(flying, cascade, scenario, fleet_delay_line(flying, scenario),
                                        cost_fold(scenario)) is None else "scan"
    # The same fleet on the scan path, without its shared data as constants too: the loop as it was before them.
    scan = measure({"shared constants": flying, "every value per vehicle": dataclasses.replace(flying, shared=())},
                   cascade, scenario, args.samples, engine="scan")
    rate = lambda seconds: args.samples * scenario.num_steps / seconds  # noqa: E731
    result = {
        "samples": args.samples, "steps": scenario.num_steps, "dt": scenario.dt, "devices": jax.device_count(),
        "trim_s": trim_s, "engine": engine, "compile_and_first_run_s": default["first_s"],
        "run_s": default["best_s"], "vehicle_steps_per_s": rate(default["best_s"]),
        "scan": {"run_s": scan["shared constants"]["best_s"],
                 "vehicle_steps_per_s": rate(scan["shared constants"]["best_s"])},
        "without_shared_constants": {"run_s": scan["every value per vehicle"]["best_s"],
                                     "vehicle_steps_per_s": rate(scan["every value per vehicle"]["best_s"])},
        "default_over_scan": scan["shared constants"]["best_s"] / default["best_s"],
        "shared": len(flying.shared),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
