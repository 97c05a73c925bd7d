"""The optimiser loop: box parametrisation, convergence on a known minimum, NaN safety."""

import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax.validation import RemusValueError
from tuning.objective import Box
from tuning.optimize import Settings, forward_mode, minimize, to_theta, to_unconstrained

BOX = Box((0.5, 0.5), (50.0, 50.0))


def bowl(log_params):
    """A smooth bowl with its minimum at lam = 3, lam_bar = 7."""
    return jnp.sum((log_params - jnp.log(jnp.array([3.0, 7.0]))) ** 2 * jnp.array([1.0, 4.0])) + 1.0


def test_box_round_trip():
    u = to_unconstrained(BOX, (10.2, 15.8))
    np.testing.assert_allclose(jnp.exp(to_theta(BOX, u)), [10.2, 15.8], rtol=1e-5)
    mixed = Box((-0.2, 0.5), (2.0, 50.0), log_scaled=(False, True))
    u = to_unconstrained(mixed, (0.0, 15.8))
    np.testing.assert_allclose(mixed.decode(to_theta(mixed, u)), [0.0, 15.8], atol=1e-6)
    np.testing.assert_allclose(to_theta(mixed, u), [0.0, np.log(15.8)], atol=1e-6)


def test_forward_mode_wrapper_gives_the_reverse_gradient():
    import jax

    point = jnp.array([0.3, -0.2])
    wrapped = forward_mode(lambda p, args: bowl(p) * args)
    np.testing.assert_allclose(jax.grad(wrapped)(point, 2.0), 2.0 * jax.grad(bowl)(point), rtol=1e-6)


@pytest.mark.parametrize("method, iterations", [("lbfgs", 30), ("adam", 400)])
def test_reaches_the_known_minimum(method, iterations):
    settings = Settings(method=method, max_iterations=iterations, learning_rate=0.1, tolerance=1e-7)
    params, loss, used, converged, history = minimize(bowl, BOX, (10.2, 15.8), settings)
    np.testing.assert_allclose(params, [3.0, 7.0], rtol=2e-3)
    assert loss == pytest.approx(1.0, abs=1e-5)
    assert history[0].params == pytest.approx((10.2, 15.8), rel=1e-5)
    if method == "lbfgs":
        assert converged and used < 30


def test_nan_gradient_never_reaches_the_parameters():
    def poisoned(log_params):
        # Below lam = 6 both the value and the gradient are NaN.
        return bowl(log_params) + jnp.sqrt(log_params[0] - jnp.log(6.0))

    params, _, _, _, history = minimize(poisoned, BOX, (10.2, 15.8), Settings(method="adam", max_iterations=60,
                                                                               learning_rate=0.1))
    assert np.all(np.isfinite(params)) and params[0] >= 6.0 * 0.97
    assert all(np.all(np.isfinite(record.params)) for record in history)


def test_bad_settings():
    with pytest.raises(RemusValueError, match="unknown method 'newton'; valid methods are lbfgs, adam"):
        Settings(method="newton")
