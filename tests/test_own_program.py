"""The tuner's objective and gradient as a program of their own, called back by the L-BFGS iteration
(`tuning.optimize.forward_mode` with `own_program`), against the inlined ones and the closed form."""

import jax
import jax.numpy as jnp
import numpy as np

from tuning.optimize import forward_mode


def test_the_objective_as_its_own_program_gives_the_inlined_value_and_gradient():
    function = lambda u, args: jnp.sum(jnp.sin(u) * args[0]) + args[1] * jnp.sum(u**3)
    args = (jnp.array([1.0, 2.0, -0.5]), jnp.asarray(0.7))
    u = jnp.array([0.2, -0.4, 1.1])
    for own in (False, True):
        objective = forward_mode(function, own_program=own)
        value, gradient = jax.jit(jax.value_and_grad(objective))(u, args)
        np.testing.assert_allclose(value, function(u, args), rtol=1e-6)
        np.testing.assert_allclose(gradient, np.cos(u) * args[0] + 3 * args[1] * u**2, rtol=1e-5)
