"""The fixed-order dynamic controller (`remus_jax.controllers.dynamic`) and a cascade's fin law
(`remus_jax.controllers.fin_law`, `remus_jax.export.fin_law_to_control`).

Tolerances: float64; the zero filter is the rate-PD to 1e-12 (the same arithmetic but for the filter's zero
terms), the kernel and the scan agree to 1e-9 relative (rounding only), the exported fin law reproduces the
simulator's fin command to 1e-9 of its largest value (python-control's own recursion against the scan's).
"""

import control
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax import native
from remus_jax.controllers.cascade import Cascade
from remus_jax.controllers.dynamic import ORDERS, dynamic_cascade, knob_names, rate_pd_start, sections
from remus_jax.controllers.families import FAMILIES
from remus_jax.controllers.fin_law import INPUTS, fin_law
from remus_jax.controllers.pd import gains_cascade
from remus_jax.costs import cost_fold, is_stable
from remus_jax.export import fin_law_to_control
from remus_jax.fleet import fleet_costs, fleet_delay_line
from remus_jax.loop import measurement_noise
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.plants.flying import SixDofPlant, fly
from remus_jax.scenario import REMUS_FIN_LIMIT, Scenario
from remus_jax.simulate import simulate
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles
from remus_jax.validation import RemusValueError

DT = 0.05
POINT = (0.21, 0.42, 0.273, 1.5, 0.6, 0.2, -0.3, 0.1, 0.2)
"""A second-order point that holds the paper's vehicles: Prestero's gains and a modest filter."""
SCENARIO = Scenario(dt=DT, horizon=200.0, reference_depth=2.0, pitch_disturbance=0.02, pitch_disturbance_time=60.0,
                    depth_disturbance=0.3, depth_disturbance_time=120.0, noise_depth=0.01, noise_pitch=0.001,
                    noise_rate=0.002)


@pytest.mark.parametrize("order", [2] + [pytest.param(order, marks=pytest.mark.slow) for order in ORDERS if order != 2])
def test_the_zero_filter_is_the_rate_pd(order):
    gains = (0.21, 0.42, 0.273)
    pd = simulate(REMUS_NOMINAL, gains_cascade(*gains), SCENARIO)
    run = simulate(REMUS_NOMINAL, dynamic_cascade(rate_pd_start(*gains, order), order, DT), SCENARIO)
    np.testing.assert_allclose(run.delta_s, pd.delta_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(run.z, pd.z, rtol=0, atol=1e-12)


@pytest.mark.parametrize("order", [order if order in (1, 4) else pytest.param(order, marks=pytest.mark.slow)
                                   for order in ORDERS])
def test_every_point_of_the_box_has_its_poles_inside_the_unit_circle(order):
    rng = np.random.default_rng(order)
    search = FAMILIES["dynamic" if order == 2 else f"dynamic{order}"].search
    assert search.names == knob_names(order)
    for _ in range(50):
        values = [float(np.exp(rng.uniform(np.log(low), np.log(high))) if log else rng.uniform(low, high))
                  for low, high, log in zip(search.lower, search.upper, search.log_scaled)]
        cascade = dynamic_cascade(values, order, DT)
        assert np.max(np.abs(np.linalg.eigvals(np.asarray(cascade.pitch.A)))) < 1.0
    assert cascade.pitch.A.shape == (order, order) and sum(sections(order)) == order


def test_a_sections_gains_are_its_dc_and_resonance_gains():
    # omega = 2, zeta = 0.5: the continuous filter on q is q_dc at s = 0 and q_hf - j q_dc / (2 zeta) at s = j omega;
    # Tustin keeps the first exactly and the second at the discrete frequency 2 atan(omega dt / 2).
    values = (0.1, 0.5, 0.05, 2.0, 0.5, 0.0, 0.0, 0.7, -0.4)
    pitch = dynamic_cascade(values, 2, DT).pitch
    A, B, C, D = (np.asarray(value, float) for value in (pitch.A, pitch.B, pitch.C, pitch.D))

    def rate_response(z):
        return C @ np.linalg.solve(z * np.eye(2) - A, B[:, 1]) + D[1]

    assert rate_response(1.0) == pytest.approx(0.5 + 0.7, rel=1e-9)
    warped = 2.0 * np.arctan(2.0 * DT / 2.0)  # the discrete frequency Tustin maps s = 2j to
    assert rate_response(np.exp(1j * warped)) == pytest.approx(0.5 - 0.4 - 0.7j, rel=1e-9)


@pytest.mark.parametrize("values, order, match", [
    ((0.1, 0.5, 0.05, 0.0, 0.7, 0, 0, 0, 0), 2, "omega_1"),
    ((0.1, 0.5, 0.05, 1.0, -0.7, 0, 0, 0, 0), 2, "zeta_1"),
    ((0.1, float("nan"), 0.05, 1.0, 0.7, 0, 0, 0, 0), 2, "g_q"),
    ((0.1, 0.5, 0.05), 2, "takes 9 values"),
    ((0.1, 0.5, 0.05), 5, "order = 5"),
])
def test_bad_values_are_refused_by_name(values, order, match):
    with pytest.raises(RemusValueError, match=match):
        dynamic_cascade(values, order, DT)


def test_its_filter_states_are_held_while_the_fin_is_saturated_only_where_asked():
    cascade = dynamic_cascade(POINT, 2, DT, hold_filter=True)
    state = cascade.init(jnp.float64)
    state, *_ = cascade.command(state, 1.0, 0.0, 0.1, 0.05, None)
    held = state._replace(saturated=jnp.ones(()))
    after, *_ = cascade.command(held, 3.0, 0.0, -0.2, 0.3, None)
    np.testing.assert_allclose(after.pitch, held.pitch, rtol=1e-15, atol=0)
    moving, *_ = cascade.command(state, 3.0, 0.0, -0.2, 0.3, None)
    assert np.max(np.abs(np.asarray(moving.pitch - state.pitch))) > 1e-3
    # The shortfall sets the weight as the depth loop's hold does.
    assert float(cascade.applied(state, jnp.asarray(0.01)).saturated) == 1.0
    assert float(dynamic_cascade(POINT, 2, DT).applied(state, jnp.asarray(0.01)).saturated) == 0.0
    free, *_ = dynamic_cascade(POINT, 2, DT).command(held, 3.0, 0.0, -0.2, 0.3, None)
    np.testing.assert_allclose(free.pitch, moving.pitch, rtol=1e-15, atol=0)


needs_kernel = pytest.mark.skipif(not native.LOADED, reason=native.UNAVAILABLE_REASON)


@needs_kernel
@pytest.mark.parametrize("plant, order", [pytest.param("linear", 2, marks=pytest.mark.slow),
                                          pytest.param("6dof", 2, marks=pytest.mark.slow), ("linear", 4),
                                          pytest.param("6dof", 4, marks=pytest.mark.slow)])
def test_the_kernels_fly_it_as_the_scan_does(plant, order):
    """The second- and fourth-order controllers on the kernels (shapes (2, 0, 0) and (4, 0, 0)) against the scan,
    through the fin's limits (its held states), on the depth plane and on the 6-DOF vehicle."""
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(4), 10)
    scenario = SCENARIO.replace(fin_limit=REMUS_FIN_LIMIT, fin_rate_limit=float(np.radians(20.0)), horizon=300.0)
    point = POINT
    if plant == "6dof":
        vehicles = fly(vehicles, SixDofPlant())
        scenario = scenario.replace(reference_depth=1.0, reference_rate=0.05, pitch_disturbance=0.005)
        point = (0.111, 2.829, 0.0498, 10.87, 0.1934, 0.0539, 2.5317, -1.6678, 1.7411)
    if order == 4:  # a second section of its own poles
        point = point + (3.0, 0.4, -0.1, 0.2, 0.05, -0.1)
    cascade = dynamic_cascade(point, order, DT, hold_filter=True)
    delay, fold = fleet_delay_line(vehicles, scenario), cost_fold(scenario)
    assert native.why_not(vehicles, cascade, scenario, delay, fold) is None
    scan = fleet_costs(vehicles, cascade, scenario, delay, fold, "scan")
    fast = fleet_costs(vehicles, cascade, scenario, delay, fold, "native")
    stable = np.asarray(is_stable(scan))
    assert stable.sum() >= 8
    for name, a, b in zip(fast._fields, fast, scan):
        a, b = np.asarray(a)[stable], np.asarray(b)[stable]
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, float(np.max(np.abs(b)))), err_msg=name)


@pytest.mark.parametrize("name, values", [
    ("dynamic", dict(zip(FAMILIES["dynamic"].knob_names, POINT))),
    ("dynamic3", {}),
    ("h2", {"lam": 2.0, "lam_bar": 6.5}),
    ("pd_rate", {"rate_filter": 0.1}),
    ("pd", {}),
])
def test_the_exported_fin_law_reproduces_the_simulators_fin_command(name, values):
    family = FAMILIES[name]
    cascade = family.build(family.defaults() | values, REMUS_NOMINAL, DT, None, True)
    run = simulate(REMUS_NOMINAL, cascade, SCENARIO)
    system = fin_law_to_control(fin_law(cascade, float(REMUS_NOMINAL.U)).record())
    assert isinstance(system, control.StateSpace) and system.dt == DT and system.ninputs == len(INPUTS)
    steps = np.arange(SCENARIO.num_steps)
    noise = np.asarray(jax.vmap(lambda k: measurement_noise(SCENARIO, k, jnp.float64))(steps))
    disturbance = np.where(steps >= SCENARIO.step_index(SCENARIO.pitch_disturbance_time),
                           SCENARIO.pitch_disturbance, 0.0)
    measured = np.stack([np.asarray(run.theta) + disturbance + noise[:, 1], np.asarray(run.q) + noise[:, 2],
                         np.asarray(run.z_d) - np.asarray(run.z_meas)])
    command = np.ravel(control.forced_response(system, T=steps * DT, U=measured).outputs)
    scale = float(np.max(np.abs(np.asarray(run.delta_s_cmd))))
    np.testing.assert_allclose(command, np.asarray(run.delta_s_cmd), rtol=0, atol=1e-9 * scale)


def test_a_fin_law_needs_a_cascade_built_at_a_step():
    with pytest.raises(ValueError, match="static gains"):
        fin_law(gains_cascade(0.1, 0.5, 0.05))
    assert isinstance(dynamic_cascade(POINT, 2, DT), Cascade)


def test_a_family_that_cannot_fly_the_plant_is_refused_unless_named():
    import dataclasses

    from experiments.config import RunConfig
    from experiments.tune.config import TuneConfig
    from remus_jax.plants.tune_defaults import SIXDOF_FAMILY
    from experiments.tune.search import NoStablePoint, refuse_unflyable
    from tuning.start import Start

    config = TuneConfig(run=RunConfig(plant=SixDofPlant()), controller="h2")
    found = Start([((10.2, 15.8), 1.02)], 0, 81)
    with pytest.raises(NoStablePoint, match=f"controller h2 cannot fly this plant.*--controller {SIXDOF_FAMILY} can"):
        refuse_unflyable(config, found)
    refuse_unflyable(dataclasses.replace(config, controller_named=True), found)  # searched all the same
