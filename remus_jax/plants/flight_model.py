"""The trimmed 6-DOF vehicle as one linear plant, for the loop margins: its full linearisation.

The classical margins of a cascade flying Prestero's vehicle (`remus_jax.analysis.margins.plant_margins`) are
taken on the Jacobian of the 6-DOF model at its trim (`remus_jax.plants.trim.linearise`), not on a reduced
model. The 4-state heave model (w, q, z, theta; `remus_jax.plants.heave.heave_model`) freezes surge, and the
surge-heave-pitch coupling moves the peak sensitivity a great deal: for one rate-PD point, Ms 3.8 on
the 4-state model and about 2.3 with surge kept. The model here keeps every state the loop can
feel:

- all six body velocities (u, v, w, p, q, r), the depth z_n and the three Euler angles;
- the heading hold when the plant has one: delta_r = delta_r0 + k (psi - psi0 + r), closed into A
  as the rollout closes it (undelayed, `remus_jax.simulate.rollout` of a `FlyingVehicle`);
- not the horizontal position (x_n, y_n): no force or moment depends on it (its columns of the
  Jacobian are zero), so dropping it changes no response from the fin to q, z or theta.

The fin enters through the first column of B. The rate the pitch loop measures is the body rate q,
and at the vehicle's trim roll (about -5.3 deg, from the propeller torque) theta' = cos(phi0) q -
sin(phi0) r is not q: the loop gain reads q's own response (`remus_jax.analysis.loop_gain.plant_loop_gain`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from remus_jax.plants.linear import LinearPlant
from remus_jax.plants.sixdof import STATE
from remus_jax.plants.trim import Trim, linearise

FLIGHT_STATES = tuple(STATE[name] for name in ("u", "v", "w", "p", "q", "r", "z_n", "phi", "theta", "psi"))
"""The 6-DOF states kept (`remus_jax.plants.sixdof.STATE_NAMES`): all but the horizontal position."""
Q, Z, THETA, PSI, R = (STATE[name] for name in ("q", "z_n", "theta", "psi", "r"))
"""Indices of q, z_n, theta, psi and r in the 6-DOF state."""


@jax.jit
def flight_model(vehicle) -> LinearPlant:
    """The linearisation at trim of a trimmed 6-DOF vehicle (`remus_jax.plants.flying.fly`), with its
    heading hold closed and the horizontal position dropped: 10 states, the fin as its input
    (compiled: `jax.jacfwd` of the 6-DOF equations op by op takes seconds)."""
    linear = linearise(vehicle.constants(), Trim(vehicle.x0, vehicle.inputs0))
    A, B = linear.A, linear.B
    gain = vehicle.plant.heading_gain
    if gain is not None:
        feedback = jnp.zeros(A.shape[-1], A.dtype).at[PSI].set(gain).at[R].set(gain)
        A = A + jnp.outer(B[:, 1], feedback)
    index = jnp.asarray(FLIGHT_STATES)
    kept = {state: FLIGHT_STATES.index(state) for state in (Q, Z, THETA)}
    return LinearPlant(A[index][:, index], B[index, 0], kept[Q], kept[Z], kept[THETA], vehicle.x0[..., STATE["u"]])


@jax.jit
def flight_fleet(vehicles) -> LinearPlant:
    """`flight_model` of every vehicle of a batch of trimmed 6-DOF vehicles (leading axis n)."""
    return jax.vmap(flight_model)(vehicles)
