"""`remus-jax steps`: depth steps on the nonlinear 6-DOF REMUS, with the fin saturating, beside the linear plant.

For each controller (H2 at the paper's values, H2 at tuned values, Prestero's PD)
and each step size (1, 5 and 10 m by default), one run of the trimmed 6-DOF
vehicle and one of the paper's linear plant, in `STEP_SCENARIO` (the depth command
ramped at `GUIDANCE_RATE` and paced by the fin's reserve, the fin limited to 13.6 deg and the
pitch command to 30 deg, anti-windup on, no output disturbances, dt = 0.05 s, 400 s) with any
[scenario] settings and flags on top of it (`--reference-rate none` gives the bare step,
`--guidance-reserve-deg none` the fixed ramp).
Writes steps.json, steps.png and the table.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from experiments import outputs, plots, viewer, viewer_logs
from experiments.config import RunConfig
from experiments.controller_spec import ControllerSpec
from remus_jax.controllers.h2 import PAPER_LAM, PAPER_LAM_BAR
from remus_jax.analysis.closed_loop import largest_delay, loop_spectral_radius
from remus_jax.plants.linear import depth_plane_model
from experiments.report import stability_report
from remus_jax.plants.flight_model import flight_model
from remus_jax.plants.heave import heave_model
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.margins import plant_margins
from remus_jax.analysis.loop_gain import controller_responses
from remus_jax.analysis.metrics import step_figures
from remus_jax.plants.run_plant import DEPTH_PLANE
from remus_jax.plants.flying import SixDofPlant, fly
from remus_jax.scenario import GUIDANCE_RATE, GUIDANCE_RESERVE, PITCH_COMMAND_LIMIT, REMUS_FIN_LIMIT, Scenario
from remus_jax.validation import RemusValueError

STEPS_M = (1.0, 5.0, 10.0)
TUNED = (1.82, 6.52)
"""Where `remus-jax tune` with its defaults ends (README, "Tuning"); pass --tuned to use another result."""
HEAVE = (1.0, 10.0, 1.5)
"""lambda, lambda-bar and k_q of the heave-aware H2 cascade (`remus_jax.controllers.heave`); pass --heave to use another."""
RATE_PD = (0.3, 3.0, -0.3)
"""Kp, tau_d and gamma of a PD on the measured pitch rate that flies the nominal 6-DOF vehicle; pass
--rate-pd to use another (e.g. where `remus-jax tune --plant nonlinear --controller pd` ends)."""
LINEAR_DELAY_LIMIT = 2.0
"""The largest delay searched for on the linearised loop [s]."""


def controllers(tuned: tuple[float, float] = TUNED, heave: tuple[float, float, float] = HEAVE,
                rate_pd: tuple[float, float, float] = RATE_PD) -> dict[str, ControllerSpec]:
    """The steps' controllers by name: the paper's H2, the H2 at tuned values, the heave-aware H2,
    Prestero's PD (error derivative, his gains) and a PD on the pitch rate."""
    return {
        "H2 paper": ControllerSpec.of("h2", lam=PAPER_LAM, lam_bar=PAPER_LAM_BAR),
        "H2 tuned": ControllerSpec.of("h2", lam=tuned[0], lam_bar=tuned[1]),
        "H2 heave": ControllerSpec.of("h2_heave", lam=heave[0], lam_bar=heave[1], k_q=heave[2]),
        "PD": ControllerSpec("pd"),
        "PD rate": ControllerSpec.of("pd_rate", Kp=rate_pd[0], tau_d=rate_pd[1], gamma=rate_pd[2]),
    }


def linearised_report(base: RunConfig, specs: dict[str, ControllerSpec], plant: SixDofPlant) -> dict:
    """Per controller, on the nominal 6-DOF vehicle's full linearisation at trim (`remus_jax.plants.flight_model`,
    the model the tuner's goals and the decision report use) and on its 4-state (w, q, z, theta) model: the
    closed loop's spectral radius at the vehicle's delay and the largest delay it tolerates
    (`remus_jax.analysis.closed_loop`), beside the same on the paper's 3-state model, and the peak sensitivity Ms
    at the fin input (`remus_jax.analysis.margins`; with an open-loop unstable plant the gain and phase margins at
    a crossover are no stability margins, Ms still bounds the input uncertainty the loop tolerates). A
    loop whose radius is 1 or more has no Ms: it is None, printed "unstable"."""
    dt, tau = base.scenario.dt, float(base.vehicle.tau)
    flying = fly(base.vehicle, plant, fin_limit=base.scenario.fin_limit)
    full, four = flight_model(flying), heave_model(flying)
    three = depth_plane_model(base.vehicle)
    steps = int(round(tau / dt))
    report = {}
    for name, spec in specs.items():
        cascade = spec.build(base.design, dt, plant.design_model)
        report[name] = {
            f"{model}_spectral_radius": loop_spectral_radius(linear, cascade, dt, steps)
            for model, linear in (("full", full), ("four_state", four), ("three_state", three))}
        responses = controller_responses(cascade, dt, margin_omega(dt))
        for model, linear in (("full", full), ("four_state", four), ("three_state", three)):
            report[name][f"{model}_largest_delay_s"] = largest_delay(linear, cascade, dt, LINEAR_DELAY_LIMIT)
        # Ms bounds the input uncertainty a stable loop tolerates; an unstable loop has no margin to report.
        for model, linear in (("full", full), ("four_state", four)):
            stable = report[name][f"{model}_spectral_radius"] < 1.0
            report[name][f"{model}_ms"] = float(plant_margins(linear, tau, responses).ms) if stable else None
    return report


STEP_SCENARIO = Scenario(dt=0.05, horizon=400.0, pitch_disturbance=0.0, depth_disturbance=0.0,
                         fin_limit=REMUS_FIN_LIMIT, pitch_command_limit=PITCH_COMMAND_LIMIT,
                         reference_rate=GUIDANCE_RATE, guidance_reserve=GUIDANCE_RESERVE)
"""The steps' scenario before the step size: no disturbances, the REMUS limits in the loop, the
depth change ramped at `GUIDANCE_RATE` (a 10 m change takes 200 s, so the run is 400 s) and paced by
the fin's reserve (`GUIDANCE_RESERVE`), as the 6-DOF tune flies it: the ramp slows where the
low-passed fin comes within 2 deg of its limit (`--guidance-reserve-deg none` keeps the rate fixed)."""


def check_steps(steps_m, base: RunConfig) -> tuple[float, ...]:
    """The step sizes, each a finite depth change other than 0 [m] that `base.scenario`'s ramp completes
    before its settling window."""
    for step in steps_m:
        if not (math.isfinite(step) and step != 0):
            raise RemusValueError(f"--step {step:g} is not allowed; a step is a finite depth change other than 0 m")
        try:
            base.scenario.replace(reference_depth=float(step))
        except RemusValueError as error:
            raise RemusValueError(f"--step {step:g}: {error}") from None
    return tuple(float(step) for step in steps_m)


def step_report(trajectory, scenario: Scenario) -> dict:
    """Time in saturation, overshoot, ISE, settling (the arrival at the final depth, where the decision report's
    settling tracks the depth command) and the final error of one step run (`remus_jax.analysis.metrics.step_figures`;
    no time in saturation without a fin limit), beside the stability verdict."""
    figures = step_figures(trajectory, scenario)
    verdict = stability_report(trajectory, scenario)
    return {
        "stable": verdict["stable"],
        "tail_peak_to_peak_m": verdict["tail_peak_to_peak_m"],
        "saturated_s": figures["saturated_s"],
        "overshoot_pct": figures["overshoot_pct"],
        "ise": figures["ise_target"],
        "settling_s": figures["arrival_time_s"],
        "final_error_m": figures["final_target_error_m"],
        "peak_pitch_deg": None if figures["tumbled"] else figures["peak_pitch_deg"],
        "tumbled": figures["tumbled"],
    }


def run_steps(out: str | Path, base: RunConfig = RunConfig(scenario=STEP_SCENARIO), *, steps_m=STEPS_M,
              specs: dict[str, ControllerSpec] | None = None, plant: SixDofPlant = SixDofPlant(),
              recording: viewer.Recording | None = None) -> dict:
    """Every controller (`specs`, default `controllers()`) on every step, on the 6-DOF and the linear
    plant, in `base.scenario` with the step as its reference; write steps.json and steps.png."""
    specs = controllers() if specs is None else specs
    out = outputs.ensure_dir(out)
    results, runs = {}, {}
    for step_m in steps_m:
        scenario = base.scenario.replace(reference_depth=step_m)
        for name, spec in specs.items():
            for chosen in (plant, DEPTH_PLANE):
                config = dataclasses.replace(base, scenario=scenario, controller=spec, plant=chosen)
                trajectory = config.simulate()
                results.setdefault(f"{step_m:g} m", {}).setdefault(name, {})[chosen.name] = step_report(trajectory,
                                                                                                       scenario)
                runs[(step_m, name, chosen.name)] = trajectory
    fin_limit = base.scenario.fin_limit
    summary = {"tau_s": float(base.vehicle.tau), "dt": base.scenario.dt, "horizon_s": base.scenario.horizon,
               "reference_rate_m_s": base.scenario.reference_rate,
               "guidance_reserve_deg": None if base.scenario.guidance_reserve is None else
               math.degrees(base.scenario.guidance_reserve), "plant": dataclasses.asdict(plant),
               "controllers": {name: dataclasses.asdict(spec) for name, spec in specs.items()},
               "linearised": linearised_report(base, specs, plant),
               "fin_limit_deg": None if fin_limit is None else math.degrees(fin_limit), "results": results}
    outputs.write_json(out / "steps.json", summary)
    figure = plots.steps_figure(runs, steps_m, list(specs), (plant.name, DEPTH_PLANE.name))
    outputs.write_figure(out / "steps.png", figure)
    plots.close(figure)
    table = format_steps_table(results) + "\n\n" + format_linearised_table(summary["linearised"], summary["tau_s"])
    if recording is not None:
        for (step_m, name, plant_name), trajectory in runs.items():
            prefix = f"steps/{step_m:g}m/{name.replace(' ', '_')}/{plant_name}"
            viewer_logs.log_trajectory(recording, prefix, trajectory, fin_limit)
        recording.text("run/config", viewer_logs.config_document("remus-jax steps", summary | {"results": None}, [table]))
    return summary | {"table": table}


def steps_blueprint(steps_m=STEPS_M, names=tuple(controllers()), plants=(SixDofPlant.name, DEPTH_PLANE.name)):
    sections = {f"{step_m:g} m": [f"steps/{step_m:g}m/{name.replace(' ', '_')}/{plant}/depth"
                                  for name in names for plant in plants]
                for step_m in steps_m}
    return viewer_logs.blueprint(sections)


def _ms_text(ms: float | None) -> str:
    """Ms, or "unstable" for a loop that has none (`linearised_report`)."""
    return "unstable" if ms is None else f"{ms:.3g}"


def format_linearised_table(report: dict, tau: float) -> str:
    models = (("full", "full"), ("four_state", "4-state"), ("three_state", "3-state"))
    columns = []
    for key, label in models:
        columns += [(f"{key}_spectral_radius", f"rho {label}", "11.5f"),
                    (f"{key}_largest_delay_s", f"max delay {label}", "15.2f")]
        if key != "three_state":
            columns.append((f"{key}_ms", f"Ms {label}", None))
    header = (f"{'controller':>9}  " + "  ".join(f"{label:>{max(len(label), 11)}}" for _, label, _ in columns)
              + f"   (spectral radius at tau = {tau:g} s; < 1 is stable)")
    lines = [header, "-" * len(header)]
    for name, r in report.items():
        cells = []
        for key, label, spec in columns:
            width = max(len(label), 11)
            text = _ms_text(r[key]) if spec is None else (f"{r[key]:{spec}} s" if key.endswith("_s") else
                                                           f"{r[key]:{spec}}")
            cells.append(f"{text:>{width}}")
        lines.append(f"{name:>9}  " + "  ".join(cells))
    return "\n".join(lines)


def format_steps_table(results: dict) -> str:
    header = (f"{'step':>5}  {'controller':>9}  {'plant':>9}  {'stable':>6}  {'saturated s':>11}  {'overshoot %':>11}  "
              f"{'ISE m^2 s':>10}  {'settling s':>10}  {'final e_z m':>11}  {'p2p last 60 s m':>15}  {'peak pitch':>10}")
    lines = [header, "-" * len(header)]
    for step, by_controller in results.items():
        for name, by_plant in by_controller.items():
            for plant, r in by_plant.items():
                pitch = "tumbled" if r["tumbled"] else f"{r['peak_pitch_deg']:.1f} deg"
                settling = "never" if math.isinf(r["settling_s"]) else f"{r['settling_s']:.1f}"
                lines.append(f"{step:>5}  {name:>9}  {plant:>9}  {'yes' if r['stable'] else 'NO':>6}  "
                             f"{r['saturated_s']:11.1f}  {r['overshoot_pct']:11.1f}  {r['ise']:10.4g}  {settling:>10}  "
                             f"{r['final_error_m']:+11.3g}  {r['tail_peak_to_peak_m']:15.3g}  {pitch:>10}")
    return "\n".join(lines)
