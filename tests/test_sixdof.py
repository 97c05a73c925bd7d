"""Prestero's 6-DOF REMUS: trim, RK4 order, linearisation, decoupling, agreement with the linear plant."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import remus_jax.plants.flying as nonlinear
from remus_jax.controllers.pd import pd_cascade
from remus_jax.delay import delay_line
from remus_jax.integrate import rk4_step
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.scenario import Scenario
from remus_jax.simulate import rollout_jit
from remus_jax.plants.sixdof import ADJUSTED, COEFFICIENT_NAMES, coefficient_set, derivative, prestero
from remus_jax.plants.trim import PRESTERO_TABLE_9_3, Trim, depth_plane_coefficients, linearise, trim
from remus_jax.validation import RemusValueError


@pytest.fixture(scope="module")
def remus():
    params = prestero()
    return params, trim(params)


def test_trim_is_an_equilibrium(remus):
    params, point = remus
    rates = np.asarray(derivative(params, point.x, point.inputs))
    # Body accelerations, depth rate and attitude rates vanish; only x_n and y_n move on.
    assert np.max(np.abs(np.delete(rates, [6, 7]))) < 1e-9
    assert 1.4 < float(point.speed) < 1.6
    # Prestero's propeller torque rolls the trimmed vehicle by about -5 deg (his measured -5.3 deg).
    assert np.degrees(float(point.x[9])) == pytest.approx(-5.3, abs=0.3)


@pytest.mark.slow
def test_rk4_converges_at_fourth_order(remus):
    params, point = remus
    x0 = point.x.at[4].set(0.2).at[2].set(0.1)
    inputs = point.inputs + jnp.array([0.05, 0.02])

    def integrate(steps):
        h = 2.0 / steps
        step = lambda _, x: rk4_step(derivative, params, x, inputs, h)  # noqa: E731
        return np.asarray(jax.jit(lambda x: jax.lax.fori_loop(0, steps, step, x))(x0))

    reference = integrate(8192)
    errors = [np.max(np.abs(integrate(n) - reference)) for n in (64, 128, 256)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # The observed order approaches 4 from above (4.32, then 4.18) as h shrinks.
    assert np.all(np.abs(orders - 4.0) < 0.35), orders


def test_linearisation_matches_central_differences(remus):
    params, trimmed = remus
    # Away from zero velocities, where the quadratic drags x|x| are smooth.
    point = Trim(trimmed.x + jnp.array([0.1, 0.05, 0.03, 0.02, 0.04, 0.03, 0, 0, 0, 0.1, 0.05, 0.2]),
                 trimmed.inputs + 0.01)
    A, B = map(np.asarray, linearise(params, point))
    h = 1e-6
    for column in range(12):
        step = jnp.zeros(12).at[column].set(h)
        difference = (derivative(params, point.x + step, point.inputs) - derivative(params, point.x - step, point.inputs)) / (2 * h)
        np.testing.assert_allclose(A[:, column], np.asarray(difference), rtol=1e-6, atol=1e-8)
    for column in range(2):
        step = jnp.zeros(2).at[column].set(h)
        difference = (derivative(params, point.x, point.inputs + step) - derivative(params, point.x, point.inputs - step)) / (2 * h)
        np.testing.assert_allclose(B[:, column], np.asarray(difference), rtol=1e-6, atol=1e-8)


def test_pure_pitch_command_excites_no_lateral_motion_without_roll_torque():
    params = prestero(K_prop=0.0)
    point = trim(params)
    assert abs(float(point.x[9])) < 1e-12 and abs(float(point.inputs[1])) < 1e-12

    def step(k, x):
        fin = point.inputs[0] + 0.1 * jnp.sin(0.05 * k)
        return rk4_step(derivative, params, x, jnp.stack([fin, 0.0]), 0.05)

    x = jax.jit(lambda x: jax.lax.fori_loop(0, 400, step, x))(point.x)
    lateral = np.asarray(x)[[1, 3, 5, 7, 9, 11]]  # v, p, r, y_n, phi, psi
    assert np.max(np.abs(lateral)) == 0.0
    assert abs(float(x[8])) > 0.01  # it did move in depth


def test_depth_plane_coefficients_against_prestero_table(remus):
    params, point = remus
    ours = depth_plane_coefficients(params, point)
    # Same hydrostatics and added mass as Table 9.3; the fin and damping terms differ (see README).
    assert ours["M_qdot"] == pytest.approx(PRESTERO_TABLE_9_3["M_qdot"]) and ours["Z_wdot"] == pytest.approx(-35.5)
    assert ours["M_theta"] == pytest.approx(-params.z_g * params.W * np.cos(float(point.x[10])), rel=1e-9)
    assert ours["M_ds"] == pytest.approx(ADJUSTED["M_uuds"] * float(point.speed) ** 2, rel=1e-9)


def depth_steps(step_m):
    """z(t) of a small depth step on the 6-DOF vehicle and on its linearisation, same loop, same RK4."""
    # A one-step delay, where this PD stabilises the vehicle.
    plant = nonlinear.SixDofPlant(roll_torque=False)
    flying = nonlinear.fly(REMUS_NOMINAL.replace(tau=0.05), plant)
    scenario = Scenario(dt=0.05, horizon=60.0, reference_depth=step_m, pitch_disturbance=0.0, depth_disturbance=0.0)
    cascade = pd_cascade(scenario.dt, 2.0, 1.0, -0.3)
    z_nonlinear = np.asarray(rollout_jit(flying, cascade, scenario, delay_line(0.05, 0.05, 0.05)).z)
    point = trim(plant.base())
    A, B = map(np.asarray, linearise(plant.base(), point))
    linear = lambda _, x, u: A @ x + B @ u  # noqa: E731

    def step(carry, _):
        x, pitch, depth, pending = carry
        depth, theta_d = cascade.depth.step(depth, step_m - x[8], -point.x[0] * x[10])
        pitch, command = cascade.pitch.step(pitch, theta_d - x[10], x[4])
        return (rk4_step(linear, None, x, jnp.stack([pending, 0.0]), scenario.dt), pitch, depth, command), x[8]

    carry = (jnp.zeros(12), cascade.pitch.init(), cascade.depth.init(), jnp.zeros(()))
    _, z_linear = jax.lax.scan(step, carry, None, length=scenario.num_steps)
    return z_nonlinear, np.asarray(z_linear)


@pytest.mark.slow
def test_small_depth_steps_nonlinear_against_its_linearisation():
    errors = {}
    for step_m in (0.05, 0.005):
        z_nonlinear, z_linear = depth_steps(step_m)
        assert np.abs(z_linear[-1] - step_m) < 0.02 * step_m
        errors[step_m] = np.max(np.abs(z_nonlinear - z_linear)) / step_m
    # Documented tolerance: within 1 % of a 5 mm step. The gap is the quadratic drag
    # (M_q|q| = -188 beside the linear M_q = -2.9), so it shrinks in proportion to the step.
    assert errors[0.005] < 0.01
    assert errors[0.05] / errors[0.005] == pytest.approx(10, rel=0.3)


@pytest.mark.parametrize("values, fragment", [
    ({**ADJUSTED, "Z_bogus": 1.0}, "unknown coefficient name(s) Z_bogus"),
    ({k: v for k, v in ADJUSTED.items() if k != "M_uuds"}, "missing coefficient(s) M_uuds"),
    ({**ADJUSTED, "M_qq": float("nan")}, "M_qq = nan is not allowed"),
])
def test_bad_coefficient_sets(values, fragment):
    with pytest.raises(RemusValueError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        coefficient_set(values)


def test_a_thrust_that_cannot_trim():
    with pytest.raises(RemusValueError, match="X_prop = -1 N cannot trim"):
        trim(prestero(X_prop=-1.0))
    with pytest.raises(RemusValueError, match="needs fins of .* deg to trim, beyond the limit"):
        trim(prestero(X_prop=2.5), fin_limit=np.radians(13.6))
    with pytest.raises(RemusValueError, match="X_prop = 0.5 N cannot trim the vehicle in straight, level flight"):
        trim(prestero(X_prop=0.5))
    with pytest.raises(RemusValueError, match="unknown coefficient set 'fodrea'"):
        prestero("fodrea")
    assert len(COEFFICIENT_NAMES) == len(set(COEFFICIENT_NAMES)) == len(ADJUSTED)


@pytest.mark.slow
def test_steps_command_reports_each_controller_on_both_plants(tmp_path, capsys):
    import json

    from experiments.cli import main

    status = main(["steps", "--out", str(tmp_path), "--step", "1", "--horizon", "40", "--rerun", "off"])
    assert status == 0
    result = json.loads((tmp_path / "steps.json").read_text())["results"]["1 m"]
    assert set(result) == {"H2 paper", "H2 tuned", "H2 heave", "PD", "PD rate"}
    for entry in result.values():
        assert set(entry) == {"nonlinear", "linear"}
        assert {"stable", "tail_peak_to_peak_m", "saturated_s", "overshoot_pct", "ise", "tumbled"} <= set(
            entry["nonlinear"])
    linearised = json.loads((tmp_path / "steps.json").read_text())["linearised"]
    # The paper's structure cannot hold the 4-state vehicle at tau = 0.4 s; the heave-aware one can.
    assert linearised["H2 paper"]["four_state_spectral_radius"] > 1 > linearised["H2 heave"]["four_state_spectral_radius"]
    assert linearised["H2 heave"]["four_state_largest_delay_s"] >= 0.4
    # An unstable loop has no Ms to print (an Ms near 1 would read as the most robust loop).
    assert linearised["H2 paper"]["four_state_ms"] is None and linearised["H2 heave"]["four_state_ms"] > 1
    # The same on the full linearisation at trim, the model the tuner's goals use, first in the table.
    for name, entry in linearised.items():
        assert (entry["full_ms"] is None) == (entry["full_spectral_radius"] >= 1), name
    assert linearised["H2 paper"]["full_spectral_radius"] > 1
    printed = capsys.readouterr().out
    row = next(line for line in printed.splitlines() if line.strip().startswith("H2 paper") and "unstable" in line)
    assert row.split()[2] == f"{linearised['H2 paper']['full_spectral_radius']:.5f}"
    assert f"{linearised['H2 paper']['four_state_spectral_radius']:.5f}" in row.split()
    # The linear plant never saturates the PD for long on a 1 m step; the 6-DOF vehicle, trimmed at
    # -9.3 deg of fin against its 7 N of buoyancy, has 4.3 deg left before 13.6 deg.
    assert result["PD"]["nonlinear"]["saturated_s"] > result["PD"]["linear"]["saturated_s"]
    assert (tmp_path / "steps.png").exists() and "PD" in printed


@pytest.mark.slow
def test_batch_on_the_nonlinear_plant(tmp_path, capsys):
    import json

    from experiments.cli import main

    status = main(["batch", "--plant", "nonlinear", "--controller", "pd", "--samples", "16", "--dt", "0.1",
                   "--out", str(tmp_path), "--rerun", "off"])
    assert status == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["n"] == 16 and summary["plant"]["coefficients"] == "adjusted"


def test_a_delay_the_6dof_plant_cannot_take_is_refused(tmp_path, capsys):
    from experiments.cli import main

    status = main(["simulate", "--plant", "nonlinear", "--dt", "0.03", "--out", str(tmp_path), "--rerun", "off"])
    assert status == 2 and "whole number of steps" in capsys.readouterr().err


def test_data_every_vehicle_shares_are_constants_and_change_no_result():
    from remus_jax.fleet import evaluate_fleet
    from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles

    fleet = nonlinear.fly(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 6))
    shared = dict(fleet.shared)
    # The uncertain values are not shared; the rest of Prestero's data is.
    assert not {"M_uq", "M_qq", "M_uuds", "z_g", "X_prop"} & set(shared)
    assert shared["X_uu"] == ADJUSTED["X_uu"] and shared["m"] == pytest.approx(299.0 / 9.81)
    # 44 coefficients and 14 rigid-body values, less the five uncertain ones.
    assert len(shared) == len(COEFFICIENT_NAMES) + 14 - 5
    scenario = Scenario(dt=0.05, horizon=60.0, pitch_disturbance_time=20.0, depth_disturbance_time=40.0)
    cascade = pd_cascade(scenario.dt, derivative="rate")
    plain = evaluate_fleet(dataclasses.replace(fleet, shared=()), cascade, scenario)
    constant = evaluate_fleet(fleet, cascade, scenario)
    for name in ("ise", "iae", "peak_pitch", "fin_activity"):
        np.testing.assert_allclose(constant[name], plain[name], rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_a_6dof_loop_whose_linearisation_grows_is_not_counted_as_settled():
    """The trim of a loop whose full linearisation grows is an unstable equilibrium: however small its
    last 60 s look (a limit cycle inside the band), the fleet report counts it as not settling, and its
    decay rate, the decay-rate goal's measure, is negative."""
    import jax

    from experiments import batch
    from remus_jax.controllers.pd import pd_cascade
    from remus_jax.analysis.frequency import margin_omega
    from remus_jax.scenario import DEPLOYMENT
    from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles

    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(1), 2)
    flying = nonlinear.fly(vehicles, fin_limit=DEPLOYMENT.fin_limit)
    # A 0.5 m change: its ramp arrives (10 s) before the settling window of the 30 s run begins.
    scenario = DEPLOYMENT.replace(horizon=30.0, pitch_disturbance_time=10.0, depth_disturbance_time=20.0,
                                  reference_rate=0.05, reference_depth=0.5)
    growing = pd_cascade(0.05, 0.2364, 1.111, -0.0887, derivative="rate")  # a rate-PD that limit-cycles
    settling = pd_cascade(0.05, 0.08718, 11.81, -1.020, derivative="rate")
    assert batch.linear_divergence(vehicles, flying, growing, scenario, plant=flying.plant).all()
    assert not batch.linear_divergence(vehicles, flying, settling, scenario, plant=flying.plant).any()
    costs, summary, _, _ = batch.fleet_report(REMUS_NOMINAL, vehicles, growing, scenario, margin_omega(0.05),
                                              simulated=flying, plant=flying.plant)
    assert not costs["stable"].any() and summary["linear_divergence"] == {"checked": 2, "growing": 2}
    radii = batch.linear_radii(vehicles, flying, growing, scenario, plant=flying.plant)
    assert summary["margins"]["decay_rate_per_s"] == pytest.approx(-np.log(radii.max()) / 0.05, rel=1e-6)
    assert summary["margins"]["decay_rate_per_s"] < 0


def test_a_6dof_tune_ramps_its_depth_change_and_floors_the_decay_rate_unless_told_otherwise(tmp_path):
    from experiments.cli import parser
    from experiments.commands.tune import tune_config as _tune_config
    from experiments.tune.config import TuneConfig
    from remus_jax.plants.tune_defaults import SIXDOF_DECAY_RATE, SIXDOF_FAMILY, SIXDOF_GOALS
    from remus_jax.scenario import GUIDANCE_RATE, GUIDANCE_RESERVE
    from remus_jax.validation import RemusValueError

    config = _tune_config(parser().parse_args(["tune", "--plant", "nonlinear", "--controller", "pd"]))
    assert config.run.scenario.reference_rate == GUIDANCE_RATE
    assert config.run.scenario.guidance_reserve == GUIDANCE_RESERVE  # the ramp paced by the fin
    assert config.problem.fixed == {"rate_filter": 0.0}
    for flags, reserve in ((["--guidance-reserve-deg", "none"], None), (["--guidance-reserve-deg", "3"], math.radians(3)),
                           (["--reference-rate", "none"], None)):
        given = _tune_config(parser().parse_args(["tune", "--plant", "nonlinear", *flags]))
        assert given.run.scenario.guidance_reserve == pytest.approx(reserve)
    filtered = _tune_config(parser().parse_args(["tune", "--plant", "nonlinear", "--controller", "pd",
                                                 "--rate-filter", "0.05"]))
    assert filtered.problem.fixed == {"rate_filter": 0.05}
    assert config.goals_in_use.decay_rate_per_s == SIXDOF_DECAY_RATE
    for name, bound in SIXDOF_GOALS.items():
        assert getattr(config.goals_in_use, name) == bound
    assert config.goals_in_use.pitch_max_T_Delta is None
    # The family: the plant's own unless one is named, and a named one is searched even where it cannot fly.
    assert config.controller == "pd" and config.controller_named
    unnamed = _tune_config(parser().parse_args(["tune", "--plant", "nonlinear"]))
    assert unnamed.controller == SIXDOF_FAMILY and not unnamed.controller_named
    assert _tune_config(parser().parse_args(["tune"])).controller == "h2"
    toml = tmp_path / "t.toml"
    toml.write_text("[scenario]\nreference_rate = 0.1\n[goals]\ndecay_rate_per_s = false\n")
    config = _tune_config(parser().parse_args(["tune", "--plant", "nonlinear", "--config", str(toml)]))
    assert config.run.scenario.reference_rate == 0.1 and config.goals_in_use.decay_rate_per_s is None
    assert config.run.scenario.guidance_reserve == GUIDANCE_RESERVE
    config = _tune_config(parser().parse_args(["tune"]))
    assert config.run.scenario.reference_rate is None and config.goals.decay_rate_per_s is None
    assert config.run.scenario.guidance_reserve is None
    with pytest.raises(RemusValueError, match="decay_rate_per_s = 0.02 needs a plant judged on linear models"):
        TuneConfig(goals=TuneConfig().goals.replace(decay_rate_per_s=0.02))
