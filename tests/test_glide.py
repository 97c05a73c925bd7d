"""Steady glides of the 6-DOF REMUS and the descent rates its fin can hold, against scipy and the simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import fsolve

from experiments.config import RunConfig
from experiments.controller_spec import ControllerSpec
from experiments.steps import STEP_SCENARIO
from remus_jax.plants.authority import GLIDE_RATE_STEP, glide_envelope
from remus_jax.costs import is_stable, trajectory_costs
from remus_jax.plants.flying import SixDofPlant, fly
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.scenario import DEPLOYMENT, REMUS_FIN_LIMIT
from remus_jax.plants.sixdof import derivative
from remus_jax.plants.trim import Trim, steady_glides
from remus_jax.uncertainty import PAPER_UNCERTAINTY, corner_vehicles

SLOW = REMUS_NOMINAL.replace(U=0.9, M_theta=-4.3275, M_ds=-27.68)
"""The uncertainty box's slowest corner: 0.9 U (81% of the thrust), the least hydrostatic restoring
(M_theta scales z_g) and the least fin lift."""


@pytest.fixture(scope="module")
def nominal():
    jax.config.update("jax_enable_x64", True)
    return jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf)[None], fly(REMUS_NOMINAL, SixDofPlant()))


@pytest.mark.slow
def test_glides_are_equilibria_and_scipy_finds_the_same(nominal):
    rates = jnp.array([0.0, 0.05, 0.1, 0.15, -0.2])
    descents = steady_glides(nominal.params, Trim(nominal.x0, nominal.inputs0), rates[:4])
    climb = steady_glides(nominal.params, Trim(nominal.x0, nominal.inputs0), rates[4:])
    np.testing.assert_allclose(descents.x[0, 0], nominal.x0[0], atol=1e-9)  # rate 0 is the level trim
    params = jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf)[0] if jnp.ndim(leaf) else leaf, nominal.params)
    for glides, index in ((descents, 1), (descents, 2), (descents, 3), (climb, 0)):
        x, inputs, rate = glides.x[0, index], glides.inputs[0, index], float(glides.depth_rate[index])
        rates_of_change = np.asarray(derivative(params, x, inputs))
        np.testing.assert_allclose(rates_of_change[:6], 0.0, atol=1e-9)
        assert rates_of_change[8] == pytest.approx(rate, abs=1e-9)

        # scipy's hybrid Powell method, with finite-difference Jacobians, from the level trim.
        def residual(z, rate=rate):
            state = np.zeros(12)
            state[[0, 1, 2, 9, 10]] = z[:5]
            out = np.asarray(derivative(params, jnp.asarray(state), jnp.asarray(z[5:])))
            return np.concatenate([out[:6], [out[8] - rate]])

        level = np.asarray(nominal.x0[0])[[0, 1, 2, 9, 10]].tolist() + np.asarray(nominal.inputs0[0]).tolist()
        solution = fsolve(residual, np.array(level), xtol=1e-12)
        np.testing.assert_allclose(solution[:5], np.asarray(x)[[0, 1, 2, 9, 10]], atol=1e-7)
        np.testing.assert_allclose(solution[5:], np.asarray(inputs), atol=1e-7)


@pytest.mark.slow
def test_descending_slows_the_vehicle_and_needs_more_nose_up_fin(nominal):
    """Thrust drives the 7 N of buoyancy down the path: speed falls and, up to 0.15 m/s, the stern
    plane goes further from 0 (nose up) as the descent steepens."""
    glides = steady_glides(nominal.params, Trim(nominal.x0, nominal.inputs0), jnp.arange(1, 16) * 0.01)
    speed, fin = np.asarray(glides.x[0, :, 0]), np.asarray(glides.inputs[0, :, 0])
    assert np.all(np.diff(speed) < 0) and np.all(np.diff(fin) < 0)
    assert speed[0] < float(nominal.x0[0, 0]) and fin[0] < float(nominal.inputs0[0, 0]) < 0


@pytest.mark.slow
def test_the_envelope_ends_where_the_fin_runs_out_or_no_glide_exists(nominal):
    envelope = glide_envelope(nominal, REMUS_FIN_LIMIT)
    fastest = float(envelope["descent"][0])
    assert 0.1 < fastest < 0.3 and envelope["climb"][0] == pytest.approx(0.5)
    assert abs(envelope["descent_fin"][0]) <= REMUS_FIN_LIMIT
    beyond = steady_glides(nominal.params, Trim(nominal.x0, nominal.inputs0),
                           jnp.array([fastest, fastest + GLIDE_RATE_STEP]))
    fins = np.abs(np.asarray(beyond.inputs[0, :, 0]))
    assert fins[0] <= REMUS_FIN_LIMIT and (fins[1] > REMUS_FIN_LIMIT or not beyond.residual[0, 1] < 1e-6)
    # The nominal vehicle's glides end before its fin does: a wider fin holds no faster descent.
    assert glide_envelope(nominal, np.radians(20.0))["descent"][0] == pytest.approx(fastest)


@pytest.mark.slow
def test_the_slowest_corner_descends_least_and_every_corner_is_held():
    jax.config.update("jax_enable_x64", True)
    corners = fly(corner_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL), SixDofPlant(), fin_limit=REMUS_FIN_LIMIT)
    envelope = glide_envelope(corners, REMUS_FIN_LIMIT)
    speeds = np.asarray(corner_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL).U)
    assert np.all(envelope["descent"] > 0)
    assert np.max(envelope["descent"][speeds < 1]) < np.min(envelope["descent"][speeds > 1])
    slow = glide_envelope(fly(SLOW, SixDofPlant(), fin_limit=REMUS_FIN_LIMIT), REMUS_FIN_LIMIT)
    assert slow["descent"][0] == pytest.approx(np.min(envelope["descent"])) and slow["descent"][0] < 0.05
    # Its envelope is the fin's: a 20 deg fin would let it descend several times faster.
    slow_vehicle = fly(SLOW, SixDofPlant())
    assert glide_envelope(slow_vehicle, np.radians(20.0))["descent"][0] > 3 * slow["descent"][0]


@pytest.mark.slow
def test_a_step_past_the_envelope_traps_the_vehicle_in_a_dive_and_a_ramp_inside_it_settles():
    """The slowest corner under a bare 5 m step: the loop pitches it down past what its fin can pull
    out of, and it sinks with the fin at its nose-up limit. Ramped at a fixed 0.02 m/s (no pace), inside its
    envelope, the same cascade brings it to 5 m."""
    jax.config.update("jax_enable_x64", True)
    spec = ControllerSpec.of("h2_heave", lam=1.0, lam_bar=10.0, k_q=1.5)
    ends = {}
    for rate in (None, 0.02):
        scenario = STEP_SCENARIO.replace(reference_depth=5.0, reference_rate=rate, guidance_reserve=None)
        trajectory = RunConfig(scenario=scenario, vehicle=SLOW, design=REMUS_NOMINAL, controller=spec,
                               plant=SixDofPlant()).simulate()
        ends[rate] = (bool(is_stable(trajectory_costs(trajectory, scenario))), float(trajectory.z[-1]),
                      float(trajectory.delta_s[-1]))
    stable, depth, fin = ends[None]
    assert not stable and depth > 15.0 and fin == pytest.approx(-REMUS_FIN_LIMIT)
    stable, depth, fin = ends[0.02]
    assert stable and depth == pytest.approx(5.0, abs=0.01) and abs(fin) < REMUS_FIN_LIMIT


@pytest.mark.slow
def test_a_vehicle_with_no_glide_at_the_guided_rate_is_not_holdable_on_the_6dof_plant():
    """`SixDofPlant.holdable`: the slowest corner holds no steady 0.05 m/s descent within the fin (its glide
    envelope ends at 0.025 m/s, `test_the_slowest_corner_descends_least_and_every_corner_is_held`), so no
    controller can follow that guidance; it can follow 0.02 m/s, and the nominal vehicle (0.21 m/s) both."""
    jax.config.update("jax_enable_x64", True)
    plant = SixDofPlant()
    pair = fly(jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), REMUS_NOMINAL, SLOW), plant,
               fin_limit=REMUS_FIN_LIMIT)
    for rate, expected in ((0.05, [True, False]), (0.02, [True, True])):
        scenario = DEPLOYMENT.replace(reference_rate=rate)
        assert plant.holdable(pair, scenario).tolist() == expected
        assert f"{rate:g} m/s" in plant.authority(pair, scenario)["why"]
    # A bare step has no guided rate, and without a fin limit any glide is held: neither is assessed.
    assert plant.holdable(pair, DEPLOYMENT) is None
    assert plant.holdable(pair, DEPLOYMENT.replace(reference_rate=0.05, fin_limit=None)) is None


@pytest.mark.slow
def test_a_6dof_tune_reports_the_vehicles_that_cannot_follow_its_guidance():
    from experiments.tune.config import TuneConfig
    from experiments.tune.fleet import Fleet, authority_report

    jax.config.update("jax_enable_x64", True)
    pair = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), REMUS_NOMINAL, SLOW)
    scenario = DEPLOYMENT.replace(reference_rate=0.05)
    config = TuneConfig(run=RunConfig(scenario=scenario, plant=SixDofPlant()))
    flown = config.run.simulated(pair)
    held = config.run.plant.holdable(flown, scenario)
    report = authority_report(config, Fleet(pair, flown, held, None, True))
    assert (report["n"], report["unholdable"], report["fraction"]) == (2, 1, 0.5)
    assert report["guided_rate_m_s"] == 0.05 and report["fin_limit_deg"] == pytest.approx(13.6)
    assert report["why"] == "no steady descent at the guided 0.05 m/s within the 13.6 deg fin"


@pytest.mark.slow
def test_the_envelope_in_float32_is_the_float64_one():
    """The default precision of fleets: the glide's residual tolerance follows the dtype, as the trim's."""
    double = glide_envelope(fly(SLOW, SixDofPlant(), fin_limit=REMUS_FIN_LIMIT), REMUS_FIN_LIMIT)
    jax.config.update("jax_enable_x64", False)
    single = glide_envelope(fly(SLOW, SixDofPlant(), fin_limit=REMUS_FIN_LIMIT), REMUS_FIN_LIMIT)
    assert single["descent"][0] == pytest.approx(double["descent"][0], abs=GLIDE_RATE_STEP)
    assert single["climb"][0] == pytest.approx(double["climb"][0], abs=GLIDE_RATE_STEP)
