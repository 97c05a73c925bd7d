"""Uncertainty sets: per-parameter distributions about a nominal vehicle, and sampling.

An uncertainty set maps parameter names to `Spread`s (a dict is a pytree with the
specs as leaves). Each sampled value is nominal * (1 + spread * xi), with xi
uniform on [-1, 1] or standard normal truncated to [-truncation, truncation] (a plain normal
is not offered: unbounded, it would change some vehicle's coefficient's sign). Sampling is seeded
by a JAX PRNG key.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.plants.depth_plane import VEHICLE_PARAMETERS, Vehicle
from remus_jax.validation import RemusValueError, require_key, require_positive, require_vehicle

DISTRIBUTIONS = ("uniform", "truncated_normal")


@dataclasses.dataclass(frozen=True)
class Spread:
    """How one parameter varies: nominal * (1 + spread * xi).

    Attributes:
        spread: relative half-width (uniform) or relative standard deviation, > 0.
        distribution: one of `DISTRIBUTIONS`.
        truncation: where "truncated_normal" is cut, in standard deviations.
    """

    spread: float
    distribution: str = "uniform"
    truncation: float = 2.0

    def __post_init__(self) -> None:
        if self.distribution == "normal":
            raise RemusValueError("distribution 'normal' is not offered: unbounded, it would change a coefficient's "
                                  "sign on some vehicle; use truncated_normal, cut at `truncation` standard "
                                  "deviations (2 by default)")
        if self.distribution not in DISTRIBUTIONS:
            raise RemusValueError(
                f"distribution {self.distribution!r} is unknown; choose one of {', '.join(DISTRIBUTIONS)}"
            )
        require_positive("spread", self.spread)
        require_positive("truncation", self.truncation)

    @property
    def extent(self) -> float:
        """Largest |xi| the distribution can draw."""
        return {"uniform": 1.0, "truncated_normal": self.truncation}[self.distribution]


UncertaintySet = Mapping[str, Spread]

PAPER_UNCERTAINTY: UncertaintySet = {
    "M_ds": Spread(0.20),
    "M_q": Spread(0.25),
    "M_theta": Spread(0.25),
    "U": Spread(0.10),
}
"""Section 4.2: M_ds +-20%, M_q and M_theta +-25%, U +-10%, uniform about nominal."""


def validate_uncertainty(uncertainty: UncertaintySet, nominal: Vehicle) -> None:
    """Raise for unknown names and for ranges that let a parameter reach zero or change sign."""
    for name, spec in uncertainty.items():
        if name not in VEHICLE_PARAMETERS:
            raise RemusValueError(
                f"unknown uncertain parameter {name!r}; valid names are {', '.join(VEHICLE_PARAMETERS)}"
            )
        if not isinstance(spec, Spread):
            raise RemusValueError(f"uncertainty for {name} must be a Spread, got {spec!r}")
        if spec.spread * spec.extent >= 1.0:
            low = float(getattr(nominal, name)) * (1.0 - spec.spread * spec.extent) + 0.0  # no "-0"
            raise RemusValueError(
                f"{name} +-{100 * spec.spread * spec.extent:g}% ({spec.distribution}) reaches {low:g}, changing "
                f"the parameter's sign; keep spread * extent below 1 (extent: 1 uniform, truncation for "
                f"truncated_normal)"
            )


def _draw(key: jax.Array, spec: Spread, n: int, dtype) -> jax.Array:
    if spec.distribution == "uniform":
        return jax.random.uniform(key, (n,), dtype, -1.0, 1.0)
    return jax.random.truncated_normal(key, -spec.truncation, spec.truncation, (n,), dtype)


def _batched(nominal: Vehicle, n: int, values: Mapping[str, jax.Array], dtype) -> Vehicle:
    fields = {
        name: values[name] if name in values else jnp.full((n,), getattr(nominal, name), dtype)
        for name in VEHICLE_PARAMETERS
    }
    return Vehicle(**fields)


def sample_vehicles(uncertainty: UncertaintySet, nominal: Vehicle, key: jax.Array, n: int) -> Vehicle:
    """n vehicles drawn from `uncertainty` about `nominal`, as one batched `Vehicle`.

    Parameters are drawn independently, each from its own split of `key` (in the
    order of `VEHICLE_PARAMETERS`), so adding a parameter to the set does not change
    the draws of the others.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n <= 0:
        raise RemusValueError(f"samples = {n!r} is not allowed; it must be a whole number > 0")
    if not isinstance(uncertainty, Mapping):
        raise RemusValueError(f"uncertainty = {repr(uncertainty)[:40]} ({type(uncertainty).__name__}) is not allowed; "
                              f"it takes a mapping of parameter names to Spreads, e.g. PAPER_UNCERTAINTY")
    require_vehicle("nominal", nominal, batched=False)
    require_key("key", key)
    validate_uncertainty(uncertainty, nominal)
    nominal.validate()
    dtype = jnp.result_type(float)
    keys = dict(zip(VEHICLE_PARAMETERS, jax.random.split(key, len(VEHICLE_PARAMETERS))))
    values = {
        name: getattr(nominal, name) * (1.0 + spec.spread * _draw(keys[name], spec, int(n), dtype))
        for name, spec in uncertainty.items()
    }
    return _batched(nominal, int(n), values, dtype)


def corner_vehicles(uncertainty: UncertaintySet, nominal: Vehicle) -> Vehicle:
    """All 2^k vertices of the uncertainty box (bounded distributions only)."""
    validate_uncertainty(uncertainty, nominal)
    names = list(uncertainty)
    dtype = jnp.result_type(float)
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=len(names))), dtype=float).reshape(-1, len(names))
    values = {
        name: jnp.asarray(
            float(getattr(nominal, name)) * (1.0 + uncertainty[name].spread * uncertainty[name].extent * signs[:, i]),
            dtype,
        )
        for i, name in enumerate(names)
    }
    return _batched(nominal, signs.shape[0], values, dtype)


def batch_size(vehicles) -> int:
    """Number of vehicles in a batched `Vehicle` (or `remus_jax.plants.flying.FlyingVehicle`)."""
    return int(np.shape(vehicles.tau)[0])


def take(vehicles: Vehicle, index) -> Vehicle:
    """The vehicle(s) at `index` of a batch; a concrete batch is indexed on the host (numpy), without a
    compiled gather per leaf shape, and put back on the device by a transfer (`jax.device_put`), not by an
    operation of its own per leaf (`jnp.asarray`)."""
    return jax.tree_util.tree_map(
        lambda leaf: leaf[index] if isinstance(leaf, jax.core.Tracer) else jax.device_put(np.asarray(leaf)[index]),
        vehicles)
