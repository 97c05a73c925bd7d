"""A trimmed 6-DOF vehicle as the cascade's loop drives it (`SixDofLoop`, a `remus_jax.loop.LoopPlant`), and when it
counts as tumbled (`TUMBLE_PITCH`, `TUMBLE_MARK`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp

from remus_jax.integrate import rk4
from remus_jax.plants.sixdof import STATE, SixDofParams, derivative
from remus_jax.signals import STATE_BOUND, TUMBLE_MARK

TUMBLE_PITCH = 1.2
"""|theta| [rad] (69 deg) beyond which a vehicle counts as tumbled. Closer to 90 deg the
Euler-angle kinematics (tan theta, 1/cos theta) blow up in a single step; the REMUS's
own software stops the vehicle at 30 deg."""


@dataclasses.dataclass(frozen=True)
class SixDofLoop:
    """A trimmed 6-DOF vehicle as the cascade's loop drives it (`remus_jax.loop.LoopPlant`).

    Its state is the 12 states and whether it has tumbled. Each step holds the fin for dt and
    integrates with RK4 (`SixDofPlant.substeps` steps); the rudder is held at its trim or
    holds the heading.
    """

    vehicle: Any
    """The trimmed vehicle (`remus_jax.plants.flying.FlyingVehicle`, which builds this loop)."""
    params: SixDofParams
    dt: float

    @property
    def dtype(self):
        return self.vehicle.x0.dtype

    @property
    def speed(self):
        return self.vehicle.x0[STATE["u"]]

    def init(self):
        return self.vehicle.x0, jnp.zeros((), bool)

    def outputs(self, state):
        x, x0 = state[0], self.vehicle.x0
        z, theta, q = STATE["z_n"], STATE["theta"], STATE["q"]
        return x[z] - x0[z], x[theta] - x0[theta], x[q]

    def fin(self, command):
        return self.vehicle.inputs0[0] + command

    def initial_fin(self):
        return self.vehicle.inputs0[0]

    def advance(self, state, fin, d):
        x, tumbled = state
        vehicle, plant = self.vehicle, self.vehicle.plant
        x0, rudder = vehicle.x0, vehicle.inputs0[1]
        if plant.heading_gain is not None:
            # A positive rudder gives a negative yaw moment (N_uu-delta_r < 0), so it turns a heading error back.
            psi, r = STATE["psi"], STATE["r"]
            rudder = rudder + plant.heading_gain * ((x[psi] - x0[psi]) + x[r])

        def model(params, x, inputs):
            return derivative(params, x, inputs, vehicle.inverse_mass)

        x_next = rk4(model, self.params, x, jnp.stack([fin, rudder]), self.dt, plant.substeps)
        x_next = jnp.clip(x_next, -STATE_BOUND, STATE_BOUND)
        tumbled = tumbled | (jnp.abs(x_next[STATE["theta"]]) > TUMBLE_PITCH) | ~jnp.all(jnp.isfinite(x_next))
        return jnp.where(tumbled, x, x_next), tumbled

    def pitch_sample(self, theta, state):
        return jnp.where(state[1], TUMBLE_MARK, theta)
