"""The tests' tiny tuning problem: the deployment scenario, short and coarse (its limits, noise and
goals at a fraction of the cost), on a dozen vehicles. The tunes of the fast suite use these sizes,
so that they share their compiled programs."""

import dataclasses
import tomllib

from experiments.tune.config import TuneConfig, tune_config_from_tables
from experiments.tune.reporting import Reporting

TINY_TOML = """[scenario]
dt = 0.1
horizon = 240.0
pitch_disturbance_time = 60.0
depth_disturbance_time = 120.0

[tuning]
training_samples = 12
held_out_samples = 12
max_iterations = 4
max_outer = 2
margin_samples = 8
landscape_points = 3
landscape_vehicles = 4
"""
"""`remus-jax tune --config` of the tiny problem (a 3 x 3 landscape over 4 vehicles)."""

TINY = tune_config_from_tables(tomllib.loads(TINY_TOML))
"""The same as a `TuneConfig`."""

QUICK = Reporting(landscape_points=0, report_steps=(1.0,), report_horizon=100.0)
"""For a tune whose landscape and decision report no test reads: neither moves the tuned point."""


def quick(config: TuneConfig = TINY, **changes) -> TuneConfig:
    """`config` with `changes` and the `QUICK` reporting."""
    return dataclasses.replace(config, reporting=QUICK, **changes)
