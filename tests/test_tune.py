"""`remus-jax tune` on a tiny problem: bad input, and, in the slow suite, the outputs of one run (the session's
`tiny_tune`), resume, the PD and paper-grid searches and the goals end to end."""

import csv
import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.tune.checkpoints import load_checkpoint, load_optimizer_state, restored, save_checkpoint, write_history
from experiments.config import RunConfig
from experiments.tune.pipeline import active_bounds, tune
from experiments.tune.fleet import authority_report, sample_fleet
from experiments.tune.config import scenario_base, tune_config_from_tables
from experiments.tune.reporting import Reporting
from remus_jax.plants.authority import steady_fin
from remus_jax.plants.tune_defaults import DEPTH_PLANE_TUNE, SIXDOF_TUNE
from remus_jax.scenario import Scenario
from remus_jax.validation import RemusValueError
from tiny import TINY, quick
from tuning.goals import Goals
from tuning.optimize import Iteration, Settings, initial_state

class Killed(Exception):
    pass


@pytest.mark.slow
def test_tune_writes_every_result(tiny_tune):
    folder, full, _ = tiny_tune
    assert {"lam", "lam_bar", "objective", "converged", "feasible", "active_bounds", "iterations", "outer",
            "wall_time_s", "train", "held_out", "paper_values", "baseline_pd", "authority", "report",
            "stages"} <= set(full)
    assert full["held_out"]["n"] == TINY.held_out_samples and full["held_out"]["objective"] < full["paper_values"]["held_out"]["objective"]
    rows = {row["name"]: row for row in full["constraints"]["goals"]}
    assert set(rows) == {"ms", "phase_margin_deg", "delay_margin_s", "pitch_max_T_Delta", "depth_max_T_Delta",
                         "holdable vehicles that do not settle", "vehicles losing their depth under noise"}
    for name, row in rows.items():
        if name in full["held_out"]["margins"]:
            assert row["held_out"] == pytest.approx(full["held_out"]["margins"][name])
    assert full["constraints"]["met"] == all(row["met"] for row in rows.values())
    assert full["primal_equivalent_simulations"] == 3 * full["vehicle_simulations"]
    work = full["work"]
    assert work["search"] == full["primal_equivalent_simulations"] and work["search_tangents_per_evaluation"] == 2
    assert work["summaries"] == 3 * (TINY.training_samples + TINY.held_out_samples) and work["decision_report"] == 4
    # The 3 x 3 landscape over the first 4 training vehicles, and the two nominal runs.
    assert work["figures"] == 3 * 3 * 4 + 2
    assert work["total"] == sum(work[key] for key in ("search", "start", "summaries", "decision_report", "figures"))
    report = full["report"]["vehicles"]
    assert set(report) == {"nominal", "worst held-out"} and set(report["nominal"]["steps"]) == {"1 m", "5 m"}
    for name in ("result.json", "history.csv", "convergence.png", "landscape.png", "nominal.png", "report.md",
                 "report.png", "controller.png"):
        assert (folder / name).exists()
    law = full["controller_state_space"]
    assert law["dt"] == TINY.run.scenario.dt and len(law["inputs"]) == 3 and np.shape(law["A"]) == (5, 5)
    assert "## The controller" in (folder / "report.md").read_text()
    rows = list(csv.DictReader(open(folder / "history.csv")))
    assert list(rows[0]) == ["iteration", "loss", "lam", "lam_bar", "grad_norm", "wall_s"]
    assert len(rows) == full["iterations"]


@pytest.mark.slow
def test_the_stages_account_for_the_run_and_count_its_compilations(tiny_tune):
    stages = tiny_tune[1]["stages"]
    assert list(stages["seconds"]) == ["setup", "start", "search", "held_out_and_baselines", "report", "figures",
                                       "landscape"]
    assert sum(stages["seconds"].values()) == pytest.approx(tiny_tune[1]["wall_time_s"], rel=0.05, abs=0.5)
    assert stages["xla_programs"] == stages["compiled"] + stages["loaded_from_cache"] > 0
    assert 0 < stages["compile_and_load_s"] < tiny_tune[1]["wall_time_s"]


@pytest.mark.slow
def test_a_killed_tune_resumes_without_losing_iterations(tmp_path, tiny_tune):
    folder, full, _ = tiny_tune

    def kill_after_two(record):
        if record.iteration == 2:
            raise Killed

    # The landscape and the report do not move the tuned point: the resumed run skips them.
    with pytest.raises(Killed):
        tune(tmp_path / "killed", quick(), on_iteration=kill_after_two)
    assert len(json.loads((tmp_path / "killed" / "checkpoint.json").read_text())["history"]) == 2
    resumed = tune(tmp_path / "killed", quick(), resume=True)
    np.testing.assert_allclose([r["params"] for r in resumed["outer"]], [r["params"] for r in full["outer"]],
                               rtol=1e-5)
    rows = list(csv.DictReader(open(tmp_path / "killed" / "history.csv")))
    assert [int(r["iteration"]) for r in rows] == list(range(1, resumed["iterations"] + 1))
    assert resumed["iterations"] == full["iterations"]
    assert resumed["lam"] == pytest.approx(full["lam"], rel=1e-5)
    assert resumed["lam_bar"] == pytest.approx(full["lam_bar"], rel=1e-5)
    assert not (tmp_path / "killed" / "landscape.png").exists()


@pytest.mark.slow
def test_a_finished_or_foreign_run_is_refused(tmp_path, tiny_tune):
    folder, _, _ = tiny_tune
    with pytest.raises(RemusValueError, match="already holds a tuning run; pass --resume"):
        tune(folder, TINY)
    other = dataclasses.replace(TINY, seed=5)
    with pytest.raises(RemusValueError, match="used a different configuration"):
        tune(folder, other, resume=True)
    with pytest.raises(RemusValueError, match="holds no checkpoint"):
        tune(tmp_path / "empty", TINY, resume=True)


@pytest.mark.parametrize("changes, fragment", [
    ({"landscape_points": 1}, "landscape_points = 1 is not allowed"),
    ({"landscape_vehicles": 0}, "landscape_vehicles = 0 is not allowed"),
    ({"report_steps": ()}, r"report_steps = \[\] is not allowed"),
    ({"report_horizon": -1.0}, "report_horizon = -1.0 is not allowed"),
    ({"baseline_vehicles": 0}, "baseline_vehicles = 0 is not allowed"),
])
def test_bad_reporting_settings(changes, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        Reporting(**changes)


def test_reporting_settings_come_from_the_tuning_table_and_leave_the_fingerprint_alone():
    config = tune_config_from_tables({"tuning": {"landscape_points": False, "report_steps": [2, 4],
                                                 "landscape_vehicles": 7}})
    assert config.reporting == Reporting(landscape_points=0, landscape_vehicles=7, report_steps=(2.0, 4.0))
    assert config.fingerprint() == tune_config_from_tables({}).fingerprint()
    assert config.reporting.landscape_size(DEPTH_PLANE_TUNE) == 0
    assert Reporting().landscape_size(DEPTH_PLANE_TUNE) == 15 and Reporting().landscape_size(SIXDOF_TUNE) == 9
    # The published cascades: every held-out vehicle on the depth plane, the first 1000 on the 6-DOF plant.
    assert Reporting().baseline_size(DEPTH_PLANE_TUNE, 10_000) == 10_000
    assert Reporting().baseline_size(SIXDOF_TUNE, 10_000) == 1000 and Reporting().baseline_size(SIXDOF_TUNE, 256) == 256
    assert tune_config_from_tables({"tuning": {"baseline_vehicles": 50}}).reporting.baseline_size(DEPTH_PLANE_TUNE, 12) == 12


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


@pytest.mark.slow
def test_tune_the_dynamic_controller(tmp_path):
    from remus_jax.controllers.fin_law import fin_law
    from remus_jax.export import fin_law_to_control

    config = quick(controller="dynamic", settings=Settings(max_iterations=2), max_outer=1)
    result = tune(tmp_path, config)
    names = config.problem.names
    assert result["controller"] == "dynamic" and all(name in result for name in names)
    system = fin_law_to_control(result["controller_state_space"])
    assert system.nstates == 2 and system.ninputs == 3 and system.dt == config.run.scenario.dt
    cascade = config.problem.cascade(config.problem.encode(tuple(result[name] for name in names)), system.dt)
    np.testing.assert_allclose(system.D, fin_law(cascade).D[None], rtol=1e-6)
    assert (tmp_path / "controller.png").exists()
    header = open(tmp_path / "history.csv").readline().strip().split(",")
    assert header[2:-2] == list(names)


@pytest.mark.slow
def test_tune_pd_gains(tmp_path):
    config = quick(controller="pd", settings=Settings(max_iterations=2), max_outer=1)
    result = tune(tmp_path, config)
    assert result["controller"] == "pd" and result["k_q"] > 0 and result["k_z"] > 0
    # Both forms: the loop gains, and Prestero's (Kp, tau_d, gamma) of the same fin law where k_theta > 0.
    if result["k_theta"] > 0:
        as_pd = result["as_pd"]
        assert (as_pd["Kp"], as_pd["Kp"] * as_pd["tau_d"], -as_pd["Kp"] * as_pd["gamma"]) == pytest.approx(
            (result["k_theta"], result["k_q"], result["k_z"]))
    else:
        assert result["as_pd"] is None
    assert "baseline_h2" in result and result["paper_values"]["Kp"] == pytest.approx(0.21)
    assert result["paper_values"]["k_z"] == pytest.approx(0.21 * 1.3)
    assert result["paper_values"]["derivative"] == "rate"
    header = open(tmp_path / "history.csv").readline().strip()
    assert header == "iteration,loss,k_theta,k_q,k_z,grad_norm,wall_s"
    with pytest.raises(RemusValueError, match="pd tunes k_theta, k_q, k_z; lower, upper and start need 3 entries"):
        dataclasses.replace(TINY, controller="pd", start=(10.2, 15.8))


@pytest.mark.slow
def test_paper_grid_steps_to_robust_stability_and_resumes(tmp_path):
    # The paper's scenario (no limits), started just below the step where the depth loop becomes robustly
    # stable, so the test takes few steps.
    config = quick(run=RunConfig(scenario=Scenario(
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


@pytest.mark.slow
def test_a_tighter_goal_is_met_on_the_returned_point(tmp_path, tiny_tune):
    # An Ms goal 10% below where the default run ends: the returned point meets it on the training set.
    # (An impossible goal, and the exit status it gives, are tested through the CLI in test_cli.py.)
    default = tiny_tune[1]
    bound = 0.9 * {row["name"]: row for row in default["constraints"]["goals"]}["ms"]["train"]
    tight = tune(tmp_path / "tight", quick(goals=Goals(ms=bound), max_outer=4))
    assert tight["feasible"] and tight["violation"] <= 0
    ms = {row["name"]: row for row in tight["constraints"]["goals"]}["ms"]
    assert ms["bound"] == pytest.approx(bound) and ms["train"] <= bound
    # The goal was active: its multiplier is positive.
    assert tight["outer"][-1]["multipliers"][0] > 0


def test_a_point_on_the_box_says_which_bound_is_active():
    assert active_bounds(TINY, (0.1, 15.8)) == ["lam at its lower bound 0.1"]
    assert active_bounds(TINY, (10.2, 100.0)) == ["lam_bar at its upper bound 100"]
    assert active_bounds(TINY, (10.2, 15.8)) == []


@pytest.mark.slow
def test_paper_scenario_counts_and_excludes_the_vehicles_no_fin_can_hold(tmp_path):
    paper = scenario_base("paper")
    config = quick(run=dataclasses.replace(paper.run, scenario=paper.run.scenario.replace(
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


@pytest.mark.slow
def test_a_6dof_tune_with_goals_finishes_on_two_host_devices(tmp_path):
    """The 6-DOF fleet with the Ms goal on: XLA:CPU deadlocks in its all-reduce when that search runs
    sharded over host devices (every thread asleep, no error), so the search runs on one device
    (`experiments.tune.search.search_fleet`). Four vehicles, one iteration: it must end, met or not."""
    import os
    import subprocess
    import sys

    config = tmp_path / "tiny.toml"
    config.write_text("[scenario]\ndt = 0.1\nhorizon = 100.0\npitch_disturbance_time = 40.0\n"
                      "depth_disturbance_time = 70.0\nreference_rate = 0.05\nreference_depth = 2.0\n"
                      "noise_depth = 0.0\n"
                      "noise_pitch_deg = 0.0\nnoise_rate_deg_s = 0.0\n\n[tuning]\ntraining_samples = 4\n"
                      "held_out_samples = 4\nmax_iterations = 1\nmax_outer = 1\nmargin_samples = 4\n")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    done = subprocess.run([sys.executable, "-m", "experiments.cli", "tune", "--plant", "nonlinear", "--controller",
                           "h2_heave", "--config", str(config), "--out", str(tmp_path / "out"), "--rerun", "off"],
                          env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode in (0, 3), done.stderr[-2000:]
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    assert result["constraints"]["goals"][0]["name"] == "ms"


def test_the_paper_scenario_counts_the_vehicles_no_fin_can_hold():
    # The held-out fleet of the paper scenario's tune: a few of its vehicles need more than 13.6 deg of
    # steady fin to hold depth, and are left out of the objective (`include`).
    config = dataclasses.replace(scenario_base("paper"), training_samples=200, held_out_samples=200)
    fleet = sample_fleet(config, config.held_out_seed, 200)
    authority = authority_report(config, fleet)
    assert authority["assessed"] and 0 < authority["unholdable"] < 20
    assert authority["steady_fin_max_deg"] > 13.6 > 0 and authority["fin_limit_deg"] == pytest.approx(13.6)
    fin = np.degrees(np.abs(steady_fin(fleet.vehicles, config.run.scenario)))
    np.testing.assert_array_equal(~fleet.include, fin > 13.6)


def test_a_checkpoint_round_trips_and_guards_its_configuration(tmp_path):
    settings = TINY.settings
    u = jnp.asarray([0.3, -0.2])
    state = initial_state(settings, u)
    history = [Iteration(1, 2.5, (1.0, 2.0), 0.1, 3), Iteration(2, 2.25, (1.5, 2.5), 0.05, 1)]
    save_checkpoint(tmp_path, "abcd", history, [1.0, 2.0], u, state, outer={"round": 1})
    record = load_checkpoint(tmp_path, "abcd")
    assert [restored(Iteration, r) for r in record["history"]] == history
    assert record["wall_s"] == [1.0, 2.0] and record["outer"] == {"round": 1}
    u_back, state_back = load_optimizer_state(tmp_path, settings)
    np.testing.assert_array_equal(u_back, u)
    for a, b in zip(jax.tree_util.tree_leaves(state_back), jax.tree_util.tree_leaves(state)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(RemusValueError, match="used a different configuration"):
        load_checkpoint(tmp_path, "ef01")
    write_history(tmp_path, ("lam", "lam_bar"), history, [1.0, 2.0])
    rows = list(csv.DictReader(open(tmp_path / "history.csv")))
    assert [float(r["lam_bar"]) for r in rows] == [2.0, 2.5] and rows[1]["wall_s"] == "2.000"


def test_the_published_cascades_part_of_a_fleet_is_its_first_vehicles():
    from experiments.tune.fleet import held_out_part, sample_fleet

    fleet = sample_fleet(TINY, TINY.held_out_seed, 12)
    part = held_out_part(fleet, 5)
    assert len(part.include) == 5 and np.shape(part.vehicles.M_q) == (5,)
    np.testing.assert_array_equal(np.asarray(part.simulated.M_q), np.asarray(fleet.simulated.M_q)[:5])
    assert part.margin_vehicles is fleet.margin_vehicles
    assert held_out_part(fleet, 12) is fleet and held_out_part(fleet, 50) is fleet


def test_a_held_knob_goes_from_the_tuning_table_into_every_cascade_the_search_builds():
    config = tune_config_from_tables({"tuning": {"controller": "pd", "rate_filter": 0.05}})
    assert config.problem.fixed == {"rate_filter": 0.05}
    assert config.fingerprint() != tune_config_from_tables({"tuning": {"controller": "pd"}}).fingerprint()
    cascade = config.problem.cascade(config.problem.encode(jnp.asarray(config.initial)), 0.05)
    assert cascade.pitch.A.shape == (1, 1) and cascade.pitch.uses_rate
    assert tune_config_from_tables({"tuning": {"controller": "pd"}}).problem.fixed == {"rate_filter": 0.0}


@pytest.mark.parametrize("tuning, fragment", [
    ({"rate_filter": 0.05}, "tuning.rate_filter is not a setting of this tune; it holds none"),
    ({"controller": "pd", "rate_filter": -1.0}, "rate_filter"),
])
def test_a_bad_held_knob_is_refused(tuning, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        tune_config_from_tables({"tuning": tuning})


def test_the_stages_name_each_program_and_the_stage_that_obtained_it():
    from experiments.tune.stages import Stages

    def first_program(x):
        return x * 2.0 + 1.0

    def second_program(x):
        return jnp.sin(x) - 3.0

    with Stages() as stages:
        jax.jit(first_program)(jnp.arange(3.0))
        stages.lap("one")
        jax.jit(second_program)(jnp.arange(4.0))
        stages.lap("two")
    table = stages.table()
    assert "jit(first_program)" in table["programs"]["one"] and "jit(second_program)" in table["programs"]["two"]
    assert "jit(second_program)" not in table["programs"]["one"]
    counted = [entry for programs in table["programs"].values() for entry in programs.values()]
    assert sum(entry["count"] for entry in counted) == table["xla_programs"]
    assert sum(entry["from_cache"] for entry in counted) == table["loaded_from_cache"]
