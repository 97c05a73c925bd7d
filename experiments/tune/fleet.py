"""A tune's fleets: the sampled training and held-out vehicles, what is simulated, which vehicles count, the
vehicles the goals are checked on, and each fleet's summary under a cascade (`experiments.batch.fleet_report`)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments.batch import fleet_report, margin_count
from experiments.tune.config import TuneConfig
from remus_jax.costs import RunningCosts
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.uncertainty import corner_vehicles, sample_vehicles, take
from tuning.goals import worst_values
from tuning.objective import fleet_objective
from remus_jax.analysis.fleet_analysis import FleetAnalysis
from remus_jax.analysis.frequency import tuning_omega
from remus_jax.plants.judging import DepthPlaneModels, MarginPlants


class Fleet(NamedTuple):
    """A sampled fleet: depth-plane vehicles, what is simulated (themselves or their 6-DOF trims),
    which vehicles the objective includes (those that can be held), the vehicles the goals are
    checked on (on the 6-DOF plant, their full linearisations at trim), and whether the plant assessed which
    can be held (`remus_jax.plants.run_plant.RunPlant.holdable`; where not, every vehicle is included)."""

    vehicles: Vehicle
    simulated: Any
    include: np.ndarray
    margin_vehicles: DepthPlaneModels | MarginPlants
    assessed: bool


def sample_fleet(config: TuneConfig, seed: int, count: int) -> Fleet:
    """The fleet of `count` vehicles drawn with `seed` from the run's uncertainty set (the paper's by default)."""
    uncertainty = config.run.uncertainty_set
    vehicles = sample_vehicles(uncertainty, config.run.vehicle, jax.random.key(seed), count)
    simulated = config.run.simulated(vehicles)
    holds = config.run.plant.holdable(simulated, config.run.scenario)
    subset = take(vehicles, np.arange(min(config.margin_samples, count)))
    # Each corner once per place of a set's period (`RunPlant.corner_copies`), so that every model meets it.
    copies = config.run.plant.corner_copies
    corners = jax.tree_util.tree_map(lambda leaf: jnp.repeat(leaf, copies),
                                     corner_vehicles(uncertainty, config.run.vehicle))
    margin_vehicles = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), subset, corners)
    # E.g. the 6-DOF vehicles' own linearisations, not the depth-plane model that drops heave.
    margin_vehicles = config.run.plant.goal_models(margin_vehicles, config.run.simulated(margin_vehicles),
                                                   config.run.scenario.dt)
    return Fleet(vehicles, simulated, np.ones(count, bool) if holds is None else holds,
                 margin_vehicles, holds is not None)


def held_out_part(fleet: Fleet, count: int) -> Fleet:
    """The first `count` vehicles of `fleet` (its goals' margin vehicles kept): what the published cascades
    are summarised on (`Reporting.baseline_size`)."""
    if count >= len(fleet.include):
        return fleet
    chosen = np.arange(count)
    return fleet._replace(vehicles=take(fleet.vehicles, chosen), simulated=take(fleet.simulated, chosen),
                          include=fleet.include[:count])


def authority_report(config: TuneConfig, fleet: Fleet) -> dict:
    """How many vehicles of a fleet no controller can hold at depth (`RunPlant.holdable`), and why
    (`RunPlant.authority`)."""
    count, n = int(np.sum(~fleet.include)), int(len(fleet.include))
    limit = config.run.scenario.fin_limit
    measured = config.run.plant.authority(fleet.simulated, config.run.scenario) if fleet.assessed else {}
    return {"n": n, "unholdable": count, "fraction": count / n, **measured,
            "fin_limit_deg": None if limit is None else math.degrees(limit), "assessed": fleet.assessed}


_objective = jax.jit(lambda costs, penalties, objective, include: fleet_objective(costs, penalties, objective,
                                                                                include=include),
                     static_argnames=("objective",))
"""`fleet_objective` as one program (the summaries run it outside any trace)."""


def chunk_size(config: TuneConfig) -> int:
    """Vehicles per compiled piece of a fleet report: the training fleet's size, so that the held-out
    fleet reuses the training fleet's programs."""
    return min(config.training_samples, 10_000)


def _goal_values(analysis, goals) -> dict[str, float]:
    return {name: float(value) for name, value in worst_values(analysis, goals).items()}


def summaries(config: TuneConfig, fleet: Fleet, cascade) -> dict:
    """Fleet summary, robust and classical margins, each goal's worst value by its measure (`goals`; for a set of
    models, each model's too), and the tuning objective of `cascade` on `fleet`."""
    return analysed_summaries(config, fleet, cascade)[0]


def analysed_summaries(config: TuneConfig, fleet: Fleet, cascade) -> tuple[dict, FleetAnalysis]:
    """`summaries` and the fleet's analysis they come from (its vehicles' margins, for `worst_margin_vehicles`)."""
    costs, summary, analysis, _ = fleet_report(config.run.design, fleet.vehicles, cascade, config.run.scenario,
                                               tuning_omega(), simulated=fleet.simulated, plant=config.run.plant,
                                               chunk_size=chunk_size(config), engine=config.run.engine)
    goals = config.goals_in_use
    summary["goals"] = _goal_values(analysis, goals)
    for name, model in (analysis.models or {}).items():
        summary["models"][name]["goals"] = _goal_values(model, goals.without("robust"))
    running = RunningCosts(**{name: jax.device_put(costs[name]) for name in RunningCosts._fields})
    include = jax.device_put(fleet.include)
    penalties = None if goals.active else analysis.robust
    summary["objective"] = float(_objective(running, penalties, config.objective, include))
    stable = np.asarray(costs["stable"], bool)
    summary["holdable_stable_fraction"] = float(stable[fleet.include].mean()) if fleet.include.any() else None
    summary["holdable_unstable"] = int(np.sum(~stable & fleet.include))
    return summary, analysis


def worst_margin_vehicles(config: TuneConfig, fleet: Fleet, analysis: FleetAnalysis) -> dict:
    """The vehicle with the largest peak sensitivity Ms (the one closest to instability), among those the fleet
    report took margins over (`experiments.batch.margin_count`; `analysis`, the fleet's from `analysed_summaries`),
    under the key None; for a set of models (`RunPlant.groups`) also each model's, under its name."""
    count = margin_count(fleet.vehicles, config.run.plant)
    ms = np.where(fleet.include[:count], np.asarray(analysis.margins.ms), -np.inf)
    worst = {None: take(fleet.vehicles, int(np.argmax(ms)))}
    for name, index in config.run.plant.groups(count).items():
        worst[name] = take(fleet.vehicles, int(index[np.argmax(ms[index])]))
    return worst
