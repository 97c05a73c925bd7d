"""`remus-jax tune`: pick a family's knobs against a training fleet, check them on a held-out one.

By default it tunes in the deployment scenario (`remus_jax.scenario.DEPLOYMENT`: fin
limit, rate limit and pitch-command limit in the loop, anti-windup on, measurement
noise), with the classical margins of the worst training vehicle as hard goals
(`tuning.goals`) enforced by an augmented Lagrangian (`tuning.augmented`). Vehicles
that no controller can hold at depth (`remus_jax.plants.authority`) are counted and left
out of the objective.

Files in the output folder, each written atomically:
- checkpoint.json and checkpoint_state.npz after every iteration (`--resume` continues);
- history.csv (iteration, loss, the knobs, grad_norm, wall_s);
- result.json; report.md and report.png (`experiments.tune.decision`); convergence.png,
  landscape.png, nominal.png.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable, Mapping

import jax
import numpy as np

from experiments import outputs, viewer, viewer_logs
from experiments.tune import decision
from experiments.batch import uncertainty_record
from experiments.tune.checkpoints import load_checkpoint
from experiments.controller_report import controller_section
from experiments.tune.stages import Stages
from experiments.tune.config import TuneConfig
from remus_jax.controllers.families import FAMILIES
from remus_jax.controllers.fin_law import fin_law
from remus_jax.sharding import check_spread
from remus_jax.validation import RemusValueError
from tuning.goals import GOAL, Goals, goal_table
from tuning.optimize import Iteration
from experiments.tune.fleet import (analysed_summaries, authority_report, held_out_part, sample_fleet, summaries,
                                    worst_margin_vehicles)
from experiments.tune.search import START_VEHICLES, gradient_search, paper_grid_search, resolve_start
from experiments.tune.figures import figures, landscape_points, log_iteration, restored_iteration


def preflight(out: str | Path, config: TuneConfig, resume: bool, *, overwrite: bool = False) -> dict | None:
    """Check that a run may start in `out` without touching it: a fresh run needs a folder that
    holds no run (unless `overwrite`: it then replaces that run's files), a resumed one a checkpoint with
    the same settings. Returns that checkpoint."""
    out = Path(out)
    check_spread(config.training_samples)
    if out.exists() and not out.is_dir():
        raise RemusValueError(f"--out {str(out)!r} is a file; it must be a folder")
    if resume:
        return load_checkpoint(out, config.fingerprint())
    if not overwrite and ((out / "checkpoint.json").exists() or (out / "result.json").exists()):
        raise RemusValueError(f"{str(out)!r} already holds a tuning run; pass --resume to continue it, choose "
                              f"another --out, or add --overwrite to start afresh")
    return None


def expected_iterations(config: TuneConfig) -> int | None:
    """About how many iterations a run takes (the progress bar's total): the cap of the first outer
    iteration plus a third of it for each later one, which start near their answer; None for the
    paper-grid search, whose length is not known in advance."""
    if config.method == "paper-grid":
        return None
    cap = config.settings.max_iterations
    return cap + (config.max_outer - 1) * max(1, cap // 3)


def tune(out: str | Path, config: TuneConfig = TuneConfig(), *, resume: bool = False, overwrite: bool = False,
         on_iteration: Callable[[Iteration], None] | None = None,
         on_stage: Callable[[str], None] | None = None,
         recording: viewer.Recording | None = None) -> dict:
    """Run the tuner, evaluate on a held-out fleet, write every output; return result.json's content.

    With a `recording`, every iteration (the restored ones of a resumed run too) and the
    nominal response at its point go to the rerun viewer as they happen; `on_stage` hears
    each long step after the search (the held-out evaluation, the report, the figures).
    """
    with Stages() as stages:
        return _tune(out, config, resume, overwrite, on_iteration, on_stage, recording, stages)


def _tune(out, config: TuneConfig, resume: bool, overwrite: bool, on_iteration, on_stage, recording,
          stages: Stages) -> dict:
    started = time.perf_counter()
    previous = preflight(out, config, resume, overwrite=overwrite)
    stage = on_stage or (lambda text: None)
    out = outputs.ensure_dir(out)
    scenario, design = config.run.scenario, config.run.design
    train = sample_fleet(config, config.seed, config.training_samples)
    # Wall time continues from where a resumed run stopped.
    wall = list(previous["wall_s"]) if previous else []
    offset = wall[-1] if wall else 0.0

    def clock() -> float:
        return time.perf_counter() - started + offset

    if recording is not None and recording.active:
        show = on_iteration
        # Compiled once: the iterations' nominal replays then cost one simulation each.
        cascade_of = jax.jit(lambda theta: config.problem.cascade(theta, scenario.dt))

        def on_iteration(record: Iteration) -> None:
            log_iteration(recording, config, record, cascade_of)
            if show is not None:
                show(record)

        for record in previous["history"] if previous else []:
            log_iteration(recording, config, restored_iteration(config, record), cascade_of)
    stages.lap("setup")
    start = resolve_start(config, train, stage)
    stages.lap("start")
    search = paper_grid_search if config.method == "paper-grid" else gradient_search
    found = search(out, config, train, previous, wall, clock, on_iteration, start["params"])
    params, history = found["params"], found["history"]
    stages.lap("search")
    # Each gradient evaluation carries one tangent per knob beside the primal: count them as simulations.
    evaluations = sum(record.evaluations for record in history) + found["extra_evaluations"]
    tangents = 0 if config.method == "paper-grid" else len(params)
    problem = config.problem
    baseline_count = config.reporting.baseline_size(config.run.plant.tune_defaults, config.held_out_samples)
    stage(f"evaluating the tuned, the paper's and the baseline cascades on {config.training_samples} training and "
          f"{config.held_out_samples} held-out vehicles"
          + ("" if baseline_count == config.held_out_samples else f" (the published ones on the first {baseline_count})"))
    held_out = sample_fleet(config, config.held_out_seed, config.held_out_samples)
    tuned = problem.cascade(problem.encode(params), scenario.dt)
    # The published design of the family (h2_heave's is the paper's own cascade, which has no SAS, k_q = 0), and
    # the other published one.
    search = problem.search
    paper, other = (FAMILIES[name].build(FAMILIES[name].defaults(), design, scenario.dt,
                                         config.run.plant.design_model, True)
                    for name in (search.compared_with, search.baseline))
    other_name = f"baseline_{search.baseline}"
    natural = dict(zip(problem.names, params)) | dict(problem.fixed)
    if search.other_forms is not None:
        natural |= search.other_forms(tuple(params))
    paper_settings = dict(search.paper_values)
    compared = held_out_part(held_out, baseline_count)
    train_summary = summaries(config, train, tuned)
    held_out_summary, held_out_analysis = analysed_summaries(config, held_out, tuned)
    result = {
        "controller": config.controller, "method": config.method, "scenario": config.scenario_name, **natural,
        "objective": found["cost"], "converged": found["converged"], "feasible": found["feasible"],
        "violation": found["violation"], "active_bounds": active_bounds(config, params),
        "iterations": len(history), "outer": found["outer"], "start": start,
        "fleet_evaluations": evaluations,
        "vehicle_simulations": evaluations * config.training_samples,
        "primal_equivalent_simulations": evaluations * (1 + tangents) * config.training_samples,
        "authority": {"train": authority_report(config, train), "held_out": authority_report(config, held_out)},
        "train": train_summary,
        "held_out": held_out_summary,
        "paper_values": {
            **paper_settings,
            "train": summaries(config, train, paper),
            "held_out": summaries(config, compared, paper),
        },
        other_name: {"train": summaries(config, train, other), "held_out": summaries(config, compared, other)},
        "uncertainty": uncertainty_record(config.run),
        "fingerprint": config.fingerprint(),
    }
    result["constraints"] = constraint_report(result, config, found["goals_train"])
    stages.lap("held_out_and_baselines")
    steps_text = " and ".join(f"{step:g}" for step in config.reporting.report_steps)
    stage(f"decision report: the nominal and the worst held-out vehicle on {steps_text} m steps")
    worst = worst_margin_vehicles(config, held_out, held_out_analysis)
    vehicles, plants = {"nominal": config.run.vehicle, "worst held-out": worst[None]}, {}
    models = config.run.plant.groups(config.held_out_samples)
    if models:
        # A set of models: each model's nominal and worst held-out vehicle, flown on that model's own plant.
        vehicles = {}
        for name in models:
            for label, vehicle in (("nominal", config.run.vehicle), ("worst held-out", worst[name])):
                plants[f"{name} {label}"], vehicles[f"{name} {label}"] = config.run.plant.member(name, vehicle)
    speed = float(config.run.vehicle.U)
    laws = {f"{config.controller} tuned": fin_law(tuned, speed), f"{search.compared_with} (published)":
            fin_law(paper if paper.dt is not None else dataclasses.replace(paper, dt=scenario.dt), speed)}
    result["controller_state_space"] = laws[f"{config.controller} tuned"].record()
    result["report"] = decision.decision_report(out, config.run, tuned, vehicles,
                                                title=f"{config.controller.upper()} tuned",
                                                steps=config.reporting.report_steps,
                                                horizon=config.reporting.report_horizon, plants=plants,
                                                appendix=controller_section(out, laws))
    stages.lap("report")
    stage("figures: convergence, landscape, nominal runs")
    runs = figures(out, config, train, history, params, start["params"], stages)
    result["work"] = run_work(config, result, tangents)
    result["wall_time_s"] = clock()
    result["stages"] = stages.table()
    outputs.write_json(out / "result.json", result)
    if recording is not None:
        for name, trajectory in runs.items():
            viewer_logs.log_trajectory(recording, f"nominal/{name}", trajectory, scenario.fin_limit)
        recording.text("run/config", viewer_logs.config_document(
            f"remus-jax tune: {config.controller}, {config.method}", dataclasses.asdict(config),
            [result["report"]["table"], json.dumps(outputs.jsonable(result), indent=2)]))
    return result


def run_work(config: TuneConfig, result: Mapping, tangents: int) -> dict:
    """Every vehicle trajectory the run simulated, by stage. A tangent carried beside a primal run
    counts as one more trajectory (in wall time it costs more: `benchmarks/results/gradient_cost.json`)."""
    search = result["primal_equivalent_simulations"]
    flown = len(result["start"].get("flown", ())) * min(START_VEHICLES, config.training_samples)
    # The tuned point, the paper's values and the other baseline, on both fleets (the published ones on the
    # part of the held-out one their summaries name).
    summaries = 3 * config.training_samples + config.held_out_samples + 2 * result["paper_values"]["held_out"]["n"]
    report = sum(len(entry["steps"]) for entry in result["report"]["vehicles"].values())
    landscape = landscape_points(config) ** 2 * min(config.reporting.landscape_vehicles, config.training_samples) + 2
    work = {"search": search, "search_tangents_per_evaluation": tangents, "start": flown, "summaries": summaries,
            "decision_report": report, "figures": landscape}
    return work | {"total": sum(value for key, value in work.items() if key != "search_tangents_per_evaluation")}


def active_bounds(config: TuneConfig, params) -> list[str]:
    """The knobs within 0.1% of a box bound on their search scale (log or linear), e.g.
    ["lam_bar at its upper bound 100"]."""
    box, names = config.box, config.problem.names
    low, high, value = (np.asarray(box.encode(point)) for point in (box.lower, box.upper, params))
    active = []
    for index, name in enumerate(names):
        span = high[index] - low[index]
        if value[index] - low[index] <= 1e-3 * span:
            active.append(f"{name} at its lower bound {box.lower[index]:g}")
        elif high[index] - value[index] <= 1e-3 * span:
            active.append(f"{name} at its upper bound {box.upper[index]:g}")
    return active


def constraint_report(result: Mapping, config: TuneConfig, goals_train: Mapping[str, float]) -> dict:
    """The hard goals on both fleets (name, bound, train, held-out, met), and whether every vehicle
    that can be held settles, on both fleets. The training values are those the goals were enforced
    on (`MARGIN_SAMPLES` training vehicles and the box's corners); the held-out ones are over the
    held-out fleet."""
    rows = goal_table(goals_train, result["held_out"]["goals"], config.goals_in_use)
    settle = {fleet: result[fleet]["holdable_unstable"] == 0 for fleet in ("train", "held_out")}
    rows.append({"name": "holdable vehicles that do not settle", "sense": "<=", "bound": 0,
                 "train": result["train"]["holdable_unstable"], "held_out": result["held_out"]["holdable_unstable"],
                 "met": all(settle.values())})
    if "losing_depth" in result["held_out"]:
        lost = {fleet: result[fleet]["losing_depth"]["count"] for fleet in ("train", "held_out")}
        rows.append({"name": "vehicles losing their depth under noise", "sense": "<=", "bound": 0, **lost,
                     "met": not any(lost.values())})
    report = {"goals": rows, "met": all(row["met"] for row in rows)}
    # Where a plant's goals are not the depth plane's (the 6-DOF's Ms <= 2.2, PM >= 27), how far the held-out
    # worst case is from the depth plane's bounds.
    usual = Goals()
    report["depth_plane_bounds"] = [
        {"name": row["name"], "sense": row["sense"], "bound": getattr(usual, row["name"]), "held_out": row["held_out"],
         "met": GOAL[row["name"]].met(row["held_out"], getattr(usual, row["name"]))}
        for row in rows if row["name"] in GOAL and getattr(usual, row["name"]) not in (None, row["bound"])]
    models = result["held_out"].get("models")
    if models:
        # A set of models: every goal on the worst vehicle of each (train: over the training fleet's margin vehicles).
        report["models"] = {}
        for name, held in models.items():
            train = result["train"]["models"][name]
            rows = goal_table(train["goals"], held["goals"], config.goals_in_use)
            if any(fleet["margins"].get("decay_rate_per_s", 1.0) < 0 for fleet in (train, held)):
                # Some loop of this model grows: no margin of it is met, whatever its numbers.
                rows = [row | {"met": False} for row in rows]
            rows.append({"name": "vehicles that do not settle", "sense": "<=", "bound": 0, "train": train["unstable"],
                         "held_out": held["unstable"], "met": train["unstable"] == 0 and held["unstable"] == 0})
            report["models"][name] = {"goals": rows, "met": all(row["met"] for row in rows)}
    return report


def binding_goal(constraints: Mapping) -> str | None:
    """The goal that binds most, on the training or held-out fleet (for a set of models, among its models' rows: "goal
    on model M: value against bound"), or None where every goal is met: a loop that grows first (its margins do not apply), then the
    margin goal furthest from its bound relative to it, then a count of vehicles that do not settle."""
    models = {name: entry["goals"] for name, entry in constraints.get("models", {}).items()}
    # A set names its models' own rows: the whole fleet's row is the worst of them.
    tables = models or {None: constraints["goals"]}
    failed = []
    for model, rows in tables.items():
        for row in rows:
            for fleet in ("train", "held_out"):
                value = row[fleet]
                if value is None or row["met"]:
                    continue
                gap = (value - row["bound"]) if row["sense"] == "<=" else (row["bound"] - value)
                if gap <= 0 and row["name"] in GOAL:
                    continue
                rank = (0 if row["name"] == "decay_rate_per_s" and value < 0 else 1 if row["name"] in GOAL else 2,
                        -gap / max(abs(row["bound"]), 1e-12))
                where = "" if model is None else f" on model {model}"
                failed.append((rank, f"{row['name']}{where}: {value:.4g} on the {fleet.replace('_', '-')} fleet "
                                     f"against {row['sense']} {row['bound']:g}"))
    return min(failed)[1] if failed else None
