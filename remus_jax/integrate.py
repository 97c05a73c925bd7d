"""Fixed-step integrators for ODE models dx/dt = f(params, x, inputs), kept apart from the models."""

from __future__ import annotations

from typing import Any, Callable

import jax

Model = Callable[[Any, jax.Array, jax.Array], jax.Array]


def rk4_step(model: Model, params: Any, x: jax.Array, inputs: jax.Array, h: float) -> jax.Array:
    """One classical Runge-Kutta step of length `h` with the inputs held (zero-order hold).

    Fourth order in h for smooth models; Prestero's thesis integrates his REMUS
    model the same way (his Sec. 6.2.3), there with the input averaged between steps.
    """
    k1 = model(params, x, inputs)
    k2 = model(params, x + 0.5 * h * k1, inputs)
    k3 = model(params, x + 0.5 * h * k2, inputs)
    k4 = model(params, x + h * k3, inputs)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rk4(model: Model, params: Any, x: jax.Array, inputs: jax.Array, h: float, substeps: int) -> jax.Array:
    """`substeps` RK4 steps of h / substeps each (a static count, unrolled)."""
    small = h / substeps
    for _ in range(substeps):
        x = rk4_step(model, params, x, inputs, small)
    return x
