"""Controllers against the printed equations, python-control's Tustin and the IMC design."""

import control as ct
import jax
import numpy as np
import pytest

from reference import TABLE1, eq37, eq49, pitch_tf
from remus_jax.controllers.h2 import PRINTED_PITCH_GAIN, h2_cascade, h2_depth, h2_pitch
from remus_jax.controllers.pd import pd_pitch
from remus_jax.export import h2_depth_tf, h2_pitch_tf, sampled_tf
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.validation import RemusValueError

OMEGA = np.logspace(-3, 1.5, 40)


def discrete_response(controller, dt, rate_input=False):
    A, B, C, D = (np.asarray(v) for v in (controller.A, controller.B, controller.C, controller.D))
    column = 1 if rate_input else 0
    z = np.exp(1j * OMEGA * dt)
    out = []
    for zk in z:
        state_part = C @ np.linalg.solve(zk * np.eye(A.shape[0]) - A, B[:, column]) if A.shape[0] else 0.0
        out.append(state_part + D[column])
    return np.array(out)


def reference_response(tf, dt):
    return ct.frequency_response(ct.sample_system(tf, dt, method="tustin"), OMEGA).complex.ravel()


@pytest.mark.parametrize("lam", [10.2, 0.3, 2.0])
def test_h2_pitch_is_eq37_sampled_by_tustin(lam):
    dt = 0.01
    np.testing.assert_allclose(
        discrete_response(h2_pitch(REMUS_NOMINAL, lam, dt), dt),
        reference_response(eq37(lam, 0.4, **TABLE1), dt),
        rtol=1e-6,
    )


@pytest.mark.parametrize("lam, lam_bar", [(10.2, 15.8), (1.0, 2.0), (0.5, 3.2)])
def test_h2_depth_is_eq49_sampled_by_tustin(lam, lam_bar):
    # lam_bar = 2 and 3.2 < 8 tau give complex poles, 15.8 real ones, 3.2 = 8 tau a double pole.
    dt = 0.01
    np.testing.assert_allclose(
        discrete_response(h2_depth(REMUS_NOMINAL, lam, lam_bar, dt), dt),
        reference_response(eq49(lam, lam_bar, 0.4, 1.0), dt),
        rtol=1e-5,
    )


def test_eq53_as_printed():
    tf = h2_pitch_tf(REMUS_NOMINAL, 10.2, gain=PRINTED_PITCH_GAIN)
    num, den = (np.ravel(v) for v in ct.tfdata(tf))
    # eq. (53): -1/0.602 (1.45 s^2 + 1.2 s + 1) / (0.4 lam s^2 + (lam + 0.8) s), rounded in print.
    np.testing.assert_allclose(num / num[-1], [1.45, 1.2, 1.0], atol=0.01)
    np.testing.assert_allclose(den, [0.4 * 10.2, 10.2 + 0.8, 0.0])
    assert num[-1] == pytest.approx(-1 / 0.602)
    ratio = PRINTED_PITCH_GAIN * -5.9965
    assert ratio == pytest.approx(9.96, abs=0.01)  # the printed gain is ten times 1/K


def test_h2_design_closed_loops_are_the_imc_targets():
    """With the Taylor model G = K(1 - tau s)/(...), eq. (37) gives T = (1 - tau s)/((1 + tau s)(lam s + 1)),
    and eq. (49) on G2 gives T1 = (1 - tau s)((3 lb + 2 tau) s + 1)/((tau s + 1)(lb s + 1)^3)."""
    lam, lb, tau = 10.2, 15.8, 0.4
    G = ct.tf([-tau, 1.0], [1.0]) * pitch_tf(**TABLE1)
    s = 1j * OMEGA
    T = ct.feedback(G * h2_pitch_tf(REMUS_NOMINAL, lam), 1)
    np.testing.assert_allclose(
        ct.frequency_response(T, OMEGA).complex.ravel(), (1 - tau * s) / ((1 + tau * s) * (lam * s + 1)), rtol=1e-6
    )
    G2 = ct.tf([-tau, 1.0], [1.0]) * ct.tf([-1.0], [lam * tau, lam + tau, 1.0, 0.0])
    T1 = ct.feedback(G2 * h2_depth_tf(REMUS_NOMINAL, lam, lb), 1)
    np.testing.assert_allclose(
        ct.frequency_response(T1, OMEGA).complex.ravel(),
        (1 - tau * s) * ((3 * lb + 2 * tau) * s + 1) / ((tau * s + 1) * (lb * s + 1) ** 3),
        rtol=1e-6,
    )


def test_pd_variants():
    dt, Kp, tau_d = 0.01, 0.21, 2.0
    error = pd_pitch(Kp, tau_d, dt, derivative="error")
    backward = -Kp * (1 + tau_d * (1 - np.exp(-1j * OMEGA * dt)) / dt)
    np.testing.assert_allclose(discrete_response(error, dt), backward, rtol=1e-12)
    rate = pd_pitch(Kp, tau_d, dt, derivative="rate")
    np.testing.assert_allclose(discrete_response(rate, dt), -Kp)
    np.testing.assert_allclose(discrete_response(rate, dt, rate_input=True), Kp * tau_d)
    filtered = pd_pitch(Kp, tau_d, dt, derivative="filtered", N=20.0)
    continuous = -Kp * (1 + ct.tf([tau_d, 0], [tau_d / 20.0, 1]))
    np.testing.assert_allclose(discrete_response(filtered, dt), reference_response(continuous, dt), rtol=1e-8)


def test_filtered_pd_stability_threshold():
    """The docstring's claim: the continuous cascade with N = 12 is unstable, N = 13 stable."""
    num, den = ct.pade(0.4, 6)
    pitch = pitch_tf(**TABLE1) * ct.tf(num, den)

    def worst_pole(N):
        C = -0.21 * (1 + ct.tf([2.0, 0], [2.0 / N, 1]))
        outer = ct.feedback(ct.tf([-1.0], [1, 0]) * ct.feedback(pitch * C, 1) * -1.3, 1)
        return np.max(outer.poles().real)

    assert worst_pole(12.0) > 0 > worst_pole(13.0)


def test_sampled_tf_export_matches_discrete_response():
    dt = 0.05
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, dt)
    exported = sampled_tf(cascade.depth, dt)
    np.testing.assert_allclose(
        ct.frequency_response(exported, OMEGA[OMEGA < np.pi / dt]).complex.ravel(),
        discrete_response(cascade.depth, dt)[OMEGA < np.pi / dt],
        rtol=1e-6,
    )


def test_h2_is_differentiable_in_lam():
    dt = 0.01
    f = lambda lam: h2_pitch(REMUS_NOMINAL, lam, dt).C.sum()  # noqa: E731
    h = 1e-5
    assert float(jax.grad(f)(10.2)) == pytest.approx(float((f(10.2 + h) - f(10.2 - h)) / (2 * h)), rel=1e-7)


@pytest.mark.parametrize("lam, lam_bar, fragment", [(0.0, 15.8, "lam = 0"), (-1.0, 15.8, "lam = -1"), (10.2, 0.0, "lam_bar = 0")])
def test_nonpositive_performance_degrees_are_refused(lam, lam_bar, fragment):
    with pytest.raises(RemusValueError, match=f"{fragment} is not allowed; it must be > 0"):
        h2_cascade(REMUS_NOMINAL, lam, lam_bar, 0.01)


@pytest.mark.slow
def test_the_loop_gain_form_is_the_rate_pd_and_stays_regular_at_no_pitch_feedback():
    """gains_cascade(Kp, Kp tau_d, -Kp gamma) runs the rate-PD cascade's fin law, its pitch command limit
    included (here it binds: 10 deg against gamma e_z of 23 deg at the 1 m step): the same run to rounding.
    Without a pitch command limit, the run moves continuously through k_theta = 0, where the
    (Kp, tau_d, gamma) form's gamma diverges."""
    from remus_jax.controllers.pd import gains_cascade, gains_of_pd, pd_cascade, pd_of_gains
    from remus_jax.scenario import REMUS_FIN_LIMIT, Scenario
    from remus_jax.simulate import simulate

    scenario = Scenario(dt=0.05, horizon=200.0, pitch_disturbance_time=80.0, depth_disturbance_time=140.0,
                        fin_limit=REMUS_FIN_LIMIT, noise_pitch=1e-3, noise_rate=1e-3)
    limited = scenario.replace(pitch_command_limit=float(np.radians(10.0)))
    pd = simulate(REMUS_NOMINAL, pd_cascade(scenario.dt, 0.3, 3.0, -0.4, derivative="rate"), limited)
    assert np.max(np.abs(np.asarray(pd.theta_d))) == pytest.approx(np.radians(10.0))
    gains = gains_of_pd(0.3, 3.0, -0.4)
    assert pd_of_gains(*gains) == pytest.approx((0.3, 3.0, -0.4))
    assert pd_of_gains(0.0, 1.0, 0.1) is None
    same = simulate(REMUS_NOMINAL, gains_cascade(*gains), limited)
    for name in ("z", "theta", "delta_s_cmd", "delta_s"):
        np.testing.assert_allclose(getattr(same, name), getattr(pd, name), rtol=1e-9, atol=1e-12, err_msg=name)
    runs = [simulate(REMUS_NOMINAL, gains_cascade(k, 0.9, 0.12), scenario).z for k in (1e-4, 0.0, -1e-4)]
    assert np.all(np.isfinite(runs[1]))
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-3)
    np.testing.assert_allclose(runs[2], runs[1], atol=1e-3)


def test_the_rate_filter_is_tustins_low_pass_on_the_measured_rate_and_zero_is_none():
    from scipy import signal

    from remus_jax.analysis.robust import controller_response
    from remus_jax.controllers.pd import gains_cascade

    dt, time_constant, k_q = 0.05, 0.2, 1.07
    plain, none = gains_cascade(0.08, k_q, 0.06), gains_cascade(0.08, k_q, 0.06, rate_filter=0.0, dt=dt)
    assert plain.pitch.A.shape == none.pitch.A.shape == (0, 0)
    np.testing.assert_array_equal(plain.pitch.D, none.pitch.D)
    filtered = gains_cascade(0.08, k_q, 0.06, rate_filter=time_constant, dt=dt)
    assert filtered.pitch.A.shape == (1, 1) and filtered.pitch.uses_rate
    omega = np.array([0.01, 0.3, 1.0, 5.0, 20.0])
    error = np.asarray(controller_response(filtered.pitch, omega, dt))
    rate = (np.asarray(controller_response(filtered.pitch, omega, dt, rate_gain=1.0)) - error) / (1j * omega)
    np.testing.assert_allclose(error, -1.0, atol=1e-12)
    # scipy's bilinear sampling of k_q / (T_f s + 1).
    numerator, denominator, _ = signal.cont2discrete(([k_q], [time_constant, 1.0]), dt, method="bilinear")
    _, expected = signal.freqz(numerator.ravel(), denominator, worN=omega * dt)
    np.testing.assert_allclose(rate, expected, rtol=1e-10)
    # Far below 1 / T_f it is the unfiltered gain (a lag of w T_f: 0.2% at 0.01 rad/s).
    assert abs(rate[0] - k_q) < 3e-3 * k_q


@pytest.mark.parametrize("changes, fragment", [
    ({"rate_filter": -0.1, "dt": 0.05}, "rate_filter"),
    ({"rate_filter": 0.2}, "needs the step dt"),
])
def test_a_bad_rate_filter_is_refused(changes, fragment):
    from remus_jax.controllers.pd import gains_cascade

    with pytest.raises(RemusValueError, match=fragment):
        gains_cascade(0.08, 1.0, 0.06, **changes)
