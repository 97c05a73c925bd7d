"""The frequency grids the analyses are taken on, in one place.

Each is a log grid; they differ because each answers a different question:
- `margin_omega`: the classical margins at the fin input (`remus_jax.analysis.margins`), up to 0.9 of
  the Nyquist rate, fine enough (1500 points) to find each crossing;
- `default_omega`: the paper's robust-stability tests (`remus_jax.analysis.robust`, Fig. 6), down to
  1e-4 rad/s and up to a quarter of the Nyquist rate (at most 100 rad/s);
- `tuning_omega`: the same tests inside a tune (`experiments.tune.pipeline`), 200 points, independent of dt.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def margin_omega(dt: float, points: int = 1500) -> jax.Array:
    """Log grid from 1e-3 rad/s to 0.9 of the Nyquist rate pi/dt."""
    return jnp.logspace(-3.0, jnp.log10(0.9 * jnp.pi / dt), points)


def default_omega(dt: float, points: int = 400) -> jax.Array:
    """Log grid from 1e-4 rad/s to a quarter of the Nyquist rate pi/dt (at most 100 rad/s)."""
    top = min(100.0, 0.25 * jnp.pi / dt)
    return jnp.logspace(-4.0, jnp.log10(top), points)


TUNING_OMEGA = (-4.0, 1.5, 200)
"""log10 range and points of the grid of a tune's robust margins (its goals or its penalty)."""


def tuning_omega() -> jax.Array:
    return jnp.logspace(*TUNING_OMEGA)
