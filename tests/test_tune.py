"""`remus-jax tune` end to end on a tiny problem: outputs, checkpoints, resume, bad input."""

import csv
import dataclasses
import json

import jax
import numpy as np
import pytest

from experiments.config import RunConfig
from experiments.tune import active_bounds, tune
from experiments.tune_config import TuneConfig, scenario_base, tune_config_from_tables
from remus_jax.scenario import DEPLOYMENT, Scenario
from remus_jax.validation import RemusValueError
from tuning.goals import Goals
from tuning.optimize import Settings

# The deployment scenario, short and coarse: its limits, noise and goals, at a fraction of the cost.

@pytest.fixture(autouse=True)
def _release_compiled_programs():
    """Every tune compiles a few dozen programs: release them after each test, not only after the
    module (see conftest.py), which keeps the process far from the kernel's limit on mappings."""
    yield
    jax.clear_caches()

TINY = TuneConfig(
    run=RunConfig(scenario=DEPLOYMENT.replace(dt=0.1, horizon=240.0, pitch_disturbance_time=60.0,
                                              depth_disturbance_time=120.0)),
    training_samples=12,
    held_out_samples=24,
    settings=Settings(max_iterations=4),
    max_outer=2,
    margin_samples=8,
)


class Killed(Exception):
    pass


def test_tune_writes_results_and_resumes_without_losing_iterations(tmp_path):
    full = tune(tmp_path / "full", TINY)
    assert {"lam", "lam_bar", "objective", "converged", "feasible", "active_bounds", "iterations", "outer",
            "wall_time_s", "train", "held_out", "paper_values", "baseline_pd", "authority", "report"} <= set(full)
    assert full["held_out"]["n"] == 24 and full["held_out"]["objective"] < full["paper_values"]["held_out"]["objective"]
    rows = {row["name"]: row for row in full["constraints"]["goals"]}
    assert set(rows) == {"ms", "phase_margin_deg", "delay_margin_s", "pitch_max_T_Delta", "depth_max_T_Delta",
                         "holdable vehicles that do not settle"}
    for name, row in rows.items():
        if name in full["held_out"]["margins"]:
            assert row["held_out"] == pytest.approx(full["held_out"]["margins"][name])
    assert full["constraints"]["met"] == all(row["met"] for row in rows.values())
    assert full["primal_equivalent_simulations"] == 3 * full["vehicle_simulations"]
    work = full["work"]
    assert work["search"] == full["primal_equivalent_simulations"] and work["search_tangents_per_evaluation"] == 2
    assert work["summaries"] == 3 * (TINY.training_samples + TINY.held_out_samples) and work["decision_report"] == 4
    assert work["total"] == sum(work[key] for key in ("search", "start", "summaries", "decision_report", "figures"))
    report = full["report"]["vehicles"]
    assert set(report) == {"nominal", "worst held-out"} and set(report["nominal"]["steps"]) == {"1 m", "5 m"}
    for name in ("result.json", "history.csv", "convergence.png", "landscape.png", "nominal.png", "report.md",
                 "report.png"):
        assert (tmp_path / "full" / name).exists()
    rows = list(csv.DictReader(open(tmp_path / "full" / "history.csv")))
    assert list(rows[0]) == ["iteration", "loss", "lam", "lam_bar", "grad_norm", "wall_s"]
    assert len(rows) == full["iterations"]

    def kill_after_two(record):
        if record.iteration == 2:
            raise Killed

    with pytest.raises(Killed):
        tune(tmp_path / "killed", TINY, on_iteration=kill_after_two)
    assert len(json.loads((tmp_path / "killed" / "checkpoint.json").read_text())["history"]) == 2
    resumed = tune(tmp_path / "killed", TINY, resume=True)
    np.testing.assert_allclose([r["params"] for r in resumed["outer"]], [r["params"] for r in full["outer"]],
                               rtol=1e-5)
    rows = list(csv.DictReader(open(tmp_path / "killed" / "history.csv")))
    assert [int(r["iteration"]) for r in rows] == list(range(1, resumed["iterations"] + 1))
    assert resumed["iterations"] == full["iterations"]
    assert resumed["lam"] == pytest.approx(full["lam"], rel=1e-5)
    assert resumed["lam_bar"] == pytest.approx(full["lam_bar"], rel=1e-5)

    with pytest.raises(RemusValueError, match="already holds a tuning run; pass --resume"):
        tune(tmp_path / "full", TINY)
    other = dataclasses.replace(TINY, seed=5)
    with pytest.raises(RemusValueError, match="used a different configuration"):
        tune(tmp_path / "full", other, resume=True)
    with pytest.raises(RemusValueError, match="holds no checkpoint"):
        tune(tmp_path / "empty", TINY, resume=True)


@pytest.mark.parametrize(
    "tables, fragment",
    [
        ({"tuning": {"start": [200.0, 15.8]}}, "start lam = 200 is outside its bounds"),
        ({"tuning": {"lower": [5.0, 1.0], "upper": [2.0, 50.0]}}, r"bounds \[5, 2\] are not allowed"),
        ({"tuning": {"aggregate": "median"}}, "unknown aggregate 'median'"),
        ({"tuning": {"weights": {"ise": 1.0, "overshoot": 2.0}}}, "unknown objective term 'overshoot'"),
        ({"tuning": {"weights": {"ise": -1.0}}}, "weight of ise = -1.0 is not allowed"),
        ({"tuning": {"iterations": 3}}, "unknown key 'iterations' in \\[tuning\\]"),
        ({"goals": {"ms": -2}}, "goal ms = -2.0 is not allowed"),
        ({"goals": {"gain": 2}}, "unknown key 'gain' in \\[goals\\]"),
        ({"goals": {"ms": "two"}}, "goals.ms = 'two' must be a number or false"),
        ({"tuning": {"max_outer": 0}}, "max_outer = 0 is not allowed"),
    ],
)
def test_bad_tuning_configuration(tables, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        tune_config_from_tables(tables)


def test_tune_pd_gains(tmp_path):
    config = dataclasses.replace(TINY, controller="pd", settings=Settings(max_iterations=2), max_outer=1)
    result = tune(tmp_path, config)
    assert result["controller"] == "pd" and result["gamma"] < 0 < result["Kp"] and result["tau_d"] > 0
    assert "baseline_h2" in result and result["paper_values"]["Kp"] == pytest.approx(0.21)
    assert result["paper_values"]["derivative"] == "rate"
    header = open(tmp_path / "history.csv").readline().strip()
    assert header == "iteration,loss,Kp,tau_d,minus_gamma,grad_norm,wall_s"
    with pytest.raises(RemusValueError, match="pd tunes Kp, tau_d, minus_gamma; lower, upper and start need 3 entries"):
        dataclasses.replace(TINY, controller="pd", start=(10.2, 15.8))


def test_paper_grid_steps_to_robust_stability_and_resumes(tmp_path):
    # The paper's scenario (no limits), started just below the step where the depth loop becomes robustly
    # stable, so the test takes few steps.
    config = dataclasses.replace(TINY, run=RunConfig(scenario=Scenario(
        dt=0.1, horizon=400.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0)),
        search="paper-grid", lower=(0.1, 0.33), start=(0.1, 0.33))
    full = tune(tmp_path / "full", config)
    assert full["method"] == "paper-grid" and full["converged"]
    assert full["vehicle_simulations"] == full["iterations"] * config.training_samples
    assert full["lam"] == pytest.approx(0.1) and full["lam_bar"] > 0.33
    # Each step raises lambda-bar by 0.01 tau = 0.004 s while the depth loop fails.
    assert full["lam_bar"] == pytest.approx(0.33 + 0.004 * (full["iterations"] - 1), abs=1e-9)
    assert full["train"]["robust"]["depth_max_T_Delta"] < 1 and full["train"]["stable_fraction"] == 1
    rows = list(csv.DictReader(open(tmp_path / "full" / "history.csv")))
    assert len(rows) == full["iterations"] >= 3
    assert float(rows[-1]["lam_bar"]) == pytest.approx(full["lam_bar"])

    def kill_after_two(record):
        if record.iteration == 2:
            raise Killed

    with pytest.raises(Killed):
        tune(tmp_path / "killed", config, on_iteration=kill_after_two)
    resumed = tune(tmp_path / "killed", config, resume=True)
    assert resumed["iterations"] == full["iterations"] and resumed["lam_bar"] == pytest.approx(full["lam_bar"])
    with pytest.raises(RemusValueError, match="used a different configuration"):
        tune(tmp_path / "full", dataclasses.replace(config, search="gradient"), resume=True)


def test_a_tighter_goal_is_met_on_the_returned_point(tmp_path):
    # An Ms goal 10% below where the default run ends: the returned point meets it on the training set.
    # (An impossible goal, and the exit status it gives, are tested through the CLI in test_cli.py.)
    default = tune(tmp_path / "default", TINY)
    bound = 0.9 * {row["name"]: row for row in default["constraints"]["goals"]}["ms"]["train"]
    tight = tune(tmp_path / "tight", dataclasses.replace(TINY, goals=Goals(ms=bound), max_outer=4))
    assert tight["feasible"] and tight["violation"] <= 0
    ms = {row["name"]: row for row in tight["constraints"]["goals"]}["ms"]
    assert ms["bound"] == pytest.approx(bound) and ms["train"] <= bound
    # The goal was active: its multiplier is positive.
    assert tight["outer"][-1]["multipliers"][0] > 0


def test_a_point_on_the_box_says_which_bound_is_active():
    assert active_bounds(TINY, (0.1, 15.8)) == ["lam at its lower bound 0.1"]
    assert active_bounds(TINY, (10.2, 100.0)) == ["lam_bar at its upper bound 100"]
    assert active_bounds(TINY, (10.2, 15.8)) == []


def test_paper_scenario_counts_and_excludes_the_vehicles_no_fin_can_hold(tmp_path):
    paper = scenario_base("paper")
    config = dataclasses.replace(TINY, run=dataclasses.replace(paper.run, scenario=paper.run.scenario.replace(
        dt=0.1, horizon=400.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0)),
        training_samples=200, held_out_samples=200, scenario_name="paper", objective=paper.objective,
        settings=Settings(max_iterations=1), max_outer=1)
    result = tune(tmp_path, config)
    authority = result["authority"]["held_out"]
    assert authority["assessed"] and 0 < authority["unholdable"] < 20
    assert authority["steady_fin_max_deg"] > 13.6 > 0
    assert result["held_out"]["n_unstable"] >= authority["unholdable"]


def test_paper_grid_is_for_the_h2_knobs_only():
    with pytest.raises(RemusValueError, match="cannot tune controller 'pd'"):
        tune_config_from_tables({"tuning": {"method": "paper-grid", "controller": "pd"}})
    with pytest.raises(RemusValueError, match="unknown method 'newton'; valid methods are lbfgs, adam, paper-grid"):
        tune_config_from_tables({"tuning": {"method": "newton"}})
    assert tune_config_from_tables({"tuning": {"method": "paper-grid"}}).method == "paper-grid"
    assert tune_config_from_tables({"tuning": {"method": "adam"}}).settings.method == "adam"


def test_a_6dof_tune_with_goals_finishes_on_two_host_devices(tmp_path):
    """The 6-DOF fleet with the Ms goal on: XLA:CPU deadlocks in its all-reduce when that search runs
    sharded over host devices (every thread asleep, no error), so the search runs on one device
    (`experiments.tune.search_fleet`). Four vehicles, one iteration: it must end, met or not."""
    import os
    import subprocess
    import sys

    config = tmp_path / "tiny.toml"
    config.write_text("[scenario]\ndt = 0.1\nhorizon = 100.0\npitch_disturbance_time = 40.0\n"
                      "depth_disturbance_time = 70.0\nreference_rate = 0.05\nnoise_depth = 0.0\n"
                      "noise_pitch_deg = 0.0\nnoise_rate_deg_s = 0.0\n\n[tuning]\ntraining_samples = 4\n"
                      "held_out_samples = 4\nmax_iterations = 1\nmax_outer = 1\nmargin_samples = 4\n")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", REMUS_JAX_CACHE="")
    done = subprocess.run([sys.executable, "-m", "experiments.cli", "tune", "--plant", "nonlinear", "--controller",
                           "h2_heave", "--config", str(config), "--out", str(tmp_path / "out"), "--rerun", "off"],
                          env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode in (0, 3), done.stderr[-2000:]
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    assert result["constraints"]["goals"][0]["name"] == "ms"
