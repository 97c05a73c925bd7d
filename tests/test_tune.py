"""`remus-jax tune` end to end on a tiny problem: outputs, checkpoints, resume, bad input."""

import csv
import dataclasses
import json

import pytest

from experiments.config import RunConfig
from experiments.tune import TuneConfig, tune, tune_config_from_tables
from remus_jax.scenario import Scenario
from remus_jax.validation import RemusValueError
from tuning.optimize import Settings

TINY = TuneConfig(
    run=RunConfig(scenario=Scenario(dt=0.1, horizon=300.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0)),
    training_samples=12,
    held_out_samples=24,
    settings=Settings(max_iterations=4),
)


class Killed(Exception):
    pass


def test_tune_writes_results_and_resumes_without_losing_iterations(tmp_path):
    full = tune(tmp_path / "full", TINY)
    assert {"lam", "lam_bar", "objective", "converged", "iterations", "wall_time_s", "train", "held_out",
            "paper_values", "baseline_pd"} <= set(full)
    assert full["held_out"]["n"] == 24 and full["held_out"]["objective"] < full["paper_values"]["held_out"]["objective"]
    constraints = full["constraints"]
    assert constraints["met"] == (constraints["train"]["all_stable"] and constraints["held_out"]["all_stable"]
                                  and full["held_out"]["robust"]["depth_max_T_Delta"] < 1
                                  and full["held_out"]["robust"]["pitch_max_T_Delta"] < 1
                                  and full["train"]["robust"]["depth_max_T_Delta"] < 1
                                  and full["train"]["robust"]["pitch_max_T_Delta"] < 1)
    for name in ("result.json", "history.csv", "convergence.png", "landscape.png", "nominal.png"):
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
    ],
)
def test_bad_tuning_configuration(tables, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        tune_config_from_tables(tables)


def test_tune_pd_gains(tmp_path):
    config = dataclasses.replace(TINY, controller="pd", settings=Settings(max_iterations=2))
    result = tune(tmp_path, config)
    assert result["controller"] == "pd" and result["gamma"] < 0 < result["Kp"] and result["tau_d"] > 0
    assert "baseline_h2" in result and result["paper_values"]["Kp"] == pytest.approx(0.21)
    header = open(tmp_path / "history.csv").readline().strip()
    assert header == "iteration,loss,Kp,tau_d,minus_gamma,grad_norm,wall_s"
    with pytest.raises(RemusValueError, match="pd tunes Kp, tau_d, minus_gamma; lower, upper and start need 3 entries"):
        dataclasses.replace(TINY, controller="pd", start=(10.2, 15.8))


def test_paper_grid_steps_to_robust_stability_and_resumes(tmp_path):
    # Start just below the step where the depth loop becomes robustly stable, so the test takes few steps.
    config = dataclasses.replace(TINY, search="paper-grid", lower=(0.1, 0.33), start=(0.1, 0.33))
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


def test_constraint_report_flags_a_margin_past_the_bound():
    from experiments.tune import constraint_report

    fleet = {"stable_fraction": 1.0, "robust": {"pitch_max_T_Delta": 0.55, "depth_max_T_Delta": 1.06}}
    report = constraint_report({"train": fleet, "held_out": dict(fleet, stable_fraction=0.99)}, 1.0)
    assert not report["met"]
    assert report["train"] == {"all_stable": True, "robust_margins_below_bound": False}
    assert report["held_out"] == {"all_stable": False, "robust_margins_below_bound": False}


def test_paper_grid_is_for_the_h2_knobs_only():
    with pytest.raises(RemusValueError, match="cannot tune controller 'pd'"):
        tune_config_from_tables({"tuning": {"method": "paper-grid", "controller": "pd"}})
    with pytest.raises(RemusValueError, match="unknown method 'newton'; valid methods are lbfgs, adam, paper-grid"):
        tune_config_from_tables({"tuning": {"method": "newton"}})
    assert tune_config_from_tables({"tuning": {"method": "paper-grid"}}).method == "paper-grid"
    assert tune_config_from_tables({"tuning": {"method": "adam"}}).settings.method == "adam"
