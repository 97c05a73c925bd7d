"""Robust stability of section 3.3 (Fig. 6): T, T1 and the multiplicative bounds.

The pitch loop is robustly stable iff ||T Delta_m||_inf < 1 (eq. 50), the depth
loop iff ||T1 Delta_1m||_inf < 1 (eq. 51). Here:

- G(jw) = k e^{-jw tau} / ((jw)^2 + 2 xi varpi jw + varpi^2) is the continuous pitch
  plant of a vehicle, delay included (eq. 12);
- C is the controller the simulator runs, evaluated at z = e^{jw dt}; its rate input
  (q = jw theta) folds into an effective C_eff = C_e - jw C_r;
- T = G C / (1 + G C) on the nominal vehicle; G2 = -U/(jw) T is the depth loop's
  plant and T1 = G2 C1 / (1 + G2 C1);
- Delta_m(jw) = max over sampled vehicles of |G~/G - 1|, and Delta_1m the same for
  G2 with each vehicle's own pitch closed loop T~ = G~ C / (1 + G~ C).

Everything is JAX and differentiable in lambda, lambda-bar and the coefficients,
so the margins can serve as tuning constraints.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.controllers.cascade import Cascade, LinearController
from remus_jax.linalg import inverse, matmul, solve
from remus_jax.plants.depth_plane import Vehicle


def pitch_plant_response(vehicle: Vehicle, omega: jax.Array) -> jax.Array:
    """G(jw) of eq. (12), theta / delta_s with the delay, for a (possibly batched) vehicle."""
    s = 1j * omega
    inertia = vehicle.I_yy - vehicle.M_qdot
    return (vehicle.M_ds / inertia) * jnp.exp(-s * vehicle.tau) / (
        s**2 - (vehicle.M_q / inertia) * s - vehicle.M_theta / inertia
    )


def controller_response(controller: LinearController, omega: jax.Array, dt: float, *, rate_gain: jax.Array = 0.0):
    """C(e^{jw dt}) from the error input, plus jw * (rate path) weighted by `rate_gain`.

    For the pitch loop the rate input is q = jw theta = -jw e (the loop's output is
    fed back with a minus sign), so `rate_gain = -1` gives the effective controller.
    """
    z = jnp.exp(1j * omega * dt)
    n = controller.C.shape[0]

    def one(zk, wk):
        if n == 0:
            error_part, rate_part = controller.D[0], controller.D[1]
        else:
            shifted, inputs = zk * jnp.eye(n) - controller.A, controller.B.astype(zk.dtype)
            resolvent = matmul(inverse(shifted), inputs) if n <= 3 else solve(shifted, inputs)
            error_part = controller.C @ resolvent[:, 0] + controller.D[0]
            rate_part = controller.C @ resolvent[:, 1] + controller.D[1]
        return error_part + rate_gain * 1j * wk * rate_part

    return jax.vmap(one)(z, omega)


def complementary(loop_gain: jax.Array) -> jax.Array:
    """T = L / (1 + L)."""
    return loop_gain / (1.0 + loop_gain)


class LoopResponses(NamedTuple):
    """Frequency responses on `omega` (each (W,), complex unless noted).

    Attributes:
        omega: rad/s.
        T: nominal pitch complementary sensitivity.
        T1: nominal depth complementary sensitivity.
        Delta_m: multiplicative pitch-plant bound (real, >= 0).
        Delta_1m: multiplicative depth-plant bound (real, >= 0).
    """

    omega: jax.Array
    T: jax.Array
    T1: jax.Array
    Delta_m: jax.Array
    Delta_1m: jax.Array


def _pitch_controllers(cascade: Cascade, omega: jax.Array, dt: float):
    """C, the pitch loop's controller on the fed-back pitch (its rate path folded in), and its
    controller from theta_d, None where that is C_e and the pitch weight is 1."""
    C = controller_response(cascade.pitch, omega, dt, rate_gain=-1.0)
    if cascade.pitch_weight is None:
        return C, None
    error = controller_response(cascade.pitch, omega, dt)
    return C + (cascade.pitch_weight - 1.0) * error, error


def _pitch_tracking(G: jax.Array, C: jax.Array, reference: jax.Array | None) -> jax.Array:
    """theta / theta_d of a pitch loop: T = G C / (1 + G C), or G C_e / (1 + G C) for a weighted one."""
    return complementary(G * C) if reference is None else G * reference / (1.0 + G * C)


def _nominal_loops(nominal: Vehicle, cascade: Cascade, dt: float, omega: jax.Array):
    """C, the reference path, G, T, G2 and T1 of the nominal loop."""
    C, reference = _pitch_controllers(cascade, omega, dt)
    C1 = controller_response(cascade.depth, omega, dt)
    G = pitch_plant_response(nominal, omega)
    T = complementary(G * C)
    G2 = -nominal.U / (1j * omega) * _pitch_tracking(G, C, reference)
    return C, reference, G, T, G2, complementary(G2 * C1)


def loop_responses(nominal: Vehicle, cascade: Cascade, dt: float, omega: jax.Array) -> tuple[jax.Array, jax.Array]:
    """T and T1 of `cascade` on one vehicle."""
    _, _, _, T, _, T1 = _nominal_loops(nominal, cascade, dt, omega)
    return T, T1


@functools.partial(jax.jit, static_argnames=("dt",))
def uncertainty_responses(
    nominal: Vehicle, vehicles: Vehicle, cascade: Cascade, dt: float, omega: jax.Array
) -> LoopResponses:
    """T, T1 of the nominal loop and the bounds Delta_m, Delta_1m over `vehicles` (batched; jitted)."""
    C, reference, G, T, G2, T1 = _nominal_loops(nominal, cascade, dt, omega)

    def bounds(vehicle):
        G_tilde = pitch_plant_response(vehicle, omega)
        G2_tilde = -vehicle.U / (1j * omega) * _pitch_tracking(G_tilde, C, reference)
        return jnp.abs(G_tilde / G - 1.0), jnp.abs(G2_tilde / G2 - 1.0)

    pitch_bounds, depth_bounds = jax.vmap(bounds)(vehicles)
    return LoopResponses(omega=omega, T=T, T1=T1, Delta_m=pitch_bounds.max(0), Delta_1m=depth_bounds.max(0))


@jax.jit
def robust_margins(responses: LoopResponses) -> dict[str, jax.Array]:
    """max_w |T Delta_m| and max_w |T1 Delta_1m|; below 1 means robustly stable (eqs. 50-51)."""
    return {
        "pitch_max_T_Delta": jnp.max(jnp.abs(responses.T) * responses.Delta_m),
        "depth_max_T_Delta": jnp.max(jnp.abs(responses.T1) * responses.Delta_1m),
    }
