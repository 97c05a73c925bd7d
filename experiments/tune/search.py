"""A tune's search: where it starts (`resolve_start`), the gradient search under the hard goals (`tuning.augmented`)
and the paper's grid, each checkpointed after every iteration so that `--resume` continues."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from experiments.tune.checkpoints import load_optimizer_state, restored, save_checkpoint, write_history
from experiments.tune.config import TuneConfig
from remus_jax.costs import cost_fold, is_stable
from remus_jax.fleet import fleet_delay_line, lay_out, scan_reason
from remus_jax.uncertainty import take
from tuning.augmented import minimize_augmented
from tuning.goals import goal_values
from tuning.optimize import Iteration
from tuning.paper_grid import GridCheck, GridStep, paper_grid
from remus_jax.plants.judging import whole_steps
from tuning.problem import fleet_cost_function, fleet_evaluation, goal_function, vehicle_goal_function
from tuning.start import stabilising_start, toward_the_goals, worst_radius
from experiments.tune.fleet import Fleet
from remus_jax.validation import RemusValueError
from remus_jax.analysis.frequency import tuning_omega


GRID_STEP_FRACTION = 0.01
"""`--method paper-grid` raises a failing loop's knob by this fraction of tau per step (the paper: 0.01 tau)."""


START_CANDIDATES = 24
"""On the 6-DOF plant the search starts at the best of this many of the sweep's stable points
(and the default start)..."""


START_VEHICLES = 16
"""...flown on this many training vehicles."""


def train_evaluation(config: TuneConfig, train: Fleet):
    """theta -> `tuning.problem.Evaluation` on the training fleet: objective over the holdable vehicles,
    the goals on the margin vehicles."""
    scenario = config.run.scenario
    goals = config.goals_in_use if config.goals_in_use.active else None
    return fleet_evaluation(config.problem, train.simulated, scenario, fleet_delay_line(train.vehicles, scenario),
                            config.objective, omega=tuning_omega(), margin_vehicles=train.margin_vehicles,
                            goals=goals, include=jnp.asarray(train.include),
                            engine="scan" if on_one_device(config, train.simulated) else config.run.engine)


def resolve_start(config: TuneConfig, train: Fleet, stage: Callable[[str], None]) -> dict:
    """Where the search starts: the given start; the default one on the depth-plane plant; on a plant judged
    on linear models at trim (`RunPlant.sweeps_start`: the 6-DOF vehicles' full linearisations, a user's model)
    the default one where it holds every margin model stable and meets every goal there, else the
    stabilising sweep's point (`tuning.start`): of its best few, flown on part of the training fleet, the one
    nearest to meeting the goals, then the cheapest."""
    if config.start is not None or not config.run.plant.sweeps_start or config.method == "paper-grid":
        return {"params": config.initial, "how": "given" if config.start is not None else "default"}
    plants = train.margin_vehicles
    scenario = config.run.scenario
    goals = config.goals_in_use
    violation = (jax.jit(goal_function(config.problem, plants, scenario.dt, goals, tuning_omega())) if goals.active
                 else lambda theta: jnp.zeros((0,)))
    default = config.problem.encode(config.initial)
    radius = worst_radius(config.problem, plants.plants, whole_steps(plants.taus, scenario.dt), scenario.dt, default)
    if radius < 1.0 and float(jnp.max(violation(default), initial=0.0)) <= 0.0:
        # Nothing to find: the default start holds every margin model stable and meets every goal there.
        stage(f"start: the default point holds every margin model stable (worst spectral radius {radius:.5f}) and "
              f"meets every goal there")
        return {"params": config.initial, "how": "default, stable on every margin model",
                "worst_spectral_radius": radius, "goal_violation": 0.0}
    stage(f"stabilising sweep: {len(config.problem.names)} knobs on a coarse grid, closed-loop spectral radius of "
          f"{np.shape(plants.taus)[0]} vehicles' linear models (RunPlant.margin_plants)")
    found = stabilising_start(config.problem, plants.plants, plants.taus, config.run.scenario.dt, config.box,
                              extra=(config.initial,))
    if found.stable_points == 0 and not any(radius < 1.0 for _, radius in found.extra):
        refuse_unstabilisable_set(config, plants, found.points)
        refuse_unflyable(config, found)
    # The goals are hard: every stable grid point is ranked by its largest normalised goal violation on the
    # margin plants (none counting below 0; no simulation), the spectral radius breaking ties.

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
        point, point_worst = toward_the_goals(
            vehicle_goal_function(config.problem, plants, scenario.dt, goals), config.box, params, goals.slack,
            cheap=vehicle_goal_function(config.problem, plants, scenario.dt, goals.without("decay")))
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
    shown = dict(zip(config.problem.names, (round(float(value), 4) for value in params)))
    stage(f"start {shown}: worst spectral radius {radius:.5f} "
          f"({found.stable_points} of {found.points} grid points stable on every model), largest goal violation "
          f"{worst:.3g}, objective {objective:.4g} on {count} training vehicles, the best of {len(tried)} flown")
    return {"params": params, "how": "stabilising sweep", "worst_spectral_radius": radius, "goal_violation": worst,
            "toward_the_goals": refined, "stable_points": found.stable_points, "points": found.points,
            "flown": [{"params": list(p), "worst_spectral_radius": r, "objective": o, "goal_violation": v}
                      for p, r, o, v in tried]}


class NoStablePoint(RemusValueError):
    """No point of the family's box holds every model of a set stable: the tune ends (exit 3) before its search."""


def refuse_unflyable(config: TuneConfig, found) -> None:
    """Where the family was not named by the user (`TuneConfig.controller_named`) and no point of the sweep holds
    every margin model stable, raise `NoStablePoint` naming the family the plant is tuned with by default; a family
    the user named is searched all the same, from the point nearest to stable."""
    if config.controller_named:
        return
    default = config.run.plant.tune_defaults.controller or config.controller
    other = f"; --controller {default} can (the plant's default)" if default != config.controller else ""
    raise NoStablePoint(f"controller {config.controller} cannot fly this plant: none of the {found.points} grid points "
                        f"of its box holds every margin vehicle's loop stable (smallest worst spectral radius "
                        f"{found.worst_radius:.4g} >= 1){other}. Name it with --controller {config.controller} to "
                        f"search it all the same")


def refuse_unstabilisable_set(config: TuneConfig, plants, points: int) -> None:
    """For a set of models (`RunPlant.groups`) of which no grid point holds every one stable, raise `NoStablePoint`
    naming the models that no grid point holds on their own; where each has some, return (the search goes on from
    the point nearest to holding them all: a finer one may)."""
    groups = config.run.plant.groups(int(np.shape(plants.taus)[0]))
    if not groups:
        return
    alone = {}
    for name, index in groups.items():
        own = stabilising_start(config.problem, take(plants.plants, index), np.asarray(plants.taus)[index],
                                config.run.scenario.dt, config.box)
        alone[name] = (own.stable_points, own.worst_radius)
    never = [name for name, (count, _) in alone.items() if count == 0]
    if never:
        why = "; ".join(f"model {name}: smallest worst spectral radius {alone[name][1]:.4g} >= 1" for name in never)
        raise NoStablePoint(f"no {config.controller} point holds every model stable: none of the {points} grid points "
                            f"of the box holds {', '.join(never)} stable on its own ({why}), so the goal that binds "
                            f"is stability on {never[0]}; tune a family that can fly it, or leave it out of the set")
    # Each model alone has stable grid points: the search goes on from the point nearest to holding them all.


def gradient_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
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


def start_cascade(config: TuneConfig):
    return config.problem.cascade(config.problem.encode(config.initial), config.run.scenario.dt)


def on_one_device(config: TuneConfig, simulated) -> bool:
    """A fleet with classical goals on a plant whose goals cannot share a program with a sharded fleet
    (`RunPlant.shards_with_goals`), in one process, on the `lax.scan` path: that search runs on one device. Where
    the native kernel runs the fleet, it is on one device anyway (`lay_out`)."""
    return (not config.run.plant.shards_with_goals and config.goals_in_use.active and jax.process_count() == 1
            and scan_reason(simulated, start_cascade(config), config.run.scenario,
                            fleet_delay_line(simulated, config.run.scenario), cost_fold(config.run.scenario),
                            config.run.engine) is not None)


def search_fleet(config: TuneConfig, simulated):
    """The training fleet as the gradient search takes it: where the engine wants it (`lay_out`), except
    where the search runs on one device (`on_one_device`)."""
    if on_one_device(config, simulated):
        return simulated
    return lay_out(simulated, start_cascade(config), config.run.scenario, config.run.engine)


def paper_grid_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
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
    history = [grid_iteration(step) for step in steps]

    def checkpoint(step: GridStep) -> None:
        steps.append(step)
        history.append(grid_iteration(step))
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


def grid_iteration(step: GridStep) -> Iteration:
    """A grid step as an optimiser iteration (no gradient), for history.csv and the figures."""
    return Iteration(step.iteration, step.objective, step.params, math.nan, 1)
