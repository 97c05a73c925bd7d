"""`remus-jax tune`: pick lambda and lambda-bar against a training fleet, check on a held-out one.

Files in the output folder, each written atomically:
- checkpoint.json and checkpoint_state.npz after every iteration (`--resume` continues);
- history.csv (iteration, loss, lam, lam_bar, grad_norm, wall_s);
- result.json; convergence.png, landscape.png, nominal.png.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import time
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments import outputs, plots, viewer
from experiments.batch import fleet_report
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
from remus_jax.fleet import fleet_delay_line, shard_fleet
from remus_jax.scenario import Scenario
from remus_jax.plant import Vehicle
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles, take
from remus_jax.validation import RemusValueError
from remus_jax.costs import RunningCosts, is_stable
from tuning.objective import Box, Objective, fleet_objective
from tuning.optimize import Iteration, Settings, initial_state, minimize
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

DEFAULT_BOXES = {
    "h2": ((0.1, 0.1), (100.0, 100.0), (PAPER_LAM, PAPER_LAM_BAR)),
    "pd": ((0.01, 0.01, 0.01), (10.0, 20.0, 10.0), (PRESTERO_KP, PRESTERO_TAU_D, -PRESTERO_GAMMA)),
}
"""Per controller: lower bounds, upper bounds and start (PD's third knob is |gamma|)."""


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run depends on (its fingerprint guards `--resume`)."""

    run: RunConfig = RunConfig(scenario=Scenario(dt=0.05))
    training_samples: int = 1000
    held_out_samples: int = 10_000
    seed: int = 0
    held_out_seed: int = 1
    objective: Objective = Objective()
    settings: Settings = Settings()
    controller: str = "h2"
    search: str = "gradient"
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    start: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.controller not in DEFAULT_BOXES:
            raise RemusValueError(f"controller {self.controller!r} cannot be tuned; choose one of h2, pd")
        for name in ("training_samples", "held_out_samples"):
            if getattr(self, name) <= 0:
                raise RemusValueError(f"{name} = {getattr(self, name)} is not allowed; it must be > 0")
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
               "instability_weight", "robust_bound", "robust_weight", "lower", "upper", "start", "controller")


def tune_config_from_tables(tables: Mapping[str, Any], base: TuneConfig = TuneConfig()) -> TuneConfig:
    """Apply TOML tables: [tuning] here, the rest as for `simulate`."""
    tables = dict(tables)
    table = dict(tables.pop("tuning", {}))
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
    return dataclasses.replace(base, run=run, settings=settings, objective=objective, **table)


def method_changes(method: str) -> dict[str, Any]:
    """`TuneConfig` changes for a `--method` value (see `METHODS`)."""
    if method not in METHODS:
        raise RemusValueError(f"unknown method {method!r}; valid methods are {', '.join(METHODS)}")
    return {"search": "paper-grid"} if method == "paper-grid" else {"search": "gradient", "method": method}


def load_tune_config(path: str | Path) -> TuneConfig:
    """Read a TOML file with optional [scenario], [vehicle], [design] and [tuning] tables."""
    try:
        return tune_config_from_tables(tomllib.loads(Path(path).read_text()))
    except FileNotFoundError:
        raise RemusValueError(f"configuration file {str(path)!r} does not exist") from None
    except tomllib.TOMLDecodeError as error:
        raise RemusValueError(f"configuration file {str(path)!r} is not valid TOML: {error}") from None


def _omega() -> jax.Array:
    return jnp.logspace(*ROBUST_OMEGA)


def _save_checkpoint(out: Path, config: TuneConfig, history: list, wall: list[float], u=None, state=None) -> None:
    """checkpoint.json (fingerprint, history, wall times) and, for the gradient search, its optimiser state."""
    if u is not None:
        leaves = jax.tree_util.tree_leaves(state)
        buffer = io.BytesIO()
        np.savez(buffer, u=np.asarray(u), **{f"leaf_{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)})
        outputs.write_bytes(out / "checkpoint_state.npz", buffer.getvalue())
    outputs.write_json(out / "checkpoint.json", {
        "fingerprint": config.fingerprint(),
        "history": [record._asdict() for record in history],
        "wall_s": wall,
    })


def _load_checkpoint(out: Path, config: TuneConfig) -> dict:
    try:
        record = json.loads((out / "checkpoint.json").read_text())
    except FileNotFoundError:
        raise RemusValueError(f"--resume: {str(out)!r} holds no checkpoint of a tuning run") from None
    if record["fingerprint"] != config.fingerprint():
        raise RemusValueError(
            f"--resume: the run in {str(out)!r} used a different configuration "
            f"(fingerprint {record['fingerprint']}, now {config.fingerprint()}); resume with the same settings"
        )
    return record


def _load_optimizer_state(out: Path, config: TuneConfig):
    arrays = np.load(out / "checkpoint_state.npz")
    u = jnp.asarray(arrays["u"])
    template = initial_state(config.settings, u)
    leaves, treedef = jax.tree_util.tree_flatten(template)
    state = jax.tree_util.tree_unflatten(
        treedef, [jnp.asarray(arrays[f"leaf_{i}"], dtype=leaf.dtype) for i, leaf in enumerate(leaves)])
    return u, state


def _write_history(out: Path, names: tuple[str, ...], history: list[Iteration], wall: list[float]) -> None:
    lines = [",".join(("iteration", "loss") + names + ("grad_norm", "wall_s"))]
    lines += [",".join([str(r.iteration), repr(r.loss)] + [repr(v) for v in r.params] + [repr(r.grad_norm), f"{w:.3f}"])
              for r, w in zip(history, wall)]
    outputs.write_bytes(out / "history.csv", ("\n".join(lines) + "\n").encode())


class Fleet(NamedTuple):
    """Depth-plane vehicles (for the robust margins) and what is simulated (themselves, or their 6-DOF trims)."""

    vehicles: Vehicle
    simulated: Any


def _fleet(config: TuneConfig, seed: int, count: int) -> Fleet:
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, config.run.vehicle, jax.random.key(seed), count)
    return Fleet(vehicles, shard_fleet(config.run.simulated(vehicles)))


def _summaries(config: TuneConfig, fleet: Fleet, cascade) -> dict:
    """Fleet summary, robust margins and the tuning objective of `cascade` on `fleet`."""
    costs, summary, margins, _ = fleet_report(config.run.design, fleet.vehicles, cascade, config.run.scenario,
                                              _omega(), simulated=fleet.simulated)
    running = RunningCosts(**{name: jnp.asarray(costs[name]) for name in RunningCosts._fields})
    summary["objective"] = float(fleet_objective(running, margins, config.objective))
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
    train = _fleet(config, config.seed, config.training_samples)
    previous = _load_checkpoint(out, config) if resume else None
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
    params, loss, converged, history = search(out, config, train, previous, wall, clock, on_iteration)
    iterations = len(history)
    # The gradient search evaluates its final point once more; the grid's last step is its final point.
    evaluations = sum(record.evaluations for record in history) + (config.method != "paper-grid")
    problem = config.problem
    held_out = _fleet(config, config.held_out_seed, config.held_out_samples)
    tuned = problem.cascade(jnp.log(jnp.asarray(params)), scenario.dt)
    h2_paper = h2_cascade(design, PAPER_LAM, PAPER_LAM_BAR, scenario.dt)
    pd_paper = pd_cascade(scenario.dt)
    paper, other, other_name = (h2_paper, pd_paper, "baseline_pd") if config.controller == "h2" else (
        pd_paper, h2_paper, "baseline_h2")
    natural = dict(zip(problem.names, params))
    if config.controller == "pd":
        natural["gamma"] = -natural.pop("minus_gamma")
    paper_settings = {"lam": PAPER_LAM, "lam_bar": PAPER_LAM_BAR} if config.controller == "h2" else {
        "Kp": PRESTERO_KP, "tau_d": PRESTERO_TAU_D, "gamma": PRESTERO_GAMMA}
    result = {
        "controller": config.controller, "method": config.method, **natural,
        "objective": loss, "converged": converged, "iterations": iterations,
        "fleet_evaluations": evaluations,
        "vehicle_simulations": evaluations * config.training_samples,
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
    result["constraints"] = constraint_report(result, config.objective.robust_bound)
    runs = _figures(out, config, train, history, params)
    result["wall_time_s"] = clock()
    outputs.write_json(out / "result.json", result)
    if recording is not None:
        for name, trajectory in runs.items():
            viewer.log_trajectory(recording, f"nominal/{name}", trajectory, scenario.fin_limit)
        recording.text("run/config", viewer.config_document(
            f"remus-jax tune: {config.controller}, {config.method}", dataclasses.asdict(config),
            [json.dumps(outputs.jsonable(result), indent=2)]))
    return result


def constraint_report(result: Mapping, bound: float) -> dict:
    """Whether the tuned settings meet the constraints the objective only penalises, on both fleets.

    The penalties are soft, so a tuned point can end just past them; this says so.
    """
    report = {}
    for fleet in ("train", "held_out"):
        summary = result[fleet]
        report[fleet] = {
            "all_stable": summary["stable_fraction"] == 1.0,
            "robust_margins_below_bound": all(margin < bound for margin in summary["robust"].values()),
        }
    report["met"] = all(all(entry.values()) for entry in report.values())
    return report


def tune_blueprint(config: TuneConfig):
    """Tabs: the tuning curves with the nominal replay, then the start and tuned nominal runs."""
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
        return _grid_iteration(_restored(GridStep, record))
    return _restored(Iteration, record)


def _restored(kind, record: dict):
    """A checkpoint.json record as `kind` (JSON has no tuples)."""
    return kind(**{**record, "params": tuple(record["params"])})


def _train_evaluation(config: TuneConfig, train: Fleet):
    """theta -> (objective, costs, margins) on the training fleet, robust penalties included."""
    scenario = config.run.scenario
    return fleet_evaluation(config.problem, train.simulated, scenario, fleet_delay_line(train.vehicles, scenario),
                            config.objective, omega=_omega(), margin_vehicles=train.vehicles)


def _gradient_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
                     clock: Callable[[], float], on_iteration):
    """L-BFGS or Adam on the training fleet's objective, checkpointed every iteration."""
    problem = config.problem
    evaluate = _train_evaluation(config, train)
    train_cost = jax.jit(lambda log_params: evaluate(log_params)[0])
    history: list[Iteration] = [_restored(Iteration, record) for record in previous["history"]] if previous else []

    def checkpoint(record: Iteration, u, state) -> None:
        history.append(record)
        wall.append(clock())
        _save_checkpoint(out, config, history, wall, u, state)
        _write_history(out, problem.names, history, wall)
        if on_iteration is not None:
            on_iteration(record)

    resume = (*_load_optimizer_state(out, config), list(history)) if previous else None
    params, loss, _, converged, _ = minimize(
        train_cost, config.box, config.initial, config.settings, on_iteration=checkpoint, resume=resume)
    return params, loss, converged, history


def _paper_grid_search(out: Path, config: TuneConfig, train, previous: dict | None, wall: list[float],
                       clock: Callable[[], float], on_iteration):
    """The paper's manual procedure (`tuning.paper_grid`) from the box's lower corner, in 0.01 tau steps."""
    problem = config.problem
    evaluate = jax.jit(_train_evaluation(config, train))
    bound = config.objective.robust_bound

    def check(lam: float, lam_bar: float) -> GridCheck:
        value, costs, margins = evaluate(jnp.log(jnp.asarray([lam, lam_bar])))
        stable = bool(jnp.all(is_stable(costs)))
        return GridCheck(float(value), float(margins["pitch_max_T_Delta"]) < bound,
                         stable and float(margins["depth_max_T_Delta"]) < bound)

    steps = [_restored(GridStep, record) for record in previous["history"]] if previous else []
    history = [_grid_iteration(step) for step in steps]

    def checkpoint(step: GridStep) -> None:
        steps.append(step)
        history.append(_grid_iteration(step))
        wall.append(clock())
        _save_checkpoint(out, config, steps, wall)
        _write_history(out, problem.names, history, wall)
        if on_iteration is not None:
            on_iteration(history[-1])

    params, _, met = paper_grid(check, config.box.lower, GRID_STEP_FRACTION * config.run.design.tau,
                                config.box.upper, history=list(steps), on_step=checkpoint)
    return params, steps[-1].objective, met, history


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
    figure = plots.comparison_figure(runs, f"Nominal vehicle: {config.controller.upper()} at the start and tuned")
    outputs.write_figure(out / "nominal.png", figure)
    plots.close(figure)
    return runs

