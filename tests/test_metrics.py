"""Step-response measures (`remus_jax.analysis.metrics`) on responses whose measures are known in closed form."""

import math

import numpy as np
import pytest

from remus_jax.analysis.metrics import SETTLING_BAND, sample_times, step_metrics, window_bounds
from remus_jax.scenario import Scenario
from remus_jax.signals import Trajectory

SCENARIO = Scenario(dt=0.01, horizon=300.0, reference_depth=2.0, pitch_disturbance_time=100.0,
                    depth_disturbance_time=200.0)


def response(z, fin=None) -> Trajectory:
    """A trajectory with depth z(t) under the scenario's reference (every other signal zero but the fin)."""
    t = np.arange(SCENARIO.num_steps) * SCENARIO.dt
    z = np.asarray(z(t), float)
    zero = np.zeros_like(t)
    fields = dict.fromkeys(Trajectory._fields, zero)
    fields |= {"t": t, "z_d": np.full_like(t, SCENARIO.reference_depth), "z": z, "z_meas": z,
               "e_z": SCENARIO.reference_depth - z, "delta_s_cmd": zero if fin is None else fin(t)}
    return Trajectory(**fields)


def test_a_first_order_step_settles_at_T_ln_50_without_overshoot():
    T = 7.0
    metrics = step_metrics(response(lambda t: 2.0 * (1 - np.exp(-t / T))), SCENARIO)
    # |e| = 2 exp(-t/T) leaves the 2% band at t = T ln(1 / 0.02).
    assert float(metrics["settling_time_s"]) == pytest.approx(T * math.log(1 / SETTLING_BAND), abs=SCENARIO.dt)
    assert float(metrics["overshoot_pct"]) == 0.0
    # ISE over the whole run: the integral of 4 exp(-2t/T) is 2T (the rectangle rule, to O(dt)).
    assert float(metrics["ise_depth"]) == pytest.approx(2 * T, rel=2e-3)


def test_a_second_order_step_overshoots_by_the_damping_formula():
    zeta, wn = 0.4, 0.5
    wd = wn * math.sqrt(1 - zeta**2)
    phase = math.acos(zeta)
    z = lambda t: 2.0 * (1 - np.exp(-zeta * wn * t) * np.sin(wd * t + phase) / math.sqrt(1 - zeta**2))  # noqa: E731
    metrics = step_metrics(response(z), SCENARIO)
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert float(metrics["overshoot_pct"]) == pytest.approx(expected, rel=1e-4)


def test_a_response_that_never_settles_has_infinite_settling_time():
    metrics = step_metrics(response(lambda t: 2.0 + 0.5 * np.sin(t)), SCENARIO)
    assert math.isinf(float(metrics["settling_time_s"]))


def test_windows_samples_and_peaks_follow_the_scenarios_events():
    assert window_bounds(SCENARIO) == (0, 10_000, 20_000, 30_000)
    assert sample_times(SCENARIO) == (90.0, 190.0, 290.0)
    # A fin peaking at 0.1, 0.2 and 0.3 rad in the three windows; a depth error ramping after 100 s.
    fin = lambda t: np.select([t < 100, t < 200], [0.1, 0.2], 0.3) * np.sin(t) ** 2  # noqa: E731
    z = lambda t: 2.0 - np.where((t >= 100) & (t < 200), 0.01 * (t - 100), 0.0)  # noqa: E731
    metrics = step_metrics(response(z, fin), SCENARIO)
    np.testing.assert_allclose(metrics["peak_fin_rad"], [0.1, 0.2, 0.3], rtol=1e-4)
    np.testing.assert_allclose(metrics["depth_error_m"], [0.0, 0.9, 0.0], atol=1e-9)
    assert float(metrics["peak_depth_error_after_pitch_disturbance_m"]) == pytest.approx(1.0 - 0.0001, abs=1e-3)
