"""Batch evaluation of one cascade over an uncertain fleet: summary, figures, timing."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import jax
import numpy as np

from experiments import outputs, plots, viewer, viewer_logs
from experiments.config import RunConfig
from remus_jax.chunks import padded_piece
from remus_jax.delay import is_whole
from remus_jax.analysis.statistics import fleet_summary
from remus_jax.fleet import engine_of, evaluate_fleet, fleet_envelope
from remus_jax.analysis.closed_loop import decay_of_radius
from remus_jax.analysis.fleet_analysis import FleetAnalysis
from remus_jax.plants.run_plant import DEPTH_PLANE, RunPlant
from remus_jax.analysis.frequency import default_omega
from remus_jax.analysis.robust import robust_margins, uncertainty_responses
from remus_jax.scenario import REMUS_FIN_LIMIT
from remus_jax.uncertainty import batch_size, sample_vehicles, take

ROBUST_SAMPLES = 10_000
"""The multiplicative bounds Delta_m, Delta_1m use at most this many of the samples (the classical margins,
the plant's `margin_samples`, `remus_jax.plants.run_plant`)."""
ENVELOPE_SAMPLES = 256
"""Fig. 5 bands use at most this many of the stable samples."""
RADIUS_TOLERANCE = 1e-9
"""A linear loop counts as growing when its spectral radius exceeds 1 by more than this."""
def margin_count(vehicles, plant: RunPlant = DEPTH_PLANE) -> int:
    """How many of a fleet's first vehicles its classical margins are taken over (`RunPlant.margin_samples`)."""
    return min(batch_size(vehicles), plant.margin_samples)


def linear_radii(vehicles, simulated, cascade, scenario, chunk_size: int = 10_000,
                 plant: RunPlant = DEPTH_PLANE) -> np.ndarray | None:
    """Per vehicle, the spectral radius of the unlimited linear loop (`remus_jax.analysis.closed_loop`) on the model
    `plant` judges it on (`RunPlant.loop_radii`) for the flown vehicles `simulated` (default `vehicles`). None where
    a delay is not one whole number of steps for every vehicle."""
    flown = vehicles if simulated is None else simulated
    taus = np.unique(np.asarray(flown.tau, dtype=float))
    if taus.size != 1 or not is_whole(float(taus[0]), scenario.dt):
        return None
    return plant.loop_radii(flown, cascade, scenario.dt, int(round(float(taus[0]) / scenario.dt)), chunk_size)


def linear_divergence(vehicles, simulated, cascade, scenario, chunk_size: int = 10_000,
                      plant: RunPlant = DEPTH_PLANE) -> np.ndarray | None:
    """Per vehicle, whether the unlimited linear loop grows (`linear_radii` above 1): exact for the
    depth-plane plant, whose equilibrium a limit cannot then make stable; on the 6-DOF plant the trim
    is then an unstable equilibrium of the loop (Lyapunov's indirect method), which the vehicle leaves,
    at best for a limit cycle. None where `linear_radii` is."""
    return growing_loops(linear_radii(vehicles, simulated, cascade, scenario, chunk_size, plant))


def growing_loops(radii: np.ndarray | None) -> np.ndarray | None:
    """Which loops of `linear_radii` grow (None where there are no radii)."""
    return None if radii is None else radii > 1.0 + RADIUS_TOLERANCE


def pieces(count: int, size: int) -> list[np.ndarray]:
    """The indices 0 .. count - 1 in consecutive pieces of exactly `size`, the last padded with the last index: a
    bound over the vehicles of each is the same, and one compiled program serves every piece (a short last one
    would compile its own, e.g. 10,000 held-out vehicles in pieces of 256)."""
    return [padded_piece(start, size, count) for start in range(0, count, size)]


def fleet_report(design, vehicles, cascade, scenario, omega, *, simulated=None, plant: RunPlant = DEPTH_PLANE,
                 **options):
    """Costs, fleet summary with robust and classical margins, the fleet's analysis and responses of one cascade on
    a fleet.

    `simulated` is what runs (default `vehicles`; e.g. their 6-DOF counterparts on `plant`). Whether each settles
    is decided without the scenario's measurement noise, and not where its linearised loop grows; the
    costs are those of the scenario as given. The
    margins (`summary["robust"]`, and the worst classical ones at the fin input in
    `summary["margins"]`, see `RunPlant.margins`) are of at most `ROBUST_SAMPLES` vehicles;
    `options` go to `evaluate_fleet`. The analysis (`remus_jax.analysis.fleet_analysis.FleetAnalysis`: the
    classical margins of those vehicles, every loop's decay rate where the plant judges its loops by their linear
    models, the robust margins, and for a set each model's own) is what the goals' measures read (`tuning.goals`).
    """
    flown = vehicles if simulated is None else simulated
    costs = evaluate_fleet(flown, cascade, scenario, **options)
    if scenario.noisy:
        # Whether a loop settles is decided on the loop, not on a noisy signal: measurement noise keeps the
        # fin and the depth moving, and the band that calls a run settled is for the loop's own motion. The
        # costs stay those of the noisy runs.
        costs["stable"] = evaluate_fleet(flown, cascade, scenario.noise_free(), **options)["stable"]
    radii = linear_radii(vehicles, simulated, cascade, scenario, options.get("chunk_size", 10_000), plant)
    growing = growing_loops(radii)
    if growing is not None:
        # A loop whose linearisation grows does not settle, however small its last 60 s look.
        costs["stable"] = costs["stable"] & ~growing
    fin_limit = scenario.fin_limit if scenario.fin_limit is not None else REMUS_FIN_LIMIT
    summary = fleet_summary(costs, vehicles, fin_limit, scenario.horizon)
    summary["linear_divergence"] = None if growing is None else {
        "checked": int(growing.size), "growing": int(growing.sum())}
    count = min(batch_size(vehicles), ROBUST_SAMPLES)
    # In chunks of the fleet's chunk size: a held-out fleet then reuses the training fleet's programs.
    size = min(options.get("chunk_size", count), count)
    parts = [uncertainty_responses(design, take(vehicles, piece), cascade, scenario.dt, omega)
             for piece in pieces(count, size)]
    # The bounds are the largest over the vehicles, exactly the same in pieces (and with a vehicle repeated).
    responses = parts[0]._replace(Delta_m=np.max([part.Delta_m for part in parts], axis=0),
                                  Delta_1m=np.max([part.Delta_1m for part in parts], axis=0))
    robust = robust_margins(responses)
    summary["robust"] = {name: float(value) for name, value in robust.items()}
    count = margin_count(vehicles, plant)
    each = plant.margins(take(flown, np.arange(count)), cascade, scenario.dt, min(size, count))
    decay = None if radii is None else decay_of_radius(radii, scenario.dt)
    # A set of models (`RunPlant.groups`): every model's own analysis, and how many of its vehicles do not settle.
    grouped, measured = plant.groups(batch_size(vehicles)), plant.groups(count)
    analysis = FleetAnalysis(each, decay, robust, {
        name: FleetAnalysis(take(each, measured[name]), None if decay is None else decay[index])
        for name, index in grouped.items()} or None)
    summary["margins_of"] = count
    summary["margins"] = analysis.worst()
    stable = np.asarray(costs["stable"], bool)
    if grouped:
        summary["models"] = {name: {"n": int(index.size), "unstable": int(np.sum(~stable[index])),
                                    "margins": analysis.models[name].worst()}
                             for name, index in grouped.items()}
    return costs, summary, analysis, responses


def evaluate(
    config: RunConfig,
    samples: int,
    seed: int,
    *,
    chunk_size: int = 10_000,
    on_chunk: Callable[[int, int], None] | None = None,
) -> dict:
    """Sample the fleet from the configured uncertainty set, evaluate it, and return summary, robust margins
    and plot data."""
    started = time.perf_counter()
    vehicles = sample_vehicles(config.uncertainty_set, config.vehicle, jax.random.key(seed), samples)
    cascade = config.cascade()
    scenario = config.scenario
    simulated = config.simulated(vehicles)
    # Compile (and run one chunk) first, so the throughput below is simulation only.
    evaluate_fleet(take(simulated, np.arange(min(chunk_size, samples))), cascade, scenario, chunk_size=chunk_size,
                   engine=config.engine)
    finished = []

    def chunk_done(done: int, total: int) -> None:
        finished.append(time.perf_counter())
        if on_chunk is not None:
            on_chunk(done, total)

    simulation_started = time.perf_counter()
    costs, summary, _, responses = fleet_report(
        config.design, vehicles, cascade, scenario, default_omega(scenario.dt), simulated=simulated, plant=config.plant,
        chunk_size=chunk_size, on_chunk=chunk_done, engine=config.engine,
    )
    simulation_s = finished[-1] - simulation_started
    summary["plant"] = config.plant.describe()
    summary["uncertainty"] = uncertainty_record(config)
    summary["wall_time_s"] = time.perf_counter() - started
    summary["vehicle_steps_per_s"] = samples * scenario.num_steps / simulation_s
    summary["engine"] = engine_of(simulated, cascade, scenario, config.engine)
    # The bands are over stable vehicles: one that diverged to the state clamp would stretch them to +-1e6.
    stable = np.flatnonzero(np.asarray(costs["stable"], bool))
    chosen = stable[:ENVELOPE_SAMPLES] if stable.size else np.arange(min(samples, ENVELOPE_SAMPLES))
    envelope = fleet_envelope(take(simulated, chosen), cascade, scenario)
    envelope["vehicles"] = {"n": int(chosen.size), "stable_only": bool(stable.size), "unstable_left_out":
                            int(samples - stable.size) if stable.size else 0}
    nominal = config.simulate(cascade=cascade)
    worst_index = summary["worst_vehicle"]["index"] if summary["worst_vehicle"] else 0
    worst = config.simulate(take(vehicles, worst_index), cascade)
    return {"summary": summary, "costs": costs, "envelope": envelope, "nominal": nominal, "worst": worst,
            "responses": responses, "vehicles": vehicles}


def uncertainty_record(config: RunConfig) -> dict:
    """The fleet's uncertainty set, for result files: per parameter its spread, distribution and truncation."""
    return {name: dataclasses.asdict(spread) for name, spread in config.uncertainty}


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
        viewer_logs.log_trajectory(recording, f"nominal/{name}", result["nominal"], config.scenario.fin_limit)
        viewer_logs.log_fleet(recording, name, result["envelope"], result["worst"])
        recording.text("run/config", viewer_logs.config_document(
            f"remus-jax batch: {name}, {samples} vehicles",
            {"config": dataclasses.asdict(config), "samples": samples, "seed": seed},
            [json.dumps(outputs.jsonable(summary), indent=2)]))
    return result


def batch_blueprint(name: str):
    """Tabs: the fleet's bands, then the nominal vehicle's run."""
    return viewer_logs.blueprint({f"fleet {name}": viewer_logs.fleet_views(name),
                             f"nominal {name}": viewer_logs.trajectory_views(f"nominal/{name}")},
                            names=viewer_logs.fleet_view_names(name))
