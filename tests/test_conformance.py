"""The interfaces as a specification: every run plant (`PLANTS`, a user's model, a set of models) and every
controller family (`FAMILIES`) goes through the same checks. A new plant or family that passes them plugs into
the tune, the batch and the reports."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import jax
import numpy as np
import pytest

from experiments.model_files import load_model
from remus_jax.analysis.frequency import margin_omega, tuning_omega
from remus_jax.analysis.margins import Margins
from remus_jax.analysis.loop_gain import controller_responses
from remus_jax.controllers.cascade import Cascade
from remus_jax.controllers.families import FAMILIES, TUNABLE
from remus_jax.controllers.pd import gains_cascade
from remus_jax.fleet import evaluate_fleet
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.plants.flying import SixDofPlant
from remus_jax.plants.model_set import Member, ModelSet
from remus_jax.plants.run_plant import DEPTH_PLANE, PLANTS
from remus_jax.plants.tune_defaults import TuneDefaults
from remus_jax.scenario import DEPLOYMENT
from remus_jax.simulate import simulate
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread, sample_vehicles, take
from tuning.goals import GOAL_NAMES, MEASURES, Goals
from tuning.objective import Box
from tuning.problem import goal_function, tuning_problem

DT = 0.05
SCENARIO = DEPLOYMENT.noise_free().replace(horizon=40.0, reference_depth=1.0, pitch_disturbance_time=20.0,
                                            depth_disturbance_time=30.0)
"""A short deployment run: its fin, rate and pitch limits, no noise."""
CRUISE = Path(__file__).resolve().parents[1] / "models" / "cruise_1p54.toml"
COUNT = 4


def run_plants():
    cruise = load_model(CRUISE)
    return {
        "linear": DEPTH_PLANE,
        "nonlinear": SixDofPlant(),
        "model": cruise,
        "set": ModelSet((Member("paper", DEPTH_PLANE, tuple(PAPER_UNCERTAINTY.items())),
                         Member("cruise", cruise, (("M_ds", Spread(0.2)),)))),
    }


PLANT_CASES = run_plants()
CASCADE = gains_cascade(0.0919, 1.052, 0.0514)
"""The rate-PD of the 6-DOF tune. The h2_heave family, designed on the 6-DOF model (about 12 s), builds in the slow
suite."""


def test_every_registered_plant_is_among_the_cases():
    assert {cls.name for cls in map(type, PLANT_CASES.values())} >= set(PLANTS)


@functools.cache
def flown_case(name: str):
    """A plant, a few vehicles of its set and those vehicles as it flies them."""
    plant = PLANT_CASES[name]
    uncertainty = plant.fleet_uncertainty(PAPER_UNCERTAINTY)
    vehicles = sample_vehicles(uncertainty, REMUS_NOMINAL, jax.random.key(3), COUNT)
    return plant, vehicles, plant.fly(vehicles, fin_limit=SCENARIO.fin_limit)


@pytest.fixture(params=list(PLANT_CASES))
def flown(request):
    return flown_case(request.param)


HEAVY = [pytest.param(name, marks=pytest.mark.slow) if name == "nonlinear" else name for name in PLANT_CASES]
"""The cases of the checks that compile the 6-DOF linearisation's margins (about 15 s): the 6-DOF one is slow."""


@pytest.mark.xdist_group("conformance")
def test_a_plant_declares_what_a_run_asks(flown):
    plant, _, _ = flown
    assert plant.name in PLANTS or plant.name in ("model", "set")
    assert isinstance(plant.title, str) and plant.title
    assert set(plant.measures) <= set(MEASURES) and "classical" in plant.measures
    assert isinstance(plant.sweeps_start, bool) and isinstance(plant.shards_with_goals, bool)
    assert isinstance(plant.margin_samples, int) and plant.margin_samples > 0
    assert isinstance(plant.corner_copies, int) and plant.corner_copies >= 1
    defaults = plant.tune_defaults
    assert isinstance(defaults, TuneDefaults)
    assert defaults.controller is None or defaults.controller in TUNABLE
    assert {name for name, _ in defaults.goals} <= set(GOAL_NAMES)
    json.dumps(plant.describe())
    plant.check_delay(0.4, DT)


@pytest.mark.xdist_group("conformance")
def test_a_plant_flies_a_fleet_and_groups_it(flown):
    plant, vehicles, simulated = flown
    costs = evaluate_fleet(simulated, CASCADE, SCENARIO)
    assert costs["stable"].shape == (COUNT,) and np.all(np.isfinite(costs["ise"]))
    holds = plant.holdable(simulated, SCENARIO)
    assert holds is None or (holds.shape == (COUNT,) and holds.dtype == bool)
    assert isinstance(plant.authority(simulated, SCENARIO), dict)
    groups = plant.groups(COUNT)
    if groups:
        assert np.array_equal(np.sort(np.concatenate(list(groups.values()))), np.arange(COUNT))
    trajectory = simulate(take(simulated, 0), CASCADE, SCENARIO)
    assert np.all(np.isfinite(np.asarray(trajectory.z)))


@pytest.mark.xdist_group("conformance")
@pytest.mark.parametrize("name", HEAVY)
def test_a_plant_judges_its_loops_the_same_by_fleet_and_by_vehicle(name):
    plant, vehicles, simulated = flown_case(name)
    margins = plant.margins(simulated, CASCADE, DT)
    assert isinstance(margins, Margins) and np.shape(margins.ms) == (COUNT,)
    responses = controller_responses(CASCADE, DT, margin_omega(DT))
    one = plant.vehicle_margins(take(vehicles, 1), take(simulated, 1), responses)
    for name in ("ms", "phase_margin_deg", "delay_margin_s", "disk_margin"):
        np.testing.assert_allclose(float(getattr(one, name)), float(np.asarray(getattr(margins, name))[1]),
                                   rtol=1e-5, err_msg=name)
    radii = plant.loop_radii(simulated, CASCADE, DT, 8)
    assert radii.shape == (COUNT,) and np.all(radii > 0) and np.all(np.isfinite(radii))


@pytest.mark.xdist_group("conformance")
@pytest.mark.parametrize("name", HEAVY)
def test_a_plants_goal_models_give_every_goal_it_measures(name):
    plant, vehicles, simulated = flown_case(name)
    problem = tuning_problem("pd", REMUS_NOMINAL, SixDofPlant().design_model)
    goals = Goals(decay_rate_per_s=0.015 if "decay" in plant.measures else None)
    for measure in MEASURES:
        goals = goals if measure in plant.measures else goals.without(measure)
    models = plant.goal_models(vehicles, simulated, DT)
    values = goal_function(problem, models, DT, goals, tuning_omega())(problem.encode((0.0919, 1.052, 0.0514)))
    assert values.shape == (len(goals.active),) and np.all(np.isfinite(np.asarray(values)))


@pytest.mark.slow
def test_a_plant_hands_out_a_heave_design_model_of_the_design_vehicle():
    # What a heave-aware family designs on (h2_heave): the design vehicle trimmed as a 6-DOF one, 4 states
    # (w, q, z, theta), open-loop unstable in pitch and heave (the Munk moment); the plants without 6-DOF settings
    # of their own take the default ones.
    models = {name: plant.design_model(REMUS_NOMINAL) for name, plant in PLANT_CASES.items()}
    for name, model in models.items():
        assert np.shape(model.A) == (4, 4) and np.shape(model.B) == (4,), name
        assert np.max(np.linalg.eigvals(np.asarray(model.A)).real) > 0, name
        np.testing.assert_allclose(model.A, models["nonlinear"].A, rtol=1e-12, err_msg=name)


@pytest.mark.parametrize("name", [pytest.param(name, marks=pytest.mark.slow) if name == "h2_heave" else name
                                  for name in FAMILIES])
def test_a_family_builds_at_its_defaults_and_flies(name):
    found = FAMILIES[name]
    for knob in found.knobs:
        knob.check(knob.default)
    cascade = found.build(found.defaults(), REMUS_NOMINAL, DT, SixDofPlant().design_model, True)
    assert isinstance(cascade, Cascade)
    trajectory = simulate(REMUS_NOMINAL, cascade, SCENARIO)
    assert np.all(np.isfinite(np.asarray(trajectory.delta_s)))


@pytest.mark.parametrize("name", [pytest.param(name, marks=pytest.mark.slow) if name == "h2_heave" else name
                                  for name in TUNABLE])
def test_a_tunable_family_has_a_valid_box_and_its_start_builds(name):
    search = FAMILIES[name].search
    sizes = {len(search.names), len(search.log_scaled), len(search.lower), len(search.upper), len(search.start)}
    assert sizes == {len(search.names)}
    box = Box(search.lower, search.upper, search.log_scaled)
    box.check(search.start, search.names)
    assert all(low < high for low, high in zip(search.lower, search.upper))
    assert all(low > 0 for low, log in zip(search.lower, search.log_scaled) if log)
    assert search.plants is None or set(search.plants) <= set(PLANTS)
    problem = tuning_problem(name, REMUS_NOMINAL, SixDofPlant().design_model)
    point = problem.encode(search.start)
    assert np.all(np.isfinite(np.asarray(point)))
    np.testing.assert_allclose(problem.decode(point), search.start, rtol=1e-5)
    cascade = problem.cascade(point, DT)
    assert isinstance(cascade, Cascade)
    assert all(math.isfinite(float(leaf)) for leaf in jax.tree_util.tree_leaves(cascade) if np.ndim(leaf) == 0)
