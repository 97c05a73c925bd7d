"""The delayed depth cascade of Fig. 2, simulated for one vehicle with `lax.scan`.

Signals at step k (time t = k dt), in the order they are computed:

    z_meas  = z + d1                    depth measured through the output disturbance
    e_z     = z_d - z_meas              depth error
    theta_d = C1[e_z]                   depth loop output, the pitch reference
    e_theta = theta_d - (theta + d)     pitch error against the disturbed pitch output
    delta_s_cmd = C[e_theta, q]         commanded stern plane
    delta_s = limits(delta_s_cmd delayed by tau)   stern plane the fin applies
    x[k+1]  = Phi x + Gamma_now delta_s[k] + Gamma_prev delta_s[k-1] + Gamma_d d

Fleets are `jax.vmap` of `rollout`; see `remus_jax.fleet`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.controllers import Cascade
from remus_jax.delay import delay_steps, delayed_scan
from remus_jax.linalg import matvec
from remus_jax.plant import Vehicle, discretize
from remus_jax.scenario import Scenario
from remus_jax.validation import RemusValueError, is_concrete


class Trajectory(NamedTuple):
    """One run, sampled at t = k dt, k = 0 .. num_steps - 1 (each field (num_steps,)).

    Angles in rad, depths in m (positive down), time in s.
    """

    t: jax.Array
    z_d: jax.Array
    d: jax.Array
    d1: jax.Array
    z: jax.Array
    z_meas: jax.Array
    theta: jax.Array
    q: jax.Array
    theta_d: jax.Array
    e_z: jax.Array
    e_theta: jax.Array
    delta_s_cmd: jax.Array
    delta_s: jax.Array


class _Sample(NamedTuple):
    z: jax.Array
    z_meas: jax.Array
    theta: jax.Array
    q: jax.Array
    theta_d: jax.Array
    e_z: jax.Array
    e_theta: jax.Array
    delta_s_cmd: jax.Array
    delta_s: jax.Array


def _step_signal(k: jax.Array, amplitude: float, index: int) -> jax.Array:
    return jnp.where(k >= index, amplitude, 0.0)


def rollout(vehicle: Vehicle, cascade: Cascade, scenario: Scenario, delay_steps: int) -> Trajectory:
    """Simulate one vehicle (pure, jit-able, differentiable; no input checks).

    Args:
        vehicle: the simulated vehicle, tau included.
        cascade: pitch and depth controllers, sampled at `scenario.dt`.
        scenario: static run settings.
        delay_steps: whole steps in tau (static), from `remus_jax.delay.delay_steps`.
    """
    dt = scenario.dt
    plant = discretize(vehicle, dt, delay_steps, depth_from_pitch_output=scenario.depth_from_pitch_output)
    dtype = plant.Phi.dtype
    coupling = 1.0 if scenario.depth_from_pitch_output else 0.0
    reference = (scenario.reference_depth, scenario.step_index(scenario.reference_time))
    pitch_disturbance = (scenario.pitch_disturbance, scenario.step_index(scenario.pitch_disturbance_time))
    depth_disturbance = (scenario.depth_disturbance, scenario.step_index(scenario.depth_disturbance_time))
    rate_bound = None if scenario.fin_rate_limit is None else scenario.fin_rate_limit * dt

    def step(carry, delayed):
        x, pitch_state, depth_state, applied_prev, k = carry
        q, z, theta = x[0], x[1], x[2]
        z_d = _step_signal(k, *reference)
        d = _step_signal(k, *pitch_disturbance)
        d1 = _step_signal(k, *depth_disturbance)
        z_meas = z + d1
        e_z = z_d - z_meas
        depth_rate = -vehicle.U * (theta + coupling * d)
        depth_state, theta_d = cascade.depth.step(depth_state, e_z, depth_rate)
        e_theta = theta_d - (theta + d)
        pitch_state, command = cascade.pitch.step(pitch_state, e_theta, q)
        applied = command if delayed is None else delayed
        if scenario.fin_limit is not None:
            applied = jnp.clip(applied, -scenario.fin_limit, scenario.fin_limit)
        if rate_bound is not None:
            applied = applied_prev + jnp.clip(applied - applied_prev, -rate_bound, rate_bound)
        x_next = (
            matvec(plant.Phi, x)
            + plant.Gamma_now * applied
            + plant.Gamma_prev * applied_prev
            + plant.Gamma_d * d
        )
        sample = _Sample(z, z_meas, theta, q, theta_d, e_z, e_theta, command, applied)
        return (x_next, pitch_state, depth_state, applied, k + 1), command, sample

    carry = (
        jnp.zeros(3, dtype),
        cascade.pitch.init().astype(dtype),
        cascade.depth.init().astype(dtype),
        jnp.zeros((), dtype),
        jnp.zeros((), jnp.int32),
    )
    _, samples = delayed_scan(step, carry, scenario.num_steps, delay_steps, dtype)
    k = jnp.arange(scenario.num_steps)
    return Trajectory(
        t=(k * dt).astype(dtype),
        z_d=_step_signal(k, *reference).astype(dtype),
        d=_step_signal(k, *pitch_disturbance).astype(dtype),
        d1=_step_signal(k, *depth_disturbance).astype(dtype),
        **samples._asdict(),
    )


rollout_jit = jax.jit(rollout, static_argnames=("scenario", "delay_steps"))
"""`rollout`, compiled once per scenario and delay length."""


def resolve_delay_steps(vehicle: Vehicle, scenario: Scenario, given: int | None) -> int:
    """The static whole-step delay for `vehicle`, checking concrete values."""
    if given is not None:
        return int(given)
    if not is_concrete(vehicle.tau):
        raise RemusValueError("vehicle.tau is traced; pass delay_steps= (see remus_jax.delay.delay_steps)")
    return delay_steps(float(vehicle.tau), scenario.dt, exact=scenario.exact_delay)


def simulate(
    vehicle: Vehicle, cascade: Cascade, scenario: Scenario = Scenario(), *, delay_steps: int | None = None
) -> Trajectory:
    """Validate the inputs and simulate one vehicle through the delayed cascade.

    Args:
        vehicle: simulated vehicle (coefficients and tau).
        cascade: controllers from `h2_cascade` or `pd_cascade`, built with `scenario.dt`.
        scenario: run settings.
        delay_steps: whole delay steps; computed from `vehicle.tau` when omitted.

    Returns:
        The `Trajectory`.
    """
    vehicle.validate()
    n = resolve_delay_steps(vehicle, scenario, delay_steps)
    return rollout_jit(vehicle, cascade, scenario, n)
