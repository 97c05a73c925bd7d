"""The augmented Lagrangian against closed-form constrained optima, and the goal vector's signs."""

import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax.validation import RemusValueError
from tuning.augmented import minimize_augmented
from tuning.goals import Goals, constraint_vector, goal_table
from tuning.objective import Box
from tuning.optimize import Settings

BOX = Box((0.1, 0.1), (100.0, 100.0))


def bowl_with_goal(bound):
    """f = (log x - log 8)^2 + (log y - log 3)^2 with the goal x <= bound (as ms <= bound)."""
    goals = Goals(ms=bound, phase_margin_deg=None, delay_margin_s=None, pitch_max_T_Delta=None,
                  depth_max_T_Delta=None)

    def evaluate(log_params):
        f = (log_params[0] - jnp.log(8.0)) ** 2 + (log_params[1] - jnp.log(3.0)) ** 2 + 1.0
        worst = {"ms": jnp.exp(log_params[0])}
        return f, constraint_vector(worst, goals), constraint_vector(worst, goals, slack=0.0)

    return evaluate


def test_an_active_goal_ends_inside_its_bound_at_the_constrained_optimum():
    # The unconstrained optimum x = 8 violates x <= 4; the constrained one is x = 4 (less the 1% slack), y = 3.
    outcome = minimize_augmented(bowl_with_goal(4.0), BOX, (1.0, 1.0), Settings(max_iterations=30))
    x, y = outcome.params
    assert outcome.feasible and outcome.violation <= 0
    # It stops once the goal itself holds and the cost has settled: between the slackened and the true bound.
    assert 4.0 * 0.99 * (1 - 1e-3) <= x <= 4.0
    assert y == pytest.approx(3.0, rel=1e-3)
    # The multiplier of an active goal is positive: the KKT condition df/dx = -mu dg/dx holds at the end.
    assert outcome.outer[-1]["multipliers"][0] > 0


def test_an_inactive_goal_changes_nothing():
    outcome = minimize_augmented(bowl_with_goal(50.0), BOX, (1.0, 1.0), Settings(max_iterations=30))
    np.testing.assert_allclose(outcome.params, (8.0, 3.0), rtol=1e-3)
    assert outcome.converged and outcome.outer[-1]["multipliers"] == [0.0]


def test_an_impossible_goal_is_reported_with_the_least_violating_point():
    # x >= 0.1 in the box, so x <= 0.05 cannot be met: the search ends at the box's edge, flagged infeasible.
    outcome = minimize_augmented(bowl_with_goal(0.05), BOX, (1.0, 1.0), Settings(max_iterations=30), max_outer=4)
    assert not outcome.feasible and outcome.violation > 0
    assert outcome.params[0] == pytest.approx(0.1, rel=1e-2)


def test_goal_signs_and_table():
    goals = Goals(slack=0.0)
    worst = {"ms": 2.2, "phase_margin_deg": 33.0, "delay_margin_s": 0.1, "pitch_max_T_Delta": 0.5,
             "depth_max_T_Delta": 1.2}
    g = np.asarray(constraint_vector({k: jnp.asarray(v) for k, v in worst.items()}, goals))
    np.testing.assert_allclose(g, [0.1, -0.1, 0.5, -0.5, 0.2], atol=1e-12)
    rows = goal_table(worst, worst, goals)
    assert [row["met"] for row in rows] == [False, True, False, True, False]
    with pytest.raises(RemusValueError, match="goal ms = -1 is not allowed"):
        Goals(ms=-1)


def test_a_goal_without_a_held_out_value_is_named_not_a_key_error():
    worst = {"ms": 2.2, "phase_margin_deg": 33.0, "delay_margin_s": 0.1, "pitch_max_T_Delta": 0.5,
             "depth_max_T_Delta": 1.2}
    goals = Goals(decay_rate_per_s=0.015)
    with pytest.raises(RemusValueError, match=r"goal decay_rate_per_s has no training or held-out value.*\(decay\)"):
        goal_table(worst, worst, goals)


def test_every_goals_measure_reads_its_worst_value_from_one_fleet_analysis():
    # One analysis, built from per-model margins and decay rates and the robust tests: each goal's worst value is
    # the worst of its own measure, in its sense, and the held-out report's summary of the same analysis
    # (`FleetAnalysis.worst`) shows the same numbers.
    from remus_jax.analysis.fleet_analysis import FleetAnalysis
    from remus_jax.analysis.margins import Margins
    from tuning.goals import GOALS, model_values, worst_values

    rng = np.random.default_rng(0)
    margins = Margins(*(jnp.asarray(rng.uniform(0.5, 3.0, 5)) for _ in Margins._fields))
    decay = jnp.asarray(rng.uniform(-0.01, 0.05, 5))
    robust = {"pitch_max_T_Delta": jnp.asarray(0.7), "depth_max_T_Delta": jnp.asarray(0.4)}
    analysis = FleetAnalysis(margins, decay, robust)
    every = Goals(**{goal.name: 1.0 for goal in GOALS})
    worst = worst_values(analysis, every)
    assert set(worst) == {goal.name for goal in GOALS}
    shown = analysis.worst() | {name: float(value) for name, value in robust.items()}
    for goal in GOALS:
        values = np.asarray(model_values(analysis, every)[goal.name])
        expected = values.max() if goal.upper else values.min()
        assert float(worst[goal.name]) == pytest.approx(float(expected), abs=0) == pytest.approx(shown[goal.name], abs=0)
    # A part the analysis did not compute gives no value, which the goal table names.
    without = worst_values(FleetAnalysis(margins), every)
    assert "decay_rate_per_s" not in without and "pitch_max_T_Delta" not in without and "ms" in without
