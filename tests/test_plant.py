"""The depth-plane plant against Table 1, scipy's ZOH and the delayed step response."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from remus_jax.delay import DelayLine, delay_line, delay_steps
from remus_jax.plants.depth_plane import (
    REMUS_NOMINAL,
    Vehicle,
    design_constants,
    discretize,
    pitch_parameters,
    with_overrides,
)
from remus_jax.validation import RemusValueError


def test_derived_constants_from_table1():
    # Hand arithmetic on Table 1: k = M_ds/(I_yy - M_qdot), varpi^2 = -M_theta/(I_yy - M_qdot), ...
    inertia = 3.45 + 4.88
    k, varpi, xi = (float(v) for v in pitch_parameters(REMUS_NOMINAL))
    assert k == pytest.approx(-34.6 / inertia, rel=1e-12) and k == pytest.approx(-4.1537, abs=5e-5)
    assert varpi == pytest.approx(0.8323, abs=5e-5)
    assert xi == pytest.approx(0.4955, abs=5e-5)
    constants = design_constants(REMUS_NOMINAL)
    assert float(constants.K) == pytest.approx(-5.9965, abs=5e-5)
    # tau1, tau2 are the roots' reciprocals: (tau1 s + 1)(tau2 s + 1) = s^2/varpi^2 + 2 xi s/varpi + 1.
    assert complex(constants.tau1 * constants.tau2).real == pytest.approx(1 / varpi**2, rel=1e-9)
    assert complex(constants.tau1).real == pytest.approx(0.5953, abs=1e-4)
    assert complex(constants.tau1).imag == pytest.approx(-1.0, abs=0.05)


def test_whole_sample_zoh_matches_scipy():
    dt = 0.05
    plant = discretize(REMUS_NOMINAL, dt, delay_line(0.4, 0.4, dt))
    inertia = 3.45 + 4.88
    A = np.array([[-6.87 / inertia, 0, -5.77 / inertia], [0, 0, -1.0], [1, 0, 0]])
    B = np.array([[-34.6 / inertia, 0], [0, -1.0], [0, 0]])
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(3), np.zeros((3, 2))), dt, method="zoh")
    np.testing.assert_allclose(plant.Phi, Ad, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(plant.Gamma[0], Bd[:, 0], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(plant.Gamma_d, Bd[:, 1], rtol=1e-10, atol=1e-13)
    assert plant.Gamma.shape == (1, 3)  # a whole-sample delay needs no fractional tap
    fractional = discretize(REMUS_NOMINAL, dt, DelayLine(8))
    np.testing.assert_allclose(fractional.Gamma[0], Bd[:, 0], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(fractional.Gamma[1], 0.0, atol=1e-15)


@pytest.mark.parametrize("tau", [0.4, 0.43, 0.477])
def test_fractional_delay_is_exact_for_a_held_step(tau):
    """A unit command from t = 0 reaches the plant at t = tau: x(t) = int_0^{t-tau} e^{As} ds B."""
    dt = 0.05
    vehicle = REMUS_NOMINAL.replace(tau=tau)
    n = delay_steps(tau, dt)
    plant = discretize(vehicle, dt, DelayLine(n))
    inertia = 3.45 + 4.88
    A = np.array([[-6.87 / inertia, 0, -5.77 / inertia], [0, 0, -1.0], [1, 0, 0]])
    B = np.array([-34.6 / inertia, 0, 0])
    x, u = np.zeros(3), np.zeros(200)
    u[:] = 1.0
    for k in range(len(u)):
        now = u[k - n] if k - n >= 0 else 0.0
        prev = u[k - n - 1] if k - n - 1 >= 0 else 0.0
        x = np.asarray(plant.Phi) @ x + np.asarray(plant.Gamma[0]) * now + np.asarray(plant.Gamma[1]) * prev
        t = (k + 1) * dt
        augmented = np.zeros((4, 4))
        augmented[:3, :3], augmented[:3, 3] = A, B
        expected = scipy.linalg.expm(augmented * max(t - tau, 0.0))[:3, 3]
        np.testing.assert_allclose(x, expected, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_discretisation_is_differentiable_in_tau_and_coefficients():
    dt = 0.05

    def gamma_sum(tau, M_q):
        plant = discretize(REMUS_NOMINAL.replace(tau=tau, M_q=M_q), dt, DelayLine(8))
        return jnp.sum(plant.Gamma * jnp.arange(1.0, 7.0).reshape(2, 3))

    grad = jax.grad(gamma_sum, argnums=(0, 1))(0.43, -6.87)
    h = 1e-6
    fd_tau = (gamma_sum(0.43 + h, -6.87) - gamma_sum(0.43 - h, -6.87)) / (2 * h)
    fd_mq = (gamma_sum(0.43, -6.87 + h) - gamma_sum(0.43, -6.87 - h)) / (2 * h)
    assert float(grad[0]) == pytest.approx(float(fd_tau), rel=1e-6)
    assert float(grad[1]) == pytest.approx(float(fd_mq), rel=1e-6)


@pytest.mark.parametrize(
    "changes, fragment",
    [
        ({"M_q": math.nan}, "M_q = nan is not finite"),
        ({"M_ds": math.inf}, "M_ds = inf is not finite"),
        ({"U": 0.0}, "U = 0 is not allowed; it must be > 0"),
        ({"tau": -0.1}, "tau = -0.1 is not allowed; it must be >= 0"),
        ({"I_yy": -6.0}, "I_yy - M_qdot"),
    ],
)
def test_bad_vehicle_values_are_named(changes, fragment):
    with pytest.raises(RemusValueError, match=fragment.replace("(", r"\(")):
        with_overrides(REMUS_NOMINAL, changes)


def test_unknown_parameter_lists_valid_names():
    with pytest.raises(RemusValueError, match="unknown vehicle parameter 'M_w'.*I_yy, M_qdot"):
        with_overrides(REMUS_NOMINAL, {"M_w": 1.0})


def test_design_model_needs_restoring_moment():
    with pytest.raises(RemusValueError, match="M_theta = 1 is not allowed"):
        Vehicle(M_theta=1.0).validate_design()


def test_exact_delay_refuses_fractional_tau():
    assert delay_steps(0.4, 0.01, exact=True) == 40
    with pytest.raises(RemusValueError, match=r"tau = 0.405 s is not a whole multiple of dt = 0.01 s"):
        delay_steps(0.405, 0.01, exact=True)
    assert delay_steps(0.405, 0.01) == 40


def test_delay_spread_taps_match_single_vehicle_sampling():
    """A fleet's shared delay line gives each vehicle the taps its own line would, shifted."""
    dt = 0.05
    line = delay_line(0.36, 0.44, dt)
    assert (line.steps, line.spread, line.taps, line.fractional) == (7, 1, 3, True)
    for tau in (0.36, 0.41, 0.44):
        shared = discretize(REMUS_NOMINAL.replace(tau=tau), dt, line)
        own_line = DelayLine(delay_steps(tau, dt))
        own = discretize(REMUS_NOMINAL.replace(tau=tau), dt, own_line)
        shift = own_line.steps - line.steps
        np.testing.assert_allclose(shared.Gamma[shift : shift + 2], own.Gamma, atol=1e-14)
        np.testing.assert_allclose(np.delete(shared.Gamma, [shift, shift + 1], axis=0), 0.0, atol=1e-14)


@pytest.mark.parametrize("scale", [1e-3, 0.05, 1.0, 40.0])
def test_expm_matches_scipy(scale):
    from remus_jax.linalg import expm

    rng = np.random.default_rng(3)
    matrix = rng.normal(size=(5, 5)) * scale
    np.testing.assert_allclose(expm(jnp.asarray(matrix)), scipy.linalg.expm(matrix), rtol=1e-11, atol=1e-13)
