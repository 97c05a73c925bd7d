"""Tuning objectives: aggregates against numpy, gradients in every mode against finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax.analysis.statistics import cvar
from remus_jax.fleet import fleet_delay_line
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.scenario import Scenario
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles
from remus_jax.validation import RemusValueError
from tuning.objective import Box, Objective, aggregate, value_and_forward_grad
from tuning.problem import fleet_cost_function, tuning_problem


def test_aggregates_match_numpy_over_stable_vehicles():
    rng = np.random.default_rng(0)
    values = rng.gamma(2.0, 100.0, size=50)
    stable = np.ones(50, bool)
    stable[[3, 17]] = False
    good = values[stable]
    k = int(np.ceil(0.1 * 50))
    tail = np.sort(good)[::-1][:k].mean()
    expected = {
        "mean": good.mean(),
        "max": good.max(),
        "cvar": tail,
        "mean_cvar": good.mean() + 0.5 * tail,
        "logsumexp": 30.0 * np.log(np.mean(np.exp(good / 30.0))),
    }
    for kind, value in expected.items():
        objective = Objective(aggregate=kind, beta=0.5, temperature=30.0)
        assert float(aggregate(jnp.asarray(values), jnp.asarray(stable), objective)) == pytest.approx(value, rel=1e-10)


def test_cvar_of_a_concrete_fleet_is_the_traced_one():
    # On the host (numpy, float64) and traced (jax.numpy, float32): the mean of the same ceil(0.1 n) largest values.
    values = np.random.default_rng(1).gamma(2.0, 100.0, size=1003)
    tail = np.sort(values)[::-1][:101].mean()
    assert cvar(values) == pytest.approx(tail, rel=1e-12)
    assert float(jax.jit(cvar)(jnp.asarray(values))) == pytest.approx(tail, rel=1e-6)
    assert cvar(values[:5]) == pytest.approx(values[:5].max(), rel=1e-12)  # one value: ceil(0.5) = 1


def test_unstable_vehicle_contributes_no_gradient():
    values = jnp.array([1.0, 2.0, 1e30, 4.0])
    stable = jnp.array([True, True, False, True])
    for kind in ("mean", "max", "cvar", "mean_cvar", "logsumexp"):
        grad = jax.grad(lambda v: aggregate(v, stable, Objective(aggregate=kind)))(values)
        assert np.all(np.isfinite(grad)) and float(grad[2]) == 0.0


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"weights": {"ise": 1.0, "overshoot": 1.0}}, "unknown objective term 'overshoot'; valid terms are ise"),
        ({"weights": {"ise": -1.0}}, "weight of ise = -1.0 is not allowed"),
        ({"weights": {"ise": 0.0}}, "every objective weight is zero"),
        ({"aggregate": "median"}, "unknown aggregate 'median'; valid aggregates are mean"),
        ({"alpha": 0.0}, "alpha = 0.0 is not allowed"),
    ],
)
def test_bad_objectives(kwargs, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        Objective(**kwargs)


def test_bad_bounds_and_start():
    with pytest.raises(RemusValueError, match=r"bounds \[5, 2\] are not allowed"):
        Box((5.0, 1.0), (2.0, 50.0))
    box = Box((1.0, 1.0), (50.0, 50.0))
    with pytest.raises(RemusValueError, match="start lam = 60 is outside its bounds"):
        box.check((60.0, 15.8), ("lam", "lam_bar"))


def gradient_problem(engine: str):
    """The objective of 6 vehicles over 300 s at dt = 0.1, its last disturbance 200 s before the end so that
    every vehicle settles (remus_jax.costs.is_stable), on `engine`."""
    scenario = Scenario(dt=0.1, horizon=300.0, pitch_disturbance_time=50.0, depth_disturbance_time=100.0)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 6)
    return fleet_cost_function(
        tuning_problem("h2", REMUS_NOMINAL), vehicles, scenario, fleet_delay_line(vehicles, scenario),
        Objective(weights={"ise": 1.0, "fin_energy": 10.0, "itae": 0.01}), omega=jnp.logspace(-3, 1, 60),
        engine=engine)


POINT = jnp.log(jnp.array([10.2, 15.8]))


def central_differences(cost, point, h: float = 1e-5) -> np.ndarray:
    return np.array([(cost(point + h * e) - cost(point - h * e)) / (2 * h) for e in np.eye(len(point))])


@pytest.mark.slow
def test_the_forward_mode_gradient_is_central_differences():
    # Forward mode on the default engine (the native kernel where it is built): the tuner's gradient.
    cost = gradient_problem("auto")
    value, forward = value_and_forward_grad(cost, POINT)
    jitted = jax.jit(cost)
    assert float(value) == pytest.approx(float(jitted(POINT)), rel=1e-12)
    np.testing.assert_allclose(forward, central_differences(jitted, POINT), rtol=1e-5)


@pytest.mark.slow
def test_reverse_mode_on_the_scan_with_and_without_checkpointing_is_central_differences():
    cost, scan_cost = gradient_problem("auto"), gradient_problem("scan")
    _, forward = value_and_forward_grad(cost, POINT)
    np.testing.assert_allclose(jax.grad(scan_cost)(POINT), central_differences(jax.jit(cost), POINT), rtol=1e-5)
    np.testing.assert_allclose(jax.grad(jax.checkpoint(scan_cost))(POINT), forward, rtol=1e-10)


def test_a_vehicle_that_settles_away_from_its_depth_is_penalised_like_one_that_does_not_settle():
    from remus_jax.costs import SETTLE_OFFSET, RunningCosts, is_stable
    from tuning.objective import instability

    zeros = {name: jnp.zeros(2) for name in RunningCosts._fields}
    # Both still (no spread); the first within the settle offset of its depth, the second 3 m short of it.
    costs = RunningCosts(**zeros | {"tail_high": jnp.array([0.5, 3.0]), "tail_low": jnp.array([0.5, 3.0])})
    assert np.asarray(is_stable(costs)).tolist() == [True, False]
    near = jax.tree_util.tree_map(lambda leaf: leaf[:1], costs)
    assert float(instability(near)) == 0.0
    assert float(instability(costs)) == pytest.approx(np.log(3.0 / SETTLE_OFFSET) ** 2 / 2)
    # Its gradient pulls the offset back towards the depth.
    slope = jax.grad(lambda high: instability(costs._replace(tail_high=high, tail_low=high)))(costs.tail_high)
    assert float(slope[1]) > 0 and float(slope[0]) == 0.0
