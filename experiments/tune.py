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
import hashlib
import json
import math
import time
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments import decision, outputs, plots, viewer
from experiments.batch import fleet_report
from experiments.checkpoints import load_checkpoint, load_optimizer_state, restored, save_checkpoint, write_history
from experiments.config import RunConfig, build_config, check_keys
from remus_jax.controllers import (
    PAPER_LAM,
    PAPER_LAM_BAR,
    PRESTERO_GAMMA,
    PRESTERO_KP,
    PRESTERO_TAU_D,
    h2_cascade,
    pd_cascade,
)
from remus_jax.authority import holdable, steady_fin
from remus_jax.costs import RunningCosts, is_stable
from remus_jax.fleet import fleet_delay_line, shard_fleet
from remus_jax.plant import Vehicle
from remus_jax.scenario import DEPLOYMENT, REMUS_FIN_LIMIT, Scenario
from remus_jax.uncertainty import PAPER_UNCERTAINTY, batch_size, corner_vehicles, sample_vehicles, take
from remus_jax.validation import RemusValueError
from tuning.augmented import minimize_augmented
from tuning.goals import GOAL_NAMES, Goals, goal_table, goal_values
from tuning.objective import Box, Objective, fleet_objective
from tuning.optimize import Iteration, Settings
from tuning.paper_grid import GridCheck, GridStep, paper_grid
from tuning.problem import H2Problem, PDProblem, fleet_cost_function, fleet_evaluation

GRID_STEP_FRACTION = 0.01
"""`--method paper-grid` raises a failing loop's knob by this fraction of tau per step (the paper: 0.01 tau)."""
ROBUST_OMEGA = (-4.0, 1.5, 200)
"""log10 range and points of the frequency grid of the robust-margin penalty."""
LANDSCAPE_VEHICLES = 100
LANDSCAPE_POINTS = 9


SEARCHES = ("gradient", "paper-grid")
"""How the knobs are chosen: an optax optimiser on the gradient, or the paper's manual stepping."""
METHODS = ("lbfgs", "adam", "paper-grid")
"""`--method` values: the gradient search's two optimisers, and the paper-grid baseline."""

SCENARIOS = {
    "deployment": (DEPLOYMENT, Objective(weights={"ise": 1.0, "fin_activity": 10.0, "saturated_time": 10.0})),
    "paper": (Scenario(dt=0.05, fin_limit=REMUS_FIN_LIMIT), Objective()),
}
"""`--scenario`: the scenario the tuner flies and its default objective. "paper" is the
paper's section 4 (unit steps, 1 rad pitch disturbance, 1300 s) with the fin limit in
the loop; its default objective is ISE + 1000 x the fin demand beyond 13.6 deg. The
deployment objective is ISE + 10 x fin activity (the applied fin rate squared, which
measurement noise drives) + 10 x the time the fin spends at its limit."""
MARGIN_SAMPLES = 256
"""The goals are checked on this many training vehicles plus the uncertainty box's 16 corners."""

DEFAULT_BOXES = {
    "h2": ((0.1, 0.1), (100.0, 100.0), (PAPER_LAM, PAPER_LAM_BAR)),
    "pd": ((0.01, 0.01, 0.01), (10.0, 20.0, 10.0), (PRESTERO_KP, PRESTERO_TAU_D, -PRESTERO_GAMMA)),
}
"""Per controller: lower bounds, upper bounds and start (PD's third knob is |gamma|)."""


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run depends on (its fingerprint guards `--resume`)."""

    run: RunConfig = RunConfig(scenario=DEPLOYMENT)
    scenario_name: str = "deployment"
    training_samples: int = 1000
    held_out_samples: int = 10_000
    seed: int = 0
    held_out_seed: int = 1
    objective: Objective = SCENARIOS["deployment"][1]
    goals: Goals = Goals()
    settings: Settings = Settings(max_iterations=15)
    max_outer: int = 6
    margin_samples: int = MARGIN_SAMPLES
    controller: str = "h2"
    search: str = "gradient"
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    start: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.controller not in DEFAULT_BOXES:
            raise RemusValueError(f"controller {self.controller!r} cannot be tuned; choose one of h2, pd")
        if self.scenario_name not in SCENARIOS:
            raise RemusValueError(f"unknown scenario {self.scenario_name!r}; choose one of {', '.join(SCENARIOS)}")
        for name in ("training_samples", "held_out_samples", "max_outer", "margin_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise RemusValueError(f"{name} = {value!r} is not allowed; it must be a whole number > 0")
        if not len(self.box.lower) == len(self.initial) == len(self.problem.names):
            raise RemusValueError(f"{self.controller} tunes {', '.join(self.problem.names)}; lower, upper and start "
                                  f"need {len(self.problem.names)} entries each")
        self.box.check(self.initial, self.problem.names)
        if self.search not in SEARCHES:
            raise RemusValueError(f"unknown search {self.search!r}; valid searches are {', '.join(SEARCHES)}")
        if self.search == "paper-grid" and self.controller != "h2":
            raise RemusValueError(f"--method paper-grid is the paper's procedure for lambda and lambda-bar; "
                                  f"it cannot tune controller {self.controller!r} (use h2)")

    @property
    def method(self) -> str:
        """"paper-grid", or the optimiser of the gradient search."""
        return "paper-grid" if self.search == "paper-grid" else self.settings.method

    @property
    def problem(self) -> H2Problem | PDProblem:
        """The knobs: (lam, lam_bar) for H2, (Kp, tau_d, |gamma|) for PD."""
        return H2Problem(self.run.design) if self.controller == "h2" else PDProblem(self.run.design)

    @property
    def box(self) -> Box:
        lower, upper, _ = DEFAULT_BOXES[self.controller]
        return Box(tuple(self.lower or lower), tuple(self.upper or upper))

    @property
    def initial(self) -> tuple[float, ...]:
        """The start, in the box's positive form (PD: |gamma|)."""
        return tuple(self.start or DEFAULT_BOXES[self.controller][2])

    def fingerprint(self) -> str:
        """A hash of every setting, as JSON."""
        text = json.dumps(outputs.jsonable(dataclasses.asdict(self)), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


TUNING_KEYS = ("training_samples", "held_out_samples", "seed", "held_out_seed", "method", "max_iterations",
               "tolerance", "learning_rate", "weights", "aggregate", "alpha", "beta", "temperature",
               "instability_weight", "robust_bound", "robust_weight", "lower", "upper", "start", "controller",
               "max_outer", "margin_samples")
GOAL_KEYS = GOAL_NAMES + ("slack",)


def scenario_base(name: str) -> TuneConfig:
    """The default `TuneConfig` of a `--scenario` (see `SCENARIOS`)."""
    if name not in SCENARIOS:
        raise RemusValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    scenario, objective = SCENARIOS[name]
    return TuneConfig(run=RunConfig(scenario=scenario), scenario_name=name, objective=objective)


def _goals(table: Mapping[str, Any], base: Goals) -> Goals:
    """[goals]: a bound per goal (false switches it off) and the slack."""
    check_keys("[goals]", table, GOAL_KEYS)
    changes = {}
    for key, value in table.items():
        if value is False and key != "slack":
            changes[key] = None
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise RemusValueError(f"goals.{key} = {value!r} must be a number{'' if key == 'slack' else ' or false'}")
        else:
            changes[key] = float(value)
    return base.replace(**changes)


def tune_config_from_tables(tables: Mapping[str, Any], base: TuneConfig = TuneConfig()) -> TuneConfig:
    """Apply TOML tables: [tuning] and [goals] here, the rest as for `simulate`."""
    tables = dict(tables)
    table = dict(tables.pop("tuning", {}))
    goals = _goals(dict(tables.pop("goals", {})), base.goals)
    check_keys("[tuning]", table, TUNING_KEYS)
    run = build_config(tables, base.run)
    if "method" in table:
        table.update(method_changes(table.pop("method")))
    settings = dataclasses.replace(base.settings, **{k: table.pop(k) for k in list(table)
                                                     if k in ("method", "max_iterations", "tolerance", "learning_rate")})
    objective = dataclasses.replace(base.objective, **{k: table.pop(k) for k in list(table) if k in (
        "weights", "aggregate", "alpha", "beta", "temperature", "instability_weight", "robust_bound", "robust_weight")})
    for key in ("lower", "upper", "start"):
        if key in table:
            table[key] = tuple(float(v) for v in table[key])
    return dataclasses.replace(base, run=run, settings=settings, objective=objective, goals=goals, **table)


def method_changes(method: str) -> dict[str, Any]:
    """`TuneConfig` changes for a `--method` value (see `METHODS`)."""
    if method not in METHODS:
        raise RemusValueError(f"unknown method {method!r}; valid methods are {', '.join(METHODS)}")
    return {"search": "paper-grid"} if method == "paper-grid" else {"search": "gradient", "method": method}


def load_tune_config(path: str | Path, base: TuneConfig = TuneConfig()) -> TuneConfig:
    """Read a TOML file with optional [scenario], [vehicle], [design], [tuning] and [goals] tables."""
    try:
        return tune_config_from_tables(tomllib.loads(Path(path).read_text()), base)
    except FileNotFoundError:
        raise RemusValueError(f"configuration file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as error:
        raise RemusValueError(f"configuration file {str(path)!r} is not valid TOML: {error}") from None


def _omega() -> jax.Array:
    return jnp.logspace(*ROBUST_OMEGA)


class Fleet(NamedTuple):
    """A sampled fleet: depth-plane vehicles, what is simulated (themselves or their 6-DOF trims),
    which vehicles the objective includes (those that can be held), and the vehicles the goals are
    checked on."""

    vehicles: Vehicle
    simulated: Any
    include: np.ndarray
    margin_vehicles: Vehicle


def sample_fleet(config: TuneConfig, seed: int, count: int) -> Fleet:
    """The fleet of `count` vehicles drawn with `seed` from the paper's uncertainty set."""
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, config.run.vehicle, jax.random.key(seed), count)
    include = holdable(vehicles, config.run.scenario) if config.run.plant is None else np.ones(count, bool)
    subset = take(vehicles, np.arange(min(config.margin_samples, count)))
    corners = corner_vehicles(PAPER_UNCERTAINTY, config.run.vehicle)
    margin_vehicles = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), subset, corners)
    return Fleet(vehicles, shard_fleet(config.run.simulated(vehicles)), include, margin_vehicles)


def authority_report(config: TuneConfig, fleet: Fleet) -> dict:
    """How many vehicles of a fleet no controller can hold at depth (steady fin beyond the limit)."""
    fin = np.abs(np.atleast_1d(steady_fin(fleet.vehicles, config.run.scenario)))
    count = int(np.sum(~fleet.include))
    return {"n": int(fin.size), "unholdable": count, "fraction": count / fin.size,
            "steady_fin_max_deg": float(np.degrees(fin.max())),
            "fin_limit_deg": None if config.run.scenario.fin_limit is None else math.degrees(
                config.run.scenario.fin_limit),
            "assessed": config.run.plant is None}


def _summaries(config: TuneConfig, fleet: Fleet, cascade) -> dict:
    """Fleet summary, robust and classical margins, and the tuning objective of `cascade` on `fleet`."""
    # Chunks of the training fleet's size: the held-out fleet then reuses the training fleet's compilation.
    costs, summary, margins, _ = fleet_report(config.run.design, fleet.vehicles, cascade, config.run.scenario,
                                              _omega(), simulated=fleet.simulated,
                                              chunk_size=min(config.training_samples, 10_000))
    running = RunningCosts(**{name: jnp.asarray(costs[name]) for name in RunningCosts._fields})
    include = jnp.asarray(fleet.include)
    penalties = None if config.goals.active else margins
    summary["objective"] = float(fleet_objective(running, penalties, config.objective, include=include))
    stable = np.asarray(costs["stable"], bool)
    summary["holdable_stable_fraction"] = float(stable[fleet.include].mean()) if fleet.include.any() else None
    summary["holdable_unstable"] = int(np.sum(~stable & fleet.include))
    return summary


def tune(out: str | Path, config: TuneConfig = TuneConfig(), *, resume: bool = False,
         on_iteration: Callable[[Iteration], None] | None = None,
         recording: viewer.Recording | None = None) -> dict:
    """Run the tuner, evaluate on a held-out fleet, write every output; return result.json's content.

    With a `recording`, every iteration (the restored ones of a resumed run too) and the
    nominal response at its point go to the rerun viewer as they happen.
    """
    started = time.perf_counter()
    out = outputs.ensure_dir(out)
    if not resume and (out / "checkpoint.json").exists():
        raise RemusValueError(f"{str(out)!r} already holds a tuning run; pass --resume or choose another --out")
    scenario, design = config.run.scenario, config.run.design
    previous = load_checkpoint(out, config.fingerprint()) if resume else None
    train = sample_fleet(config, config.seed, config.training_samples)
    # Wall time continues from where a resumed run stopped.
    wall = list(previous["wall_s"]) if previous else []
    offset = wall[-1] if wall else 0.0

    def clock() -> float:
        return time.perf_counter() - started + offset

    if recording is not None:
        show = on_iteration

        def on_iteration(record: Iteration) -> None:
            _log_iteration(recording, config, record)
            if show is not None:
                show(record)

        for record in previous["history"] if previous else []:
            _log_iteration(recording, config, _restored_iteration(config, record))
    search = _paper_grid_search if config.method == "paper-grid" else _gradient_search
    found = search(out, config, train, previous, wall, clock, on_iteration)
    params, history = found["params"], found["history"]
    # Each gradient evaluation carries one tangent per knob beside the primal: count them as simulations.
    evaluations = sum(record.evaluations for record in history) + found["extra_evaluations"]
    tangents = 0 if config.method == "paper-grid" else len(params)
    problem = config.problem
    held_out = sample_fleet(config, config.held_out_seed, config.held_out_samples)
    tuned = problem.cascade(jnp.log(jnp.asarray(params)), scenario.dt)
    h2_paper = h2_cascade(design, PAPER_LAM, PAPER_LAM_BAR, scenario.dt)
    pd_paper = pd_cascade(scenario.dt)
    paper, other, other_name = (h2_paper, pd_paper, "baseline_pd") if config.controller == "h2" else (
        pd_cascade(scenario.dt, derivative=problem.derivative), h2_paper, "baseline_h2")
    natural = dict(zip(problem.names, params))
    if config.controller == "pd":
        natural["gamma"] = -natural.pop("minus_gamma")
    paper_settings = {"lam": PAPER_LAM, "lam_bar": PAPER_LAM_BAR} if config.controller == "h2" else {
        "Kp": PRESTERO_KP, "tau_d": PRESTERO_TAU_D, "gamma": PRESTERO_GAMMA, "derivative": problem.derivative}
    result = {
        "controller": config.controller, "method": config.method, "scenario": config.scenario_name, **natural,
        "objective": found["cost"], "converged": found["converged"], "feasible": found["feasible"],
        "violation": found["violation"], "active_bounds": active_bounds(config, params),
        "iterations": len(history), "outer": found["outer"],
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
        "fingerprint": config.fingerprint(),
    }
    result["constraints"] = constraint_report(result, config, found["goals_train"])
    worst = _worst_margin_vehicle(config, held_out, tuned)
    result["report"] = decision.decision_report(out, config.run, tuned, {"nominal": config.run.vehicle,
                                                                         "worst held-out": worst},
                                                title=f"{config.controller.upper()} tuned")
    runs = _figures(out, config, train, history, params)
    result["wall_time_s"] = clock()
    outputs.write_json(out / "result.json", result)
    if recording is not None:
        for name, trajectory in runs.items():
            viewer.log_trajectory(recording, f"nominal/{name}", trajectory, scenario.fin_limit)
        recording.text("run/config", viewer.config_document(
            f"remus-jax tune: {config.controller}, {config.method}", dataclasses.asdict(config),
            [result["report"]["table"], json.dumps(outputs.jsonable(result), indent=2)]))
    return result


def active_bounds(config: TuneConfig, params) -> list[str]:
    """The knobs within 0.1% (in log) of a box bound, e.g. ["lam_bar at its upper bound 100"]."""
    box, names = config.box, config.problem.names
    active = []
    for name, value, low, high in zip(names, params, box.lower, box.upper):
        span = math.log(high / low)
        if math.log(value / low) <= 1e-3 * span:
            active.append(f"{name} at its lower bound {low:g}")
        elif math.log(high / value) <= 1e-3 * span:
            active.append(f"{name} at its upper bound {high:g}")
    return active


def constraint_report(result: Mapping, config: TuneConfig, goals_train: Mapping[str, float]) -> dict:
    """The hard goals on both fleets (name, bound, train, held-out, met), and whether every vehicle
    that can be held settles, on both fleets. The training values are those the goals were enforced
    on (`MARGIN_SAMPLES` training vehicles and the box's corners); the held-out ones are over the
    held-out fleet."""
    rows = goal_table(goals_train, _worst(result["held_out"]), config.goals)
    settle = {fleet: result[fleet]["holdable_unstable"] == 0 for fleet in ("train", "held_out")}
    rows.append({"name": "holdable vehicles that do not settle", "sense": "<=", "bound": 0,
                 "train": result["train"]["holdable_unstable"], "held_out": result["held_out"]["holdable_unstable"],
                 "met": all(settle.values())})
    return {"goals": rows, "met": all(row["met"] for row in rows)}


def _worst(summary: Mapping) -> dict:
    return {**summary["margins"], **summary["robust"]}


def _worst_margin_vehicle(config: TuneConfig, fleet: Fleet, cascade) -> Vehicle:
    """The held-out vehicle with the largest peak sensitivity Ms (the one closest to instability)."""
    from remus_jax.margins import fleet_margins

    margins = fleet_margins(fleet.vehicles, cascade, config.run.scenario.dt)
    ms = np.where(fleet.include, np.asarray(margins.ms), -np.inf)
    return take(fleet.vehicles, int(np.argmax(ms)))


def tune_blueprint(config: TuneConfig):
    """Tabs: the tuning curves with the nominal replay (first, so the viewer opens on it), then the
    start and tuned nominal runs."""
    names = [f"tuning/{name}" for name in ("loss", *config.problem.names, "grad_norm")]
    sections = {f"nominal {name}": viewer.trajectory_views(f"nominal/{name}") for name in ("start", "tuned")}
    return viewer.blueprint(sections, iteration_views=names, curve_views=["tuning/nominal"])


def _log_iteration(recording: viewer.Recording, config: TuneConfig, record: Iteration) -> None:
    """The iteration's loss, knobs and gradient norm, and the nominal depth response at its knobs."""
    scenario = config.run.scenario
    cascade = config.problem.cascade(jnp.log(jnp.asarray(record.params)), scenario.dt)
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
    goals = config.goals if config.goals.active else None
    return fleet_evaluation(config.problem, train.simulated, scenario, fleet_delay_line(train.vehicles, scenario),
                            config.objective, omega=_omega(), margin_vehicles=train.margin_vehicles,
                            goals=goals, include=jnp.asarray(train.include))


def _gradient_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
                     clock: Callable[[], float], on_iteration) -> dict:
    """L-BFGS (or Adam) on the training objective inside the augmented Lagrangian of the goals,
    checkpointed every iteration."""
    problem = config.problem
    evaluate = train_evaluation(config, train)

    def value_and_constraints(log_params):
        evaluation = evaluate(log_params)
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
    outcome = minimize_augmented(value_and_constraints, config.box, config.initial, config.settings,
                                 max_outer=config.max_outer, state=outer, history=history,
                                 resume_inner=resume_inner, on_iteration=checkpoint, on_outer=outer_done)
    # Each outer iteration ends with one evaluation of its point (value and constraints, no tangents).
    return {"params": outcome.params, "cost": outcome.cost, "converged": outcome.converged,
            "feasible": outcome.feasible, "violation": outcome.violation, "history": history,
            "outer": outcome.outer, "extra_evaluations": len(outcome.outer),
            "goals_train": goal_values(outcome.constraints, config.goals)}


def _paper_grid_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
                       clock: Callable[[], float], on_iteration) -> dict:
    """The paper's manual procedure (`tuning.paper_grid`) from the box's lower corner, in 0.01 tau steps."""
    problem = config.problem
    evaluate = jax.jit(train_evaluation(config, train))
    bound = config.objective.robust_bound
    include = np.asarray(train.include)

    def check(lam: float, lam_bar: float) -> GridCheck:
        evaluation = evaluate(jnp.log(jnp.asarray([lam, lam_bar])))
        stable = bool(np.all(np.asarray(is_stable(evaluation.costs))[include]))
        robust = evaluation.robust
        return GridCheck(float(evaluation.objective), float(robust["pitch_max_T_Delta"]) < bound,
                         stable and float(robust["depth_max_T_Delta"]) < bound)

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
    final = evaluate(jnp.log(jnp.asarray(params)))
    violation = float(np.max(np.asarray(final.violations), initial=-np.inf))
    return {"params": params, "cost": steps[-1].objective, "converged": met, "feasible": violation <= 0,
            "violation": violation, "history": history, "outer": [], "extra_evaluations": 0,
            "goals_train": goal_values(np.asarray(final.violations), config.goals)}


def _grid_iteration(step: GridStep) -> Iteration:
    """A grid step as an optimiser iteration (no gradient), for history.csv and the figures."""
    return Iteration(step.iteration, step.objective, step.params, math.nan, 1)


def _figures(out: Path, config: TuneConfig, train: Fleet, history: list[Iteration], params) -> dict:
    """Write the figures; return the nominal runs at the start and at the tuned knobs."""
    figure = plots.convergence_figure(history, config.problem.names)
    outputs.write_figure(out / "convergence.png", figure)
    plots.close(figure)
    scenario = config.run.scenario
    subset = take(train.simulated, np.arange(min(LANDSCAPE_VEHICLES, config.training_samples)))
    problem = config.problem
    small = fleet_cost_function(problem, subset, scenario, fleet_delay_line(subset, scenario), config.objective)
    path = np.array([record.params for record in history] + [params])
    low = np.maximum(np.min(path, axis=0) / 2, config.box.lower)
    high = np.minimum(np.max(path, axis=0) * 2, config.box.upper)
    # Over the first two knobs; any others stay at their tuned values.
    first = np.geomspace(low[0], high[0], LANDSCAPE_POINTS)
    second = np.geomspace(low[1], high[1], LANDSCAPE_POINTS)
    points = jnp.log(jnp.array([[a, b, *params[2:]] for b in second for a in first]))
    values = np.asarray(jax.jit(jax.vmap(small))(points)).reshape(LANDSCAPE_POINTS, LANDSCAPE_POINTS)
    figure = plots.landscape_figure(first, second, values, path, problem.names[:2])
    outputs.write_figure(out / "landscape.png", figure)
    plots.close(figure)
    runs = {
        "start": config.run.simulate(cascade=problem.cascade(jnp.log(jnp.asarray(config.initial)), scenario.dt)),
        "tuned": config.run.simulate(cascade=problem.cascade(jnp.log(jnp.asarray(params)), scenario.dt)),
    }
    figure = plots.comparison_figure(runs, f"Nominal vehicle: {config.controller.upper()} at the start and tuned",
                                     scenario.fin_limit)
    outputs.write_figure(out / "nominal.png", figure)
    plots.close(figure)
    return runs
