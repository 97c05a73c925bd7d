"""Batch evaluation of one cascade over an uncertain fleet: summary, figures, timing."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from experiments import outputs, plots, viewer
from experiments.config import RunConfig
from remus_jax.fleet import evaluate_fleet, fleet_envelope, fleet_summary
from remus_jax.margins import fleet_margins, worst_margins
from remus_jax.robust import default_omega, robust_margins, uncertainty_responses
from remus_jax.scenario import REMUS_FIN_LIMIT
from remus_jax.uncertainty import PAPER_UNCERTAINTY, UncertaintySet, batch_size, sample_vehicles, take

ROBUST_SAMPLES = 10_000
"""The multiplicative bounds Delta_m, Delta_1m use at most this many of the samples."""
ENVELOPE_SAMPLES = 256
"""Fig. 5 bands use at most this many of the samples."""


def fleet_report(design, vehicles, cascade, scenario, omega, *, simulated=None, **options):
    """Costs, fleet summary with robust and classical margins, margins and responses of one cascade on a fleet.

    `simulated` is what runs (default `vehicles`; e.g. their 6-DOF counterparts); the
    margins (`summary["robust"]`, and the worst classical ones at the fin input in
    `summary["margins"]`) are of the depth-plane `vehicles`, at most `ROBUST_SAMPLES` of them;
    `options` go to `evaluate_fleet`.
    """
    costs = evaluate_fleet(vehicles if simulated is None else simulated, cascade, scenario, **options)
    fin_limit = scenario.fin_limit if scenario.fin_limit is not None else REMUS_FIN_LIMIT
    summary = fleet_summary(costs, vehicles, fin_limit)
    count = min(batch_size(vehicles), ROBUST_SAMPLES)
    responses = uncertainty_responses(design, take(vehicles, np.arange(count)), cascade, scenario.dt, omega)
    margins = robust_margins(responses)
    summary["robust"] = {name: float(value) for name, value in margins.items()}
    classical = worst_margins(fleet_margins(take(vehicles, np.arange(count)), cascade, scenario.dt))
    summary["margins"] = {name: float(value) for name, value in classical.items()}
    return costs, summary, margins, responses


def evaluate(
    config: RunConfig,
    samples: int,
    seed: int,
    *,
    uncertainty: UncertaintySet = PAPER_UNCERTAINTY,
    chunk_size: int = 10_000,
    on_chunk: Callable[[int, int], None] | None = None,
) -> dict:
    """Sample the fleet, evaluate it, and return summary, robust margins and plot data."""
    started = time.perf_counter()
    vehicles = sample_vehicles(uncertainty, config.vehicle, jax.random.key(seed), samples)
    cascade = config.cascade()
    scenario = config.scenario
    simulated = config.simulated(vehicles)
    # Compile (and run one chunk) first, so the throughput below is simulation only.
    evaluate_fleet(take(simulated, np.arange(min(chunk_size, samples))), cascade, scenario, chunk_size=chunk_size)
    finished = []

    def chunk_done(done: int, total: int) -> None:
        finished.append(time.perf_counter())
        if on_chunk is not None:
            on_chunk(done, total)

    simulation_started = time.perf_counter()
    costs, summary, _, responses = fleet_report(
        config.design, vehicles, cascade, scenario, default_omega(scenario.dt), simulated=simulated,
        chunk_size=chunk_size, on_chunk=chunk_done,
    )
    simulation_s = finished[-1] - simulation_started
    summary["plant"] = "linear" if config.plant is None else dataclasses.asdict(config.plant)
    summary["wall_time_s"] = time.perf_counter() - started
    summary["vehicle_steps_per_s"] = samples * scenario.num_steps / simulation_s
    envelope = fleet_envelope(take(simulated, np.arange(min(samples, ENVELOPE_SAMPLES))), cascade, scenario)
    nominal = config.simulate(cascade=cascade)
    worst_index = summary["worst_vehicle"]["index"] if summary["worst_vehicle"] else 0
    worst = config.simulate(take(vehicles, worst_index), cascade)
    return {"summary": summary, "costs": costs, "envelope": envelope, "nominal": nominal, "worst": worst,
            "responses": responses}


def run_batch(out: str | Path, config: RunConfig, samples: int, seed: int, *,
              recording: viewer.Recording | None = None, **options) -> dict:
    """`evaluate`, then write summary.json, histogram.png and envelope.png to `out` (and log to `recording`)."""
    out = outputs.ensure_dir(out)
    result = evaluate(config, samples, seed, **options)
    summary = result["summary"]
    outputs.write_json(out / "summary.json", summary)
    figure = plots.cost_histogram({config.controller.name: result["costs"]})
    outputs.write_figure(out / "histogram.png", figure)
    plots.close(figure)
    figure = plots.envelope_figure({config.controller.name: result}, fin_limit=config.scenario.fin_limit)
    outputs.write_figure(out / "envelope.png", figure)
    plots.close(figure)
    if recording is not None:
        name = config.controller.name
        viewer.log_trajectory(recording, f"nominal/{name}", result["nominal"], config.scenario.fin_limit)
        viewer.log_fleet(recording, name, result["envelope"], result["worst"])
        recording.text("run/config", viewer.config_document(
            f"remus-jax batch: {name}, {samples} vehicles",
            {"config": dataclasses.asdict(config), "samples": samples, "seed": seed},
            [json.dumps(outputs.jsonable(summary), indent=2)]))
    return result


def batch_blueprint(name: str):
    """Tabs: the fleet's bands, then the nominal vehicle's run."""
    return viewer.blueprint({f"fleet {name}": viewer.fleet_views(name),
                             f"nominal {name}": viewer.trajectory_views(f"nominal/{name}")})
