"""Per-vehicle running costs, accumulated inside the scan (no trajectory is stored).

This is what fleets and the tuner evaluate: a vehicle's whole run reduces to a
`RunningCosts` of scalars, so memory does not grow with the horizon or the fleet.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.scenario import REMUS_FIN_LIMIT
from remus_jax.simulate import Sample

DIVERGED_PITCH = 100.0
"""A vehicle whose |theta| or |q| ever exceeds this [rad, rad/s] is flagged unstable."""


class RunningCosts(NamedTuple):
    """Integrals and peaks of one run (each a scalar).

    Attributes:
        ise: integral of e_z^2 [m^2 s].
        iae: integral of |e_z| [m s].
        itae: integral of t |e_z| [m s^2].
        fin_energy: integral of the applied delta_s^2 [rad^2 s].
        fin_excess: integral of max(|delta_s_cmd| - limit, 0)^2 [rad^2 s].
        pitch_ise: integral of e_theta^2 [rad^2 s].
        peak_fin: max |delta_s_cmd| [rad].
        peak_pitch: max of |theta| and |q|, for divergence detection.
    """

    ise: jax.Array
    iae: jax.Array
    itae: jax.Array
    fin_energy: jax.Array
    fin_excess: jax.Array
    pitch_ise: jax.Array
    peak_fin: jax.Array
    peak_pitch: jax.Array


@dataclasses.dataclass(frozen=True)
class CostFold:
    """The `remus_jax.simulate.Fold` that accumulates `RunningCosts`.

    Attributes:
        dt: step [s], the integrals' weight.
        fin_limit: the excess term's threshold [rad] (13.6 deg by default).
    """

    dt: float
    fin_limit: float = REMUS_FIN_LIMIT

    def init(self, dtype) -> RunningCosts:
        return RunningCosts(*(jnp.zeros((), dtype) for _ in RunningCosts._fields))

    def update(self, costs: RunningCosts, sample: Sample, t: jax.Array) -> RunningCosts:
        dt = self.dt
        error = jnp.abs(sample.e_z)
        fin = jnp.abs(sample.delta_s_cmd)
        excess = jnp.maximum(fin - self.fin_limit, 0.0)
        return RunningCosts(
            ise=costs.ise + sample.e_z**2 * dt,
            iae=costs.iae + error * dt,
            itae=costs.itae + t * error * dt,
            fin_energy=costs.fin_energy + sample.delta_s**2 * dt,
            fin_excess=costs.fin_excess + excess**2 * dt,
            pitch_ise=costs.pitch_ise + sample.e_theta**2 * dt,
            peak_fin=jnp.maximum(costs.peak_fin, fin),
            peak_pitch=jnp.maximum(costs.peak_pitch, jnp.maximum(jnp.abs(sample.theta), jnp.abs(sample.q))),
        )


def is_stable(costs: RunningCosts) -> jax.Array:
    """Divergence detection: finite costs and pitch that stayed below `DIVERGED_PITCH`."""
    finite = jnp.isfinite(costs.ise) & jnp.isfinite(costs.fin_energy) & jnp.isfinite(costs.peak_pitch)
    return finite & (costs.peak_pitch < DIVERGED_PITCH)
