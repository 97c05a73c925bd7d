"""Tuning problems: which knobs are tuned, in log space, and the fleet cost as their function."""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.analysis.fleet_analysis import FleetAnalysis
from remus_jax.controllers.cascade import Cascade
from remus_jax.costs import RunningCosts, cost_fold
from remus_jax.delay import DelayLine
from remus_jax.fleet import _fleet
from remus_jax.controllers.families import DesignModel, Family, Search, searched
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.plants.judging import DepthPlaneModels, MarginPlants
from remus_jax.scenario import Scenario
from remus_jax.validation import RemusValueError
from tuning.goals import Goals, constraint_vector, model_values, worst_values
from tuning.objective import Objective, decode, encode, fleet_objective


class Knobs:
    """What every tuning problem shares: its knobs' names and scales, and the map between natural
    parameters and theta, the coordinates its `cascade` takes (log for a log-scaled knob,
    `tuning.objective.encode`)."""

    names: tuple[str, ...]
    log_scaled: tuple[bool, ...]

    def encode(self, params) -> jax.Array:
        """theta of natural parameters."""
        return encode(self.log_scaled, params)

    def decode(self, theta) -> jax.Array:
        """The natural parameters of theta."""
        return decode(self.log_scaled, theta)


@dataclasses.dataclass(frozen=True, eq=False)
class Problem(Knobs):
    """A family's tuning problem (`remus_jax.controllers.families.Search`): its knobs, their scales, and the cascade of
    theta, designed on `design` (with what the search prepared once for it, e.g. h2_heave's 4-state model).

    The tunable families: h2, theta = (log lambda, log lambda-bar); pd, the rate-PD inside a P depth loop by
    its loop gains (`remus_jax.controllers.pd.gains_cascade`), theta = (k_theta, log k_q, log k_z), the pitch
    feedback on a linear scale so the search may take it to zero or below, where the (Kp, tau_d, gamma) form
    is singular; h2_heave (`remus_jax.controllers.heave`), theta = (log lambda, log lambda-bar, log k_q)."""

    family: Family
    design: Vehicle
    prepared: Any = None
    fixed: Mapping[str, float] = dataclasses.field(default_factory=dict)

    @property
    def search(self) -> Search:
        return self.family.search

    @property
    def names(self) -> tuple[str, ...]:
        return self.search.names

    @property
    def log_scaled(self) -> tuple[bool, ...]:
        return self.search.log_scaled

    def cascade(self, theta: jax.Array, dt: float) -> Cascade:
        return self.search.build(tuple(self.decode(theta)), self.design, self.prepared, dt, self.fixed)


def tuning_problem(name: str, design: Vehicle, design_model: DesignModel | None = None,
                   fixed: Mapping[str, float] | None = None) -> Problem:
    """The tuning problem of the tunable family `name` (`remus_jax.controllers.families.TUNABLE`), designed on `design`;
    `design_model` gives the design vehicle's 4-state model, where the family designs on one (a run plant's
    `design_model`); `fixed` the values of the knobs the search holds (`remus_jax.controllers.families.Search.fixed`;
    the defaults stand for the others)."""
    found = searched(name)
    values = found.search.fixed_values(fixed or {})
    prepare = found.search.prepare
    return Problem(found, design, None if prepare is None else prepare(design, design_model), values)


class Evaluation(NamedTuple):
    """One fleet evaluation at a point.

    Attributes:
        objective: the cost f (with the robust-margin penalties only when no goals are given).
        costs: every simulated vehicle's running costs.
        analysis: the margin models' analysis (`remus_jax.analysis.fleet_analysis.FleetAnalysis`): the robust
            margins max |T Delta| where they apply, and with goals the classical margins and what else they read.
        constraints: the goals as g <= 0 with their slack, and without it ((0,) without goals).
    """

    objective: jax.Array
    costs: RunningCosts
    analysis: FleetAnalysis
    constraints: jax.Array
    violations: jax.Array

    @property
    def robust(self) -> dict[str, jax.Array] | None:
        """The robust margins max |T Delta| of the margin vehicles, or None."""
        return self.analysis.robust


def fleet_evaluation(
    problem: Problem,
    vehicles: Vehicle,
    scenario: Scenario,
    delay: DelayLine,
    objective: Objective,
    *,
    omega: jax.Array | None = None,
    margin_vehicles: DepthPlaneModels | MarginPlants | None = None,
    goals: Goals | None = None,
    include: jax.Array | None = None,
    engine: str = "auto",
) -> Callable[[jax.Array], Evaluation]:
    """theta -> `Evaluation` on `vehicles` (pure; jit, jvp or grad it); (theta, vehicles) -> the same, with
    the same vehicles as an argument (e.g. laid over several processes, `remus_jax.sharding.spread_fleet`).

    `vehicles` are what is simulated: depth-plane `Vehicle`s, or 6-DOF
    `remus_jax.plants.flying.FlyingVehicle`s. `margin_vehicles` are the goal models
    (`remus_jax.plants.run_plant.RunPlant.goal_models`; default `vehicles` as `DepthPlaneModels`, which they
    must then be). With `omega`, the robust margins of depth-plane models against the design model are
    computed; without `goals` they enter the objective as penalties (see `tuning.objective.fleet_objective`),
    with `goals` each goal's measure of the models' analysis is a constraint (`tuning.goals`). `MarginPlants`
    have classical margins and decay rates and no robust margins (the paper's multiplicative uncertainty
    is of the depth-plane model). `include` (bool, one
    per simulated vehicle) leaves vehicles out of the objective, e.g. those no
    controller can hold (`remus_jax.plants.authority.holdable`). `engine` picks how the fleet is simulated
    (`remus_jax.fleet.ENGINES`): reverse mode (`jax.grad`) needs "scan"; forward mode works on all.
    """
    margin_vehicles = DepthPlaneModels(vehicles) if margin_vehicles is None else margin_vehicles
    fold = cost_fold(scenario)
    if goals is not None and omega is None:
        raise RemusValueError("goals need the robust margins' frequency grid (omega)")
    parts = ("robust",) if goals is None else _parts(goals)

    def evaluate(log_params: jax.Array, simulated=vehicles) -> Evaluation:
        # `simulated` passed in is a traced argument: a fleet laid over several processes must be one.
        cascade = problem.cascade(log_params, scenario.dt)
        costs = _fleet(simulated, cascade, scenario, delay, fold, engine)
        analysis = margin_vehicles.analyse(problem.design, cascade, scenario.dt, omega, parts)
        if goals is not None:
            worst = worst_values(analysis, goals)
            g = constraint_vector(worst, goals)
            g_true = constraint_vector(worst, goals, slack=0.0)
        else:
            g = g_true = jnp.zeros((0,))
        value = fleet_objective(costs, None if goals is not None else analysis.robust, objective, include=include)
        return Evaluation(value, costs, analysis, g, g_true)

    return evaluate


def _parts(goals: Goals) -> tuple[str, ...]:
    """What an analysis for `goals` computes: the robust tests where the models have them (they price the objective
    without goals, and are cheap), the classical margins with any goal, the decay rate only for its goal (an
    eigenvalue problem per model)."""
    return ("robust", "classical") + (("decay",) if goals.measured_by("decay") else ())


def vehicle_goal_function(problem, plants: MarginPlants, dt: float, goals: Goals) -> Callable[[jax.Array], jax.Array]:
    """theta -> every margin plant's normalised goal values without slack, (goals, plants) (<= 0: met), for the
    classical and decay goals (those of a plant judged on linear models): `goal_function` before its worst case.
    Without a decay goal no eigenvalue is computed (the classical margins alone cost about a seventh)."""
    parts = _parts(goals)

    def violations(log_params: jax.Array) -> jax.Array:
        analysis = plants.analyse(problem.design, problem.cascade(log_params, dt), dt, None, parts)
        return constraint_vector(model_values(analysis, goals), goals, slack=0.0)

    return violations


def goal_function(problem, margin_vehicles, dt: float, goals: Goals,
                  omega: jax.Array) -> Callable[[jax.Array], jax.Array]:
    """theta -> the goals' normalised values without slack (<= 0: met) on the goal models `margin_vehicles`, as
    in `fleet_evaluation`'s `violations`, with no simulation (pure; e.g. vmap it over a grid)."""
    parts = _parts(goals)

    def violations(log_params: jax.Array) -> jax.Array:
        analysis = margin_vehicles.analyse(problem.design, problem.cascade(log_params, dt), dt, omega, parts)
        return constraint_vector(worst_values(analysis, goals), goals, slack=0.0)

    return violations


def fleet_cost_function(problem: Problem, vehicles: Vehicle, scenario: Scenario, delay: DelayLine,
                        objective: Objective, **options) -> Callable[[jax.Array], jax.Array]:
    """theta -> objective over `vehicles` (pure; jit, jvp or grad it); see `fleet_evaluation`."""
    evaluate = fleet_evaluation(problem, vehicles, scenario, delay, objective, **options)
    return lambda log_params: evaluate(log_params).objective
