"""The decision report of a tuned controller: what an engineer signing off a dive reads.

For each vehicle given (the nominal one and the worst held-out one), 1 m and 5 m
depth steps with the scenario's actuator limits in the loop (fin, rate and pitch
command; no disturbances and no noise, so the step response itself is measured),
and the classical margins of the loop broken at the fin input
(`remus_jax.analysis.margins`): on the depth-plane model for the linear plant, on the vehicle's
full linearisation at trim (`remus_jax.plants.flight_model`) for the 6-DOF plant. Written to
result.json (`report`), report.md and report.png.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

from experiments import outputs, plots
from experiments.config import RunConfig
from experiments.other_models import judged_elsewhere, verdict_lines
from experiments.report import disk_text
from remus_jax.controllers.cascade import Cascade
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.loop_gain import controller_responses
from remus_jax.analysis.metrics import step_figures
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.scenario import Scenario

REPORT_STEPS = (1.0, 5.0)
"""Depth steps of the report [m]."""
REPORT_HORIZON = 300.0
"""Length of each step run [s]."""


def step_scenario(scenario: Scenario, step_m: float, horizon: float = REPORT_HORIZON) -> Scenario:
    """`scenario`'s limits with a clean depth step: no disturbances, no noise."""
    return scenario.noise_free().replace(reference_depth=step_m, reference_time=0.0, pitch_disturbance=0.0,
                                         depth_disturbance=0.0, pitch_disturbance_time=horizon,
                                         depth_disturbance_time=horizon, horizon=horizon)


def step_row(trajectory, scenario: Scenario) -> dict:
    """Settling (2%, on the command), overshoot, peak pitch, peak applied fin, time at the fin limit and the final
    error of one step run (`remus_jax.analysis.metrics.step_figures`)."""
    figures = step_figures(trajectory, scenario)
    settle = figures["settling_time_s"]
    return {"settling_time_s": settle if math.isfinite(settle) else None,
            **{name: figures[name] for name in ("overshoot_pct", "peak_pitch_deg", "peak_fin_deg", "saturated_s",
                                                "final_error_m")}}


def decision_report(out: Path, run: RunConfig, cascade: Cascade, vehicles: Mapping[str, Vehicle], *,
                    title: str, steps: tuple[float, ...] = REPORT_STEPS, horizon: float = REPORT_HORIZON,
                    plants: Mapping[str, object] | None = None, appendix: str = "") -> dict:
    """Steps (of `steps` metres, `horizon` seconds each) and margins of `cascade` on each named vehicle, flown on
    its plant in `plants` (a set's models, each on its own) or else on the run's; writes report.md (ending with
    `appendix`) and report.png to `out`.

    Returns {"vehicles": {name: {"steps": {"1 m": row, ...}, "margins": {...}, "parameters": {...}}},
    "table": the printed table}.
    """
    dt = run.scenario.dt
    responses = controller_responses(cascade, dt, margin_omega(dt))
    report, runs = {}, {}
    for name, vehicle in vehicles.items():
        plant = (plants or {}).get(name, run.plant)
        rows = {}
        for step_m in steps:
            scenario = step_scenario(run.scenario, step_m, horizon)
            trajectory = RunConfig(scenario=scenario, vehicle=vehicle, design=run.design, plant=plant).simulate(
                vehicle, cascade)
            runs[(name, step_m)] = trajectory
            rows[f"{step_m:g} m"] = step_row(trajectory, scenario)
        margins = plant.vehicle_margins(vehicle, plant.fly(vehicle, fin_limit=run.scenario.fin_limit), responses)
        report[name] = {
            "steps": rows,
            "margins": {key: float(value) for key, value in margins._asdict().items()},
            "parameters": {key: float(np.asarray(value)) for key, value in vars(vehicle).items()},
        }
    # A set of models judges each of its own models (`plants`): the built-in ones it holds are among them.
    elsewhere = {} if plants else judged_elsewhere(run, cascade, vehicles)
    verdicts = verdict_lines(elsewhere)
    table = "\n".join([format_report(report), "", *verdicts])
    figure = plots.report_figure(runs, run.scenario.fin_limit, run.scenario.pitch_command_limit, title)
    outputs.write_figure(out / "report.png", figure)
    plots.close(figure)
    text = markdown(report, title, run.scenario, steps, horizon)
    if verdicts:
        text += "\n".join(["", "## On the other built-in model", "",
                            "The same cascade, unchanged, on the built-in plant it was not tuned on "
                            "(experiments/other_models.py):", "", *[f"- {line}" for line in verdicts], ""])
    outputs.write_bytes(out / "report.md", (text + appendix).encode())
    return {"vehicles": report, "elsewhere": elsewhere, "table": table}


def _cell(value, digits: int = 1) -> str:
    return "never" if value is None else f"{value:.{digits}f}"


def format_report(report: Mapping[str, dict]) -> str:
    """The printed table: one line per vehicle and step, then one per vehicle with its margins."""
    header = f"{'vehicle':>15}  {'step':>5}  {'settle s':>8}  {'overshoot %':>11}  {'peak pitch deg':>14}  " \
             f"{'peak fin deg':>12}  {'saturated s':>11}"
    lines = [header, "-" * len(header)]
    for name, entry in report.items():
        for step, row in entry["steps"].items():
            lines.append(f"{name:>15}  {step:>5}  {_cell(row['settling_time_s']):>8}  {row['overshoot_pct']:>11.1f}  "
                         f"{row['peak_pitch_deg']:>14.1f}  {row['peak_fin_deg']:>12.1f}  {row['saturated_s']:>11.1f}")
    lines.append("")
    header = f"{'vehicle':>15}  {'GM':>6}  {'GM down':>7}  {'PM deg':>6}  {'DM s':>6}  {'Ms':>5}  " \
             f"{'noise->fin pitch':>16}  {'noise->fin depth':>16}  disk margin"
    lines += [header, "-" * len(header)]
    for name, entry in report.items():
        m = entry["margins"]
        lines.append(f"{name:>15}  {m['gain_margin']:>6.2f}  {m['gain_reduction_margin']:>7.3f}  "
                     f"{m['phase_margin_deg']:>6.1f}  {m['delay_margin_s']:>6.2f}  {m['ms']:>5.2f}  "
                     f"{m['noise_to_fin_pitch']:>16.3f}  {m['noise_to_fin_depth']:>16.3f}  "
                     f"{disk_text(m['disk_margin'])}")
    return "\n".join(lines)


def markdown(report: Mapping[str, dict], title: str, scenario: Scenario, steps: tuple[float, ...] = REPORT_STEPS,
             horizon: float = REPORT_HORIZON) -> str:
    """report.md: the steps and margins tables and the figure."""
    limits = []
    if scenario.fin_limit is not None:
        limits.append(f"fin limit {math.degrees(scenario.fin_limit):g} deg")
    if scenario.fin_rate_limit is not None:
        limits.append(f"fin rate limit {math.degrees(scenario.fin_rate_limit):g} deg/s")
    if scenario.pitch_command_limit is not None:
        limits.append(f"pitch command limit {math.degrees(scenario.pitch_command_limit):g} deg")
    lines = [f"# Decision report: {title}", "",
             f"Depth steps of {', '.join(f'{s:g}' for s in steps)} m, {horizon:g} s, "
             f"dt = {scenario.dt:g} s, {', '.join(limits) or 'no actuator limits'}; no disturbances, no noise. "
             "Margins of the loop broken at the fin input.", "",
             "| vehicle | step | settling (2%) s | overshoot % | peak pitch deg | peak fin deg | saturated s |",
             "|---|---|---|---|---|---|---|"]
    for name, entry in report.items():
        for step, row in entry["steps"].items():
            lines.append(f"| {name} | {step} | {_cell(row['settling_time_s'])} | {row['overshoot_pct']:.1f} | "
                         f"{row['peak_pitch_deg']:.1f} | {row['peak_fin_deg']:.1f} | {row['saturated_s']:.1f} |")
    lines += ["", "| vehicle | gain margin | gain-reduction margin | phase margin deg | delay margin s | Ms | "
                  "noise to fin, pitch rad/rad | noise to fin, depth rad/m | disk margin |",
              "|---|---|---|---|---|---|---|---|---|"]
    for name, entry in report.items():
        m = entry["margins"]
        lines.append(f"| {name} | {m['gain_margin']:.2f} | {m['gain_reduction_margin']:.3f} | "
                     f"{m['phase_margin_deg']:.1f} | {m['delay_margin_s']:.2f} | {m['ms']:.2f} | "
                     f"{m['noise_to_fin_pitch']:.3f} | {m['noise_to_fin_depth']:.3f} | {disk_text(m['disk_margin'])} |")
    lines += ["", "The disk margin alpha: the loop stays stable with the fin's gain anywhere in the range and its "
                  "phase shifted by up to the angle given, both at once (remus_jax.analysis.disk)."]
    lines += ["", "Vehicles:", ""]
    for name, entry in report.items():
        parameters = ", ".join(f"{key} = {value:.4g}" for key, value in entry["parameters"].items())
        lines.append(f"- {name}: {parameters}")
    lines += ["", "![steps](report.png)", ""]
    return "\n".join(lines)
