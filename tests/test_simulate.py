"""The simulator against python-control loops, closed forms and finite differences."""

import control as ct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reference import TABLE1, cascade, discrete_delay, eq37, eq49, plant_ss
from remus_jax.delay import DelayLine
from remus_jax.controllers.cascade import Cascade
from remus_jax.controllers.h2 import h2_cascade, h2_pitch
from remus_jax.controllers.pd import p_depth, pd_cascade
from remus_jax.plants.depth_plane import REMUS_NOMINAL, Vehicle, design_constants
from remus_jax.scenario import Scenario
from remus_jax.simulate import rollout_jit, simulate
from remus_jax.validation import RemusValueError

SHORT = Scenario(dt=0.01, horizon=300.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0)
OFF_NOMINAL = Vehicle(M_ds=-34.6 * 1.2, M_q=-6.87 * 0.75, M_theta=-5.77 * 1.25, U=0.9)


def table(vehicle):
    return dict(I_yy=vehicle.I_yy, M_qdot=vehicle.M_qdot, M_q=vehicle.M_q, M_theta=vehicle.M_theta, M_ds=vehicle.M_ds)


def inputs(scenario, times, centred=False):
    """z_d, d, d1 on the time grid; `centred` ramps each step over +-dt/2 so that
    python-control's linear input interpolation puts it at the same instant as a held step."""
    ramp = lambda t0: np.clip((times - t0) / scenario.dt + 0.5, 0, 1) if centred else (times >= t0) * 1.0  # noqa: E731
    return np.vstack([np.ones_like(times), ramp(scenario.pitch_disturbance_time), ramp(scenario.depth_disturbance_time)])


@pytest.mark.parametrize("vehicle", [REMUS_NOMINAL, OFF_NOMINAL], ids=["nominal", "off-nominal"])
def test_matches_python_control_discrete_loop(vehicle):
    dt = SHORT.dt
    plant = ct.sample_system(plant_ss(U=vehicle.U, **table(vehicle)), dt, "zoh")
    pitch = ct.sample_system(eq37(10.2, 0.4, **TABLE1), dt, "tustin")
    depth = ct.sample_system(eq49(10.2, 15.8, 0.4, 1.0), dt, "tustin")
    loop = cascade(plant, discrete_delay(40, dt), pitch, depth)
    times = np.arange(SHORT.num_steps) * dt
    expected = ct.forced_response(loop, times, inputs(SHORT, times)).outputs
    trajectory = simulate(vehicle, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, dt), SHORT)
    # python-control samples the printed polynomials; their coefficient form costs about 1e-6 m here.
    np.testing.assert_allclose(trajectory.z, expected[0], atol=1e-5)
    np.testing.assert_allclose(trajectory.delta_s_cmd, expected[2], atol=1e-5)


@pytest.mark.parametrize("depth", [2.0, -0.7])
def test_a_ramped_depth_command_matches_python_control_driven_by_the_ramp(depth):
    """reference_rate: z_d moves rate * dt per step from the step's index until it reaches the step; the
    loop is python-control's discrete loop driven by that sequence, built here from its definition."""
    dt, rate = 0.05, 0.1
    scenario = SHORT.replace(dt=dt, reference_depth=depth, reference_time=10.0, reference_rate=rate)
    trajectory = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, dt), scenario)
    k = np.arange(scenario.num_steps)
    ramp = np.where(k >= 200, np.sign(depth) * np.minimum(abs(depth), rate * dt * (k - 199)), 0.0)
    np.testing.assert_allclose(trajectory.z_d, ramp, rtol=0, atol=1e-12)
    assert trajectory.z_d[200] == pytest.approx(np.sign(depth) * rate * dt) and trajectory.z_d[199] == 0.0
    plant = ct.sample_system(plant_ss(U=REMUS_NOMINAL.U, **table(REMUS_NOMINAL)), dt, "zoh")
    pitch = ct.sample_system(eq37(10.2, 0.4, **TABLE1), dt, "tustin")
    loop = cascade(plant, discrete_delay(8, dt), pitch, ct.sample_system(eq49(10.2, 15.8, 0.4, 1.0), dt, "tustin"))
    drive = inputs(scenario, k * dt)
    drive[0] = ramp
    expected = ct.forced_response(loop, k * dt, drive).outputs
    np.testing.assert_allclose(trajectory.z, expected[0], atol=1e-5)


@pytest.mark.parametrize("controller, vehicle", [
    ("h2", REMUS_NOMINAL),
    pytest.param("h2", OFF_NOMINAL, marks=pytest.mark.slow),
    pytest.param("pd_rate", REMUS_NOMINAL, marks=pytest.mark.slow),
    pytest.param("pd_rate", OFF_NOMINAL, marks=pytest.mark.slow),
], ids=["nominal-h2", "off-nominal-h2", "nominal-pd_rate", "off-nominal-pd_rate"])
def test_converges_to_continuous_loop_with_pade_delay(controller, vehicle):
    """Within 5e-3 m of the continuous loop at dt = 0.01, and first order in dt."""
    num, den = ct.pade(0.4, 6)  # Pade orders above 8 lose accuracy in python-control here
    plant = plant_ss(U=vehicle.U, **table(vehicle))
    if controller == "h2":
        loop = cascade(plant, ct.tf(num, den), eq37(10.2, 0.4, **TABLE1), eq49(10.2, 15.8, 0.4, 1.0))
        build = lambda dt: h2_cascade(REMUS_NOMINAL, 10.2, 15.8, dt)  # noqa: E731
    else:
        loop = cascade(plant, ct.tf(num, den), ct.tf([-0.21], [1]), ct.tf([-1.3], [1]), pitch_rate_gain=0.21 * 2.0)
        build = lambda dt: pd_cascade(dt, derivative="rate")  # noqa: E731
    times = np.arange(SHORT.num_steps) * SHORT.dt
    expected = ct.forced_response(loop, times, inputs(SHORT, times, centred=True)).outputs[0]
    errors = []
    for dt in (0.04, 0.02, 0.01):
        trajectory = simulate(vehicle, build(dt), SHORT.replace(dt=dt))
        errors.append(np.max(np.abs(np.interp(times, trajectory.t, trajectory.z) - expected)))
    assert errors[-1] <= 5e-3
    assert errors[0] / errors[1] == pytest.approx(2.0, rel=0.15)
    assert errors[1] / errors[2] == pytest.approx(2.0, rel=0.15)


def test_pitch_loop_follows_imc_design():
    """With the depth loop open, theta = -T d: T(s) = (1 - tau s)/((1 + tau s)(lam s + 1))."""
    lam, tau, dt = 10.2, 0.4, 0.01
    scenario = Scenario(dt=dt, horizon=80.0, reference_depth=0.0, pitch_disturbance_time=0.0, depth_disturbance=0.0)
    loops = Cascade(pitch=h2_pitch(REMUS_NOMINAL, lam, dt), depth=p_depth(0.0))
    trajectory = simulate(REMUS_NOMINAL, loops, scenario)
    T = ct.tf([-tau, 1], np.polymul([tau, 1], [lam, 1]))
    expected = ct.step_response(T, np.asarray(trajectory.t)).outputs
    # The design replaces e^{-tau s} by 1 - tau s: its 1.2% undershoot in the first 0.4 s, where the
    # real loop simply waits out the delay, is the largest difference.
    np.testing.assert_allclose(-np.asarray(trajectory.theta), expected, atol=0.015)
    late = np.asarray(trajectory.t) > 2.0
    np.testing.assert_allclose(-np.asarray(trajectory.theta)[late], expected[late], atol=0.005)


def test_final_values():
    """H2 rejects both disturbances; PD is left with e_z = 1/(K Kp gamma) after d (final-value theorem)."""
    scenario = Scenario(dt=0.05)
    h2 = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.05), scenario)
    assert abs(float(h2.e_z[17800])) < 1e-3 and abs(float(h2.e_z[-1])) < 1e-3
    K = float(design_constants(REMUS_NOMINAL).K)
    for derivative in ("error", "rate", "filtered"):
        pd = simulate(REMUS_NOMINAL, pd_cascade(0.05, derivative=derivative), scenario)
        assert float(pd.e_z[17800]) == pytest.approx(1 / (K * 0.21 * -1.3), abs=1e-4)
    true_pitch = simulate(REMUS_NOMINAL, pd_cascade(0.05), scenario.replace(depth_from_pitch_output=False))
    # With dz/dt = -U theta, theta settles at 0, so theta_d = d and e_z = d / gamma.
    assert float(true_pitch.e_z[17800]) == pytest.approx(1 / -1.3, abs=1e-4)


def test_fin_limits():
    scenario = Scenario(dt=0.05, fin_limit=np.radians(13.6), fin_rate_limit=np.radians(30.0))
    trajectory = simulate(REMUS_NOMINAL, pd_cascade(0.05), scenario)
    applied = np.asarray(trajectory.delta_s)
    assert np.max(np.abs(applied)) <= np.radians(13.6) + 1e-12
    assert np.max(np.abs(np.diff(applied))) <= np.radians(30.0) * 0.05 + 1e-12
    assert np.max(np.abs(np.asarray(trajectory.delta_s_cmd))) > np.radians(13.6)


@pytest.mark.slow
def test_gradients_match_central_differences():
    scenario = Scenario(dt=0.05, horizon=200.0, pitch_disturbance_time=100.0, depth_disturbance_time=150.0)

    @jax.jit
    def cost(lam, lam_bar, M_q, tau):
        vehicle = REMUS_NOMINAL.replace(M_q=M_q, tau=tau)
        trajectory = rollout_jit(vehicle, h2_cascade(REMUS_NOMINAL, lam, lam_bar, scenario.dt), scenario, DelayLine(8))
        return jnp.sum(trajectory.e_z**2) * scenario.dt

    point = (10.2, 15.8, -6.87, 0.43)
    grads = jax.jit(jax.grad(cost, argnums=(0, 1, 2, 3)))(*point)
    for i, h in enumerate((1e-5, 1e-5, 1e-6, 1e-7)):
        up = list(point); up[i] += h
        down = list(point); down[i] -= h
        fd = (cost(*up) - cost(*down)) / (2 * h)
        assert float(grads[i]) == pytest.approx(float(fd), rel=1e-5)


def test_no_recompile_for_new_values():
    scenario = Scenario(dt=0.05, horizon=100.0, pitch_disturbance_time=50.0, depth_disturbance_time=80.0)
    simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.05), scenario)
    before = rollout_jit._cache_size()
    simulate(OFF_NOMINAL, h2_cascade(REMUS_NOMINAL, 7.0, 12.0, 0.05), scenario)
    assert rollout_jit._cache_size() == before


def test_one_program_serves_every_value_of_a_scenario_shape():
    """Amplitudes, limit values and noise scales are traced: one program per shape, and the
    values still act (the unlimited loop is linear in its inputs; a tighter fin limit bites)."""
    base = Scenario(dt=0.05, horizon=60.0, pitch_disturbance_time=20.0, depth_disturbance_time=40.0,
                    fin_limit=10.0, noise_depth=0.01)
    cascade_ = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.05)
    first = simulate(REMUS_NOMINAL, cascade_, base)
    before = rollout_jit._cache_size()
    scaled = simulate(REMUS_NOMINAL, cascade_, base.replace(reference_depth=5.0, pitch_disturbance=5.0,
                                                            depth_disturbance=5.0, noise_depth=0.05))
    tight = simulate(REMUS_NOMINAL, cascade_, base.replace(reference_depth=5.0, fin_limit=0.01))
    as_arrays = jax.tree_util.tree_map(lambda value: jnp.asarray(value, jnp.result_type(float)), REMUS_NOMINAL)
    again = simulate(as_arrays, cascade_, base)
    assert rollout_jit._cache_size() == before
    # The 10 rad limit never acts: five times every input is five times the run.
    assert float(np.max(np.abs(scaled.delta_s))) < 10.0
    np.testing.assert_allclose(np.asarray(scaled.z), 5.0 * np.asarray(first.z), rtol=1e-4, atol=1e-5)
    assert float(np.max(np.abs(tight.delta_s))) == pytest.approx(0.01, rel=1e-6)
    np.testing.assert_array_equal(np.asarray(again.z), np.asarray(first.z))
    simulate(REMUS_NOMINAL, cascade_, base.replace(fin_limit=None))
    assert rollout_jit._cache_size() == before + 1


@pytest.mark.slow
def test_delay_longer_than_horizon_blocks_and_zero_delay():
    scenario = Scenario(dt=0.1, horizon=50.0, pitch_disturbance_time=20.0, depth_disturbance_time=30.0)
    for tau in (0.0, 0.05, 0.4, 0.45):
        trajectory = simulate(REMUS_NOMINAL.replace(tau=tau), pd_cascade(0.1, derivative="rate"), scenario)
        assert trajectory.z.shape == (500,)
        n = int(np.floor(tau / 0.1 + 1e-9))
        applied, commanded = np.asarray(trajectory.delta_s), np.asarray(trajectory.delta_s_cmd)
        np.testing.assert_allclose(applied[n:], commanded[: len(commanded) - n])


@pytest.mark.parametrize(
    "changes, fragment",
    [
        ({"dt": 0.0}, "dt = 0 is not allowed; it must be > 0"),
        ({"dt": -0.01}, "dt = -0.01 is not allowed"),
        ({"horizon": 400.0}, "pitch_disturbance_time = 500 s is not inside the horizon of 400 s"),
        ({"horizon": 800.0}, "depth_disturbance_time = 900 s is not inside the horizon of 800 s"),
        ({"fin_limit": 0.0}, "fin_limit = 0 is not allowed"),
        ({"reference_rate": 0.0}, "reference_rate = 0 is not allowed; it must be > 0"),
        ({"reference_rate": float("nan")}, "reference_rate"),
    ],
)
def test_bad_scenarios_are_named(changes, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        Scenario(**changes)


def test_any_linear_plant_flies_through_the_same_loop():
    # A third plant through the plant interface alone: eq. (8) as a generic `LinearPlant`, sampled by the
    # loop itself, against the depth-plane `Vehicle`, with the limits, noise and both disturbances in the
    # loop. With the true pitch in the depth kinematics the pitch disturbance enters only the measurement,
    # as it does for a LinearPlant. The two differ only in how the zero-order hold is computed.
    from remus_jax.plants.linear import depth_plane_model
    from remus_jax.simulate import rollout

    scenario = Scenario(dt=0.05, horizon=120.0, reference_depth=20.0, pitch_disturbance=0.05,
                        pitch_disturbance_time=40.0, depth_disturbance=0.5, depth_disturbance_time=80.0, fin_limit=0.02, fin_rate_limit=0.5,
                        noise_depth=0.01, noise_pitch=0.001, depth_from_pitch_output=False)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    delay = DelayLine(8, fractional=False)
    as_vehicle = rollout_jit(REMUS_NOMINAL, cascade, scenario, delay)
    as_linear = jax.jit(rollout, static_argnames=("delay",))(depth_plane_model(REMUS_NOMINAL), cascade, scenario,
                                                              delay)
    for field in ("z", "theta", "q", "delta_s", "theta_d"):
        np.testing.assert_allclose(getattr(as_linear, field), getattr(as_vehicle, field), rtol=1e-6, atol=1e-6,
                                   err_msg=field)
    assert float(np.max(np.abs(as_vehicle.delta_s))) == pytest.approx(0.02)  # the fin limit acted
    with pytest.raises(RemusValueError, match="one whole-step delay"):
        rollout(depth_plane_model(REMUS_NOMINAL), cascade, scenario, DelayLine(8))
