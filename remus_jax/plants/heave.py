"""The 4-state heave-and-pitch model x = (w, q, z, theta) of the 6-DOF vehicle at trim.

The paper's 3-state depth-plane model drops heave. Prestero's vehicle linearised at trim
(`heave_model`, the rows and columns of its linearisation) is open-loop unstable in heave and
pitch: the Munk moment M_w > 0 feeds the pitch back through w. `remus_jax.controllers.heave`
designs the heave-aware H2 cascade on it, taken of a design vehicle flown as a 6-DOF one
(`remus_jax.plants.flying.design_heave_model`, which a run plant's `design_model` hands out).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from remus_jax.plants.linear import LinearPlant
from remus_jax.plants.sixdof import STATE
from remus_jax.plants.trim import PRESTERO_TABLE_9_3, Trim, linearise

HEAVE_STATES = tuple(STATE[name] for name in ("w", "q", "z_n", "theta"))
"""w, q, z_n, theta in the 6-DOF state (`remus_jax.plants.sixdof.STATE_NAMES`)."""


def heave_model(vehicle) -> LinearPlant:
    """The 4-state (w, q, z, theta) model of a trimmed 6-DOF vehicle (`remus_jax.plants.flying.fly`),
    the rows and columns of its `jax.jacfwd` linearisation at trim."""
    linear = linearise(vehicle.constants(), Trim(vehicle.x0, vehicle.inputs0))
    index = jnp.asarray(HEAVE_STATES)
    return LinearPlant(linear.A[index][:, index], linear.B[index, 0],
                       *(HEAVE_STATES.index(STATE[name]) for name in ("q", "z_n", "theta")), vehicle.x0[..., STATE["u"]])


@jax.jit
def heave_fleet(vehicles) -> LinearPlant:
    """`heave_model` of every vehicle of a batch of trimmed 6-DOF vehicles (leading axis n), as one program."""
    return jax.vmap(heave_model)(vehicles)


def prestero_heave_model(table: dict = PRESTERO_TABLE_9_3, *, m: float = 30.48, I_yy: float = 3.45,
                         x_g: float = 0.0) -> LinearPlant:
    """The 4-state model of Prestero's printed linear coefficients (thesis eqs. 9.28-9.29, Table 9.3):

        (m - Z_wdot) w' = Z_w w + (m U + Z_q) q + Z_ds delta_s
        (I_yy - M_qdot) q' = M_w w + M_q q + M_theta theta + M_ds delta_s
        z' = w - U theta,  theta' = q
    """
    U = table["U"]
    heave, pitch = m - table["Z_wdot"], I_yy - table["M_qdot"]
    A = jnp.array([[table["Z_w"] / heave, (m * U + table["Z_q"]) / heave, 0.0, 0.0],
                   [table["M_w"] / pitch, (table["M_q"] - m * x_g * U) / pitch, 0.0, table["M_theta"] / pitch],
                   [1.0, 0.0, 0.0, -U],
                   [0.0, 1.0, 0.0, 0.0]])
    B = jnp.array([table["Z_ds"] / heave, table["M_ds"] / pitch, 0.0, 0.0])
    return LinearPlant(A, B, 1, 2, 3, jnp.asarray(U))

