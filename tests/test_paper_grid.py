"""The paper's manual procedure: each failing loop's knob rises by one step until both loops pass."""

import pytest

from tuning.paper_grid import GridCheck, paper_grid


def thresholds(pitch_needed, depth_needed, calls):
    def check(lam, lam_bar):
        calls.append((lam, lam_bar))
        return GridCheck(objective=lam + lam_bar, pitch_ok=lam >= pitch_needed, depth_ok=lam_bar >= depth_needed)
    return check


def test_each_knob_rises_only_while_its_loop_fails():
    calls = []
    point, history, met = paper_grid(thresholds(0.3, 0.5, calls), (0.1, 0.1), 0.1, (10.0, 10.0))
    assert met and point == pytest.approx((0.3, 0.5))
    # lambda stops rising once the pitch loop passes; lambda-bar goes on alone.
    assert [pytest.approx(c) for c in calls] == [(0.1, 0.1), (0.2, 0.2), (0.3, 0.3), (0.3, 0.4), (0.3, 0.5)]
    assert [step.iteration for step in history] == [1, 2, 3, 4, 5]
    assert history[-1].objective == pytest.approx(0.8)


def test_grid_has_no_drift_after_many_steps():
    point, history, met = paper_grid(thresholds(0.0, 2.0, []), (0.1, 0.1), 0.004, (10.0, 10.0))
    assert met and len(history) == 476
    assert point[1] == pytest.approx(2.0, abs=1e-12)


def test_requirement_never_met_stops_at_the_bounds():
    point, history, met = paper_grid(thresholds(5.0, 0.0, []), (0.1, 0.1), 0.25, (1.0, 1.0))
    assert not met and point == pytest.approx((1.0, 0.1)) and len(history) == 5


def test_resume_continues_without_repeating_a_step():
    calls = []
    _, first, _ = paper_grid(thresholds(0.3, 0.5, []), (0.1, 0.1), 0.1, (10.0, 10.0))
    point, history, met = paper_grid(thresholds(0.3, 0.5, calls), (0.1, 0.1), 0.1, (10.0, 10.0), history=first[:2])
    assert met and point == pytest.approx((0.3, 0.5))
    assert [pytest.approx(c) for c in calls] == [(0.3, 0.3), (0.3, 0.4), (0.3, 0.5)]
    assert history == first
