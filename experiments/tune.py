"""`remus-jax tune`: pick lambda and lambda-bar against a training fleet, check on a held-out one.

By default it tunes in the deployment scenario (`remus_jax.scenario.DEPLOYMENT`: fin
limit, rate limit and pitch-command limit in the loop, anti-windup on, measurement
noise), with the classical margins of the worst training vehicle as hard goals
(`tuning.goals`) enforced by an augmented Lagrangian (`tuning.augmented`). Vehicles
that no controller can hold at depth (`remus_jax.authority`) are counted and left
out of the objective.

Files in the output folder, each written atomically:
- checkpoint.json and checkpoint_state.npz after every iteration (`--resume` continues);
- history.csv (iteration, loss, the knobs, grad_norm, wall_s);
- result.json; report.md and report.png (`experiments.decision`); convergence.png,
  landscape.png, nominal.png.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments import decision, outputs, plots, viewer
from experiments.batch import classical_margins, fleet_report, margin_count, uncertainty_record
from experiments.checkpoints import load_checkpoint, load_optimizer_state, restored, save_checkpoint, write_history
from experiments.stages import Stages
from experiments.tune_config import TuneConfig
from remus_jax.authority import steady_fin
from remus_jax.costs import RunningCosts, cost_fold, is_stable
from remus_jax.families import FAMILIES
from remus_jax.fleet import check_spread, fleet_delay_line, lay_out, scan_reason
from remus_jax.plant import Vehicle
from remus_jax.uncertainty import corner_vehicles, sample_vehicles, take
from remus_jax.validation import RemusValueError
from tuning.augmented import minimize_augmented
from tuning.goals import goal_table, goal_values
from tuning.objective import fleet_objective
from tuning.optimize import Iteration
from tuning.paper_grid import GridCheck, GridStep, paper_grid
from tuning.problem import (MarginPlants, fleet_cost_function, fleet_evaluation, goal_function, margin_plants,
                            whole_steps)
from tuning.start import stabilising_start, toward_the_goals, worst_radius

GRID_STEP_FRACTION = 0.01
"""`--method paper-grid` raises a failing loop's knob by this fraction of tau per step (the paper: 0.01 tau)."""
ROBUST_OMEGA = (-4.0, 1.5, 200)
"""log10 range and points of the frequency grid of the robust-margin penalty."""
START_CANDIDATES = 24
"""On the 6-DOF plant the search starts at the best of this many of the sweep's stable points
(and the default start)..."""
START_VEHICLES = 16
"""...flown on this many training vehicles."""


def _omega() -> jax.Array:
    return jnp.logspace(*ROBUST_OMEGA)


class Fleet(NamedTuple):
    """A sampled fleet: depth-plane vehicles, what is simulated (themselves or their 6-DOF trims),
    which vehicles the objective includes (those that can be held), the vehicles the goals are
    checked on (on the 6-DOF plant, their full linearisations at trim), and whether the plant assessed which
    can be held (`remus_jax.plants.RunPlant.holdable`; where not, every vehicle is included)."""

    vehicles: Vehicle
    simulated: Any
    include: np.ndarray
    margin_vehicles: Vehicle | MarginPlants
    assessed: bool


def sample_fleet(config: TuneConfig, seed: int, count: int) -> Fleet:
    """The fleet of `count` vehicles drawn with `seed` from the run's uncertainty set (the paper's by default)."""
    uncertainty = config.run.uncertainty_set
    vehicles = sample_vehicles(uncertainty, config.run.vehicle, jax.random.key(seed), count)
    holds = config.run.plant.holdable(vehicles, config.run.scenario)
    subset = take(vehicles, np.arange(min(config.margin_samples, count)))
    corners = corner_vehicles(uncertainty, config.run.vehicle)
    margin_vehicles = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), subset, corners)
    if config.run.plant.linearised:
        # E.g. the 6-DOF vehicles' own linearisations, not the depth-plane model that drops heave.
        margin_vehicles = margin_plants(config.run.plant.margin_plants(config.run.simulated(margin_vehicles)),
                                        margin_vehicles.tau, config.run.scenario.dt)
    return Fleet(vehicles, config.run.simulated(vehicles), np.ones(count, bool) if holds is None else holds,
                 margin_vehicles, holds is not None)


def authority_report(config: TuneConfig, fleet: Fleet) -> dict:
    """How many vehicles of a fleet no controller can hold at depth (steady fin beyond the limit)."""
    fin = np.abs(np.atleast_1d(steady_fin(fleet.vehicles, config.run.scenario)))
    count = int(np.sum(~fleet.include))
    return {"n": int(fin.size), "unholdable": count, "fraction": count / fin.size,
            "steady_fin_max_deg": float(np.degrees(fin.max())),
            "fin_limit_deg": None if config.run.scenario.fin_limit is None else math.degrees(
                config.run.scenario.fin_limit),
            "assessed": fleet.assessed}


_objective = jax.jit(lambda costs, penalties, objective, include: fleet_objective(costs, penalties, objective,
                                                                                include=include),
                     static_argnames=("objective",))
"""`fleet_objective` as one program (the summaries run it outside any trace)."""


def _chunk_size(config: TuneConfig) -> int:
    """Vehicles per compiled piece of a fleet report: the training fleet's size, so that the held-out
    fleet reuses the training fleet's programs."""
    return min(config.training_samples, 10_000)


def _summaries(config: TuneConfig, fleet: Fleet, cascade) -> dict:
    """Fleet summary, robust and classical margins, and the tuning objective of `cascade` on `fleet`."""
    costs, summary, margins, _ = fleet_report(config.run.design, fleet.vehicles, cascade, config.run.scenario,
                                              _omega(), simulated=fleet.simulated, plant=config.run.plant,
                                              chunk_size=_chunk_size(config), engine=config.run.engine)
    running = RunningCosts(**{name: jnp.asarray(costs[name]) for name in RunningCosts._fields})
    include = jnp.asarray(fleet.include)
    penalties = None if config.goals_in_use.active else margins
    summary["objective"] = float(_objective(running, penalties, config.objective, include))
    stable = np.asarray(costs["stable"], bool)
    summary["holdable_stable_fraction"] = float(stable[fleet.include].mean()) if fleet.include.any() else None
    summary["holdable_unstable"] = int(np.sum(~stable & fleet.include))
    return summary


def preflight(out: str | Path, config: TuneConfig, resume: bool) -> dict | None:
    """Check that a run may start in `out` without touching it: a fresh run needs a folder that
    holds no run, a resumed one a checkpoint with the same settings. Returns that checkpoint."""
    out = Path(out)
    check_spread(config.training_samples)
    if out.exists() and not out.is_dir():
        raise RemusValueError(f"--out {str(out)!r} is a file; it must be a folder")
    if not resume:
        if (out / "checkpoint.json").exists() or (out / "result.json").exists():
            raise RemusValueError(f"{str(out)!r} already holds a tuning run; pass --resume to continue it or "
                                  f"choose another --out")
        return None
    return load_checkpoint(out, config.fingerprint())


def expected_iterations(config: TuneConfig) -> int | None:
    """About how many iterations a run takes (the progress bar's total): the cap of the first outer
    iteration plus a third of it for each later one, which start near their answer; None for the
    paper-grid search, whose length is not known in advance."""
    if config.method == "paper-grid":
        return None
    cap = config.settings.max_iterations
    return cap + (config.max_outer - 1) * max(1, cap // 3)


def tune(out: str | Path, config: TuneConfig = TuneConfig(), *, resume: bool = False,
         on_iteration: Callable[[Iteration], None] | None = None,
         on_stage: Callable[[str], None] | None = None,
         recording: viewer.Recording | None = None) -> dict:
    """Run the tuner, evaluate on a held-out fleet, write every output; return result.json's content.

    With a `recording`, every iteration (the restored ones of a resumed run too) and the
    nominal response at its point go to the rerun viewer as they happen; `on_stage` hears
    each long step after the search (the held-out evaluation, the report, the figures).
    """
    with Stages() as stages:
        return _tune(out, config, resume, on_iteration, on_stage, recording, stages)


def _tune(out, config: TuneConfig, resume: bool, on_iteration, on_stage, recording, stages: Stages) -> dict:
    started = time.perf_counter()
    previous = preflight(out, config, resume)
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
            _log_iteration(recording, config, record, cascade_of)
            if show is not None:
                show(record)

        for record in previous["history"] if previous else []:
            _log_iteration(recording, config, _restored_iteration(config, record), cascade_of)
    stages.lap("setup")
    start = resolve_start(config, train, stage)
    stages.lap("start")
    search = _paper_grid_search if config.method == "paper-grid" else _gradient_search
    found = search(out, config, train, previous, wall, clock, on_iteration, start["params"])
    params, history = found["params"], found["history"]
    stages.lap("search")
    # Each gradient evaluation carries one tangent per knob beside the primal: count them as simulations.
    evaluations = sum(record.evaluations for record in history) + found["extra_evaluations"]
    tangents = 0 if config.method == "paper-grid" else len(params)
    problem = config.problem
    stage(f"evaluating the tuned, the paper's and the baseline cascades on {config.training_samples} training and "
          f"{config.held_out_samples} held-out vehicles")
    held_out = sample_fleet(config, config.held_out_seed, config.held_out_samples)
    tuned = problem.cascade(problem.encode(params), scenario.dt)
    # The published design of the family (h2_heave's is the paper's own cascade, which has no SAS, k_q = 0), and
    # the other published one.
    search = problem.search
    paper, other = (FAMILIES[name].build(FAMILIES[name].defaults(), design, scenario.dt, config.run.plant, True)
                    for name in (search.compared_with, search.baseline))
    other_name = f"baseline_{search.baseline}"
    natural = dict(zip(problem.names, params))
    if search.other_forms is not None:
        natural |= search.other_forms(tuple(params))
    paper_settings = dict(search.paper_values)
    result = {
        "controller": config.controller, "method": config.method, "scenario": config.scenario_name, **natural,
        "objective": found["cost"], "converged": found["converged"], "feasible": found["feasible"],
        "violation": found["violation"], "active_bounds": active_bounds(config, params),
        "iterations": len(history), "outer": found["outer"], "start": start,
        "fleet_evaluations": evaluations,
        "vehicle_simulations": evaluations * config.training_samples,
        "primal_equivalent_simulations": evaluations * (1 + tangents) * config.training_samples,
        "authority": {"train": authority_report(config, train), "held_out": authority_report(config, held_out)},
        "train": _summaries(config, train, tuned),
        "held_out": _summaries(config, held_out, tuned),
        "paper_values": {
            **paper_settings,
            "train": _summaries(config, train, paper),
            "held_out": _summaries(config, held_out, paper),
        },
        other_name: {"train": _summaries(config, train, other), "held_out": _summaries(config, held_out, other)},
        "uncertainty": uncertainty_record(config.run),
        "fingerprint": config.fingerprint(),
    }
    result["constraints"] = constraint_report(result, config, found["goals_train"])
    stages.lap("held_out_and_baselines")
    steps_text = " and ".join(f"{step:g}" for step in config.reporting.report_steps)
    stage(f"decision report: the nominal and the worst held-out vehicle on {steps_text} m steps")
    worst = _worst_margin_vehicle(config, held_out, tuned)
    result["report"] = decision.decision_report(out, config.run, tuned, {"nominal": config.run.vehicle,
                                                                         "worst held-out": worst},
                                                title=f"{config.controller.upper()} tuned",
                                                steps=config.reporting.report_steps,
                                                horizon=config.reporting.report_horizon)
    stages.lap("report")
    stage("figures: convergence, landscape, nominal runs")
    runs = _figures(out, config, train, history, params, start["params"], stages)
    result["work"] = run_work(config, result, tangents)
    result["wall_time_s"] = clock()
    result["stages"] = stages.table()
    outputs.write_json(out / "result.json", result)
    if recording is not None:
        for name, trajectory in runs.items():
            viewer.log_trajectory(recording, f"nominal/{name}", trajectory, scenario.fin_limit)
        recording.text("run/config", viewer.config_document(
            f"remus-jax tune: {config.controller}, {config.method}", dataclasses.asdict(config),
            [result["report"]["table"], json.dumps(outputs.jsonable(result), indent=2)]))
    return result


def landscape_points(config: TuneConfig) -> int:
    """Grid points per knob of landscape.png (0: none is drawn)."""
    return config.reporting.landscape_size(config.run.plant.linearised)


def run_work(config: TuneConfig, result: Mapping, tangents: int) -> dict:
    """Every vehicle trajectory the run simulated, by stage. A tangent carried beside a primal run
    counts as one more trajectory (in wall time it costs more: `benchmarks/results/gradient_cost.json`)."""
    search = result["primal_equivalent_simulations"]
    flown = len(result["start"].get("flown", ())) * min(START_VEHICLES, config.training_samples)
    # The tuned point, the paper's values and the other baseline, on both fleets.
    summaries = 3 * (config.training_samples + config.held_out_samples)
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
    rows = goal_table(goals_train, _worst(result["held_out"]), config.goals_in_use)
    settle = {fleet: result[fleet]["holdable_unstable"] == 0 for fleet in ("train", "held_out")}
    rows.append({"name": "holdable vehicles that do not settle", "sense": "<=", "bound": 0,
                 "train": result["train"]["holdable_unstable"], "held_out": result["held_out"]["holdable_unstable"],
                 "met": all(settle.values())})
    return {"goals": rows, "met": all(row["met"] for row in rows)}


def _worst(summary: Mapping) -> dict:
    return {**summary["margins"], **summary["robust"]}


def _worst_margin_vehicle(config: TuneConfig, fleet: Fleet, cascade) -> Vehicle:
    """The held-out vehicle with the largest peak sensitivity Ms (the one closest to instability), among
    those the fleet report takes margins over (`experiments.batch.margin_count`)."""
    count = margin_count(fleet.vehicles, config.run.plant)
    chosen = np.arange(count)
    margins = classical_margins(take(fleet.vehicles, chosen), take(fleet.simulated, chosen),
                                cascade, config.run.scenario.dt, min(_chunk_size(config), count), config.run.plant)
    ms = np.where(fleet.include[:count], np.asarray(margins.ms), -np.inf)
    return take(fleet.vehicles, int(np.argmax(ms)))


def tune_blueprint(config: TuneConfig):
    """Tabs: the tuning curves with the nominal replay (first, so the viewer opens on it), then the
    start and tuned nominal runs."""
    names = [f"tuning/{name}" for name in ("loss", *config.problem.names, "grad_norm")]
    sections = {f"nominal {name}": viewer.trajectory_views(f"nominal/{name}") for name in ("start", "tuned")}
    return viewer.blueprint(sections, iteration_views=names, curve_views=["tuning/nominal"])


def _log_iteration(recording: viewer.Recording, config: TuneConfig, record: Iteration, cascade_of) -> None:
    """The iteration's loss, knobs and gradient norm, and the nominal depth response at its knobs
    (`cascade_of`: theta, the problem's coordinates -> the cascade)."""
    scenario = config.run.scenario
    cascade = cascade_of(config.problem.encode(record.params))
    nominal = config.run.simulate(cascade=cascade)
    values = {"tuning/loss": record.loss, "tuning/grad_norm": record.grad_norm}
    values |= {f"tuning/{name}": value for name, value in zip(config.problem.names, record.params)}
    reference = np.array([[0.0, 0.0], [0.0, scenario.reference_depth], [scenario.horizon / 60.0,
                                                                          scenario.reference_depth]])
    recording.at_iteration(record.iteration, values, {"tuning/nominal/depth": viewer.depth_curve(nominal),
                                                      "tuning/nominal/z_d": reference})


def _restored_iteration(config: TuneConfig, record: dict) -> Iteration:
    """An iteration of checkpoint.json, whichever search wrote it."""
    if config.method == "paper-grid":
        return _grid_iteration(restored(GridStep, record))
    return restored(Iteration, record)


def train_evaluation(config: TuneConfig, train: Fleet):
    """theta -> `tuning.problem.Evaluation` on the training fleet: objective over the holdable vehicles,
    the goals on the margin vehicles."""
    scenario = config.run.scenario
    goals = config.goals_in_use if config.goals_in_use.active else None
    return fleet_evaluation(config.problem, train.simulated, scenario, fleet_delay_line(train.vehicles, scenario),
                            config.objective, omega=_omega(), margin_vehicles=train.margin_vehicles,
                            goals=goals, include=jnp.asarray(train.include),
                            engine="scan" if on_one_device(config, train.simulated) else config.run.engine)


def resolve_start(config: TuneConfig, train: Fleet, stage: Callable[[str], None]) -> dict:
    """Where the search starts: the given start, the default one on the depth-plane plant, and on
    the 6-DOF plant the stabilising sweep's point (`tuning.start`) on the margin vehicles' full
    linearisations at trim: of its best few, flown on part of the training fleet, the one nearest to
    meeting the goals, then the cheapest."""
    if config.start is not None or not config.run.plant.linearised or config.method == "paper-grid":
        return {"params": config.initial, "how": "given" if config.start is not None else "default"}
    plants = train.margin_vehicles
    stage(f"stabilising sweep: {len(config.problem.names)} knobs on a coarse grid, closed-loop spectral radius of "
          f"{np.shape(plants.taus)[0]} vehicles' full linearisations at trim")
    found = stabilising_start(config.problem, plants.plants, plants.taus, config.run.scenario.dt, config.box,
                              extra=(config.initial,))
    scenario = config.run.scenario
    # The goals are hard: every stable grid point is ranked by its largest normalised goal violation on the
    # margin plants (none counting below 0; no simulation), the spectral radius breaking ties.
    goals = config.goals_in_use
    violation = (jax.jit(goal_function(config.problem, plants, scenario.dt, goals, _omega())) if goals.active
                 else lambda theta: jnp.zeros((0,)))

    def worst_violation(params) -> float:
        return max(float(jnp.max(violation(config.problem.encode(params)), initial=0.0)), 0.0)

    stable = [entry for entry in found.ranked if entry[1] < 1.0] or found.ranked[:1]
    stable = sorted(((params, radius, worst_violation(params)) for params, radius in stable),
                    key=lambda entry: (entry[2], entry[1]))[:START_CANDIDATES]
    # The default start is always tried too.
    stable += [(params, radius, worst_violation(params)) for params, radius in found.extra
               if params not in [entry[0] for entry in stable]]
    # The linear test is necessary, not sufficient: fly the best few on part of the training fleet, and take
    # the one nearest to meeting the goals, the objective breaking ties.
    count = min(START_VEHICLES, config.training_samples)
    subset = take(train.simulated, np.arange(count))
    cost = jax.jit(fleet_cost_function(config.problem, subset, scenario, fleet_delay_line(subset, scenario),
                                       config.objective, include=jnp.asarray(train.include[:count])))
    tried = [(params, radius, float(cost(config.problem.encode(params))), worst)
             for params, radius, worst in stable]
    params, radius, objective, worst = min(tried, key=lambda entry: (entry[3], entry[2]))
    refined = {}
    if goals.active and worst > 0:
        # Phase one: toward the goals on the linear models, kept if the loop stays stable on every one.
        point, point_worst = toward_the_goals(violation, config.box, params)
        point_radius = worst_radius(config.problem, plants.plants, whole_steps(plants.taus, scenario.dt),
                                    scenario.dt, config.problem.encode(point))
        refined = {"from": list(params), "goal_violation_before": worst, "kept": bool(
            point_radius < 1.0 and point_worst < worst)}
        if refined["kept"]:
            params, radius, worst = point, point_radius, point_worst
            objective = float(cost(config.problem.encode(params)))
    if refined:
        stage(f"toward the goals on the linear models: largest violation {refined['goal_violation_before']:.3g} -> "
              f"{worst:.3g} ({'kept' if refined['kept'] else 'not kept'})")
    stage(f"start {dict(zip(config.problem.names, np.round(params, 4)))}: worst spectral radius {radius:.5f} "
          f"({found.stable_points} of {found.points} grid points stable on every model), largest goal violation "
          f"{worst:.3g}, objective {objective:.4g} on {count} 6-DOF vehicles, the best of {len(tried)} flown")
    return {"params": params, "how": "stabilising sweep", "worst_spectral_radius": radius, "goal_violation": worst,
            "toward_the_goals": refined, "stable_points": found.stable_points, "points": found.points,
            "flown": [{"params": list(p), "worst_spectral_radius": r, "objective": o, "goal_violation": v}
                      for p, r, o, v in tried]}


def _gradient_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
                     clock: Callable[[], float], on_iteration, start) -> dict:
    """L-BFGS (or Adam) on the training objective inside the augmented Lagrangian of the goals,
    checkpointed every iteration."""
    problem = config.problem
    evaluate = train_evaluation(config, train)

    def value_and_constraints(log_params, simulated):
        evaluation = evaluate(log_params, simulated)
        return evaluation.objective, evaluation.constraints, evaluation.violations

    history: list[Iteration] = [restored(Iteration, record) for record in previous["history"]] if previous else []
    outer = previous["outer"] if previous else None

    def checkpoint(record: Iteration, u, state, outer_state) -> None:
        wall.append(clock())
        save_checkpoint(out, config.fingerprint(), history, wall, u, state, outer_state)
        write_history(out, problem.names, history, wall)
        if on_iteration is not None:
            on_iteration(record)

    def outer_done(outer_state) -> None:
        save_checkpoint(out, config.fingerprint(), history, wall, outer=outer_state)

    resume_inner = None
    if outer is not None and len(history) > outer["inner_start"]:
        resume_inner = load_optimizer_state(out, config.settings)
    outcome = minimize_augmented(value_and_constraints, config.box, start, config.settings,
                                 data=search_fleet(config, train.simulated), max_outer=config.max_outer, state=outer,
                                 history=history,
                                 resume_inner=resume_inner, on_iteration=checkpoint, on_outer=outer_done)
    # Each outer iteration ends with one evaluation of its point (value and constraints, no tangents).
    return {"params": outcome.params, "cost": outcome.cost, "converged": outcome.converged,
            "feasible": outcome.feasible, "violation": outcome.violation, "history": history,
            "outer": outcome.outer, "extra_evaluations": len(outcome.outer),
            "goals_train": goal_values(outcome.constraints, config.goals_in_use)}


def _start_cascade(config: TuneConfig):
    return config.problem.cascade(config.problem.encode(config.initial), config.run.scenario.dt)


def on_one_device(config: TuneConfig, simulated) -> bool:
    """A 6-DOF fleet with classical goals in one process, on the `lax.scan` path: that program (the
    sharded 6-DOF rollouts and the margins of the linearised vehicles in one jit) deadlocks in XLA:CPU's
    all-reduce across host devices (jaxlib 0.10.2, every thread asleep at 0% CPU; reproduced with 4
    vehicles, on the scan and on the kernel laid over the devices alike), so that search runs on one
    device. Where the native kernel runs the fleet, it is on one device anyway (`lay_out`)."""
    return (config.run.plant.linearised and config.goals_in_use.active and jax.process_count() == 1
            and scan_reason(simulated, _start_cascade(config), config.run.scenario,
                            fleet_delay_line(simulated, config.run.scenario), cost_fold(config.run.scenario),
                            config.run.engine) is not None)


def search_fleet(config: TuneConfig, simulated):
    """The training fleet as the gradient search takes it: where the engine wants it (`lay_out`), except
    where the search runs on one device (`on_one_device`)."""
    if on_one_device(config, simulated):
        return simulated
    return lay_out(simulated, _start_cascade(config), config.run.scenario, config.run.engine)


def _paper_grid_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
                       clock: Callable[[], float], on_iteration, start=None) -> dict:
    """The paper's manual procedure (`tuning.paper_grid`) from the box's lower corner, in 0.01 tau steps."""
    problem = config.problem
    train_evaluate = train_evaluation(config, train)
    bound = config.objective.robust_bound
    include = jnp.asarray(train.include)
    simulated = search_fleet(config, train.simulated)

    @jax.jit
    def evaluate(log_params, simulated):
        # Scalars only: the per-vehicle costs of a fleet spread over processes stay where they are.
        evaluation = train_evaluate(log_params, simulated)
        stable = jnp.all(is_stable(evaluation.costs) | ~include)
        return evaluation.objective, stable, evaluation.robust, evaluation.violations

    def check(lam: float, lam_bar: float) -> GridCheck:
        objective, stable, robust, _ = evaluate(config.problem.encode([lam, lam_bar]), simulated)
        return GridCheck(float(objective), float(robust["pitch_max_T_Delta"]) < bound,
                         bool(stable) and float(robust["depth_max_T_Delta"]) < bound)

    steps = [restored(GridStep, record) for record in previous["history"]] if previous else []
    history = [_grid_iteration(step) for step in steps]

    def checkpoint(step: GridStep) -> None:
        steps.append(step)
        history.append(_grid_iteration(step))
        wall.append(clock())
        save_checkpoint(out, config.fingerprint(), steps, wall)
        write_history(out, problem.names, history, wall)
        if on_iteration is not None:
            on_iteration(history[-1])

    params, _, met = paper_grid(check, config.box.lower, GRID_STEP_FRACTION * config.run.design.tau,
                                config.box.upper, history=list(steps), on_step=checkpoint)
    violations = np.asarray(evaluate(config.problem.encode(params), simulated)[3])
    violation = float(np.max(violations, initial=-np.inf))
    return {"params": params, "cost": steps[-1].objective, "converged": met, "feasible": violation <= 0,
            "violation": violation, "history": history, "outer": [], "extra_evaluations": 0,
            "goals_train": goal_values(violations, config.goals_in_use)}


def _grid_iteration(step: GridStep) -> Iteration:
    """A grid step as an optimiser iteration (no gradient), for history.csv and the figures."""
    return Iteration(step.iteration, step.objective, step.params, math.nan, 1)


def _figures(out: Path, config: TuneConfig, train: Fleet, history: list[Iteration], params, start,
             stages: Stages) -> dict:
    """Write the figures; return the nominal runs at the start and at the tuned knobs."""
    figure = plots.convergence_figure(history, config.problem.names)
    outputs.write_figure(out / "convergence.png", figure)
    plots.close(figure)
    scenario, problem = config.run.scenario, config.problem
    stages.lap("figures")
    if landscape_points(config):
        _landscape(out, config, train, history, params)
    stages.lap("landscape")
    runs = {
        "start": config.run.simulate(cascade=problem.cascade(problem.encode(start), scenario.dt)),
        "tuned": config.run.simulate(cascade=problem.cascade(problem.encode(params), scenario.dt)),
    }
    figure = plots.comparison_figure(runs, f"Nominal vehicle: {config.controller.upper()} at the start and tuned",
                                     scenario.fin_limit)
    outputs.write_figure(out / "nominal.png", figure)
    plots.close(figure)
    stages.lap("figures")
    return runs


def _landscape(out: Path, config: TuneConfig, train: Fleet, history: list[Iteration], params) -> None:
    """landscape.png: the objective over the first knobs' grid around the search's path, with each goal's
    boundary."""
    scenario = config.run.scenario
    count = min(config.reporting.landscape_vehicles, config.training_samples)
    subset = take(train.simulated, np.arange(count))
    problem = config.problem
    small = fleet_cost_function(problem, subset, scenario, fleet_delay_line(subset, scenario), config.objective,
                                include=jnp.asarray(train.include[:count]))
    path = np.array([record.params for record in history] + [params])
    # Over the first two knobs, twice the path's span on each one's search scale; any others stay at
    # their tuned values.
    size = landscape_points(config)
    first, second = (_landscape_axis(config.box, index, path[:, index], size) for index in (0, 1))
    points = problem.encode(np.array([[a, b, *params[2:]] for b in second for a in first]).T).T
    values = np.asarray(jax.jit(jax.vmap(small))(points))
    # The goals as in the search, on all the margin vehicles; in a computation of their own (no simulation).
    goals = config.goals_in_use if config.goals_in_use.active else None
    violations = np.zeros((points.shape[0], 0))
    if goals is not None:
        check = goal_function(problem, train.margin_vehicles, scenario.dt, goals, _omega())
        # One point at a time: batched over the grid and the margin vehicles at once, XLA:CPU's
        # linear algebra was seen to deadlock (as jax.scipy.linalg.expm did, see remus_jax.linalg).
        violations = np.asarray(jax.jit(lambda p: jax.lax.map(check, p))(points))
    shape = (size, size)
    boundaries = {name: violations[:, i].reshape(shape) for i, name in enumerate(goals.active if goals else ())}
    figure = plots.landscape_figure(first, second, values.reshape(shape), path, problem.names[:2],
                                    boundaries=boundaries, vehicles=count, log_scaled=problem.log_scaled[:2])
    outputs.write_figure(out / "landscape.png", figure)
    plots.close(figure)


def _landscape_axis(box, index: int, path: np.ndarray, size: int) -> np.ndarray:
    """`size` points of knob `index` over its path widened by 2x (log) or by its span each way (linear),
    inside the box."""
    lower, upper = box.lower[index], box.upper[index]
    if box.scales[index]:
        return np.geomspace(max(path.min() / 2, lower), min(path.max() * 2, upper), size)
    span = max(path.max() - path.min(), 0.1 * (upper - lower))
    return np.linspace(max(path.min() - span, lower), min(path.max() + span, upper), size)
