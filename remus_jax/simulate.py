"""The delayed depth cascade of Fig. 2, simulated for one vehicle with `lax.scan`.

Signals at step k (time t = k dt), in the order they are computed:

    z_meas  = z + d1 + n_z              depth measured through the output disturbance (and noise)
    e_z     = z_d - (z + d1)            depth error (the costs' tracking error, noise-free)
    theta_d = C1[z_d - z_meas]          depth loop output, the pitch reference (limited, if asked)
    e_theta = theta_d - (theta + d)     pitch error against the disturbed pitch output
    delta_s_cmd = C[e_theta - n_theta, q + n_q]   commanded stern plane (IMC-corrected, see controllers)
    delta_s = limits(delta_s_cmd delayed by tau)   stern plane the fin applies
    x[k+1]  = Phi x + sum_j Gamma[j] delta_s[k-j] + Gamma_d d

Fleets are `jax.vmap` of `rollout`; see `remus_jax.fleet`.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from remus_jax.controllers import Cascade
from remus_jax.delay import DelayLine, delay_line, delayed_scan
from remus_jax.linalg import matvec
from remus_jax.plant import Vehicle, discretize
from remus_jax.scenario import Scenario
from remus_jax.validation import RemusValueError, is_concrete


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


Trajectory = NamedTuple(
    "Trajectory", [(name, jax.Array) for name in ("t", "z_d", "d", "d1") + Sample._fields]
)
Trajectory.__doc__ = """One run, sampled at t = k dt, k = 0 .. num_steps - 1 (each field (num_steps,)).

The time t, the reference z_d and the disturbances d, d1, then every `Sample` signal.
Angles in rad, depths in m (positive down), time in s.
"""


class Fold(Protocol):
    """Reduces the samples of a run inside the scan instead of storing them.

    Implementations are hashable (frozen dataclasses), because they are static.
    """

    def init(self, dtype) -> Any: ...

    def update(self, accumulator: Any, sample: Sample, t: jax.Array) -> Any: ...


STATE_BOUND = 1e6
"""|q|, |z| and |theta| are held below this, so that a diverging vehicle keeps finite
numbers (and finite, maskable gradients) until it is flagged."""


def step_signal(k: jax.Array, amplitude: float, index: int) -> jax.Array:
    return jnp.where(k >= index, amplitude, 0.0)


def reference_signal(k: jax.Array, scenario: Scenario) -> jax.Array:
    """The depth command z_d at step k: the scenario's step, or its ramp at `reference_rate`
    (the step through a rate limiter: it moves `reference_step` per step from the step's index)."""
    amplitude, index = scenario.reference_depth, scenario.step_index(scenario.reference_time)
    if scenario.reference_rate is None:
        return step_signal(k, amplitude, index)
    ramp = jnp.minimum(jnp.abs(amplitude), scenario.reference_step * (k - index + 1))
    return jnp.where(k >= index, jnp.where(amplitude < 0, -1.0, 1.0) * ramp, 0.0)


def measurement_noise(scenario: Scenario, k: jax.Array, dtype) -> jax.Array:
    """(n_z, n_theta, n_q) at step k: seeded white noise, the same for every vehicle (zeros without noise)."""
    if not scenario.noisy:
        return jnp.zeros(3, dtype)
    scale = jnp.asarray([scenario.noise_depth, scenario.noise_pitch, scenario.noise_rate], dtype)
    key = jax.random.fold_in(jax.random.key(scenario.noise_seed), k)
    return scale * jax.random.normal(key, (3,), dtype)


def limit_fin(scenario: Scenario, raw: jax.Array, last: jax.Array) -> jax.Array:
    """The fin the actuator delivers for a `raw` demand: saturation, then the rate limit from `last`."""
    applied = raw
    if scenario.fin_limit is not None:
        applied = jnp.clip(applied, -scenario.fin_limit, scenario.fin_limit)
    if scenario.fin_rate_limit is not None:
        bound = scenario.fin_rate_limit * scenario.dt
        applied = last + jnp.clip(applied - last, -bound, bound)
    return applied


def rollout(
    vehicle: Vehicle, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold: Fold | None = None
) -> Trajectory | Any:
    """Simulate one vehicle (pure, jit-able, differentiable; no input checks).

    Args:
        vehicle: the simulated vehicle, tau included.
        cascade: pitch and depth controllers, sampled at `scenario.dt`.
        scenario: static run settings.
        delay: static delay line (`remus_jax.delay.delay_line`) covering `vehicle.tau`.
        fold: static reducer; when given, the run returns its final accumulator and
            stores no trajectory (what fleets use).

    Returns:
        The `Trajectory`, or the fold's accumulator.
    """
    dt = scenario.dt
    plant = discretize(vehicle, dt, delay, depth_from_pitch_output=scenario.depth_from_pitch_output)
    dtype = plant.Phi.dtype
    coupling = 1.0 if scenario.depth_from_pitch_output else 0.0
    _, pitch_disturbance, depth_disturbance = scenario_steps(scenario)

    def step(carry, delayed):
        x, controls, history, k, accumulator = carry
        q, z, theta = x[0], x[1], x[2]
        z_d = reference_signal(k, scenario)
        d = step_signal(k, *pitch_disturbance)
        d1 = step_signal(k, *depth_disturbance)
        noise = measurement_noise(scenario, k, dtype)
        z_meas = z + d1 + noise[0]
        depth_rate = -vehicle.U * (theta + coupling * d)
        controls, theta_d, e_theta, command = cascade.command(
            controls, z_d - z_meas, depth_rate, theta + d + noise[1], q + noise[2], scenario.pitch_command_limit)
        raw = command if delayed is None else delayed
        applied = limit_fin(scenario, raw, history[0])
        controls = cascade.applied(controls, applied - raw)
        x_next = matvec(plant.Phi, x) + plant.Gamma[0] * applied + plant.Gamma_d * d
        for tap in range(1, delay.taps):
            x_next = x_next + plant.Gamma[tap] * history[tap - 1]
        x_next = jnp.clip(x_next, -STATE_BOUND, STATE_BOUND)
        sample = Sample(z, z_meas, theta, q, theta_d, z_d - (z + d1), e_theta, command, applied,
                        (applied - history[0]) / dt)
        history = jnp.concatenate([applied[None], history[:-1]])
        if fold is not None:
            accumulator = fold.update(accumulator, sample, k * dt)
            sample = None
        return (x_next, controls, history, k + 1, accumulator), command, sample

    carry = (
        jnp.zeros(3, dtype),
        cascade.init(dtype),
        # Previous applied commands: the older taps, and the rate limiter's last value.
        jnp.zeros((max(delay.taps - 1, 1),), dtype),
        jnp.zeros((), jnp.int32),
        None if fold is None else fold.init(dtype),
    )
    return scan_cascade(step, carry, scenario, delay, fold, dtype)


def scenario_steps(scenario: Scenario) -> tuple[tuple[float, int], tuple[float, int], tuple[float, int]]:
    """(amplitude, step index) of the reference z_d, the pitch disturbance d and the depth disturbance d1."""
    return (
        (scenario.reference_depth, scenario.step_index(scenario.reference_time)),
        (scenario.pitch_disturbance, scenario.step_index(scenario.pitch_disturbance_time)),
        (scenario.depth_disturbance, scenario.step_index(scenario.depth_disturbance_time)),
    )


def scan_cascade(step, carry, scenario: Scenario, delay: DelayLine, fold: Fold | None, dtype) -> Trajectory | Any:
    """Run a plant's cascade `step` (see `delayed_scan`) over the scenario; the fold's result or the `Trajectory`.

    The carry's last entry is the fold's accumulator. Shared by every plant.
    """
    carry, samples = delayed_scan(step, carry, scenario.num_steps, delay.steps, dtype)
    if fold is not None:
        return carry[-1]
    k = jnp.arange(scenario.num_steps)
    _, pitch_disturbance, depth_disturbance = scenario_steps(scenario)
    return Trajectory(
        t=(k * scenario.dt).astype(dtype),
        z_d=reference_signal(k, scenario).astype(dtype),
        d=step_signal(k, *pitch_disturbance).astype(dtype),
        d1=step_signal(k, *depth_disturbance).astype(dtype),
        **samples._asdict(),
    )


rollout_jit = jax.jit(rollout, static_argnames=("delay", "fold"))
"""`rollout`, compiled once per scenario shape (its values are traced), delay line and fold."""


def vehicle_delay_line(vehicle: Vehicle, scenario: Scenario) -> DelayLine:
    """The static delay line of one concrete vehicle."""
    if not is_concrete(vehicle.tau):
        raise RemusValueError("vehicle.tau is traced; call rollout with a DelayLine (remus_jax.delay.delay_line)")
    tau = float(vehicle.tau)
    return delay_line(tau, tau, scenario.dt, exact=scenario.exact_delay)


def simulate(vehicle: Vehicle, cascade: Cascade, scenario: Scenario = Scenario()) -> Trajectory:
    """Validate the inputs and simulate one vehicle through the delayed cascade.

    Args:
        vehicle: simulated vehicle (coefficients and tau).
        cascade: controllers from `h2_cascade` or `pd_cascade`, built with `scenario.dt`.
        scenario: run settings.

    Returns:
        The `Trajectory`.
    """
    vehicle.validate()
    # Python numbers as arrays of the default float type: a vehicle of numbers and one of arrays
    # (e.g. one taken from a fleet) then share one compiled rollout.
    vehicle = jax.tree_util.tree_map(
        lambda value: jnp.asarray(value, jnp.result_type(float)) if isinstance(value, int | float) else value, vehicle)
    return rollout_jit(vehicle, cascade, scenario, vehicle_delay_line(vehicle, scenario))
