"""Input that used to run silently wrong or end in a traceback: odd configuration files, a viewer URL with a
bad port, depth changes that never arrive, a mixed uncertainty set, and misuse of the Python API."""

import functools
import math
import os
import time

import jax
import numpy as np
import pytest

from experiments.arguments import build_run_config
from cli_runs import attempt
from experiments.cli import parser
from experiments.config import read_toml
from experiments.tables import CONFIG_SIZE_LIMIT
from experiments.report import stability_report
from remus_jax import (PAPER_UNCERTAINTY, REMUS_NOMINAL, Scenario, Spread, evaluate_fleet, fleet_margins,
                       h2_cascade, sample_vehicles, simulate)
from remus_jax.scenario import DEPLOYMENT, SETTLE_WINDOW
from remus_jax.validation import RemusValueError


def test_a_device_a_fifo_and_an_oversized_file_are_refused_as_configuration(tmp_path):
    with pytest.raises(RemusValueError, match="is not a regular file"):
        read_toml("/dev/zero")
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    started = time.monotonic()
    with pytest.raises(RemusValueError, match="is not a regular file"):
        read_toml(fifo)
    assert time.monotonic() - started < 1  # refused, not read (a FIFO with no writer blocks forever)
    big = tmp_path / "big.toml"
    big.write_bytes(b"# padding\n" * (CONFIG_SIZE_LIMIT // 10 + 1))
    with pytest.raises(RemusValueError, match="MiB; a configuration file is at most 1 MiB"):
        read_toml(big)


def test_a_configuration_file_with_a_byte_order_mark_is_read(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes("\ufeff[scenario]\ndt = 0.05\n".encode())
    assert read_toml(path) == {"scenario": {"dt": 0.05}}


@pytest.mark.parametrize("url", ["rerun+http://127.0.0.1:99999/proxy", "rerun+http://127.0.0.1:0/proxy",
                                 "rerun+http://127.0.0.1:port/proxy"])
def test_a_viewer_url_with_a_bad_port_is_refused_with_the_other_flags(tmp_path, capsys, url):
    status, err = attempt(["simulate", "--rerun", f"connect:{url}", "--out", tmp_path / "out"], capsys)
    assert status == 2 and "PORT a whole number from 1 to 65535" in err and "Traceback" not in err, err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "--scenario", "deployment", "--dt", "0.05", "--reference-rate", "1e-9"],
     "ramps the 5 m depth change until 5e+09 s, after the settling window begins (540 s"),
    (["simulate", "--scenario", "deployment", "--dt", "0.05", "--reference-rate", "0.05",
      "--guidance-reserve-deg", "1e9"], "is not below the fin limit of 13.6 deg"),
    (["batch", "--scenario", "deployment", "--reference-rate", "1e-9"], "raise the rate to at least 0.00926 m/s"),
    (["tune", "--reference-rate", "1e-9"], "after the settling window begins"),
    (["steps", "--step", "1000", "--horizon", "100"], "--step 1000: reference_rate = 0.05 m/s ramps the 1000 m"),
    (["steps", "--step", "1e9"], "--step 1e+09"),
])
def test_a_depth_change_that_cannot_arrive_in_the_horizon_is_refused_up_front(tmp_path, capsys, argv, fragment):
    started = time.monotonic()
    status, err = attempt([*argv, "--out", tmp_path / "out"], capsys)
    assert status == 2 and fragment in err and err.count("\n") == 1, err
    assert time.monotonic() - started < 5
    assert not (tmp_path / "out").exists()


def test_the_ramp_check_names_the_slowest_rate_and_the_horizon_that_would_do():
    scenario = Scenario(dt=0.05, horizon=600.0, reference_depth=5.0, reference_rate=5.0 / (540.0 + 1e-6) * 1.5,
                        pitch_disturbance=0.0, depth_disturbance=0.0)
    assert scenario.ramp_end <= scenario.settle_from == 600.0 - SETTLE_WINDOW
    with pytest.raises(RemusValueError, match="lengthen the horizon to at least 4060 s"):
        scenario.replace(reference_rate=5.0 / 4000.0)


@pytest.mark.slow
def test_a_paced_change_that_the_guidance_never_completes_is_not_settled():
    # The 5 deg pitch offset from t = 0 holds the fin at about 0.84 deg against a 0.9 deg limit paced within
    # 0.85 deg: the pace is about 0.07, so the 5 m change has covered about 1.6 m when the settling window
    # begins, and the loop, holding the slowed command, looks settled to the costs alone.
    scenario = DEPLOYMENT.noise_free().replace(fin_limit=math.radians(0.9), reference_rate=0.05,
                                               guidance_reserve=math.radians(0.85), pitch_disturbance_time=0.0,
                                               depth_disturbance=0.0)
    trajectory = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, 1.8, 6.5, scenario.dt), scenario)
    assert float(trajectory.z_d[-1]) < 4.0
    verdict = stability_report(trajectory, scenario)
    assert not verdict["stable"] and "the guidance slowed the change and it never arrived" in verdict["why_unstable"]
    assert "had reached 1.6" in verdict["why_unstable"]
    # A fleet judges its settling window against the depth the paced ramp was sent to: none of these settles.
    fleet = jax.tree_util.tree_map(lambda value: np.full(3, value), REMUS_NOMINAL)
    assert not np.any(evaluate_fleet(fleet, h2_cascade(REMUS_NOMINAL, 1.8, 6.5, scenario.dt), scenario)["stable"])


def _config(tmp_path, argv):
    return build_run_config(parser().parse_args(["batch", *argv, "--out", str(tmp_path / "out")]))


def test_uncertain_flags_merge_into_a_files_set_and_replace_the_papers(tmp_path):
    path = tmp_path / "set.toml"
    path.write_text("[uncertainty]\nM_q = 0.3\nM_ds = 0.1\n")
    merged = _config(tmp_path, ["--config", str(path), "--uncertain", "M_q=0.05", "--uncertain", "U=0.02"])
    assert merged.uncertainty_set == {"M_q": Spread(0.05), "M_ds": Spread(0.1), "U": Spread(0.02)}
    assert _config(tmp_path, ["--uncertain", "M_q=0.05"]).uncertainty_set == {"M_q": Spread(0.05)}
    assert _config(tmp_path, []).uncertainty_set == dict(PAPER_UNCERTAINTY)


SCENARIO = Scenario(dt=0.05, horizon=20.0, pitch_disturbance=0.0, depth_disturbance=0.0)


@functools.cache
def _cascade():
    """The paper's cascade at dt = 0.05 s, built at its first use, not at collection."""
    return h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.05)


def _fleet():
    return sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 4)


@pytest.mark.parametrize("call, fragment", [
    (lambda: simulate("REMUS", _cascade(), SCENARIO), "vehicle = 'REMUS' (str) is not a vehicle"),
    (lambda: simulate({"U": 1.5}, _cascade(), SCENARIO), "(dict) is not a vehicle"),
    (lambda: simulate(REMUS_NOMINAL, "h2", SCENARIO), "cascade = 'h2' (str) is not a Cascade"),
    (lambda: simulate(REMUS_NOMINAL, _cascade(), {"dt": 0.05}), "(dict) is not a Scenario"),
    (lambda: simulate(_fleet(), _cascade(), SCENARIO), "vehicle is a batch of 4 vehicles"),
    (lambda: simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.01), SCENARIO),
     "the cascade was built at dt = 0.01 s and cannot run at dt = 0.05 s"),
    (lambda: evaluate_fleet(_fleet(), h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.01), SCENARIO),
     "the cascade was built at dt = 0.01 s"),
    (lambda: sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, 0, 10), "key = 0 (int) is not a JAX PRNG key"),
    (lambda: sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, [0, 1], 10), "(list) is not a JAX PRNG key"),
    (lambda: sample_vehicles(PAPER_UNCERTAINTY, _fleet(), jax.random.key(0), 10), "nominal is a batch of 4"),
    (lambda: sample_vehicles(["M_q"], REMUS_NOMINAL, jax.random.key(0), 10), "it takes a mapping of parameter"),
    (lambda: evaluate_fleet(REMUS_NOMINAL, _cascade(), SCENARIO), "vehicles is one vehicle"),
    (lambda: evaluate_fleet([REMUS_NOMINAL, REMUS_NOMINAL], _cascade(), SCENARIO), "(list) is not a vehicle"),
    (lambda: fleet_margins(_fleet(), _cascade(), dt="0.05"), "dt = '0.05' (str) is not allowed; it takes a number"),
    (lambda: fleet_margins(_fleet(), _cascade(), dt=0.01), "built at dt = 0.05 s and cannot run at dt = 0.01 s"),
])
def test_misuse_of_the_public_functions_names_the_argument_and_what_it_takes(call, fragment):
    with pytest.raises(RemusValueError) as error:
        call()
    assert fragment in str(error.value)


def test_a_cascade_of_static_gains_runs_at_any_step_and_a_built_one_at_its_own():
    from remus_jax.controllers.pd import gains_cascade

    assert gains_cascade(0.3, 0.9, 0.1).dt is None
    assert _cascade().dt == 0.05
    assert np.all(np.isfinite(simulate(REMUS_NOMINAL, _cascade(), SCENARIO).z))
