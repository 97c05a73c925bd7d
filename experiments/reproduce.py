"""The paper's experiments: nominal (Fig. 4), uncertain (Fig. 5), robust stability (Fig. 6).

All on the paper's linear depth-plane plant, as in the paper; the 6-DOF vehicle is flown
by `remus-jax steps`, `batch --plant nonlinear` and `tune --plant nonlinear`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from experiments import batch, outputs, plots, viewer, viewer_logs
from experiments.config import RunConfig
from experiments.report import format_fleet_table, format_table, metrics_report
from remus_jax.plants.run_plant import DEPTH_PLANE
from remus_jax.signals import Trajectory
from remus_jax.simulate import simulate

NOMINAL_CONTROLLERS = ("h2", "h2_printed", "pd")


def nominal_runs(config: RunConfig = RunConfig()) -> dict[str, Trajectory]:
    """H2 (eq. 37), H2 with the printed gain and Prestero PD on the configured vehicle."""
    runs = {}
    for name in NOMINAL_CONTROLLERS:
        spec = config.controller.changed(name)
        cascade = spec.build(config.design, config.scenario.dt)
        runs[name] = simulate(config.vehicle, cascade, config.scenario)
    return runs


def reproduce(out: str | Path, config: RunConfig = RunConfig(), *, samples: int = 1000, seed: int = 0,
              recording: viewer.Recording | None = None, on_stage: Callable[[str], None] | None = None) -> dict:
    """Write fig4.png, fig5.png, fig6.png and metrics.json to `out`, print tables, return the metrics.

    With a `recording`, the nominal runs and the fleets also go to the rerun viewer;
    `on_stage` hears what is being computed, before each long part.
    """
    if config.plant != DEPTH_PLANE:
        raise ValueError(f"reproduce flies {DEPTH_PLANE.title}; config.plant is {config.plant.title}")
    stage = on_stage or (lambda text: None)
    out = outputs.ensure_dir(out)
    stage(f"[1/3] nominal runs of {', '.join(NOMINAL_CONTROLLERS)} ({config.scenario.num_steps} steps each)")
    runs = nominal_runs(config)
    nominal = {name: metrics_report(trajectory, config.scenario) for name, trajectory in runs.items()}
    figure = plots.nominal_figure(runs, fin_limit=config.scenario.fin_limit)
    outputs.write_figure(out / "fig4.png", figure)
    plots.close(figure)
    values = config.controller.changed("h2").values
    print(f"Nominal vehicle, dt = {config.scenario.dt:g} s, lam = {values['lam']:g}, lam_bar = {values['lam_bar']:g}")
    print(format_table(nominal))

    uncertain = {}
    for index, name in enumerate(NOMINAL_CONTROLLERS):
        stage(f"[2/3] fleet {index + 1} of {len(NOMINAL_CONTROLLERS)}: {samples} uncertain vehicles on {name}")
        spec = config.controller.changed(name)
        uncertain[name] = batch.evaluate(dataclasses.replace(config, controller=spec), samples, seed)
    figure = plots.envelope_figure({name: uncertain[name] for name in ("h2", "pd")}, fin_limit=config.scenario.fin_limit)
    outputs.write_figure(out / "fig5.png", figure)
    plots.close(figure)
    stage("[3/3] figures 5 and 6, robust-stability bounds")
    figure = plots.robustness_figure(uncertain["h2"]["responses"])
    outputs.write_figure(out / "fig6.png", figure)
    plots.close(figure)
    summaries = {name: result["summary"] for name, result in uncertain.items()}
    print(f"\nUncertain vehicles: {samples} samples (seed {seed}) of the paper's set")
    print(format_fleet_table(summaries))

    metrics = {"nominal": nominal, "uncertain": summaries}
    outputs.write_json(out / "metrics.json", metrics)
    print(f"wrote fig4.png, fig5.png, fig6.png and metrics.json to {out}")
    if recording is not None:
        for name, trajectory in runs.items():
            viewer_logs.log_trajectory(recording, f"nominal/{name}", trajectory, config.scenario.fin_limit)
            viewer_logs.log_fleet(recording, name, uncertain[name]["envelope"], uncertain[name]["worst"])
        recording.text("run/config", viewer_logs.config_document(
            "remus-jax reproduce", {"config": dataclasses.asdict(config), "samples": samples, "seed": seed},
            [format_table(nominal), format_fleet_table(summaries)]))
    return metrics


def reproduce_blueprint():
    """Tabs: each controller's nominal run, then each controller's fleet."""
    sections = {f"nominal {name}": viewer_logs.trajectory_views(f"nominal/{name}") for name in NOMINAL_CONTROLLERS}
    sections |= {f"fleet {name}": viewer_logs.fleet_views(name) for name in NOMINAL_CONTROLLERS}
    names = {origin: title for name in NOMINAL_CONTROLLERS for origin, title in viewer_logs.fleet_view_names(name).items()}
    return viewer_logs.blueprint(sections, names=names)
