"""Benchmark: what logging a fleet run to rerun adds to its wall time.

Run:  python benchmarks/rerun_overhead.py [--samples 10000] [--dt 0.01]

`experiments.batch.run_batch` on N vehicles (H2 at the paper's values, float32),
once with `--rerun off` and once saving run.rrd (bands, worst vehicle, 64-vehicle
subsample, nominal run, config text), alternating, best of three each, after one
warm-up run that compiles everything. Target: logging adds <= 10 %.
Writes benchmarks/results/rerun_overhead.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import viewer  # noqa: E402
from experiments.batch import batch_blueprint, run_batch  # noqa: E402
from experiments.config import RunConfig  # noqa: E402
from remus_jax.scenario import Scenario  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "rerun_overhead.json"


def timed(config: RunConfig, samples: int, target: viewer.Target) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as folder:
        started = time.perf_counter()
        with viewer.Recording(target, Path(folder), batch_blueprint(config.controller.name)) as recording:
            run_batch(folder, config, samples, 0, recording=recording)
        elapsed = time.perf_counter() - started
        path = Path(folder) / viewer.DEFAULT_FILE
        return elapsed, path.stat().st_size if path.exists() else 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10_000)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    config = RunConfig(scenario=Scenario(dt=args.dt))
    timed(config, args.samples, viewer.Target("off"))
    off, on, size = [], [], 0
    for _ in range(args.repeats):
        off.append(timed(config, args.samples, viewer.Target("off"))[0])
        elapsed, size = timed(config, args.samples, viewer.Target("save"))
        on.append(elapsed)
    result = {
        "samples": args.samples, "dt": args.dt, "steps": config.scenario.num_steps,
        "off_s": min(off), "save_s": min(on), "overhead_pct": 100 * (min(on) / min(off) - 1),
        "recording_bytes": size, "runs_off_s": off, "runs_save_s": on,
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{args.samples} vehicles x {result['steps']} steps: off {result['off_s']:.2f} s, "
          f"save {result['save_s']:.2f} s, overhead {result['overhead_pct']:+.1f} % "
          f"({size / 1e6:.1f} MB recording); wrote {RESULTS}")


if __name__ == "__main__":
    main()
