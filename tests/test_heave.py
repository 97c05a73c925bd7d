"""The heave-aware H2 cascade and the closed loop's spectral radius, against python-control and the 6-DOF vehicle."""

import json
from pathlib import Path

import control as ct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax.analysis.closed_loop import closed_loop_matrix, largest_delay, spectral_radius
from remus_jax.plants.linear import depth_plane_model
from remus_jax.linalg import zoh
from remus_jax.controllers.h2 import h2_cascade
from remus_jax.controllers.pd import pd_cascade
from remus_jax.costs import is_stable, trajectory_costs
from remus_jax.controllers.heave import h2_heave_cascade
from remus_jax.plants.heave import heave_fleet, heave_model, prestero_heave_model
from remus_jax.plants.linear import open_loop_poles
from remus_jax.analysis.margins import fleet_margins, fleet_plant_margins
from remus_jax.plants.flying import SixDofPlant, fly
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.scenario import PITCH_COMMAND_LIMIT, REMUS_FIN_LIMIT, Scenario
from remus_jax.simulate import rollout_jit, vehicle_delay_line
from remus_jax.uncertainty import PAPER_UNCERTAINTY, corner_vehicles, sample_vehicles
from tuning.start import REFINED_POINTS, stabilising_start
from tuning.objective import Box
from remus_jax.controllers.families import FAMILIES
from tuning.problem import Problem, tuning_problem

DT = 0.05
STEPS = 8  # tau = 0.4 s
RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
FLOWN = (1.0, 10.0, 1.5)
"""lambda, lambda-bar, k_q of a heave-aware cascade that flies the nominal 6-DOF vehicle."""


@pytest.fixture(scope="module")
def nominal():
    vehicle = fly(REMUS_NOMINAL, SixDofPlant(), fin_limit=REMUS_FIN_LIMIT)
    return vehicle, heave_model(vehicle)


def python_control_radius(plant, cascade, dt, steps):
    """The loop's spectral radius from python-control: ZOH plant, delay, both controllers, interconnected."""
    Phi, Gamma = (np.asarray(m, float) for m in zoh(jnp.asarray(plant.A), jnp.asarray(plant.B), dt))
    n = Phi.shape[0]
    outputs = np.zeros((3, n))
    outputs[0, plant.z], outputs[1, plant.theta], outputs[2, plant.q] = 1.0, 1.0, 1.0
    P = ct.ss(Phi, Gamma[:, None], outputs, np.zeros((3, 1)), dt, inputs=["ua"], outputs=["z", "theta", "q"])
    shift = np.eye(steps, k=-1)
    line = ct.ss(shift, np.eye(steps)[:, :1], np.eye(steps)[-1:], [[0.0]], dt, inputs=["u"], outputs=["ua"])

    def controller(part, inputs, output):
        A, B, C, D = (np.asarray(m, float) for m in (part.A, part.B, part.C, part.D))
        return ct.ss(A, B, C[None, :], D[None, :], dt, inputs=inputs, outputs=[output])

    depth = controller(cascade.depth, ["ez", "zr"], "thd")
    pitch = controller(cascade.pitch, ["e", "r"], "u")
    gain = lambda k, i, o: ct.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[k]], dt,  # noqa: E731
                                 inputs=[i], outputs=[o])
    error = ct.summing_junction(inputs=["thd", "-theta", "ref"], output="e", dt=dt)
    loop = ct.interconnect([P, line, depth, pitch, error, gain(-1.0, "z", "ez"), gain(-float(plant.U), "theta", "zr"),
                            gain(1.0, "q", "r")], inplist=["ref"], outlist=["z"])
    return float(np.max(np.abs(loop.poles())))


@pytest.mark.slow
def test_spectral_radius_matches_python_control_on_both_models(nominal):
    _, four = nominal
    three = depth_plane_model(REMUS_NOMINAL)
    cases = [(three, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT)), (four, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT)),
             (four, h2_heave_cascade(four, REMUS_NOMINAL, *FLOWN, DT))]
    for plant, cascade in cases:
        ours = spectral_radius(closed_loop_matrix(plant, cascade, DT, STEPS))
        assert ours == pytest.approx(python_control_radius(plant, cascade, DT, STEPS), abs=1e-9)


@pytest.mark.parametrize("folder", [pytest.param("sixdof-h2_heave", marks=pytest.mark.slow), "sixdof-pd"])
def test_the_recorded_6dof_tunes_hold_the_4_state_model_as_python_control_finds(nominal, folder):
    """The knobs `remus-jax tune --plant nonlinear` recorded (benchmarks/results/tuning): the closed loop on
    the nominal vehicle's 4-state model is stable at tau = 0.4 s, by our matrix and by python-control's
    interconnection alike, and stays stable up to the largest delay recorded in steps.json."""
    _, four = nominal
    result = json.loads((RESULTS / "tuning" / folder / "result.json").read_text())
    if "k_q" in result:
        cascade, name = h2_heave_cascade(four, REMUS_NOMINAL, result["lam"], result["lam_bar"], result["k_q"], DT), \
            "H2 heave"
    else:
        cascade, name = pd_cascade(DT, result["Kp"], result["tau_d"], result["gamma"], derivative="rate"), "PD rate"
    ours = spectral_radius(closed_loop_matrix(four, cascade, DT, STEPS))
    assert ours < 1.0
    assert ours == pytest.approx(python_control_radius(four, cascade, DT, STEPS), abs=1e-9)
    recorded = json.loads((RESULTS / "steps" / "steps.json").read_text())
    # steps.json ran at the knobs to 4 digits (as `remus-jax steps` takes them from tuning_results.py).
    assert recorded["linearised"][name]["four_state_spectral_radius"] == pytest.approx(ours, abs=1e-5)
    largest = largest_delay(four, cascade, DT, 2.0)
    assert largest >= 0.4 and largest == pytest.approx(recorded["linearised"][name]["four_state_largest_delay_s"])
    # One step more and python-control's loop is unstable too.
    assert python_control_radius(four, cascade, DT, int(round(largest / DT)) + 1) >= 1.0


def test_the_4_state_models_are_unstable_and_the_paper_cascade_cannot_hold_them(nominal):
    _, four = nominal
    for plant in (four, prestero_heave_model()):
        assert np.max(open_loop_poles(plant).real) > 0.1  # the Munk moment's pitch-heave divergence
        augmented = open_loop_poles(plant, 1.5)
        # The pitch-rate SAS alone stabilises it (all but the depth integrator's pole at 0).
        assert np.max(augmented.real[np.abs(augmented) > 1e-9]) < 0
    paper = spectral_radius(closed_loop_matrix(four, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT), DT, STEPS))
    heave = spectral_radius(closed_loop_matrix(four, h2_heave_cascade(four, REMUS_NOMINAL, *FLOWN, DT), DT, STEPS))
    assert paper > 1.0 > heave


def test_without_heave_and_sas_the_design_is_the_papers_cascade_exactly():
    three = depth_plane_model(REMUS_NOMINAL)
    ours = h2_heave_cascade(three, REMUS_NOMINAL, 10.2, 15.8, 0.0, DT)
    paper = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT)
    for mine, theirs in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(paper)):
        np.testing.assert_allclose(np.asarray(mine), np.asarray(theirs), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_margins_of_a_linear_plant_are_the_depth_plane_margins_on_the_3_state_model():
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 6)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT)
    plants = jax.vmap(depth_plane_model)(vehicles)
    for ours, reference in zip(fleet_plant_margins(plants, vehicles.tau, cascade, DT),
                               fleet_margins(vehicles, cascade, DT)):
        np.testing.assert_allclose(np.asarray(ours), np.asarray(reference), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("step_m", [1.0, pytest.param(5.0, marks=pytest.mark.slow)])
def test_the_heave_aware_cascade_flies_the_6dof_vehicle_with_the_fin_limit(nominal, step_m):
    vehicle, four = nominal
    scenario = Scenario(dt=DT, horizon=400.0, reference_depth=step_m, pitch_disturbance=0.0, depth_disturbance=0.0,
                        fin_limit=REMUS_FIN_LIMIT, pitch_command_limit=PITCH_COMMAND_LIMIT)
    cascade = h2_heave_cascade(four, REMUS_NOMINAL, *FLOWN, DT)
    trajectory = rollout_jit(vehicle, cascade, scenario, vehicle_delay_line(REMUS_NOMINAL, scenario))
    costs = trajectory_costs(trajectory, scenario)
    assert bool(is_stable(costs)) and float(costs.tail_spread) < 0.01
    assert abs(float(trajectory.z[-1]) - step_m) < 0.01
    assert float(np.max(np.abs(np.asarray(trajectory.delta_s)))) <= REMUS_FIN_LIMIT + 1e-9
    # The paper's own cascade, without the SAS, does not fly it.
    paper = rollout_jit(vehicle, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DT), scenario,
                        vehicle_delay_line(REMUS_NOMINAL, scenario))
    assert not bool(is_stable(trajectory_costs(paper, scenario)))


@pytest.mark.slow
def test_the_stabilising_sweep_finds_a_start_stable_on_every_model(nominal):
    vehicle, four = nominal
    problem = Problem(FAMILIES["h2_heave"], REMUS_NOMINAL, four)
    plants = jax.tree_util.tree_map(lambda leaf: np.stack([np.asarray(leaf)] * 2), four)
    start = stabilising_start(problem, plants, np.full(2, 0.4), DT, Box((0.1, 0.1, 0.2), (100.0, 100.0, 5.0)),
                              points=3)
    assert start.worst_radius < 1.0 and start.stable_points >= 1 and start.points == 27


@pytest.mark.slow
def test_a_sweep_with_no_stable_point_is_refined_once():
    # The rate-PD's loop gains over their default box on the 4-state models of the uncertainty box's 16
    # corners: none of the coarse grid's 125 points is stable on all of them; the refined grid's 729 hold some.
    plants = heave_fleet(fly(corner_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL)))
    box = Box((0.01, 0.01, 0.001), (1.0, 30.0, 10.0), tuning_problem("pd", REMUS_NOMINAL).log_scaled)
    start = stabilising_start(tuning_problem("pd", REMUS_NOMINAL), plants, np.full(16, 0.4), DT, box)
    assert start.points == REFINED_POINTS**3 and start.stable_points >= 1 and start.worst_radius < 1.0
    coarse = stabilising_start(tuning_problem("pd", REMUS_NOMINAL), plants, np.full(16, 0.4), DT, box, points=REFINED_POINTS)
    assert coarse.ranked == start.ranked


@pytest.mark.slow
def test_the_decision_report_of_a_6dof_tune_takes_its_margins_on_the_full_linearisation(tmp_path, nominal):
    from experiments.config import RunConfig
    from experiments.tune.decision import decision_report
    from remus_jax.plants.flight_model import flight_model
    from remus_jax.analysis.frequency import margin_omega
    from remus_jax.analysis.margins import plant_margins, vehicle_margins
    from remus_jax.analysis.loop_gain import controller_responses
    from remus_jax.plants.flying import fly

    _, four = nominal
    cascade = h2_heave_cascade(four, REMUS_NOMINAL, *FLOWN, DT)
    run = RunConfig(scenario=Scenario(dt=DT, fin_limit=REMUS_FIN_LIMIT, reference_rate=0.05), plant=SixDofPlant())
    report = decision_report(tmp_path, run, cascade, {"nominal": REMUS_NOMINAL}, title="6-DOF")
    responses = controller_responses(cascade, DT, margin_omega(DT))
    full = plant_margins(flight_model(fly(REMUS_NOMINAL, fin_limit=REMUS_FIN_LIMIT)), 0.4, responses).ms
    three_state = vehicle_margins(REMUS_NOMINAL, responses).ms
    assert report["vehicles"]["nominal"]["margins"]["ms"] == pytest.approx(float(full), rel=1e-6)
    assert abs(float(full) - float(three_state)) > 1.0
    assert report["vehicles"]["nominal"]["steps"]["1 m"]["settling_time_s"] is not None


def test_a_loop_that_is_not_finite_decays_at_a_growing_rate_and_does_not_hang():
    # A design that fails under a trace (here a NaN knob) gives a NaN one-step map, which numpy's eigenvalue
    # routine refuses (and LAPACK's can hang on, jax-ml/jax#18226). The decay-rate goal counts it as growing.
    from remus_jax.analysis.closed_loop import NOT_FINITE_RADIUS, decay_rate
    from remus_jax.controllers.h2 import h2_cascade
    from remus_jax.plants.linear import depth_plane_model

    plant = depth_plane_model(REMUS_NOMINAL)
    rate = jax.jit(lambda lam: decay_rate(plant, h2_cascade(REMUS_NOMINAL, lam, 15.8, DT), DT, 8))
    assert float(rate(jnp.nan)) == pytest.approx(-np.log(NOT_FINITE_RADIUS) / DT)
    assert float(rate(10.2)) > 0  # the paper's loop, unchanged
