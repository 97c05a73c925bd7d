"""The command line: files written, shapes of outputs, one-line errors for bad input."""

import json

import numpy as np
import pytest

from experiments.cli import main
from experiments.config import load_config
from tiny import TINY_TOML


def run(argv, capsys):
    status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.mark.slow
def test_reproduce_writes_figure_and_metrics(tmp_path, capsys):
    status, out, _ = run(["reproduce", "--out", tmp_path, "--dt", 0.1, "--samples", 64], capsys)
    assert status == 0
    assert (tmp_path / "fig4.png").stat().st_size > 10_000
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(metrics["nominal"]) == {"h2", "h2_printed", "pd"}
    for entry in metrics["nominal"].values():
        assert set(entry) == {
            "stable", "non_finite_samples", "tail_peak_to_peak_m", "why_unstable",
            "settling_time_s", "overshoot_pct", "peak_fin_rad", "depth_error_m", "ise_depth",
            "peak_depth_error_after_pitch_disturbance_m",
        }
        assert entry["stable"] and entry["why_unstable"] is None
        assert set(entry["depth_error_m"]) == {"490", "890", "1290"}
        assert len(entry["peak_fin_rad"]) == 3
    assert metrics["nominal"]["pd"]["depth_error_m"]["890"] == pytest.approx(0.611, abs=2e-3)
    assert abs(metrics["nominal"]["h2"]["depth_error_m"]["1290"]) < 1e-3
    assert "h2_printed" in out and "ISE" in out


def test_simulate_with_overrides(tmp_path, capsys):
    argv = ["simulate", "--controller", "pd_rate", "--dt", 0.05, "--set", "M_q=-5.0", "--set", "U=1.1", "--out", tmp_path]
    status, _, _ = run(argv, capsys)
    assert status == 0
    arrays = np.load(tmp_path / "trajectory.npz")
    for name in ("t", "z", "z_meas", "theta", "delta_s"):
        assert arrays[name].shape == (26000,)
    record = json.loads((tmp_path / "metrics.json").read_text())
    assert record["vehicle"]["M_q"] == -5.0 and record["design"]["M_q"] == -6.87
    assert record["metrics"]["ise_depth"] > 0


@pytest.mark.slow
def test_tau_flag_sets_vehicle_and_design(tmp_path, capsys):
    status, _, _ = run(["simulate", "--tau", 0.25, "--dt", 0.05, "--out", tmp_path], capsys)
    assert status == 0
    record = json.loads((tmp_path / "metrics.json").read_text())
    assert record["vehicle"]["tau"] == record["design"]["tau"] == 0.25


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--lam", "0"], "lam = 0 is not allowed; it must be > 0"),
        (["--lam-bar", "-2"], "lam_bar = -2 is not allowed; it must be > 0"),
        (["--set", "M_q=nan"], "not finite"),
        (["--set", "M_w=1"], "unknown vehicle parameter 'M_w'; valid names are I_yy"),
        (["--dt", "0"], "dt = 0 is not allowed; it must be > 0"),
        (["--tau", "-0.1"], "--tau = -0.1 is not allowed; it must be > 0"),
        (["--set", "tau=-0.1"], "tau = -0.1 is not allowed; it must be >= 0"),
        (["--horizon", "600"], "depth_disturbance_time = 900 s is not inside the horizon of 600 s"),
        (["--tau", "0.405", "--exact-delay"], "tau = 0.405 s is not a whole multiple of dt = 0.01 s"),
        (["--fin-limit-deg", "-5"], "--fin-limit-deg = -5 is not allowed; it must be a finite number > 0 (or none for no limit)"),
        (["--pitch-limit-deg", "0"], "--pitch-limit-deg = 0 is not allowed"),
    ],
)
def test_bad_input_gives_one_line_error(tmp_path, capsys, argv, fragment):
    status, _, err = run(["simulate", "--out", tmp_path, *argv], capsys)
    assert status == 2
    assert err.count("\n") == 1 and err.startswith("remus-jax: error: ")
    assert fragment in err


def test_config_rejects_unknown_keys(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[scenario]\ndt = 0.05\nhorizn = 1300\n")
    with pytest.raises(ValueError, match="unknown key 'horizn' in \\[scenario\\]; valid keys are dt, horizon"):
        load_config(path)
    path.write_text("[scenaro]\n")
    with pytest.raises(ValueError, match="unknown key 'scenaro' in the configuration; valid keys are scenario"):
        load_config(path)


def test_config_file_is_applied(tmp_path, capsys):
    path = tmp_path / "run.toml"
    path.write_text(
        '[scenario]\ndt = 0.05\nfin_limit_deg = 13.6\n[vehicle]\nM_ds = -30.0\n[controller]\nname = "h2"\nlam = 5.0\n'
    )
    status, _, _ = run(["simulate", "--config", path, "--out", tmp_path], capsys)
    assert status == 0
    record = json.loads((tmp_path / "metrics.json").read_text())
    assert record["scenario"]["fin_limit"] == pytest.approx(np.radians(13.6))
    assert record["vehicle"]["M_ds"] == -30.0 and record["controller"]["lam"] == 5.0
    assert np.max(np.abs(np.load(tmp_path / "trajectory.npz")["delta_s"])) <= np.radians(13.6) + 1e-9


@pytest.mark.slow
def test_deployment_scenario_and_limits_from_the_command_line(tmp_path, capsys):
    argv = ["simulate", "--scenario", "deployment", "--dt", 0.1, "--horizon", 500, "--out", tmp_path]
    status, _, _ = run(argv, capsys)
    assert status == 0
    record = json.loads((tmp_path / "metrics.json").read_text())["scenario"]
    assert record["fin_limit"] == pytest.approx(np.radians(13.6)) and record["noise_depth"] == 0.02
    assert record["pitch_command_limit"] == pytest.approx(np.radians(30.0))
    status, _, _ = run(argv + ["--fin-limit-deg", "none", "--pitch-limit-deg", "none", "--overwrite"], capsys)
    record = json.loads((tmp_path / "metrics.json").read_text())["scenario"]
    assert status == 0 and record["fin_limit"] is None and record["pitch_command_limit"] is None


@pytest.mark.slow
def test_tune_exits_3_with_the_least_violating_point_when_no_point_meets_the_goals(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML + "[goals]\nms = 1.01\n")
    status, out, err = run(["tune", "--config", config, "--out", tmp_path / "run", "--rerun", "off",
                            "--max-iterations", 2, "--landscape", "off"], capsys)
    assert status == 3
    assert "no point in the box meets every hard goal" in err
    assert "ms" in out and " NO" in out
    assert json.loads((tmp_path / "run" / "result.json").read_text())["feasible"] is False


@pytest.mark.slow
def test_tune_prints_the_knobs_the_goals_and_the_report(tiny_tune):
    folder, result, printed = tiny_tune
    assert f"lam = {result['lam']:.4g}, lam_bar = {result['lam_bar']:.4g} after {result['iterations']} iterations" \
        in printed
    for row in result["constraints"]["goals"]:
        assert row["name"] in printed
    assert "hard goal" in printed and "worst held-out" in printed and f"wrote result.json" in printed


@pytest.mark.slow
def test_an_infeasible_tune_exits_3_and_says_by_how_much(tiny_tune, tmp_path, capsys, monkeypatch):
    import experiments.tune.pipeline

    _, result, _ = tiny_tune
    infeasible = result | {"feasible": False, "violation": 0.25}
    monkeypatch.setattr(experiments.tune.pipeline, "tune", lambda *args, **kwargs: infeasible)
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    status, out, err = run(["tune", "--config", config, "--out", tmp_path / "run", "--rerun", "off"], capsys)
    assert status == 3
    assert "no point in the box meets every hard goal" in err and "largest violation 25.0% of its bound" in err
    assert "hard goal" in out


@pytest.mark.parametrize("value, fragment", [("1", "'1' is not allowed; use off or a whole number of points >= 2"),
                                             ("many", "'many' is not allowed")])
def test_a_bad_landscape_flag_is_refused(tmp_path, capsys, value, fragment):
    with pytest.raises(SystemExit) as exit_:
        main(["tune", "--landscape", value, "--out", str(tmp_path / "run")])
    assert exit_.value.code == 2 and fragment in capsys.readouterr().err
