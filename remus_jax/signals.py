"""The signals a run produces and the bounds every layer shares, below the plants, the loop and the costs:
`Sample` (one step's signals), `Trajectory` (one run), `STATE_BOUND` (the state clamp) and `DIVERGED_PITCH` (the
instability flag)."""

from __future__ import annotations

from typing import NamedTuple

import jax

STATE_BOUND = 1e6
"""|q|, |z| and |theta| are held below this, so that a diverging vehicle keeps finite
numbers (and finite, maskable gradients) until it is flagged."""
DIVERGED_PITCH = 100.0
"""A vehicle whose |theta| or |q| ever exceeds this [rad, rad/s] is flagged unstable."""
TUMBLE_MARK = 10 * DIVERGED_PITCH
"""The pitch a tumbled vehicle's samples carry from then on (`remus_jax.plants.sixdof_loop`): far past
`DIVERGED_PITCH`, so its run counts as unstable."""


class Sample(NamedTuple):
    """The signals of one step, as the scan produces them (each a scalar)."""

    z: jax.Array
    z_meas: jax.Array
    theta: jax.Array
    q: jax.Array
    theta_d: jax.Array
    e_z: jax.Array
    e_theta: jax.Array
    delta_s_cmd: jax.Array
    delta_s: jax.Array
    fin_rate: jax.Array
    z_d: jax.Array


Trajectory = NamedTuple(
    "Trajectory", [(name, jax.Array) for name in ("t", "d", "d1") + Sample._fields]
)
Trajectory.__doc__ = """One run, sampled at t = k dt, k = 0 .. num_steps - 1 (each field (num_steps,)).

The time t and the disturbances d, d1, then every `Sample` signal (the depth command z_d among them).
Angles in rad, depths in m (positive down), time in s.
"""
