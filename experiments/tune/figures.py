"""A tune's pictures: convergence, landscape and nominal runs (`experiments.plots`), and its rerun recording."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from experiments import outputs, plots, viewer, viewer_logs
from experiments.tune import plots as tune_plots
from experiments.tune.checkpoints import restored
from experiments.tune.stages import Stages
from experiments.tune.config import TuneConfig
from remus_jax.fleet import fleet_delay_line
from remus_jax.uncertainty import take
from tuning.optimize import Iteration
from tuning.paper_grid import GridStep
from tuning.problem import (fleet_cost_function, goal_function)
from experiments.tune.fleet import Fleet
from remus_jax.analysis.frequency import tuning_omega
from experiments.tune.search import grid_iteration

def landscape_points(config: TuneConfig) -> int:
    """Grid points per knob of landscape.png (0: none is drawn)."""
    return config.reporting.landscape_size(config.run.plant.tune_defaults)


def tune_blueprint(config: TuneConfig):
    """Tabs: the tuning curves with the nominal replay (first, so the viewer opens on it), then the
    start and tuned nominal runs."""
    names = [f"tuning/{name}" for name in ("loss", *config.problem.names, "grad_norm")]
    sections = {f"nominal {name}": viewer_logs.trajectory_views(f"nominal/{name}") for name in ("start", "tuned")}
    return viewer_logs.blueprint(sections, iteration_views=names, curve_views=["tuning/nominal"])


def log_iteration(recording: viewer.Recording, config: TuneConfig, record: Iteration, cascade_of) -> None:
    """The iteration's loss, knobs and gradient norm, and the nominal depth response at its knobs
    (`cascade_of`: theta, the problem's coordinates -> the cascade)."""
    scenario = config.run.scenario
    cascade = cascade_of(config.problem.encode(record.params))
    nominal = config.run.simulate(cascade=cascade)
    values = {"tuning/loss": record.loss, "tuning/grad_norm": record.grad_norm}
    values |= {f"tuning/{name}": value for name, value in zip(config.problem.names, record.params)}
    reference = np.array([[0.0, 0.0], [0.0, scenario.reference_depth], [scenario.horizon / 60.0,
                                                                          scenario.reference_depth]])
    recording.at_iteration(record.iteration, values, {"tuning/nominal/depth": viewer_logs.depth_curve(nominal),
                                                      "tuning/nominal/z_d": reference})


def restored_iteration(config: TuneConfig, record: dict) -> Iteration:
    """An iteration of checkpoint.json, whichever search wrote it."""
    if config.method == "paper-grid":
        return grid_iteration(restored(GridStep, record))
    return restored(Iteration, record)


def figures(out: Path, config: TuneConfig, train: Fleet, history: list[Iteration], params, start,
             stages: Stages) -> dict:
    """Write the figures; return the nominal runs at the start and at the tuned knobs."""
    figure = tune_plots.convergence_figure(history, config.problem.names)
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
        check = goal_function(problem, train.margin_vehicles, scenario.dt, goals, tuning_omega())
        # One point at a time, so that the grid's frequency responses never all sit in memory at once.
        violations = np.asarray(jax.jit(lambda p: jax.lax.map(check, p))(points))
    shape = (size, size)
    boundaries = {name: violations[:, i].reshape(shape) for i, name in enumerate(goals.active if goals else ())}
    figure = tune_plots.landscape_figure(first, second, values.reshape(shape), path, problem.names[:2],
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
