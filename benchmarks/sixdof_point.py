"""The default 6-DOF tune's recorded point and its margin plants, as the phase-one benchmarks take them
(`sixdof_noise_front.py`, `phase_one_cost.py`)."""

from __future__ import annotations

import json
from pathlib import Path

from experiments.cli import parser as cli_parser
from experiments.commands.tune import tune_config
from experiments.tune.fleet import sample_fleet

ROOT = Path(__file__).resolve().parents[1]
TUNED = ROOT / "benchmarks" / "results" / "tuning" / "sixdof-dynamic" / "result.json"


def tuned_point():
    """(result.json of the default 6-DOF tune, its `TuneConfig`, the point's natural values, the 272 margin plants)."""
    tuned = json.loads(TUNED.read_text())
    config = tune_config(cli_parser().parse_args(["tune", "--plant", "nonlinear", "--controller", tuned["controller"]]))
    start = tuple(float(tuned[name]) for name in config.problem.names)
    plants = sample_fleet(config, config.seed, config.training_samples).margin_vehicles
    return tuned, config, start, plants
