"""Reliability: refused or failed runs never touch a finished run's files, bad input is refused
up front with one line, Ctrl-C exits 130 at once, and divergence is never counted as stable."""

import json
import os
import signal
import subprocess
import sys
import time

import jax.numpy as jnp
import numpy as np
import pytest

from experiments import batch, memory, viewer
from experiments.arguments import build_run_config
from cli_runs import attempt
from experiments.cli import main, parser
from experiments.config import RunConfig
from experiments.steps import STEP_SCENARIO
from experiments.tune.pipeline import expected_iterations
from experiments.tune.figures import tune_blueprint
from experiments.tune.config import TuneConfig
from remus_jax.costs import RunningCosts, is_stable
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread
from remus_jax.validation import RemusValueError

FINISHED = {"run.rrd": b"a finished recording " * 1000, "result.json": b'{"finished": true}\n',
            "checkpoint.json": b'{"fingerprint": "0000000000000000", "history": [], "wall_s": [], "outer": null}\n',
            "summary.json": b'{"finished": true}\n'}


def run(argv, capsys):
    status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def finished_run(folder):
    """A folder holding a finished run's files; returns their bytes and modification times."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in FINISHED.items():
        (folder / name).write_bytes(data)
    return {path.name: (path.read_bytes(), path.stat().st_mtime_ns) for path in folder.iterdir()}


def snapshot(folder):
    return {path.name: (path.read_bytes(), path.stat().st_mtime_ns) for path in folder.iterdir()}


@pytest.mark.parametrize("argv, fragment", [
    (["tune"], "holds the finished results of a tune (result.json); choose another --out, or add --overwrite"),
    (["tune", "--resume", "--samples", "500"], "used a different configuration"),
    (["batch", "--chunk-size", "0"], "--chunk-size: '0' is not allowed"),
    (["batch", "--samples", "1000000000", "--overwrite"], "GB of memory"),
    (["simulate", "--lam", "-1", "--overwrite"], "lam = -1 is not allowed"),
])
def test_a_refused_run_leaves_a_finished_run_untouched(tmp_path, capsys, monkeypatch, argv, fragment):
    monkeypatch.setattr(memory, "available_memory", lambda: 16e9)
    before = finished_run(tmp_path / "done")
    status, err = attempt([*argv, "--out", tmp_path / "done"], capsys)
    assert status == 2 and fragment in err
    assert snapshot(tmp_path / "done") == before


def test_resume_of_a_folder_without_a_run_writes_nothing(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    for folder in (tmp_path / "empty", tmp_path / "new"):
        status, _, err = run(["tune", "--resume", "--out", folder], capsys)
        assert status == 2 and "holds no checkpoint" in err
    assert list((tmp_path / "empty").iterdir()) == []
    assert not (tmp_path / "new").exists()


def test_a_failed_recording_stays_partial_and_never_replaces_a_finished_one(tmp_path):
    (tmp_path / "run.rrd").write_bytes(b"finished")
    with pytest.raises(RuntimeError):
        with viewer.Recording(viewer.Target("save"), tmp_path) as recording:
            recording.text("run/config", "partial")
            raise RuntimeError("the run failed")
    assert (tmp_path / "run.rrd").read_bytes() == b"finished"
    assert (tmp_path / "run.rrd.partial").exists()
    with viewer.Recording(viewer.Target("save"), tmp_path) as recording:
        recording.text("run/config", "done")
    assert (tmp_path / "run.rrd").read_bytes() != b"finished" and (tmp_path / "run.rrd").stat().st_size > 0


@pytest.mark.slow
def test_ctrl_c_exits_130_at_once_with_one_line_and_keeps_the_finished_files(tmp_path):
    before = finished_run(tmp_path / "done")
    environment = dict(os.environ, PYTHONUNBUFFERED="1")
    # Two million vehicles: the run is still going at 8 s (200,000 took under 8 s on the kernel).
    # Ctrl-C as a terminal sends it to a foreground run: with SIGINT's default action, whatever this test
    # process inherited (a shell's background job starts with SIGINT ignored, and a child keeps that). A
    # handled signal is reset to its default in the child, so SIGINT is handled here while the run starts.
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        # --overwrite: a run that is allowed into the folder, and is interrupted there.
        process = subprocess.Popen([sys.executable, "-m", "experiments.cli", "batch", "--samples", "2000000",
                                    "--overwrite", "--out", str(tmp_path / "done")], stderr=subprocess.PIPE,
                                   text=True, env=environment)
    finally:
        signal.signal(signal.SIGINT, inherited)
    time.sleep(8)
    assert process.poll() is None, process.stderr.read()
    process.send_signal(signal.SIGINT)
    interrupted = time.monotonic()
    status = process.wait(timeout=30)
    waited = time.monotonic() - interrupted
    err = process.stderr.read()
    assert status == 130, err
    assert "interrupted" in err and "Traceback" not in err
    # One line, which names the partial recording.
    assert err.count("\n") == 1 and "run.rrd.partial" in err, err
    # The grace period (3 s) plus the time to stop.
    assert waited < 10
    after = snapshot(tmp_path / "done")
    assert {name: after[name] for name in before} == before
    assert set(after) - set(before) <= {"run.rrd.partial"}


@pytest.mark.parametrize("text, fragment", [
    (None, "is a folder; --config takes a TOML file"),
    (b"\xff\xfe[tuning]\n", "is not UTF-8 text"),
    (b'[tuning]\ntraining_samples = "abc"\n', "tuning.training_samples = 'abc' is not allowed"),
    (b"[tuning]\nlower = 5\n", "tuning.lower = 5 must be a list"),
    (b'[tuning]\nlower = ["a", 1]\n', "must be a number"),
    (b"[tuning]\nweights = 3\n", "tuning.weights = 3 must be a table"),
    (b'[tuning]\nseed = "x"\n', "tuning.seed = 'x' is not allowed"),
    (b"[tuning]\nseed = 99999999999999999\n", "from 0 to 4294967295"),
    (b"[controller]\nlam = 3.0\n", "a [controller] table does not apply to tune"),
    (b"[scenario]\nfin_limit_deg = -5\n", "scenario.fin_limit_deg = -5 is not allowed"),
    (b"[scenario]\nreference_rate = -0.1\n", "reference_rate = -0.1 is not allowed"),
    (b"[scenario]\nreference_rate = true\n", "scenario.reference_rate = True"),
    (b"[uncertainty]\nM_qq = 0.2\n", "unknown key 'M_qq' in [uncertainty]; valid keys are"),
    (b"[uncertainty]\nM_q = -0.2\n", "uncertainty.M_q spread = -0.2 is not allowed; it must be > 0"),
    (b"[uncertainty]\nM_q = 1.0\n", "M_q +-100% (uniform) reaches 0, changing the parameter's sign"),
    (b"[uncertainty]\nM_q = 0.6\nU = { spread = 0.5, distribution = 'truncated_normal' }\n",
     "U +-100% (truncated_normal) reaches 0"),
    (b"[uncertainty]\nM_q = { spread = 0.2, distribution = 'lognormal' }\n",
     "uncertainty.M_q.distribution = 'lognormal' is unknown; choose one of uniform, truncated_normal"),
    (b"[uncertainty]\nM_q = { distribution = 'uniform' }\n", "uncertainty.M_q needs a spread"),
    (b"[uncertainty]\nM_q = { spread = 0.2, width = 3 }\n", "unknown key 'width' in [uncertainty.M_q]"),
    (b"[uncertainty]\n", "[uncertainty] is empty"),
    (b"[uncertainty]\nM_q = 'wide'\n", "uncertainty.M_q = 'wide' must be a number"),
])
def test_bad_configuration_files_are_one_line_errors(tmp_path, capsys, text, fragment):
    path = tmp_path / "run.toml"
    if text is None:
        path.mkdir()
    else:
        path.write_bytes(text)
    status, _, err = run(["tune", "--config", path, "--out", tmp_path / "out"], capsys)
    assert status == 2 and fragment in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["batch", "--seed", "99999999999999999999"], "a seed is a whole number from 0 to 4294967295"),
    (["simulate", "--out", ""], "an empty folder name is not allowed"),
    (["reproduce", "--samples", "0"], "--samples: '0' is not allowed"),
    (["reproduce", "--plant", "nonlinear"], "unrecognized arguments: --plant nonlinear"),
    (["steps", "--plant", "linear"], "unrecognized arguments: --plant linear"),
])
def test_bad_flags_are_refused_by_the_parser(tmp_path, capsys, argv, fragment):
    with pytest.raises(SystemExit) as exit_:
        main([*argv, *(["--out", str(tmp_path / "out")] if "--out" not in argv else [])])
    assert exit_.value.code == 2 and fragment in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "--controller", "h2", "--kp", "3"], "--kp is not a knob of controller 'h2'"),
    (["simulate", "--controller", "h2", "--filter-n", "5"], "--filter-n is not a knob of controller 'h2'"),
    (["simulate", "--controller", "pd", "--lam", "3"], "--lam is not a knob of controller 'pd'"),
    (["simulate", "--set", "tau=0.2", "--tau", "0.6"], "--tau and --set tau=0.2 both set the delay"),
    (["simulate", "--coefficients", "unadjusted"], "--coefficients is a setting of --plant nonlinear; it needs"),
    (["simulate", "--tau", "-0.4"], "--tau = -0.4 is not allowed; it must be > 0"),
    (["simulate", "--tau", "0"], "--tau = 0 is not allowed; it must be > 0"),
    (["simulate", "--lam", "1e-300"], "give controller coefficients that are not finite"),
    (["simulate", "--plant", "nonlinear", "--heading-gain", "-1"], "--heading-gain = -1 is not allowed; it must be >= 0"),
    (["steps", "--tau", "0.43"], "tau = 0.43 s is 8.6 steps of dt = 0.05 s; choose tau = 0.4 or 0.45 s"),
    (["steps", "--horizon", "0"], "horizon = 0 is not allowed"),
    (["steps", "--step", "0"], "--step 0 is not allowed"),
    (["steps", "--reference-rate", "0"], "--reference-rate = 0 is not allowed; it must be a finite number > 0 (or "
                                          "none for a step)"),
    (["simulate", "--reference-rate", "nan"], "--reference-rate = nan is not allowed; it must be a finite number > 0"),
    (["simulate", "--reference-rate", "inf"], "--reference-rate = inf is not allowed; it must be a finite number > 0"),
    (["steps", "--tuned", "-1", "5"], "lam = -1 is not allowed"),
    (["batch", "--samples", "100", "--dt", "10"], "dt = 10 s is longer than the vehicle's delay tau = 0.4 s"),
    (["simulate", "--tau", "0.05", "--dt", "0.2"], "dt = 0.2 s is longer than 0.1 s, the longest step"),
    (["batch", "--uncertain", "M_q"], "--uncertain 'M_q' is not NAME=SPREAD[:DISTRIBUTION]"),
    (["batch", "--uncertain", "X=0.2"], "unknown uncertain parameter 'X'; valid names are"),
    (["batch", "--uncertain", "M_q=1.5"], "M_q +-150% (uniform) reaches"),
    (["batch", "--uncertain", "M_q=0.2:cauchy"], "--uncertain.M_q.distribution = 'cauchy' is unknown"),
    (["batch", "--uncertain", "M_q=0.2", "--uncertain", "M_q=0.3"], "--uncertain gives M_q 2 times"),
])
def test_conflicting_or_meaningless_flags_are_one_line_errors_before_any_output(tmp_path, capsys, argv, fragment):
    status, _, err = run([*argv, "--out", tmp_path / "out"], capsys)
    assert status == 2 and fragment in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


def test_a_controller_table_with_another_cascades_knob_is_refused(tmp_path, capsys):
    path = tmp_path / "run.toml"
    path.write_text('[controller]\nname = "pd"\nlam = 3.0\n')
    status, _, err = run(["simulate", "--config", path, "--out", tmp_path / "out"], capsys)
    assert status == 2 and "controller.lam is not a knob of controller 'pd'" in err


def test_steps_take_their_scenario_from_flags_and_files(tmp_path):
    path = tmp_path / "steps.toml"
    path.write_text("[scenario]\ndt = 0.1\n")
    args = parser().parse_args(["steps", "--config", str(path), "--fin-limit-deg", "20", "--horizon", "100"])
    config = build_run_config(args, RunConfig(scenario=STEP_SCENARIO))
    assert config.scenario.dt == 0.1 and config.scenario.horizon == 100.0
    assert config.scenario.fin_limit == pytest.approx(np.radians(20.0))
    assert config.scenario.pitch_disturbance == 0 and config.scenario.depth_disturbance == 0
    assert "default 0.05" in parser()._subparsers._group_actions[0].choices["steps"].format_help()


def test_steps_pace_their_ramp_by_default_and_no_fin_limit_drops_the_pace():
    config = build_run_config(parser().parse_args(["steps"]), RunConfig(scenario=STEP_SCENARIO))
    assert config.scenario.paced and config.scenario.guidance_reserve == pytest.approx(np.radians(2.0))
    unlimited = build_run_config(parser().parse_args(["steps", "--fin-limit-deg", "none"]),
                                 RunConfig(scenario=STEP_SCENARIO))
    assert unlimited.scenario.fin_limit is None and not unlimited.scenario.paced
    fixed = build_run_config(parser().parse_args(["steps", "--guidance-reserve-deg", "none"]),
                             RunConfig(scenario=STEP_SCENARIO))
    assert fixed.scenario.reference_rate == 0.05 and not fixed.scenario.paced
    with pytest.raises(RemusValueError, match="guidance_reserve = 0.0523599 rad .* needs a fin_limit"):
        build_run_config(parser().parse_args(["steps", "--fin-limit-deg", "none", "--guidance-reserve-deg", "3"]),
                         RunConfig(scenario=STEP_SCENARIO))


def test_the_memory_estimate_refuses_what_cannot_fit_and_says_what_would(monkeypatch):
    monkeypatch.setattr(memory, "available_memory", lambda: 8e9)
    memory.check_memory(1_000_000, 10_000)
    need = memory.memory_estimate(1_000_000_000, 10_000)
    fits = int(1_000_000_000 * (8e9 - memory.memory_estimate(0, 10_000)) / (need - memory.memory_estimate(0, 10_000)))
    with pytest.raises(ValueError, match=rf"needs about {need / 1e9:.1f} GB.*8.0 GB is available: at most about "
                                         rf"{fits:.3g}".replace("+", "\\+")):
        memory.check_memory(1_000_000_000, 10_000)


def test_an_unstable_single_run_is_flagged_on_the_console_and_in_its_metrics(tmp_path, capsys):
    status, out, err = run(["simulate", "--controller", "pd", "--kp", "-1", "--dt", "0.4", "--rerun", "off",
                            "--out", tmp_path], capsys)
    record = json.loads((tmp_path / "metrics.json").read_text())["metrics"]
    assert status == 0 and not record["stable"] and record["settling_time_s"] is None
    assert "|theta| or |q| reached" in record["why_unstable"]
    assert " NO " in out and "warning: the run is not stable" in err


def test_a_run_stuck_at_the_state_clamp_is_not_stable():
    zeros = {name: jnp.zeros(()) for name in RunningCosts._fields}
    settled = RunningCosts(**zeros | {"tail_high": jnp.asarray(0.01), "tail_low": jnp.asarray(-0.01)})
    clamped = RunningCosts(**zeros | {"tail_high": jnp.asarray(-1e6), "tail_low": jnp.asarray(-1e6)})
    assert bool(is_stable(settled)) and not bool(is_stable(clamped))


@pytest.mark.slow
def test_fleet_bands_leave_unstable_vehicles_out_and_say_so():
    # A 1.2 s delay with the printed gain: about half this fleet does not settle.
    args = parser().parse_args(["batch", "--set", "tau=1.2", "--design-set", "tau=1.2", "--controller", "h2_printed",
                                "--dt", "0.1"])
    result = batch.evaluate(build_run_config(args), 64, 0)
    unstable = result["summary"]["n_unstable"]
    assert 0 < unstable < 64
    assert result["envelope"]["vehicles"] == {"n": 64 - unstable, "stable_only": True, "unstable_left_out": unstable}
    assert np.max(np.abs(result["envelope"]["z"])) < 100
    # Every vehicle whose linear loop grows is counted unstable, whatever its last 60 s looked like.
    growing = batch.linear_divergence(result["vehicles"], None, build_run_config(args).cascade(),
                                      build_run_config(args).scenario)
    assert result["summary"]["linear_divergence"] == {"checked": 64, "growing": int(growing.sum())}
    assert 0 < growing.sum() <= unstable and not np.any(np.asarray(result["costs"]["stable"])[growing])


def test_the_tune_recording_opens_on_the_tuning_tab_and_every_view_shows_its_whole_run():
    blueprint = tune_blueprint(TuneConfig())
    assert blueprint.time_panel.timeline is not None
    tabs = blueprint.root_container
    assert tabs.active_tab is not None and tabs.contents[0].name is not None
    assert str(tabs.contents[0].name) == "tuning"
    views = [view for tab in tabs.contents for view in getattr(tab, "contents", [])
             if hasattr(view, "properties") and "VisibleTimeRanges" in view.properties]
    assert len(views) == 1 + 2 + 1 + 2 * 4  # loss, lam, lam_bar, grad_norm, and two nominal runs' four views


def test_the_tune_progress_total_is_an_estimate_not_the_cap():
    config = TuneConfig()
    assert expected_iterations(config) == 15 + 5 * 5
    assert expected_iterations(TuneConfig(search="paper-grid")) is None


@pytest.mark.parametrize("command", ["simulate", "batch", "tune", "steps"])
def test_an_out_that_is_a_file_gets_one_message_from_every_command(tmp_path, capsys, command):
    target = tmp_path / "a-file"
    target.write_text("keep me")
    status, _, err = run([command, "--out", target], capsys)
    assert status == 2 and err == f"remus-jax: error: --out {str(target)!r} is a file; it must be a folder\n"
    assert target.read_text() == "keep me"


@pytest.mark.parametrize("argv", [["simulate"], ["batch", "--samples", "100"], ["steps"], ["reproduce"],
                                  ["tune", "--samples", "8", "--held-out", "8"]])
def test_a_horizon_too_long_for_memory_is_refused_before_any_output(tmp_path, capsys, argv):
    status, _, err = run([*argv, "--horizon", "1e9", "--out", tmp_path / "out"], capsys)
    assert status == 2 and "horizon = 1e+09 s" in err and "at most about" in err and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_fleet_of_99_percent_spreads_keeps_honest_statistics(tmp_path, capsys):
    # Near the sign change every parameter may take: many vehicles fail; they are counted and left out,
    # the statistics stay finite, and summary.json records the set the fleet was drawn from.
    status, out, _ = run(["batch", "--samples", "64", "--dt", "0.1", "--uncertain", "M_q=0.99", "--uncertain",
                          "M_theta=0.99", "--uncertain", "M_ds=0.99", "--uncertain", "U=0.3:truncated_normal",
                          "--rerun", "off", "--out", tmp_path], capsys)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert status == 0 and summary["uncertainty"] == {
        "M_q": {"spread": 0.99, "distribution": "uniform", "truncation": 2.0},
        "M_theta": {"spread": 0.99, "distribution": "uniform", "truncation": 2.0},
        "M_ds": {"spread": 0.99, "distribution": "uniform", "truncation": 2.0},
        "U": {"spread": 0.3, "distribution": "truncated_normal", "truncation": 2.0}}
    assert 0 < summary["n_unstable"] < 64 and f"({summary['n_unstable']} unstable, left out" in out
    assert all(np.isfinite(summary[key]) for key in ("ise_mean", "ise_p95", "ise_max"))
    assert summary["robust"]["pitch_max_T_Delta"] > 1  # no "robustly stable" for such a set


def test_the_uncertainty_table_replaces_the_papers_set(tmp_path):
    from experiments.config import load_config

    path = tmp_path / "run.toml"
    path.write_text("[uncertainty]\nM_q = 0.3\ntau = { spread = 0.1, distribution = 'truncated_normal' }\n")
    config = load_config(path)
    assert config.uncertainty_set == {"M_q": Spread(0.3), "tau": Spread(0.1, "truncated_normal")}
    assert RunConfig().uncertainty_set == dict(PAPER_UNCERTAINTY)


@pytest.mark.parametrize("argv, fragment", [
    (["steps", "--heave", "-1", "10", "1.5"], "lam = -1 is not allowed"),
    (["steps", "--rate-pd", "0.3", "-3", "-0.3"], "tau_d = -3 is not allowed"),
    (["steps", "--tau", "0.43"], "tau = 0.43 s is 8.6 steps"),
    (["steps", "--step", "0"], "--step 0 is not allowed"),
    (["simulate", "--plant", "nonlinear", "--tau", "0.43", "--dt", "0.05"], "tau = 0.43 s is 8.6 steps"),
])
def test_refusals_come_before_any_design_or_trim(tmp_path, capsys, monkeypatch, argv, fragment):
    # Designing the heave-aware cascade trims a 6-DOF vehicle, and flying trims every one: a refusal
    # must not wait for either.
    import remus_jax.plants.flying as nonlinear

    def forbidden(*args, **kwargs):
        raise AssertionError("a design or trim ran before the input was checked")

    monkeypatch.setattr(nonlinear, "_design_heave_model", forbidden)
    monkeypatch.setattr(nonlinear, "fly", forbidden)
    status, _, err = run([*argv, "--out", tmp_path / "out"], capsys)
    assert status == 2 and fragment in err, err


def test_the_fleet_views_open_on_the_whole_run():
    # Both what each view shows and where its x axis starts: the whole timeline, not a window at its end.
    from experiments.batch import batch_blueprint

    tabs = batch_blueprint("h2").root_container
    views = [view for tab in tabs.contents for view in getattr(tab, "contents", [])
             if hasattr(view, "properties") and "TimeAxis" in view.properties]
    assert len(views) == 3 + 4  # the fleet's three signals (depth, pitch, fin) and the nominal run's four
    for view in views:
        assert "VisibleTimeRanges" in view.properties
        assert "view_range=[{'end': None, 'start': None}]" in repr(view.properties["TimeAxis"])


def test_the_interrupt_message_offers_resume_only_with_a_checkpoint(tmp_path):
    from experiments.interrupts import interrupt_message as _interrupt_message

    args = parser().parse_args(["tune", "--out", str(tmp_path)])
    assert "nothing to resume" in _interrupt_message(args) and "--resume" not in _interrupt_message(args)
    (tmp_path / "checkpoint.json").write_text("{}")
    assert f"resume with: remus-jax tune --resume --out {tmp_path}" in _interrupt_message(args)


def test_each_limit_flag_has_its_own_help(capsys):
    with pytest.raises(SystemExit):
        main(["tune", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "rate limit [deg/s], or none (default: 30 in the deployment scenario, none in the paper's)" in text
    assert "theta_d [deg], or none (default: 30 in the deployment scenario, none in the paper's)" in text
    assert "saturation [deg], or none; REMUS: 13.6 (default: 13.6 in both scenarios)" in text
