"""A design compiled as its own program (`remus_jax.programs.own_program`) against the same function inlined: values,
forward- and reverse-mode derivatives, and vmapped calls, and the tuner's objective called back as its own program
(`tuning.optimize.forward_mode`) against the inlined one."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax.plants.depth_plane import Vehicle
from remus_jax.programs import own_program
from tuning.optimize import forward_mode
from tuning.problem import tuning_problem

DT = 0.1


def _leaves(tree):
    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(tree)]


@pytest.fixture(scope="module")
def problem():
    return tuning_problem("h2", Vehicle())


def _summary(cascade):
    """A scalar of every coefficient of a cascade, weighted so that none cancels."""
    leaves = jax.tree_util.tree_leaves(cascade)
    return sum((index + 1.0) * jnp.sum(jnp.sin(leaf)) for index, leaf in enumerate(leaves))


def test_a_cascade_from_its_own_program_is_the_inlined_design(problem):
    theta = jnp.log(jnp.array([1.8, 6.5]))
    inline = jax.jit(lambda t: problem.designed(t, DT))(theta)
    for traced in (False, True):
        called = jax.jit(lambda t: problem.cascade(t, DT))(theta) if traced else problem.cascade(theta, DT)
        assert jax.tree_util.tree_structure(called) == jax.tree_util.tree_structure(inline)
        for a, b in zip(_leaves(called), _leaves(inline)):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def test_its_forward_and_reverse_derivatives_are_the_inlined_ones(problem):
    theta = jnp.log(jnp.array([2.3, 9.0]))
    own = jax.jit(jax.grad(lambda t: _summary(problem.cascade(t, DT))))(theta)
    inline = jax.jit(jax.grad(lambda t: _summary(problem.designed(t, DT))))(theta)
    np.testing.assert_allclose(own, inline, rtol=1e-5)
    direction = jnp.array([0.3, -1.0])
    _, own_tangent = jax.jvp(lambda t: _summary(problem.cascade(t, DT)), (theta,), (direction,))
    _, inline_tangent = jax.jvp(lambda t: _summary(problem.designed(t, DT)), (theta,), (direction,))
    np.testing.assert_allclose(own_tangent, inline_tangent, rtol=1e-5)
    assert abs(float(own_tangent)) > 1e-3


def test_a_vmapped_call_designs_each_point(problem):
    points = jnp.log(jnp.array([[1.0, 5.0], [3.0, 12.0], [6.0, 30.0]]))
    batched = jax.jit(jax.vmap(lambda t: _summary(problem.cascade(t, DT))))(points)
    one_by_one = [float(_summary(problem.designed(t, DT))) for t in points]
    np.testing.assert_allclose(batched, one_by_one, rtol=1e-6)
    assert len(set(np.round(np.asarray(batched), 6))) == 3


def test_own_program_of_a_plain_function_matches_its_closed_form():
    square_and_sum = own_program(lambda x: {"square": x**2, "sum": jnp.sum(x)})
    x = jnp.array([1.5, -2.0])
    value = jax.jit(square_and_sum)(x)
    np.testing.assert_allclose(value["square"], [2.25, 4.0])
    gradient = jax.grad(lambda y: jnp.sum(square_and_sum(y)["square"] * jnp.array([1.0, 3.0])))(x)
    np.testing.assert_allclose(gradient, [3.0, -12.0])


def test_the_objective_as_its_own_program_gives_the_inlined_value_and_gradient():
    function = lambda u, args: jnp.sum(jnp.sin(u) * args[0]) + args[1] * jnp.sum(u**3)
    args = (jnp.array([1.0, 2.0, -0.5]), jnp.asarray(0.7))
    u = jnp.array([0.2, -0.4, 1.1])
    for own in (False, True):
        objective = forward_mode(function, own_program=own)
        value, gradient = jax.jit(jax.value_and_grad(objective))(u, args)
        np.testing.assert_allclose(value, function(u, args), rtol=1e-6)
        np.testing.assert_allclose(gradient, np.cos(u) * args[0] + 3 * args[1] * u**2, rtol=1e-5)
