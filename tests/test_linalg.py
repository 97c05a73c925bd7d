"""The LAPACK-free linear algebra (`remus_jax.linalg`) against numpy, and the rule it serves: no program a
tune traces calls jaxlib's LAPACK kernels, which deadlock XLA:CPU's thread pool (see the module notes)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax import DEPLOYMENT, PAPER_UNCERTAINTY, REMUS_NOMINAL, sample_vehicles
from remus_jax.fleet import fleet_delay_line
from remus_jax.linalg import det, inverse, solve, spectral_radius
from remus_jax.plants.flight_model import flight_fleet
from remus_jax.plants.flying import SixDofPlant
from remus_jax.analysis.frequency import tuning_omega
from tuning.goals import Goals
from tuning.objective import Objective, value_and_forward_grad
from remus_jax.plants.judging import margin_plants
from tuning.problem import fleet_evaluation, goal_function, tuning_problem

RNG = np.random.default_rng(7)


@pytest.mark.parametrize("n", [1, pytest.param(2, marks=pytest.mark.slow), 3, pytest.param(6, marks=pytest.mark.slow), 12])
@pytest.mark.parametrize("complex_matrix", [False, True])
def test_solve_and_det_agree_with_numpy(n, complex_matrix):
    A = RNG.normal(size=(n, n)) + (1j * RNG.normal(size=(n, n)) if complex_matrix else 0.0)
    B = RNG.normal(size=(n, 3))
    b = RNG.normal(size=n)
    np.testing.assert_allclose(solve(jnp.asarray(A), jnp.asarray(B)), np.linalg.solve(A, B), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(solve(jnp.asarray(A), jnp.asarray(b)), np.linalg.solve(A, b), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(det(jnp.asarray(A)), np.linalg.det(A), rtol=1e-10)


def test_solve_pivots_where_elimination_without_pivoting_fails():
    # A zero in the leading corner: elimination without row exchanges divides by it.
    A = np.array([[0.0, 2.0, 1.0], [1.0, 1e-9, 3.0], [4.0, 1.0, 0.0]])
    b = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(solve(jnp.asarray(A), jnp.asarray(b)), np.linalg.solve(A, b), rtol=1e-12)
    np.testing.assert_allclose(det(jnp.asarray(A)), np.linalg.det(A), rtol=1e-12)


def test_solve_is_differentiable_like_the_lapack_solve():
    A = jnp.asarray(RNG.normal(size=(5, 5)))
    b = jnp.asarray(RNG.normal(size=5))
    dA = jnp.asarray(RNG.normal(size=(5, 5)))
    ours = jax.jvp(lambda a: solve(a, b), (A,), (dA,))[1]
    np.testing.assert_allclose(ours, jax.jvp(lambda a: jnp.linalg.solve(a, b), (A,), (dA,))[1], rtol=1e-9)


def test_spectral_radius_and_its_derivative_against_numpy_and_finite_differences():
    # A rotation-like block (a complex dominant pair), batched.
    matrices = jnp.asarray(RNG.normal(size=(4, 6, 6)) * 0.3)
    radius = jax.jit(jax.vmap(spectral_radius))(matrices)
    np.testing.assert_allclose(radius, np.max(np.abs(np.linalg.eigvals(np.asarray(matrices))), axis=-1), rtol=1e-12)
    direction = jnp.asarray(RNG.normal(size=(4, 6, 6)))
    tangent = jax.jit(jax.vmap(lambda m, d: jax.jvp(spectral_radius, (m,), (d,))[1]))(matrices, direction)
    h = 1e-6
    finite = (np.max(np.abs(np.linalg.eigvals(np.asarray(matrices + h * direction))), axis=-1)
              - np.max(np.abs(np.linalg.eigvals(np.asarray(matrices - h * direction))), axis=-1)) / (2 * h)
    np.testing.assert_allclose(tangent, finite, rtol=1e-5, atol=1e-8)
    # Reverse mode too (the custom derivative is linear in the tangent).
    gradient = jax.grad(lambda m: spectral_radius(m))(matrices[0])
    np.testing.assert_allclose(jnp.sum(gradient * direction[0]), tangent[0], rtol=1e-9)


def test_a_defective_dominant_eigenvalue_gets_a_finite_derivative():
    jordan = jnp.asarray([[0.5, 1.0], [0.0, 0.5]])
    value, tangent = jax.jvp(spectral_radius, (jordan,), (jnp.ones((2, 2)),))
    assert float(value) == pytest.approx(0.5)
    assert np.isfinite(float(tangent))


def _six_dof_case(count: int):
    plant = SixDofPlant()
    scenario = DEPLOYMENT.replace(reference_rate=0.05)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), count)
    flying = plant.fly(vehicles, fin_limit=scenario.fin_limit)
    return plant, scenario, vehicles, flying, margin_plants(flight_fleet(flying), vehicles.tau, scenario.dt)


SIX_DOF_GOALS = Goals(pitch_max_T_Delta=None, depth_max_T_Delta=None, decay_rate_per_s=0.015)


def _calls_lapack(function, theta) -> bool:
    """Whether `function`'s value and forward tangents, as one program, hold a LAPACK custom call."""
    text = jax.jit(lambda p: value_and_forward_grad(function, p)).lower(theta).as_text()
    return "lapack" in text.lower()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["h2_heave", "pd"])
def test_the_6dof_goals_and_their_tangents_call_no_lapack_kernel(name):
    """The heave-H2 6-DOF tune hung in the first L-BFGS iteration with 32 or more training vehicles: two
    batched LAPACK solves of its frequency responses held both of XLA:CPU's pool threads. The goals (design,
    margins on the full linearisations, decay rate) and their forward tangents hold no LAPACK call now."""
    plant, scenario, _, _, margins = _six_dof_case(2)
    problem = tuning_problem(name, REMUS_NOMINAL, plant.design_model)
    goals = goal_function(problem, margins, scenario.dt, SIX_DOF_GOALS, tuning_omega())
    assert not _calls_lapack(lambda p: jnp.sum(goals(p)), problem.encode(jnp.asarray(problem.search.start)))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["h2_heave", "pd"])
def test_the_6dof_tunes_whole_search_program_calls_no_lapack_kernel(name):
    """The same for what the search runs: the fleet's flight and the goals, with their tangents."""
    plant, scenario, vehicles, flying, margins = _six_dof_case(2)
    problem = tuning_problem(name, REMUS_NOMINAL, plant.design_model)
    evaluate = fleet_evaluation(problem, flying, scenario, fleet_delay_line(vehicles, scenario),
                                Objective(weights={"ise": 1.0}), omega=tuning_omega(), margin_vehicles=margins,
                                goals=SIX_DOF_GOALS, engine="scan")
    assert not _calls_lapack(lambda p: evaluate(p).objective + jnp.sum(evaluate(p).constraints),
                             problem.encode(jnp.asarray(problem.search.start)))


def test_inverse_matches_numpy_for_real_and_complex_matrices_of_one_to_four_states():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4):
        for complex_entries in (False, True):
            A = rng.normal(size=(n, n)) + 2.0 * np.eye(n)
            if complex_entries:
                A = A + 1j * rng.normal(size=(n, n))
            expected = np.linalg.inv(A)
            got = np.asarray(jax.jit(inverse)(jnp.asarray(A)))
            np.testing.assert_allclose(got, expected, rtol=2e-5, atol=2e-6)
            np.testing.assert_allclose(got @ A, np.eye(n), atol=2e-5)
