"""The paper's experiments: the nominal case of Fig. 4, as files and a table."""

from __future__ import annotations

from pathlib import Path

from experiments import outputs, plots
from experiments.config import ControllerSpec, RunConfig
from experiments.report import format_table, metrics_report
from remus_jax.simulate import Trajectory, simulate

NOMINAL_CONTROLLERS = ("h2", "h2_printed", "pd")


def nominal_runs(config: RunConfig = RunConfig()) -> dict[str, Trajectory]:
    """H2 (eq. 37), H2 with the printed gain and Prestero PD on the configured vehicle."""
    runs = {}
    for name in NOMINAL_CONTROLLERS:
        spec = ControllerSpec(name=name, lam=config.controller.lam, lam_bar=config.controller.lam_bar)
        cascade = spec.build(config.design, config.scenario.dt)
        runs[name] = simulate(config.vehicle, cascade, config.scenario)
    return runs


def reproduce(out: str | Path, config: RunConfig = RunConfig()) -> dict:
    """Write fig4.png and metrics.json to `out`, print the table, return the metrics."""
    out = outputs.ensure_dir(out)
    runs = nominal_runs(config)
    nominal = {name: metrics_report(trajectory, config.scenario) for name, trajectory in runs.items()}
    metrics = {"nominal": nominal}
    figure = plots.nominal_figure(runs)
    outputs.write_figure(out / "fig4.png", figure)
    plots.close(figure)
    outputs.write_json(out / "metrics.json", metrics)
    print(f"Nominal vehicle, dt = {config.scenario.dt:g} s, lam = {config.controller.lam:g}, "
          f"lam_bar = {config.controller.lam_bar:g}")
    print(format_table(nominal))
    print(f"wrote {out / 'fig4.png'} and {out / 'metrics.json'}")
    return metrics
