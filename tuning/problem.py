"""Tuning problems: which knobs are tuned, in log space, and the fleet cost as their function."""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp

from remus_jax.controllers import Cascade, h2_cascade, pd_cascade
from remus_jax.costs import CostFold, RunningCosts
from remus_jax.delay import DelayLine
from remus_jax.fleet import _fleet
from remus_jax.plant import Vehicle
from remus_jax.robust import robust_margins, uncertainty_responses
from remus_jax.scenario import Scenario
from tuning.objective import Objective, fleet_objective


@dataclasses.dataclass(frozen=True)
class H2Problem:
    """Tune the paper's two knobs, theta = (log lambda, log lambda-bar), on `design`."""

    design: Vehicle
    names: tuple[str, ...] = ("lam", "lam_bar")

    def cascade(self, log_params: jax.Array, dt: float) -> Cascade:
        lam, lam_bar = jnp.exp(log_params[0]), jnp.exp(log_params[1])
        return h2_cascade(self.design, lam, lam_bar, dt)


@dataclasses.dataclass(frozen=True)
class PDProblem:
    """Tune Prestero's gains, theta = (log Kp, log tau_d, log(-gamma)); gamma stays negative."""

    design: Vehicle
    derivative: str = "error"
    names: tuple[str, ...] = ("Kp", "tau_d", "minus_gamma")

    def cascade(self, log_params: jax.Array, dt: float) -> Cascade:
        Kp, tau_d, gamma = jnp.exp(log_params[0]), jnp.exp(log_params[1]), -jnp.exp(log_params[2])
        return pd_cascade(dt, Kp, tau_d, gamma, derivative=self.derivative)


def fleet_evaluation(
    problem: H2Problem | PDProblem,
    vehicles: Vehicle,
    scenario: Scenario,
    delay: DelayLine,
    objective: Objective,
    *,
    omega: jax.Array | None = None,
    margin_vehicles: Vehicle | None = None,
) -> Callable[[jax.Array], tuple[jax.Array, RunningCosts, dict[str, jax.Array] | None]]:
    """theta -> (objective, every vehicle's running costs, robust margins or None); pure.

    `vehicles` are what is simulated: depth-plane `Vehicle`s, or 6-DOF
    `remus_jax.nonlinear.FlyingVehicle`s. With `omega`, the robust margins of
    `margin_vehicles` (default `vehicles`, which must then be depth-plane ones)
    against the design model enter the objective as penalties (see
    `tuning.objective.fleet_objective`).
    """
    margin_vehicles = vehicles if margin_vehicles is None else margin_vehicles
    fold = CostFold(scenario.dt)

    def evaluate(log_params: jax.Array):
        cascade = problem.cascade(log_params, scenario.dt)
        costs = _fleet(vehicles, cascade, scenario, delay, fold)
        margins = None
        if omega is not None:
            margins = robust_margins(uncertainty_responses(problem.design, margin_vehicles, cascade, scenario.dt, omega))
        return fleet_objective(costs, margins, objective), costs, margins

    return evaluate


def fleet_cost_function(
    problem: H2Problem | PDProblem,
    vehicles: Vehicle,
    scenario: Scenario,
    delay: DelayLine,
    objective: Objective,
    *,
    omega: jax.Array | None = None,
    margin_vehicles: Vehicle | None = None,
) -> Callable[[jax.Array], jax.Array]:
    """theta -> objective over `vehicles` (pure; jit, jvp or grad it); see `fleet_evaluation`."""
    evaluate = fleet_evaluation(problem, vehicles, scenario, delay, objective, omega=omega,
                                margin_vehicles=margin_vehicles)
    return lambda log_params: evaluate(log_params)[0]
