"""Benchmark: one vehicle, 1300 s at dt = 0.01 (130,000 steps), H2 and PD cascades.

Run:  python benchmarks/single_vehicle.py [--out benchmarks/results/single_vehicle.json]

Targets: under 0.1 s per run after compile, compile under 3 s.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import jax

from remus_jax.delay import DelayLine
from remus_jax.controllers.h2 import h2_cascade
from remus_jax.controllers.pd import pd_cascade
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.scenario import Scenario
from remus_jax.simulate import rollout_jit


def measure(cascade, scenario: Scenario, repeats: int = 10) -> dict:
    start = time.perf_counter()
    compiled = rollout_jit.lower(REMUS_NOMINAL, cascade, scenario, DelayLine(40)).compile()
    compile_s = time.perf_counter() - start
    jax.block_until_ready(compiled(REMUS_NOMINAL, cascade))
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(compiled(REMUS_NOMINAL, cascade))
        runs.append(time.perf_counter() - start)
    return {
        "compile_s": round(compile_s, 3),
        "run_median_s": round(statistics.median(runs), 4),
        "run_min_s": round(min(runs), 4),
        "steps_per_s": round(scenario.num_steps / statistics.median(runs)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/single_vehicle.json"))
    args = parser.parse_args()
    scenario = Scenario(dt=0.01, horizon=1300.0)
    results = {
        "what": "one vehicle, 130,000 steps (1300 s at dt = 0.01), float32, CPU",
        "machine": f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].device_kind}",
        "jax": jax.__version__,
        "h2": measure(h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt), scenario),
        "pd": measure(pd_cascade(scenario.dt), scenario),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
