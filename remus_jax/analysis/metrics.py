"""Step-response and disturbance-rejection measures of one `Trajectory`.

The windows follow the scenario's events: the reference step up to the pitch
disturbance, then up to the depth disturbance, then to the end. With the paper's
defaults these are [0, 500), [500, 900) and [900, 1300) s. All functions are pure
`jax.numpy`, so they can be jitted, vmapped over a fleet or differentiated.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from remus_jax.scenario import Scenario
from remus_jax.signals import Trajectory

SETTLING_BAND = 0.02
"""Settling band, as a fraction of the reference step."""
SATURATED = 1.0 - 1e-6
"""A step report's fin counts as saturated at this fraction of its limit or beyond."""
SAMPLE_LEAD = 10.0
"""Depth errors are read this many seconds before each event and before the end [s]."""


def window_bounds(scenario: Scenario) -> tuple[int, int, int, int]:
    """Step indices: reference step, pitch disturbance, depth disturbance, end."""
    end = scenario.num_steps
    clamp = lambda time: min(max(scenario.step_index(time), 0), end)  # noqa: E731
    return (
        clamp(scenario.reference_time),
        clamp(scenario.pitch_disturbance_time),
        clamp(scenario.depth_disturbance_time),
        end,
    )


def sample_times(scenario: Scenario) -> tuple[float, float, float]:
    """Times [s] at which the depth error is reported (490, 890, 1290 by default)."""
    return (
        scenario.pitch_disturbance_time - SAMPLE_LEAD,
        scenario.depth_disturbance_time - SAMPLE_LEAD,
        scenario.horizon - SAMPLE_LEAD,
    )


def ise(signal: jax.Array, dt: float) -> jax.Array:
    """Integral of the squared signal, sum(signal^2) dt."""
    return jnp.sum(signal**2) * dt


def settling_time(trajectory: Trajectory, scenario: Scenario) -> jax.Array:
    """Time [s] after the reference step until |e_z| stays within 2% of the step.

    Measured before the pitch disturbance; inf when it never settles there.
    """
    start, stop, _, _ = window_bounds(scenario)
    error = jnp.abs(trajectory.e_z[start:stop])
    band = SETTLING_BAND * abs(scenario.reference_depth)
    index = jnp.arange(stop - start)
    last_outside = jnp.max(jnp.where(error > band, index, -1))
    settled = last_outside < stop - start - 1
    return jnp.where(settled, (last_outside + 1) * scenario.dt, jnp.inf)


def overshoot_pct(trajectory: Trajectory, scenario: Scenario) -> jax.Array:
    """Peak overshoot of z past the reference step [%], before the pitch disturbance."""
    start, stop, _, _ = window_bounds(scenario)
    step = scenario.reference_depth
    excess = (trajectory.z[start:stop] - step) * jnp.sign(step)
    return jnp.maximum(jnp.max(excess), 0.0) / abs(step) * 100.0


def peak_fin(trajectory: Trajectory, scenario: Scenario) -> jax.Array:
    """max |delta_s_cmd| [rad] in each of the three windows, shape (3,)."""
    start, first, second, end = window_bounds(scenario)
    fin = jnp.abs(trajectory.delta_s_cmd)
    peaks = [jnp.max(fin[a:b]) if b > a else jnp.zeros((), fin.dtype) for a, b in ((start, first), (first, second), (second, end))]
    return jnp.stack(peaks)


def depth_errors(trajectory: Trajectory, scenario: Scenario) -> jax.Array:
    """z_d - z_meas at `sample_times(scenario)` [m], shape (3,)."""
    indices = [min(max(scenario.step_index(time), 0), scenario.num_steps - 1) for time in sample_times(scenario)]
    return trajectory.e_z[jnp.asarray(indices)]


def peak_error_after_pitch_disturbance(trajectory: Trajectory, scenario: Scenario) -> jax.Array:
    """max |e_z| [m] between the pitch and the depth disturbance."""
    _, first, second, _ = window_bounds(scenario)
    if second <= first:
        return jnp.zeros((), trajectory.e_z.dtype)
    return jnp.max(jnp.abs(trajectory.e_z[first:second]))


def step_metrics(trajectory: Trajectory, scenario: Scenario) -> dict[str, jax.Array]:
    """All measures of one run, as JAX arrays keyed by their report names."""
    return {
        "settling_time_s": settling_time(trajectory, scenario),
        "overshoot_pct": overshoot_pct(trajectory, scenario),
        "peak_fin_rad": peak_fin(trajectory, scenario),
        "depth_error_m": depth_errors(trajectory, scenario),
        "ise_depth": ise(trajectory.e_z, scenario.dt),
        "peak_depth_error_after_pitch_disturbance_m": peak_error_after_pitch_disturbance(trajectory, scenario),
    }
