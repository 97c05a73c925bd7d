"""How long a user waits for `remus-jax tune` with its defaults: cold (an empty compile cache) and warm
(the same command again), on the depth-plane plant and on the 6-DOF one.

    python benchmarks/tune_time.py            # all eight runs, a few minutes each on 2 cores (the default 6-DOF: 15)
    python benchmarks/tune_time.py --linear   # the depth-plane tune only
    python benchmarks/tune_time.py --only "nonlinear h2_heave" --cold   # one tune, cold only
    python benchmarks/tune_time.py --only "nonlinear default" --cold --keep runs/   # and keep its run folder

Each run is the CLI in a fresh process (`python -m experiments.cli tune ...`, exactly what the README's
command runs, the rerun recording included), with `REMUS_JAX_CACHE` set to a new empty folder for the cold run and to the same folder for
the warm one. Writes benchmarks/results/tune_time.json: per run its CPU, the process's wall seconds,
result.json's `stages` table (seconds per stage, XLA programs compiled and loaded) and what was tuned.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from remus_jax.controllers.families import FAMILIES  # noqa: E402

RESULT = ROOT / "benchmarks" / "results" / "tune_time.json"
PLANTS = {"linear": [], "nonlinear default": ["--plant", "nonlinear"],
          "nonlinear": ["--plant", "nonlinear", "--controller", "pd"],
          "nonlinear h2_heave": ["--plant", "nonlinear", "--controller", "h2_heave"]}
"""The README's main job, the default 6-DOF tune (whatever family is its default), the rate-PD's 6-DOF tune (the key
"nonlinear", which the recorded rate-PD point is read from) and the heave H2's."""


def timed_tune(flags: list[str], cache: Path, out: Path) -> dict:
    environment = dict(os.environ, REMUS_JAX_CACHE=str(cache))
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "experiments.cli", "tune", *flags, "--out", str(out)], cwd=ROOT,
                          env=environment, capture_output=True, text=True)
    wall = time.perf_counter() - started
    if done.returncode not in (0, 3):
        raise SystemExit(f"tune {' '.join(flags)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    result = json.loads((out / "result.json").read_text())
    names = (*FAMILIES[result["controller"]].knob_names, "k_theta", "k_q", "k_z", "as_pd")
    knobs = {name: result[name] for name in names if name in result}
    held_out = result["held_out"]
    return {"command": "remus-jax tune " + " ".join(flags), "cpu": cpu(), "process_wall_s": round(wall, 1),
            "exit_status": done.returncode, "stages": result["stages"], "iterations": result["iterations"],
            "fleet_evaluations": result["fleet_evaluations"], "knobs": knobs,
            "training_samples": result["train"]["n"], "held_out_samples": result["held_out"]["n"],
            "goals_met": result["constraints"]["met"], "goals": result["constraints"]["goals"],
            "held_out": {name: held_out.get(name) for name in ("n", "stable_fraction", "n_unstable", "depth_band_m",
                                                                "fin_rate_rms_deg_s", "losing_depth")}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--linear", action="store_true", help="the depth-plane tune only")
    parser.add_argument("--only", choices=tuple(PLANTS), help="this tune only")
    parser.add_argument("--cold", action="store_true", help="the cold run only")
    parser.add_argument("--keep", type=Path, help="write each run's folder under this one (default: a temporary one)")
    args = parser.parse_args()
    runs = {}
    with tempfile.TemporaryDirectory() as scratch:
        folders = args.keep or Path(scratch)
        for plant, flags in PLANTS.items():
            if (args.linear and plant != "linear") or (args.only and plant != args.only):
                continue
            cache = Path(scratch) / f"cache-{plant}"
            for state in ("cold",) if args.cold else ("cold", "warm"):
                runs[f"{plant} {state}"] = record = timed_tune(flags, cache,
                                                               folders / f"{plant}-{state}".replace(" ", "-"))
                print(f"{plant} {state}: {record['process_wall_s']} s, stages {record['stages']['seconds']}",
                      flush=True)
    previous = json.loads(RESULT.read_text())["runs"] if RESULT.exists() else {}
    # Each run names its CPU: a run kept from an earlier call may come from another machine.
    RESULT.write_text(json.dumps({"runs": previous | runs}, indent=2) + "\n")
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
