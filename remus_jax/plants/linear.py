"""Continuous linear plants dx/dt = A x + B delta_s: the depth-plane model (eq. 8, `depth_plane_model`),
the 6-DOF vehicle's linearisations at trim (`remus_jax.plants.flight_model`, `remus_jax.plants.heave`), or
any other. A `LinearPlant` is a plant of the one loop too (`loop_plant`): `remus_jax.simulate.rollout`
flies it, and `remus_jax.analysis.closed_loop` differentiates that step."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.delay import DelayLine
from remus_jax.linalg import zoh
from remus_jax.signals import STATE_BOUND
from remus_jax.plants.depth_plane import Vehicle, state_space
from remus_jax.validation import RemusValueError


@functools.partial(jax.tree_util.register_dataclass, data_fields=["A", "B", "U"], meta_fields=["q", "z", "theta"])
@dataclasses.dataclass(frozen=True)
class LinearPlant:
    """dx/dt = A x + B delta_s, with the speed U (the depth loop's rate input is -U theta) and
    the static indices of q, z and theta in x. A batch (leading axes on A, B, U) vmaps."""

    A: jax.Array
    B: jax.Array
    q: int
    z: int
    theta: int
    U: jax.Array

    def loop_plant(self, scenario, delay: DelayLine) -> "SampledLinearPlant":
        """This plant sampled by zero-order hold for a run of the cascade (`remus_jax.loop.LoopPlant`); the
        delay must be whole steps of one tau. The pitch-loop disturbance d enters the measured pitch only."""
        if delay.taps != 1:
            raise RemusValueError(f"a LinearPlant is simulated with one whole-step delay (got {delay.taps} taps)")
        Phi, Gamma = zoh(jnp.asarray(self.A), jnp.asarray(self.B), scenario.dt)
        return SampledLinearPlant(self, Phi, Gamma)


@dataclasses.dataclass(frozen=True)
class SampledLinearPlant:
    """A `LinearPlant` sampled at the loop's dt (`remus_jax.loop.LoopPlant`); its state is x."""

    plant: LinearPlant
    Phi: jax.Array
    Gamma: jax.Array

    @property
    def dtype(self):
        return self.Phi.dtype

    @property
    def speed(self):
        return self.plant.U

    def init(self):
        return jnp.zeros(self.Phi.shape[0], self.dtype)

    def outputs(self, x):
        return x[self.plant.z], x[self.plant.theta], x[self.plant.q]

    def fin(self, command):
        return command

    def initial_fin(self):
        return jnp.zeros((), self.dtype)

    def advance(self, x, fin, d):
        # Clamped as the other plants are: a growing loop then stays finite and is flagged unstable.
        return jnp.clip(self.Phi @ x + self.Gamma * fin, -STATE_BOUND, STATE_BOUND)

    def pitch_sample(self, theta, x):
        return theta


def depth_plane_model(vehicle: Vehicle) -> LinearPlant:
    """Eq. (8): x = (q, z, theta)."""
    model = state_space(vehicle)
    return LinearPlant(model.A, model.B, 0, 1, 2, jnp.asarray(vehicle.U, dtype=float))


def with_sas(A, B, q: int, k_q):
    """The state matrix under delta_s = delta_c + k_q q (state q at index `q`)."""
    return A + k_q * jnp.outer(B, jnp.eye(A.shape[0])[q])


def open_loop_poles(plant: LinearPlant, k_q: float = 0.0) -> np.ndarray:
    """The poles of the plant with the SAS gain k_q (0: open loop), slowest first."""
    poles = np.linalg.eigvals(np.asarray(with_sas(jnp.asarray(plant.A), jnp.asarray(plant.B), plant.q, k_q), float))
    return poles[np.argsort(-poles.real)]
