"""Step-response and disturbance-rejection measures of one `Trajectory`.

The windows follow the scenario's events: the reference step up to the pitch
disturbance, then up to the depth disturbance, then to the end. With the paper's
defaults these are [0, 500), [500, 900) and [900, 1300) s. All functions are pure
`jax.numpy`, so they can be jitted, vmapped over a fleet or differentiated.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.scenario import Scenario
from remus_jax.signals import TUMBLE_MARK, Trajectory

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
    return _time_inside(jnp.abs(trajectory.e_z[start:stop]), SETTLING_BAND * abs(scenario.reference_depth),
                        scenario.dt, jnp)


def _time_inside(error, band: float, dt: float, xp):
    """The time from the first sample after which `error` stays within `band` to the last one; 0 when it always
    is, inf when the last sample is outside (`xp`: numpy or jax.numpy)."""
    index = xp.arange(error.shape[0])
    last_outside = xp.max(xp.where(error > band, index, -1))
    return xp.where(last_outside < error.shape[0] - 1, (last_outside + 1) * dt, xp.inf)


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


_step_metrics = jax.jit(step_metrics, static_argnums=1)
"""`step_metrics` as one program per run length and scenario (called eagerly, each of its operations would be one)."""


def step_figures(trajectory: Trajectory, scenario: Scenario) -> dict:
    """Every figure of one depth-step run, each defined once, as plain numbers (the step reports of
    `experiments.report`, `experiments.tune.decision` and `experiments.steps` pick theirs): `step_metrics`' (the
    fin's peaks and the depth errors as lists), and

    - `settling_time_s` (from `step_metrics`): `settling_time`, on the depth command (inf: never);
    - `arrival_time_s`: from the start, the time after which the depth stays within `SETTLING_BAND` of the step's
      target to the end (0: always; inf: never), what a guided change takes to arrive;
    - `overshoot_pct` (from `step_metrics`): `overshoot_pct`;
    - `peak_pitch_deg`: max |theta|; `tumbled`: |theta| reached `TUMBLE_MARK` (a 6-DOF vehicle that tumbled);
    - `peak_fin_deg`: max |delta_s| of the applied fin; `saturated_s`: the time it spends at its limit (from
      `SATURATED` of it; 0 without a limit);
    - `final_error_m`: e_z at the end, on the command; `final_target_error_m`: the target less the depth at the end;
    - `ise_target`: the integral of (target - depth)^2 [m^2 s].
    """
    # Peaks in the run's own precision; sums and differences in float64.
    z = np.asarray(trajectory.z, float)
    theta, fin = np.abs(np.asarray(trajectory.theta)), np.abs(np.asarray(trajectory.delta_s))
    target, dt, limit = scenario.reference_depth, scenario.dt, scenario.fin_limit
    miss = target - z
    metrics = {name: np.asarray(value, dtype=float) for name, value in _step_metrics(trajectory, scenario).items()}
    return {
        **{name: value.tolist() if value.ndim else float(value) for name, value in metrics.items()},
        "arrival_time_s": float(_time_inside(np.abs(miss), SETTLING_BAND * abs(target), dt, np)),
        "peak_pitch_deg": float(np.degrees(np.max(theta))),
        "tumbled": bool(np.any(theta >= TUMBLE_MARK)),
        "peak_fin_deg": float(np.degrees(fin.max())),
        "saturated_s": 0.0 if limit is None else float(np.sum(fin.astype(float) >= SATURATED * limit) * dt),
        "final_error_m": float(np.asarray(trajectory.e_z)[-1]),
        "final_target_error_m": float(miss[-1]),
        "ise_target": float(np.sum(miss**2) * dt),
    }
