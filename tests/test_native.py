"""The native fleet kernels against the lax.scan reference: primal and tangents, on random cases, for
the linear plant and the 6-DOF one.

Tolerances: float64 to 1e-9 relative (the two paths differ only in rounding, which a stable loop
does not amplify), float32 to 2e-3 relative; values below 1e-9 (in float32, 1e-4) of the largest
of their field are compared absolutely at that size (a settled run's tail, a saturation time of
1e-20 s).
"""

import dataclasses
import os
import re
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax import native
from remus_jax.controllers.dynamic import dynamic_cascade
from remus_jax.controllers.h2 import h2_cascade
from remus_jax.controllers.pd import gains_cascade, pd_cascade
from remus_jax.costs import RunningCosts, cost_fold, is_stable
from remus_jax.fleet import fleet_costs, fleet_delay_line, grid_costs, scan_reason
from remus_jax.controllers.heave import h2_heave_cascade
from remus_jax.plants.flying import design_heave_model
from remus_jax.plants.flying import SixDofPlant, fly
from remus_jax.plants.sixdof_loop import TUMBLE_MARK
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.scenario import REMUS_FIN_LIMIT, Scenario
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread, sample_vehicles
from remus_jax.validation import RemusValueError

needs_kernel = pytest.mark.skipif(not native.LOADED, reason=native.UNAVAILABLE_REASON)
TAU_SPREAD = PAPER_UNCERTAINTY | {"tau": Spread(0.15)}
"""The paper's set with tau uncertain too: the fleet's delay line then has fractional taps to spare."""


def test_the_kernel_is_built_where_a_compiler_is():
    if shutil.which("c++") is None and shutil.which("g++") is None:
        pytest.skip("no C++ compiler on this machine: the scan path is the only one")
    assert native.LOADED, native.UNAVAILABLE_REASON


def random_case(rng: np.random.Generator):
    """A random controller and scenario: delay whole, fractional or none, limits and noise on or off,
    the depth command a step or a ramp."""
    dt = float(rng.choice([0.05, 0.1]))
    options = {
        "fin_limit": REMUS_FIN_LIMIT if rng.random() < 0.6 else None,
        "fin_rate_limit": float(np.radians(rng.uniform(10, 40))) if rng.random() < 0.5 else None,
        "pitch_command_limit": float(np.radians(rng.uniform(5, 30))) if rng.random() < 0.5 else None,
        "depth_from_pitch_output": bool(rng.random() < 0.7),
    }
    if rng.random() < 0.3:
        options |= {"noise_depth": 0.01, "noise_pitch": 0.002, "noise_rate": 0.004, "noise_seed": int(rng.integers(100))}
    scenario = Scenario(dt=dt, horizon=300.0, reference_depth=float(rng.uniform(0.5, 5.0)),
                        pitch_disturbance=float(np.radians(rng.uniform(-5, 5))), pitch_disturbance_time=60.0,
                        depth_disturbance=float(rng.uniform(-0.5, 0.5)), depth_disturbance_time=100.0, **options)
    kind = str(rng.choice(["h2", "h2-plain", "pd-error", "pd-rate", "pd-filtered", "gains"]))
    if kind.startswith("h2"):
        cascade = h2_cascade(REMUS_NOMINAL, float(rng.uniform(5, 12)), float(rng.uniform(8, 18)), dt,
                             anti_windup=kind == "h2")
    elif kind == "gains":
        cascade = gains_cascade(float(rng.uniform(0.05, 0.3)), float(rng.uniform(0.3, 0.9)), float(rng.uniform(0.03, 0.2)))
    else:
        cascade = pd_cascade(dt, float(rng.uniform(0.15, 0.3)), float(rng.uniform(1.5, 3.0)),
                             float(-rng.uniform(0.2, 0.6)), derivative=kind.split("-")[1])
    # The delay: the design's 0.4 s (whole steps), 0.37 s (a fractional tap), none, or uncertain.
    tau = rng.choice([0.4, 0.37, 0.0, -1.0])
    uncertainty = TAU_SPREAD if tau < 0 else PAPER_UNCERTAINTY
    vehicles = sample_vehicles(uncertainty, REMUS_NOMINAL, jax.random.key(int(rng.integers(1000))), 19)
    if tau >= 0:
        vehicles = vehicles.replace(tau=jnp.full(19, float(tau)))
    if rng.random() < 0.5:
        scenario = scenario.replace(reference_rate=float(rng.uniform(0.02, 0.5)))
    return kind, vehicles, cascade, scenario


def assert_costs_close(native_costs, scan_costs, stable, rtol: float, floor: float):
    for name, a, b in zip(native_costs._fields, native_costs, scan_costs):
        a, b = np.asarray(a)[stable], np.asarray(b)[stable]
        atol = floor * max(1.0, float(np.max(np.abs(b), initial=0.0)))
        np.testing.assert_allclose(a, b, rtol=rtol, atol=atol, err_msg=name)


@needs_kernel
@pytest.mark.parametrize("seed", [0] + [pytest.param(seed, marks=pytest.mark.slow) for seed in range(1, 8)])
def test_native_and_scan_agree_on_random_cases(seed):
    assert_settled_vehicles_agree(*random_case(np.random.default_rng(seed)), at_least=5)


def assert_settled_vehicles_agree(kind, vehicles, cascade, scenario, at_least: int):
    """Both paths flag the same vehicles settled, and on those they agree to 1e-9 (float64)."""
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)
    assert native.why_not(vehicles, cascade, scenario, delay, fold) is None
    scan = fleet_costs(vehicles, cascade, scenario, delay, fold, "scan")
    fast = fleet_costs(vehicles, cascade, scenario, delay, fold, "native")
    # A vehicle that rides a saturation limit cycle is chaotic: a last-bit difference grows to 1e-2
    # in either path alone (perturbing a gain by 1e-15 does that to the scan itself), so only the
    # settled ones are compared, and they must be the same vehicles.
    stable = np.asarray(is_stable(scan))
    np.testing.assert_array_equal(np.asarray(is_stable(fast)), stable)
    assert stable.sum() >= at_least, f"{kind}: only {stable.sum()} vehicles settle; the case compares too little"
    assert_costs_close(fast, scan, stable, rtol=1e-9, floor=1e-9)


def random_flight(rng: np.random.Generator):
    """A random 6-DOF case: the tuned heave-aware H2 or rate-PD (which fly the vehicle) with the depth
    change ramped, limits, noise, RK4 substeps and the heading hold on or off, the delay whole or none."""
    dt = float(rng.choice([0.05, 0.1]))
    options = {
        "fin_rate_limit": float(np.radians(rng.uniform(10, 40))) if rng.random() < 0.5 else None,
        "pitch_command_limit": float(np.radians(rng.uniform(5, 20))) if rng.random() < 0.5 else None,
        "depth_from_pitch_output": bool(rng.random() < 0.7),
    }
    if rng.random() < 0.3:
        options |= {"noise_depth": 0.005, "noise_pitch": 0.0005, "noise_rate": 0.0005,
                    "noise_seed": int(rng.integers(100))}
    scenario = Scenario(dt=dt, horizon=400.0, reference_depth=float(rng.uniform(-3.0, 3.0)),
                        reference_rate=float(rng.uniform(0.03, 0.05)), fin_limit=REMUS_FIN_LIMIT,
                        pitch_disturbance=float(np.radians(rng.uniform(-1, 1))), pitch_disturbance_time=150.0,
                        depth_disturbance=float(rng.uniform(-0.3, 0.3)), depth_disturbance_time=200.0, **options)
    plant = SixDofPlant(substeps=int(rng.choice([1, 2])), heading_gain=1.0 if rng.random() < 0.7 else None)
    choice = rng.random()
    if choice < 0.4:
        kind = "h2-heave"
        cascade = h2_heave_cascade(design_heave_model(REMUS_NOMINAL, plant), REMUS_NOMINAL, 31.54, 3.389, 1.79, dt)
    elif choice < 0.7:
        kind = "gains"
        cascade = gains_cascade(float(rng.uniform(0.08, 0.15)), float(rng.uniform(0.9, 1.2)), float(rng.uniform(0.04, 0.08)))
    else:
        kind = "pd-rate"
        cascade = pd_cascade(dt, 0.08718, 11.81, -1.02, derivative="rate")
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(int(rng.integers(1000))), 12)
    vehicles = vehicles.replace(tau=jnp.full(12, float(rng.choice([0.4, 0.0]))))
    return kind, fly(vehicles, plant), cascade, scenario


@needs_kernel
@pytest.mark.parametrize("seed", [0] + [pytest.param(seed, marks=pytest.mark.slow) for seed in range(1, 4)])
def test_the_6dof_kernel_and_the_scan_agree_on_random_cases(seed):
    assert_settled_vehicles_agree(*random_flight(np.random.default_rng(seed)), at_least=6)


@pytest.mark.slow
@needs_kernel
def test_the_6dof_kernel_paces_a_ramp_by_the_fin_reserve_as_the_scan_does():
    """`Scenario.guidance_reserve`: a reserve of 8 deg slows the ramp of every vehicle trimmed past 5.6 deg of fin
    (the paper's set trims at 6 to 13 deg), so the pace is below 1 and moves with the fin throughout."""
    kind, vehicles, cascade, scenario = random_flight(np.random.default_rng(0))
    paced = scenario.replace(guidance_reserve=float(np.radians(8.0)))
    assert_settled_vehicles_agree(kind, vehicles, cascade, paced, at_least=6)
    unpaced = fleet_costs(vehicles, cascade, scenario, fleet_delay_line(vehicles, scenario), cost_fold(scenario), "native")
    paced_costs = fleet_costs(vehicles, cascade, paced, fleet_delay_line(vehicles, paced), cost_fold(paced), "native")
    paced_ise, unpaced_ise = np.asarray(paced_costs.ise), np.asarray(unpaced.ise)
    assert np.all(np.abs(paced_ise - unpaced_ise) > 1e-3 * unpaced_ise)  # the pace bites on every vehicle


@needs_kernel
@pytest.mark.slow
def test_a_paced_ramp_the_guidance_never_finishes_settles_neither_on_the_kernel_nor_on_the_scan():
    """A reserve of 13 deg paces every vehicle of the paper's set (trimmed at 6 to 13 deg of fin) below 0.6 of a
    0.01 m/s ramp: none reaches 3 m by the settling window, so none settles, by either engine (before the
    window judged the slowed command, and a vehicle holding it counted as settled)."""
    kind, vehicles, cascade, scenario = random_flight(np.random.default_rng(0))
    stalled = scenario.replace(reference_depth=3.0, reference_rate=0.01, guidance_reserve=float(np.radians(13.0)))
    line, fold = fleet_delay_line(vehicles, stalled), cost_fold(stalled)
    fast = fleet_costs(vehicles, cascade, stalled, line, fold, "native")
    scan = fleet_costs(vehicles, cascade, stalled, line, fold, "scan")
    assert not np.any(np.asarray(is_stable(fast))) and not np.any(np.asarray(is_stable(scan)))
    np.testing.assert_allclose(np.asarray(fast.tail_high), np.asarray(scan.tail_high), rtol=1e-9, atol=1e-9)
    assert np.all(np.asarray(scan.tail_low) > 0.5)  # every vehicle still short of its 3 m


@needs_kernel
def test_the_linear_kernel_leaves_a_paced_ramp_to_the_scan():
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 4)
    scenario = Scenario(dt=0.05, horizon=50.0, reference_rate=0.05, fin_limit=REMUS_FIN_LIMIT, pitch_disturbance=0.0,
                        depth_disturbance=0.0, guidance_reserve=float(np.radians(2.0)))
    cascade = h2_cascade(REMUS_NOMINAL, 10.0, 15.0, scenario.dt)
    reason = scan_reason(vehicles, cascade, scenario, fleet_delay_line(vehicles, scenario), cost_fold(scenario))
    assert reason is not None and "guidance_reserve" in reason
    with pytest.raises(RemusValueError, match="guidance_reserve"):
        fleet_costs(vehicles, cascade, scenario, fleet_delay_line(vehicles, scenario), cost_fold(scenario), "native")


@needs_kernel
@pytest.mark.slow
def test_the_6dof_kernel_freezes_and_marks_a_tumbling_vehicle_as_the_scan_does():
    # The paper's H2 under a bare 10 m step: most of these vehicles pitch past 69 deg and tumble.
    scenario = Scenario(dt=0.05, horizon=200.0, reference_depth=10.0, pitch_disturbance_time=100.0,
                        depth_disturbance_time=150.0, fin_limit=REMUS_FIN_LIMIT)
    vehicles = fly(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 12))
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)
    scan = fleet_costs(vehicles, cascade, scenario, delay, fold, "scan")
    fast = fleet_costs(vehicles, cascade, scenario, delay, fold, "native")
    tumbled = np.asarray(scan.peak_pitch) == TUMBLE_MARK
    assert tumbled.sum() >= 6
    np.testing.assert_array_equal(np.asarray(fast.peak_pitch) == TUMBLE_MARK, tumbled)
    # A frozen vehicle's run is not chaotic: every vehicle is compared.
    assert_costs_close(fast, scan, np.ones(12, bool), rtol=1e-9, floor=1e-9)


def sixdof_knob_jacobian(engine: str, samples: int = 8, seed: int = 5, drawn=None, noise: float = 1.0):
    """(costs, their tangents for each of the rate-PD's three log knobs) of a ramped, fin- and rate-limited,
    noisy 6-DOF fleet (`drawn`: the depth-plane vehicles, else drawn with `seed`; `noise` scales the sensor
    noise): the tuner's own form, one jvp per knob, vmapped."""
    scenario = Scenario(dt=0.05, horizon=200.0, reference_rate=0.05, pitch_disturbance=float(np.radians(2.0)),
                        pitch_disturbance_time=80.0, depth_disturbance=0.3, depth_disturbance_time=140.0,
                        fin_limit=REMUS_FIN_LIMIT, fin_rate_limit=float(np.radians(30.0)), noise_depth=0.01 * noise,
                        noise_pitch=0.001 * noise, noise_rate=0.001 * noise)
    if drawn is None:
        drawn = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(seed), samples)
    vehicles = fly(jax.tree_util.tree_map(jnp.asarray, drawn))
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)

    def costs(log_gains):
        cascade = pd_cascade(scenario.dt, *jnp.exp(log_gains[:2]), -jnp.exp(log_gains[2]), derivative="rate")
        return jnp.stack(fleet_costs(vehicles, cascade, scenario, delay, fold, engine))

    point, basis = jnp.log(jnp.array([0.08718, 11.81, 1.02])), jnp.eye(3)
    return jax.jit(lambda p: jax.vmap(lambda e: jax.jvp(costs, (p,), (e,)), out_axes=(None, 0))(basis))(point)


@pytest.mark.slow
@needs_kernel
def test_the_6dof_kernels_tangents_agree_with_the_scans_forward_mode():
    # Central differences of the kernel's recursion in float64 against forward-mode AD of the scan. The
    # truncation, h^2 times the third derivative over 6 with h = 1e-5, stays below 1e-7 of a field's
    # largest tangent, except for the saturation time, whose sigmoid is steep (a quarter band is 0.25%
    # of the limit): 1e-5 there.
    value, tangents = sixdof_knob_jacobian("native")
    scan_value, scan_tangents = sixdof_knob_jacobian("scan")
    np.testing.assert_allclose(value, scan_value, rtol=1e-9, atol=1e-12)
    for field, name in enumerate(RunningCosts._fields):
        scale = float(np.max(np.abs(np.asarray(scan_tangents[:, field]))))
        tolerance = 1e-5 if name == "saturated_time" else 1e-7
        np.testing.assert_allclose(tangents[:, field], scan_tangents[:, field], rtol=0,
                                   atol=tolerance * scale + 1e-14, err_msg=name)


@needs_kernel
@pytest.mark.slow
def test_the_6dof_kernel_in_float32_with_its_tangents():
    # The costs in float32, the differences in float64 inside the kernel: the tangents match the float64
    # scan's to the float32 rounding of the vehicles and the cascade. The same vehicles in both precisions
    # (float32 draws other numbers from the same key), without sensor noise: a noisy run through the fin's
    # limits moves by a percent between float32 and float64 on its own.
    drawn = jax.tree_util.tree_map(np.asarray, sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(5), 8))
    jax.config.update("jax_enable_x64", False)
    value, tangents = sixdof_knob_jacobian("native", drawn=drawn, noise=0.0)
    assert value.dtype == jnp.float32 and tangents.dtype == jnp.float32
    jax.config.update("jax_enable_x64", True)
    scan_value, scan_tangents = sixdof_knob_jacobian("scan", drawn=drawn, noise=0.0)
    np.testing.assert_allclose(value, scan_value, rtol=2e-3, atol=1e-4 * float(np.max(np.abs(scan_value))))
    scale = np.max(np.abs(np.asarray(scan_tangents)), axis=(0, 2), keepdims=True)
    np.testing.assert_allclose(tangents, scan_tangents, rtol=0, atol=1e-3 * float(np.max(scale)))


@needs_kernel
def test_a_6dof_delay_of_fractional_steps_is_left_to_the_scan_and_its_error():
    scenario = Scenario(dt=0.05, horizon=50.0, pitch_disturbance_time=20.0, depth_disturbance_time=30.0)
    vehicles = fly(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 2))
    vehicles = dataclasses.replace(vehicles, tau=jnp.full(2, 0.37))
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)
    assert native.why_not(vehicles, cascade, scenario, delay, fold) == \
        "the 6-DOF kernel needs the delay to be one whole number of steps"
    with pytest.raises(RemusValueError, match="the nonlinear plant needs tau to be one whole number of steps"):
        fleet_costs(vehicles, cascade, scenario, delay, fold, "auto")


@pytest.mark.slow
@needs_kernel
def test_float32_agrees_to_its_precision():
    jax.config.update("jax_enable_x64", False)
    scenario = Scenario(dt=0.05, horizon=300.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0,
                        fin_limit=REMUS_FIN_LIMIT, fin_rate_limit=float(np.radians(30.0)))
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 32)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)
    fast = fleet_costs(vehicles, cascade, scenario, delay, fold, "native")
    scan = fleet_costs(vehicles, cascade, scenario, delay, fold, "scan")
    assert fast.ise.dtype == jnp.float32
    assert_costs_close(fast, scan, np.ones(32, bool), rtol=2e-3, floor=1e-4)


def knob_jacobian(vehicles, scenario, engine: str, problem: str):
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)

    def costs(log_params):
        knobs = jnp.exp(log_params)
        if problem == "gains":  # k_theta as it is (it may be 0 or below), the others in log
            cascade = gains_cascade(log_params[0], knobs[1], knobs[2])
        elif problem == "h2":
            cascade = h2_cascade(REMUS_NOMINAL, knobs[0], knobs[1], scenario.dt)
        elif problem == "dynamic":  # every value as it is
            cascade = dynamic_cascade(log_params, 2, scenario.dt)
        else:
            cascade = pd_cascade(scenario.dt, knobs[0], knobs[1], -knobs[2], derivative="rate")
        return jnp.stack(fleet_costs(vehicles, cascade, scenario, delay, fold, engine))

    point = {"h2": jnp.log(jnp.array([10.2, 15.8])), "pd": jnp.log(jnp.array([0.3, 3.0, 0.3])),
             "gains": jnp.array([0.05, np.log(0.9), np.log(0.09)]),
             "dynamic": jnp.array([0.21, 0.42, 0.273, 1.5, 0.6, 0.2, -0.3, 0.1, 0.2])}[problem]
    basis = jnp.eye(point.shape[0])
    # The tuner's own form: one jvp per knob, vmapped (tuning.objective.value_and_forward_grad).
    return jax.jit(lambda p: jax.vmap(lambda e: jax.jvp(costs, (p,), (e,)), out_axes=(None, 0))(basis))(point)


@needs_kernel
@pytest.mark.parametrize("problem", [pytest.param("h2", marks=pytest.mark.slow), "gains",
                                     pytest.param("dynamic", marks=pytest.mark.slow),
                                     pytest.param("pd", marks=pytest.mark.slow)])
def test_tangents_agree_with_the_scan_and_with_differences(problem):
    scenario = Scenario(dt=0.05, horizon=300.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0,
                        fin_limit=REMUS_FIN_LIMIT, pitch_command_limit=float(np.radians(20.0)))
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(1), 8)
    value, tangents = knob_jacobian(vehicles, scenario, "native", problem)
    scan_value, scan_tangents = knob_jacobian(vehicles, scenario, "scan", problem)
    np.testing.assert_allclose(value, scan_value, rtol=1e-9, atol=1e-12)
    scale = np.max(np.abs(np.asarray(scan_tangents)), axis=(0, 2), keepdims=True)
    np.testing.assert_allclose(tangents, scan_tangents, rtol=1e-7, atol=1e-9 * float(np.max(scale)))


@pytest.mark.slow
@needs_kernel
def test_a_tangent_of_the_vehicles_is_carried_by_the_scan():
    scenario = Scenario(dt=0.05, horizon=200.0, pitch_disturbance_time=60.0, depth_disturbance_time=100.0)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(2), 4)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)

    def ise(M_q, engine):
        return fleet_costs(vehicles.replace(M_q=M_q), cascade, scenario, delay, fold, engine).ise

    primal, tangent = jax.jvp(lambda m: ise(m, "native"), (vehicles.M_q,), (jnp.ones(4),))
    scan_primal, scan_tangent = jax.jvp(lambda m: ise(m, "scan"), (vehicles.M_q,), (jnp.ones(4),))
    np.testing.assert_allclose(primal, scan_primal, rtol=1e-12)
    np.testing.assert_allclose(tangent, scan_tangent, rtol=1e-12)


@needs_kernel
@pytest.mark.slow
def test_a_grid_of_cascades_vmaps():
    scenario = Scenario(dt=0.1, horizon=200.0, pitch_disturbance_time=60.0, depth_disturbance_time=100.0)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(4), 6)
    cascades = jax.vmap(lambda lam, lb: h2_cascade(REMUS_NOMINAL, lam, lb, scenario.dt))(
        jnp.array([6.0, 10.2, 14.0]), jnp.array([9.0, 15.8, 20.0]))
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)
    fast = grid_costs(vehicles, cascades, scenario, delay, fold)
    scan = jax.jit(jax.vmap(lambda c: fleet_costs(vehicles, c, scenario, delay, fold, "scan")))(cascades)
    assert fast.ise.shape == (3, 6)
    np.testing.assert_allclose(fast.ise, scan.ise, rtol=1e-9)


@pytest.mark.slow
@needs_kernel
def test_a_fleet_laid_over_two_devices_gives_what_one_does(tmp_path):
    # The kernel runs a call on one device (XLA gathers a fleet laid over several, as a user may pass it).
    script = (
        "import jax, numpy as np\n"
        "jax.config.update('jax_enable_x64', True)\n"
        "from remus_jax.controllers.h2 import h2_cascade\n"
        "from remus_jax.costs import cost_fold\n"
        "from remus_jax.fleet import fleet_costs, fleet_delay_line\n"
        "from remus_jax.sharding import shard_fleet\n"
        "from remus_jax.plants.depth_plane import REMUS_NOMINAL\n"
        "from remus_jax.scenario import Scenario\n"
        "from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles\n"
        "assert jax.device_count() == 2\n"
        "s = Scenario(dt=0.1, horizon=200.0, pitch_disturbance_time=60.0, depth_disturbance_time=100.0)\n"
        "v = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(6), 34)\n"
        "c = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, s.dt)\n"
        "costs = fleet_costs(shard_fleet(v), c, s, fleet_delay_line(v, s), cost_fold(s), 'native')\n"
        f"np.save({str(tmp_path / 'ise.npy')!r}, np.asarray(costs.ise))\n"
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    subprocess.run([sys.executable, "-c", script], check=True, env=env, cwd=os.getcwd())
    s = Scenario(dt=0.1, horizon=200.0, pitch_disturbance_time=60.0, depth_disturbance_time=100.0)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(6), 34)
    one = fleet_costs(vehicles, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, s.dt), s, fleet_delay_line(vehicles, s),
                      cost_fold(s), "scan")
    np.testing.assert_allclose(np.load(tmp_path / "ise.npy"), one.ise, rtol=1e-9)


def test_engine_choice_and_its_errors(monkeypatch, tmp_path):
    scenario = Scenario(dt=0.1, horizon=100.0, pitch_disturbance_time=30.0, depth_disturbance_time=60.0)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 2)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, scenario.dt)
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)
    with pytest.raises(RemusValueError, match="engine = 'fast' is unknown; choose one of auto, native, scan"):
        fleet_costs(vehicles, cascade, scenario, delay, fold, "fast")
    # Without the kernel built, the reason given is that (the fold is checked only once the kernel is there).
    reason = "the kernel folds" if native.LOADED else re.escape(native.UNAVAILABLE_REASON)
    with pytest.raises(RemusValueError, match=f"engine = 'native' cannot run this fleet: {reason}"):
        fleet_costs(vehicles, cascade, scenario, delay, fold.__class__(0.05, fold.fin_limit, fold.settle_from),
                    "native")
    # The engine is an argument: "scan" says so, "auto" takes the kernel where it is built, with the same numbers.
    assert scan_reason(vehicles, cascade, scenario, delay, fold, "scan") == "engine = 'scan'"
    assert (scan_reason(vehicles, cascade, scenario, delay, fold) is None) == native.LOADED
    np.testing.assert_array_equal(fleet_costs(vehicles, cascade, scenario, delay, fold, "auto").ise,
                                  fleet_costs(vehicles, cascade, scenario, delay, fold,
                                              "native" if native.LOADED else "scan").ise)
    # The command line reads REMUS_JAX_ENGINE once, at its start, and refuses a value it does not know.
    from experiments.cli import main

    monkeypatch.setenv("REMUS_JAX_ENGINE", "fast")
    assert main(["simulate", "--horizon", "10", "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()
