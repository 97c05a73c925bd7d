"""The decision report's judgement of a tuned point on the built-in plant it was not tuned on
(`experiments.other_models`): stability by the spectral radius, checked against a simulation, and margins
that agree with the depth-plane margins of `remus_jax.analysis.margins`."""

import jax
import numpy as np
import pytest

from experiments.config import RunConfig
from experiments.other_models import judged_elsewhere, verdict_lines
from remus_jax import REMUS_NOMINAL, Scenario, h2_cascade, simulate
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.margins import vehicle_margins
from remus_jax.analysis.loop_gain import controller_responses
from remus_jax.controllers.pd import gains_cascade
from remus_jax.plants.flying import SixDofPlant
from remus_jax.scenario import DEPLOYMENT

SIXDOF_RUN = RunConfig(scenario=DEPLOYMENT, plant=SixDofPlant())
"""A 6-DOF run: its other built-in plant is the paper's depth-plane model."""


def test_a_point_that_holds_the_other_model_reports_the_margins_of_that_model():
    jax.config.update("jax_enable_x64", True)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, DEPLOYMENT.dt)
    row = judged_elsewhere(SIXDOF_RUN, cascade, {"nominal": REMUS_NOMINAL})["linear"]["nominal"]
    assert row["stable"] and row["spectral_radius"] < 1
    # The same loop's margins by the depth-plane formula (its own plant response, the open-loop-stable form).
    direct = vehicle_margins(REMUS_NOMINAL, controller_responses(cascade, DEPLOYMENT.dt, margin_omega(DEPLOYMENT.dt)))
    for name in ("ms", "phase_margin_deg", "delay_margin_s", "gain_margin", "disk_margin"):
        assert row["margins"][name] == pytest.approx(float(getattr(direct, name)), rel=1e-6), name
    assert "loop is stable: Ms" in verdict_lines({"linear": {"nominal": row}})[0]


def test_a_point_that_does_not_hold_the_other_model_says_so_and_a_simulation_agrees():
    jax.config.update("jax_enable_x64", True)
    # The default 6-DOF tune's rate-PD (benchmarks/results/tune_time.json) on the paper's model: the flown loop
    # turns a 1 m step into an oscillation of kilometres.
    cascade = gains_cascade(0.0919, 1.052, 0.0514)
    row = judged_elsewhere(SIXDOF_RUN, cascade, {"nominal": REMUS_NOMINAL})["linear"]["nominal"]
    assert not row["stable"] and row["margins"] is None and "unstable (spectral radius 1.0" in row["why"]
    line = verdict_lines({"linear": {"nominal": row}})[0]
    assert line.startswith("On the paper's depth-plane model (eq. 8), the tuned point does NOT hold the nominal")
    scenario = Scenario(dt=DEPLOYMENT.dt, horizon=600.0, pitch_disturbance=0.0, depth_disturbance=0.0)
    assert np.max(np.abs(np.asarray(simulate(REMUS_NOMINAL, cascade, scenario).z))) > 100.0


def test_a_delay_of_no_whole_steps_is_reported_not_judged():
    row = judged_elsewhere(SIXDOF_RUN, gains_cascade(0.0919, 1.052, 0.0514),
                           {"odd": REMUS_NOMINAL.replace(tau=0.43)})["linear"]["odd"]
    assert not row["stable"] and "not a whole number of steps" in row["why"]
