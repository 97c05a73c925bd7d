"""The depth change paced by the fin's reserve (`Scenario.guidance_reserve`, `remus_jax.loop.guided_reference`):
what it does to the command, the vehicles it lets fly, and its errors."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.config import RunConfig, build_config
from remus_jax.controllers.pd import gains_cascade
from remus_jax.costs import is_stable, trajectory_costs
from remus_jax.fleet import fleet_delay_line
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.plants.flying import SixDofPlant, fly
from remus_jax.scenario import GUIDANCE_RESERVE, REMUS_FIN_LIMIT, Scenario
from remus_jax.simulate import rollout_jit
from remus_jax.validation import RemusValueError

SLOW = REMUS_NOMINAL.replace(U=0.9, M_theta=-4.3275, M_ds=-27.68)
"""The uncertainty box's slowest corner (tests/test_glide.py): its glide envelope ends at 0.025 m/s."""

PD = gains_cascade(0.0922, 1.055, 0.0530)
"""The rate-PD where the default 6-DOF tune ends (benchmarks/results/tune_time.json), to 3 digits."""

RAMP = Scenario(dt=0.05, horizon=600.0, reference_depth=5.0, reference_rate=0.05, pitch_disturbance=0.0,
                depth_disturbance=0.0, fin_limit=REMUS_FIN_LIMIT, fin_rate_limit=math.radians(30.0))


def flown(vehicle, scenario):
    one = fly(vehicle, SixDofPlant(), fin_limit=REMUS_FIN_LIMIT)
    return rollout_jit(one, PD, scenario, fleet_delay_line(jax.tree_util.tree_map(jnp.atleast_1d, vehicle), scenario))


@pytest.mark.slow
def test_a_vehicle_with_fin_to_spare_keeps_the_full_rate():
    """The nominal vehicle trims at 9.3 deg and never comes within 2 deg of the limit: its command is the fixed
    ramp's, to rounding (the paced one adds a step at a time)."""
    jax.config.update("jax_enable_x64", True)
    # 160 s: the 5 m ramp's 100 s and the settling window's 60 s.
    fixed = flown(REMUS_NOMINAL, RAMP.replace(horizon=160.0))
    paced = flown(REMUS_NOMINAL, RAMP.replace(horizon=160.0, guidance_reserve=GUIDANCE_RESERVE))
    assert float(np.max(np.abs(np.asarray(paced.delta_s)))) < REMUS_FIN_LIMIT - GUIDANCE_RESERVE
    np.testing.assert_allclose(paced.z_d, fixed.z_d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(paced.z, fixed.z, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_the_slowest_corner_dives_on_a_fixed_ramp_and_settles_on_a_paced_one():
    """At 0.05 m/s the slowest corner is asked for twice its envelope: it runs out of fin and dives. Paced within
    2 deg of the limit, the same controller takes it to 5 m without reaching the fin limit. It trims at 13.17
    deg, 0.43 deg from the limit, so its pace is about 0.16: the 5 m take it some 640 s, not 100 s."""
    jax.config.update("jax_enable_x64", True)
    fixed = flown(SLOW, RAMP)
    assert not bool(is_stable(trajectory_costs(fixed, RAMP))) and float(fixed.z[-1]) > 10.0
    scenario = RAMP.replace(horizon=900.0, guidance_reserve=GUIDANCE_RESERVE)
    paced = flown(SLOW, scenario)
    assert bool(is_stable(trajectory_costs(paced, scenario)))
    assert float(paced.z[-1]) == pytest.approx(5.0, abs=0.02)
    reached = float(paced.t[np.argmax(np.asarray(paced.z_d) >= 5.0)])
    assert 550.0 < reached < 750.0
    assert float(np.max(np.abs(np.asarray(paced.delta_s)))) < REMUS_FIN_LIMIT
    # The pace: never faster than the guided rate, and never backwards.
    steps = np.diff(np.asarray(paced.z_d))
    assert np.all(steps >= 0) and np.all(steps <= 0.05 * RAMP.dt + 1e-15)


@pytest.mark.slow
def test_the_paced_guidance_makes_the_slowest_corner_holdable():
    """`SixDofPlant.holdable` under pacing asks only for the glides the pace asks for: the slowest corner, not
    holdable at a fixed 0.05 m/s, is holdable paced; and the report says the rate is paced."""
    jax.config.update("jax_enable_x64", True)
    plant = SixDofPlant()
    pair = fly(jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), REMUS_NOMINAL, SLOW), plant,
               fin_limit=REMUS_FIN_LIMIT)
    assert plant.holdable(pair, RAMP).tolist() == [True, False]
    paced = RAMP.replace(guidance_reserve=GUIDANCE_RESERVE)
    assert plant.holdable(pair, paced).tolist() == [True, True]
    assert "pace" in plant.authority(pair, paced)["why"]
    # A reserve as large as the whole fin would all but stop the guidance even with the fin at rest: refused.
    with pytest.raises(RemusValueError, match="guidance_reserve = 20 deg is not below the fin limit of 13.6 deg"):
        RAMP.replace(guidance_reserve=math.radians(20.0))


def test_pacing_needs_a_fin_limit_and_a_positive_reserve_and_leaves_a_step_as_it_is():
    step = RAMP.replace(reference_rate=None, guidance_reserve=0.03)
    assert not step.paced and RAMP.replace(guidance_reserve=0.03).paced
    with pytest.raises(RemusValueError, match="needs a fin_limit"):
        RAMP.replace(fin_limit=None, guidance_reserve=0.03)
    with pytest.raises(RemusValueError, match="guidance_reserve = -0.01"):
        RAMP.replace(guidance_reserve=-0.01)
    with pytest.raises(RemusValueError, match="guidance_reserve = nan"):
        RAMP.replace(guidance_reserve=float("nan"))
    # In a configuration file: degrees, false for none.
    def scenario_of(table):
        return build_config({"scenario": table}, RunConfig(scenario=RAMP)).scenario

    assert scenario_of({"guidance_reserve_deg": 2.0}).guidance_reserve == pytest.approx(math.radians(2.0))
    assert scenario_of({"guidance_reserve_deg": False}).guidance_reserve is None
    with pytest.raises(RemusValueError, match="guidance_reserve_deg = 0"):
        scenario_of({"guidance_reserve_deg": 0.0})
