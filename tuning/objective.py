"""Differentiable fleet objectives for choosing controller settings.

A vehicle's cost is a weighted sum of its `remus_jax.costs.RunningCosts` terms; a
fleet's cost aggregates the stable vehicles' costs (mean, worst case, a smooth
worst case, CVaR or mean + beta CVaR) and adds smooth penalties for unstable
training vehicles and for robust-stability margins above a bound. Parameters are
the logarithms of the controller knobs, inside box bounds.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, Mapping

import jax
import jax.numpy as jnp

from remus_jax.analysis.statistics import cvar
from remus_jax.costs import SETTLE_OFFSET, SETTLE_TOLERANCE, RunningCosts, is_stable
from remus_jax.signals import DIVERGED_PITCH
from remus_jax.validation import RemusValueError

TERMS = ("ise", "iae", "itae", "fin_energy", "fin_excess", "fin_activity", "saturated_time", "pitch_ise")
"""Per-vehicle cost terms, the integrals of `RunningCosts`."""
AGGREGATES = ("mean", "max", "logsumexp", "cvar", "mean_cvar")
"""How a fleet's vehicle costs become one number."""


@dataclasses.dataclass(frozen=True)
class Objective:
    """What the tuner minimises.

    Attributes:
        weights: term name -> weight >= 0 (see `TERMS`).
        aggregate: one of `AGGREGATES`.
        alpha: CVaR level in (0, 1]: the mean over the worst alpha fraction.
        beta: weight of CVaR in "mean_cvar", >= 0.
        temperature: "logsumexp" temperature in cost units, > 0; T log mean exp(c/T)
            tends to the max as T -> 0 and to the mean as T -> inf.
        instability_weight: penalty per unit of the smooth instability measure, >= 0.
        robust_bound: the margins max |T Delta| must stay below this (1 = robustly stable).
        robust_weight: penalty weight on (margin - bound)_+^2, >= 0.
    """

    weights: Mapping[str, float] = dataclasses.field(default_factory=lambda: {"ise": 1.0, "fin_excess": 1000.0})
    aggregate: str = "mean_cvar"
    alpha: float = 0.1
    beta: float = 1.0
    temperature: float = 100.0
    instability_weight: float = 1e4
    robust_bound: float = 1.0
    robust_weight: float = 1e4

    def __post_init__(self) -> None:
        for name, weight in self.weights.items():
            if name not in TERMS:
                raise RemusValueError(f"unknown objective term {name!r}; valid terms are {', '.join(TERMS)}")
            if not (isinstance(weight, int | float) and math.isfinite(weight) and weight >= 0):
                raise RemusValueError(f"weight of {name} = {weight!r} is not allowed; it must be a finite number >= 0")
        if not any(weight > 0 for weight in self.weights.values()):
            raise RemusValueError("every objective weight is zero; give at least one term a weight > 0")
        if self.aggregate not in AGGREGATES:
            raise RemusValueError(f"unknown aggregate {self.aggregate!r}; valid aggregates are {', '.join(AGGREGATES)}")
        if not 0 < self.alpha <= 1:
            raise RemusValueError(f"alpha = {self.alpha!r} is not allowed; it must be in (0, 1]")
        for name in ("beta", "instability_weight", "robust_weight"):
            if not getattr(self, name) >= 0:
                raise RemusValueError(f"{name} = {getattr(self, name)!r} is not allowed; it must be >= 0")
        if not self.temperature > 0:
            raise RemusValueError(f"temperature = {self.temperature!r} is not allowed; it must be > 0")
        if not self.robust_bound > 0:
            raise RemusValueError(f"robust_bound = {self.robust_bound!r} is not allowed; it must be > 0")

    def __hash__(self) -> int:
        return hash((tuple(sorted(self.weights.items())), self.aggregate, self.alpha, self.beta, self.temperature,
                     self.instability_weight, self.robust_bound, self.robust_weight))


def vehicle_costs(costs: RunningCosts, weights: Mapping[str, float]) -> jax.Array:
    """sum_term weight * term, per vehicle."""
    return sum(weight * getattr(costs, name) for name, weight in weights.items())


def aggregate(values: jax.Array, stable: jax.Array, objective: Objective) -> jax.Array:
    """The fleet cost of per-vehicle `values` over the `stable` vehicles.

    The mask carries no gradient, and masked-out values are replaced before any
    arithmetic, so an unstable vehicle contributes neither value nor gradient. A fleet
    with no stable vehicle aggregates to 0, so the instability penalty alone (finite,
    with a gradient) leads the search back.
    """
    any_stable = jnp.any(stable)
    stable = jax.lax.stop_gradient(stable)
    safe = jnp.where(stable, values, 0.0)
    count = jnp.maximum(jnp.sum(stable), 1)
    mean = jnp.sum(safe) / count
    kind = objective.aggregate
    if kind == "mean":
        return mean
    if kind == "max":
        return jnp.where(any_stable, jnp.max(jnp.where(stable, values, -jnp.inf)), 0.0)
    if kind == "logsumexp":
        scaled = jnp.where(stable, values / objective.temperature, -jnp.inf)
        return jnp.where(any_stable, objective.temperature * (jax.nn.logsumexp(scaled) - jnp.log(count)), 0.0)
    tail = cvar(safe, stable, objective.alpha)
    return tail if kind == "cvar" else mean + objective.beta * tail


def instability(costs: RunningCosts) -> jax.Array:
    """Smooth measure of divergence: mean of log(peak pitch / bound)_+^2,
    log(tail spread / settle tolerance)_+^2 and log(tail offset / settle offset)_+^2 over the fleet.

    Zero while every vehicle's pitch stays below a tenth of the divergence bound and
    its depth error has settled (`remus_jax.costs.is_stable`: a small spread, and near
    zero); it grows smoothly as vehicles approach and pass any bound, so a vehicle that
    stops settling, or settles too slowly to reach its depth, is pushed back rather
    than merely dropped from the aggregate.
    """
    excess = jnp.log(jnp.maximum(costs.peak_pitch, 1e-12) / (0.1 * DIVERGED_PITCH))
    spread = jnp.where(jnp.isfinite(costs.tail_spread), costs.tail_spread, 0.0)
    unsettled = jnp.log(jnp.maximum(spread, 1e-12) / SETTLE_TOLERANCE)
    offset = jnp.maximum(jnp.abs(costs.tail_high), jnp.abs(costs.tail_low))
    offset = jnp.where(jnp.isfinite(offset), offset, 0.0)
    away = jnp.log(jnp.maximum(offset, 1e-12) / SETTLE_OFFSET)
    return jnp.mean(jnp.maximum(excess, 0.0) ** 2 + jnp.maximum(unsettled, 0.0) ** 2 + jnp.maximum(away, 0.0) ** 2)


def fleet_objective(costs: RunningCosts, margins: Mapping[str, jax.Array] | None, objective: Objective, *,
                    include: jax.Array | None = None) -> jax.Array:
    """Aggregate cost plus the instability and robust-margin penalties.

    `include` (bool per vehicle) leaves vehicles out of the aggregate and the
    instability penalty alike.
    """
    stable = is_stable(costs)
    if include is not None:
        stable = stable & include
        costs = jax.tree_util.tree_map(lambda leaf: jnp.where(include, leaf, jnp.zeros_like(leaf)), costs)
    total = aggregate(vehicle_costs(costs, objective.weights), stable, objective)
    total = total + objective.instability_weight * instability(costs)
    if margins is not None:
        for margin in margins.values():
            total = total + objective.robust_weight * jnp.maximum(margin - objective.robust_bound, 0.0) ** 2
    return total


@dataclasses.dataclass(frozen=True)
class Box:
    """Bounds on the natural parameters, lower < upper, finite, and how each knob is searched.

    log_scaled: per knob, True for a log scale (then lower > 0), False for a linear one (a knob that
        may reach zero or change sign, e.g. the pitch feedback k_theta); None: every knob on a log scale.
    """

    lower: tuple[float, ...]
    upper: tuple[float, ...]
    log_scaled: tuple[bool, ...] | None = None

    def __post_init__(self) -> None:
        if len(self.lower) != len(self.upper) or len(self.scales) != len(self.lower):
            raise RemusValueError(f"bounds {self.lower} and {self.upper} have different lengths")
        for low, high, log in zip(self.lower, self.upper, self.scales):
            if log and not (0 < low < high and math.isfinite(high)):
                raise RemusValueError(f"bounds [{low:g}, {high:g}] are not allowed on a log scale; need "
                                      "0 < lower < upper < inf")
            if not (low < high and math.isfinite(low) and math.isfinite(high)):
                raise RemusValueError(f"bounds [{low:g}, {high:g}] are not allowed; need finite lower < upper")

    @property
    def scales(self) -> tuple[bool, ...]:
        """Per knob: True where it is searched on a log scale."""
        return (True,) * len(self.lower) if self.log_scaled is None else tuple(self.log_scaled)

    def encode(self, point) -> jax.Array:
        """theta, the search's coordinates, of natural parameters: log where log-scaled."""
        return encode(self.scales, point)

    def decode(self, theta) -> jax.Array:
        """The natural parameters of theta."""
        return decode(self.scales, theta)

    def check(self, point: tuple[float, ...], names: tuple[str, ...]) -> None:
        """Raise unless `point` lies inside the box."""
        for name, value, low, high in zip(names, point, self.lower, self.upper):
            if not low <= value <= high:
                raise RemusValueError(f"start {name} = {value:g} is outside its bounds [{low:g}, {high:g}]")


@functools.partial(jax.jit, static_argnums=0)
def encode(scales: tuple[bool, ...], point) -> jax.Array:
    """theta of natural parameters `point`: log(knob) for a log-scaled knob, the knob itself otherwise."""
    values = jnp.asarray(point, dtype=float)
    return jnp.stack([jnp.log(values[i]) if log else values[i] for i, log in enumerate(scales)])


@functools.partial(jax.jit, static_argnums=0)
def decode(scales: tuple[bool, ...], theta) -> jax.Array:
    """The natural parameters of theta (`encode`'s inverse)."""
    theta = jnp.asarray(theta)
    return jnp.stack([jnp.exp(theta[i]) if log else theta[i] for i, log in enumerate(scales)])


def value_and_forward_grad(function: Callable[[jax.Array], jax.Array], point: jax.Array):
    """function(point) and its gradient by forward mode (one jvp per parameter).

    With two or three parameters and 26,000-step scans, forward mode carries the
    tangents through the scan instead of storing the trajectory for reverse mode.
    """
    basis = jnp.eye(point.shape[0], dtype=point.dtype)
    value, tangents = jax.vmap(lambda direction: jax.jvp(function, (point,), (direction,)), out_axes=(None, 0))(basis)
    return value, tangents
