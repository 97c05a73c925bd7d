"""Benchmark: the gradient tuner against the paper's manual procedure (`--method paper-grid`).

Run:  python benchmarks/tuner_comparison.py

Both run `experiments.tune.pipeline.tune` in the paper's scenario without actuator limits and
with the robust margins as soft penalties (the paper-grid's own acceptance test; the
tuner's deployment defaults would leave the grid thousands of 0.004 s steps to
climb), 1000 training vehicles, 10,000 held-out, dt = 0.05, float32; only the search
differs. Recorded:
simulated vehicle-trajectories, the final (lambda, lambda-bar), the objective on the
training and held-out fleets, and wall time. Target: the gradient tuner reaches a
cost <= the paper-grid's with >= 10x fewer simulated vehicle-trajectories.
Writes benchmarks/results/tuner_comparison.json.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.tune.pipeline import tune  # noqa: E402
from experiments.tune.config import scenario_base  # noqa: E402
from tuning.goals import GOAL_NAMES, Goals  # noqa: E402

PAPER = scenario_base("paper")
CONFIG = dataclasses.replace(
    PAPER, run=dataclasses.replace(PAPER.run, scenario=PAPER.run.scenario.replace(fin_limit=None)),
    goals=Goals(**{name: None for name in GOAL_NAMES}))
"""The paper's scenario, no fin limit, no hard goals (soft robust-margin penalties instead)."""

RESULTS = Path(__file__).parent / "results" / "tuner_comparison.json"


def run(search: str) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        result = tune(folder, dataclasses.replace(CONFIG, search=search))
    return {
        "method": result["method"],
        "lam": result["lam"],
        "lam_bar": result["lam_bar"],
        "iterations": result["iterations"],
        "vehicle_simulations": result["vehicle_simulations"],
        "objective_train": result["objective"],
        "objective_held_out": result["held_out"]["objective"],
        "held_out_stable_fraction": result["held_out"]["stable_fraction"],
        "held_out_margins": result["held_out"]["robust"],
        "wall_time_s": result["wall_time_s"],
    }


def main() -> None:
    gradient, grid = run("gradient"), run("paper-grid")
    summary = {
        "gradient": gradient,
        "paper_grid": grid,
        "simulations_ratio": grid["vehicle_simulations"] / gradient["vehicle_simulations"],
        "gradient_cost_not_above_grid": gradient["objective_train"] <= grid["objective_train"],
    }
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(summary, indent=2) + "\n")
    for name, entry in (("gradient (lbfgs)", gradient), ("paper-grid", grid)):
        print(f"{name:17s} lam {entry['lam']:.3f}  lam_bar {entry['lam_bar']:.3f}  "
              f"{entry['vehicle_simulations']:7d} vehicle simulations  objective train {entry['objective_train']:.4g}, "
              f"held-out {entry['objective_held_out']:.4g}  {entry['wall_time_s']:.0f} s")
    print(f"paper-grid / gradient simulations: {summary['simulations_ratio']:.1f}x; wrote {RESULTS}")


if __name__ == "__main__":
    main()
