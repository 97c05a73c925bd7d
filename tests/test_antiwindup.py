"""Anti-windup: exactly today's controllers when no limit acts, and steps that settle when one does."""

import math

import jax
import numpy as np
import pytest

import remus_jax.plants.flying as nonlinear
from remus_jax.plants.authority import holdable, steady_fin
from remus_jax.controllers.h2 import h2_cascade, internal_model
from remus_jax.controllers.pd import pd_cascade
from remus_jax.fleet import evaluate_fleet
from remus_jax.plants.depth_plane import REMUS_NOMINAL, discretize
from remus_jax.delay import DelayLine
from remus_jax.scenario import DEPLOYMENT, PITCH_COMMAND_LIMIT, REMUS_FIN_LIMIT, Scenario
from remus_jax.simulate import rollout_jit, simulate
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles

DT = 0.05
AGGRESSIVE = (1.32, 2.28)
"""Where the unconstrained tuner used to end: the H2 that wound up and diverged on a 10 m step."""


def step(step_m, **limits):
    return Scenario(dt=DT, horizon=400.0, reference_depth=step_m, pitch_disturbance=0.0, depth_disturbance=0.0,
                    **limits)


@pytest.mark.slow
def test_without_limits_the_anti_windup_forms_are_todays_controllers_bit_for_bit():
    # The paper's scenario, unlimited: the IMC correction and the back-calculation are exactly zero.
    scenario = Scenario(dt=DT)
    for lam, lam_bar in ((10.2, 15.8), AGGRESSIVE):
        plain = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, lam, lam_bar, DT, anti_windup=False), scenario)
        guarded = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, lam, lam_bar, DT), scenario)
        for field in ("z", "theta", "delta_s_cmd", "delta_s"):
            np.testing.assert_array_equal(np.asarray(getattr(guarded, field)), np.asarray(getattr(plain, field)))


@pytest.mark.slow
def test_limits_that_never_bind_change_nothing_either():
    # A 1 m step needs at most 16 deg of fin and 75 deg of pitch command (the PD's gamma): 80 deg limits never act.
    scenario = step(1.0, fin_limit=math.radians(80), pitch_command_limit=math.radians(80))
    unlimited = step(1.0)
    for cascade in (h2_cascade(REMUS_NOMINAL, 3.0, 6.0, DT), pd_cascade(DT, derivative="rate")):
        a, b = simulate(REMUS_NOMINAL, cascade, scenario), simulate(REMUS_NOMINAL, cascade, unlimited)
        # Equal to rounding: the clip that never acts still changes how XLA fuses the step.
        np.testing.assert_allclose(np.asarray(a.z), np.asarray(b.z), rtol=1e-12, atol=1e-12)


def test_internal_model_is_the_design_pitch_dynamics_sampled_by_zoh():
    # Against the plant's own exact sampling (eq. 8, no delay), restricted to (q, theta).
    model = internal_model(REMUS_NOMINAL, DT)
    plant = discretize(REMUS_NOMINAL.replace(tau=0.0), DT, DelayLine(0, fractional=False))
    index = np.array([0, 2])
    np.testing.assert_allclose(model.Phi, np.asarray(plant.Phi)[np.ix_(index, index)], rtol=1e-12)
    np.testing.assert_allclose(model.Gamma, np.asarray(plant.Gamma[0])[index], rtol=1e-12)


@pytest.mark.parametrize("step_m", [1.0, 5.0, 10.0])
@pytest.mark.parametrize("name", ["h2 aggressive", "h2 paper", "pd rate"])
def test_limited_steps_settle_without_pitch_runaway(name, step_m):
    cascade = {"h2 aggressive": h2_cascade(REMUS_NOMINAL, *AGGRESSIVE, DT),
               "h2 paper": h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT),
               "pd rate": pd_cascade(DT, derivative="rate")}[name]
    scenario = step(step_m, fin_limit=REMUS_FIN_LIMIT, pitch_command_limit=PITCH_COMMAND_LIMIT)
    trajectory = simulate(REMUS_NOMINAL, cascade, scenario)
    e_z, theta = np.asarray(trajectory.e_z), np.degrees(np.abs(np.asarray(trajectory.theta)))
    assert abs(e_z[-1]) < 0.01 * step_m
    assert np.ptp(e_z[-1200:]) < 0.01 * step_m
    # The pitch loop may overshoot its 30 deg command a little, never run away.
    assert theta.max() < 40.0
    assert np.degrees(np.abs(np.asarray(trajectory.delta_s))).max() <= 13.6 + 1e-9


def test_without_anti_windup_the_aggressive_h2_diverges_on_the_10_m_step():
    scenario = step(10.0, fin_limit=REMUS_FIN_LIMIT)
    plain = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, *AGGRESSIVE, DT, anti_windup=False), scenario)
    assert np.degrees(np.abs(np.asarray(plain.theta))).max() > 90 and abs(float(plain.e_z[-1])) > 10


def test_the_imc_form_stops_the_pitch_integrator_winding_up():
    # A vehicle the fin cannot hold (unit pitch disturbance, weak fin): the fin sits on its limit and the
    # depth runs away whatever the controller does. Without anti-windup the commands grow without bound;
    # with it, and the pitch command limited, they stay bounded.
    weak = REMUS_NOMINAL.replace(M_ds=-20.0)
    scenario = Scenario(dt=DT, horizon=600.0, reference_depth=0.0, pitch_disturbance=1.0,
                        pitch_disturbance_time=10.0, depth_disturbance=0.0, fin_limit=REMUS_FIN_LIMIT)
    assert not holdable(weak, scenario)[0]
    plain = simulate(weak, h2_cascade(REMUS_NOMINAL, 3.0, 6.0, DT, anti_windup=False), scenario)
    guarded = simulate(weak, h2_cascade(REMUS_NOMINAL, 3.0, 6.0, DT),
                       scenario.replace(pitch_command_limit=PITCH_COMMAND_LIMIT))
    assert np.abs(np.asarray(plain.delta_s_cmd)).max() > 1000 * REMUS_FIN_LIMIT
    assert np.abs(np.asarray(guarded.delta_s_cmd)).max() < 3 * REMUS_FIN_LIMIT
    assert np.abs(np.asarray(guarded.theta_d)).max() <= PITCH_COMMAND_LIMIT + 1e-12
    assert not is_stable_run(guarded)


def is_stable_run(trajectory):
    return float(np.ptp(np.asarray(trajectory.e_z)[-1200:])) < 0.05


@pytest.mark.slow
def test_nonlinear_plant_unlimited_is_unchanged_by_anti_windup():
    scenario = Scenario(dt=DT, horizon=60.0, reference_depth=0.05, pitch_disturbance=0.0, depth_disturbance=0.0)
    flying = nonlinear.fly(REMUS_NOMINAL)
    delay = DelayLine(8, fractional=False)
    runs = [rollout_jit(flying, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT, anti_windup=aw), scenario, delay)
            for aw in (False, True)]
    np.testing.assert_array_equal(np.asarray(runs[0].z), np.asarray(runs[1].z))


@pytest.mark.slow
def test_vehicles_that_cannot_hold_depth_are_the_ones_the_closed_form_names():
    # The paper's 1 rad pitch disturbance with the 13.6 deg fin: steady fin = M_theta d / M_ds.
    scenario = Scenario(dt=0.1, horizon=900.0, pitch_disturbance_time=100.0, depth_disturbance=0.0,
                        fin_limit=REMUS_FIN_LIMIT)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(11), 400)
    fin = steady_fin(vehicles, scenario)
    np.testing.assert_allclose(fin, np.asarray(vehicles.M_theta) / np.asarray(vehicles.M_ds), rtol=1e-12)
    can = holdable(vehicles, scenario)
    assert 0 < np.sum(~can) < 0.1 * can.size
    # Simulated with a well-damped H2 and anti-windup: every unholdable vehicle fails to settle, and the
    # holdable ones well inside the limit settle.
    costs = evaluate_fleet(vehicles, h2_cascade(REMUS_NOMINAL, 3.0, 8.0, 0.1), scenario)
    assert not costs["stable"][~can].any()
    inside = np.abs(fin) < 0.9 * REMUS_FIN_LIMIT
    assert costs["stable"][inside].all()


def test_deployment_scenario_is_inside_the_fins_authority():
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 1000)
    assert holdable(vehicles, DEPLOYMENT).all()
    assert np.degrees(np.abs(steady_fin(vehicles, DEPLOYMENT))).max() < 1.5
    # The costs see the noise: the fin moves even when the loop is at rest.
    quiet = DEPLOYMENT.replace(reference_depth=0.0, pitch_disturbance=0.0, depth_disturbance=0.0, horizon=100.0)
    noisy = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, 3.0, 6.0, DEPLOYMENT.dt), quiet)
    assert np.std(np.asarray(noisy.delta_s)) > 0
    assert np.asarray(noisy.e_z).std() < 0.05


def test_the_depth_integrator_is_held_while_the_fin_is_saturated():
    # Cascade-level conditional integration: the step after a fin that was not delivered as commanded
    # leaves eq. (49)'s integrator (state 0) where it was and moves the other depth states; a fin
    # delivered in full lets it integrate again.
    import dataclasses

    import jax.numpy as jnp

    cascade = h2_cascade(REMUS_NOMINAL, 3.0, 6.0, DT)
    np.testing.assert_array_equal(np.asarray(cascade.depth.hold), [1.0, 0.0, 0.0])
    state = cascade.init(jnp.float64)._replace(depth=jnp.array([0.1, 0.2, -0.3]))
    free, *_ = cascade.command(state, 0.5, 0.0, 0.01, 0.0, None)
    held, *_ = cascade.command(cascade.applied(state, jnp.asarray(-0.02)), 0.5, 0.0, 0.01, 0.0, None)
    assert float(held.depth[0]) == pytest.approx(0.1, abs=1e-15) and abs(float(free.depth[0]) - 0.1) > 1e-6
    np.testing.assert_array_equal(np.asarray(held.depth[1:]), np.asarray(free.depth[1:]))
    # Below HOLD_BAND of shortfall the hold is in proportion (the cost stays continuous in the knobs).
    from remus_jax.controllers.cascade import HOLD_BAND
    half, *_ = cascade.command(cascade.applied(state, jnp.asarray(0.5 * HOLD_BAND)), 0.5, 0.0, 0.01, 0.0, None)
    assert float(half.depth[0]) == pytest.approx(0.5 * (0.1 + float(free.depth[0])), rel=1e-12)
    again = cascade.applied(cascade.applied(state, jnp.asarray(-0.02)), jnp.asarray(0.0))
    assert float(again.saturated) == 0.0
    # The aggressive H2 on a bare 10 m step with no pitch command limit holds the fin on its limit for
    # about 6 s: unheld, the integrator stores the error the saturated loop could not remove and the
    # vehicle overshoots by 6.2 m; held, by 1.4 m.
    aggressive = h2_cascade(REMUS_NOMINAL, *AGGRESSIVE, DT)
    unheld = dataclasses.replace(aggressive, depth=dataclasses.replace(aggressive.depth, hold=None))
    overshoot = {name: -float(np.min(np.asarray(simulate(REMUS_NOMINAL, c, step(10.0, fin_limit=REMUS_FIN_LIMIT)).e_z)))
                 for name, c in (("held", aggressive), ("unheld", unheld))}
    assert overshoot["held"] < 2.0 < 5.0 < overshoot["unheld"]
