"""More than one process (jax.distributed on 127.0.0.1): the same answers as one process, and
clear errors, within a timeout, when a process never joins or dies."""

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiments import cluster
from remus_jax.sharding import gather_blocks, process_block
from remus_jax.validation import RemusValueError

# Several processes run their fleets on the lax.scan path (remus_jax.native is one process's), so the
# one-process runs they are compared with do too: the two engines agree only to rounding, which the
# objective's chaotic, limit-cycling vehicles amplify.
ENVIRONMENT = dict(os.environ, PYTHONUNBUFFERED="1", REMUS_JAX_ENGINE="scan")
TIMEOUT_S = 240
"""Every process started here is killed after this long, whatever it is doing."""
TUNE_TOML = ("[scenario]\ndt = 0.1\nhorizon = 240.0\npitch_disturbance_time = 60.0\ndepth_disturbance_time = 120.0\n"
             "[tuning]\ntraining_samples = 8\nheld_out_samples = 8\nmax_iterations = 2\nmax_outer = 1\n"
             "margin_samples = 4\n")


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def command(*argv) -> list[str]:
    return [sys.executable, "-m", "experiments.cli", *map(str, argv)]


def start(argv, count: int = 0, index: int = 0, port: int = 0, timeout: int = 60):
    flags = [] if not count else ["--coordinator", f"127.0.0.1:{port}", "--num-processes", count,
                                  "--process-id", index, "--process-timeout", timeout]
    return subprocess.Popen(command(*argv, *flags), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ENVIRONMENT)


def finish(processes, timeout: float = TIMEOUT_S) -> list[tuple[int, str, str]]:
    """Wait for every process (killing all of them past `timeout`); their status, stdout and stderr."""
    deadline = time.monotonic() + timeout
    results = []
    try:
        for process in processes:
            out, err = process.communicate(timeout=max(1.0, deadline - time.monotonic()))
            results.append((process.returncode, out, err))
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.communicate()
    return results


def run_both(argv) -> None:
    """`argv` as one process, then as two on 127.0.0.1 (its --out gets "-one" and "-two")."""
    out = Path(argv[argv.index("--out") + 1])
    single = [*argv]
    single[argv.index("--out") + 1] = f"{out}-one"
    double = [*argv]
    double[argv.index("--out") + 1] = f"{out}-two"
    [(status, _, err)] = finish([start(single)])
    assert status == 0, err
    port = free_port()
    results = finish([start(double, 2, index, port) for index in range(2)])
    for status, _, err in results:
        assert status == 0, err


def assert_same(one, two, path="") -> None:
    """Equal, numbers to 1e-12 (relative, or absolute below 1); wall times, rates and the stages' timings
    and compile counts excepted (each process compiles, or loads from the cache, on its own)."""
    if isinstance(one, dict):
        assert set(one) == set(two), path
        for key in one:
            if key not in ("wall_time_s", "wall_s", "vehicle_steps_per_s", "stages"):
                assert_same(one[key], two[key], f"{path}/{key}")
    elif isinstance(one, list):
        assert len(one) == len(two), path
        for i, (a, b) in enumerate(zip(one, two)):
            assert_same(a, b, f"{path}[{i}]")
    elif isinstance(one, float) and isinstance(two, float):
        assert abs(one - two) <= 1e-12 * max(1.0, abs(one)), (path, one, two)
    else:
        assert one == two, (path, one, two)


@pytest.mark.slow
def test_a_batch_and_two_tuning_iterations_on_two_processes_equal_one_process(tmp_path):
    run_both(["batch", "--samples", 10, "--dt", 0.1, "--precision", 64, "--set", "tau=0.4", "--rerun", "off",
              "--out", tmp_path / "batch"])
    one, two = (json.loads((tmp_path / f"batch-{n}" / "summary.json").read_text()) for n in ("one", "two"))
    assert one["n"] == 10 and one["stable_fraction"] == 1.0
    assert_same(one, two)
    config = tmp_path / "tiny.toml"
    config.write_text(TUNE_TOML)
    run_both(["tune", "--config", config, "--precision", 64, "--rerun", "off", "--out", tmp_path / "tune"])
    one, two = (json.loads((tmp_path / f"tune-{n}" / "result.json").read_text()) for n in ("one", "two"))
    assert one["iterations"] == 2
    assert_same(one, two)
    # Only process 0 wrote: each run folder holds one set of files.
    assert sorted(p.name for p in (tmp_path / "tune-two").iterdir()) == sorted(
        p.name for p in (tmp_path / "tune-one").iterdir())


@pytest.mark.slow
def test_a_process_that_never_joins_is_a_one_line_error_within_the_timeout(tmp_path):
    began = time.monotonic()
    [(status, _, err)] = finish([start(["batch", "--samples", 8, "--out", tmp_path / "out"], 2, 0, free_port(),
                                       timeout=3)], timeout=60)
    assert status == 4, err
    assert "not every process joined" in err and "Traceback" not in err
    assert time.monotonic() - began < 30
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_process_that_dies_ends_the_others_within_the_timeout(tmp_path):
    port = free_port()
    argv = ["batch", "--samples", 2_000_000, "--chunk-size", 20_000, "--rerun", "off", "--out", tmp_path / "out"]
    processes = [start(argv, 2, index, port, timeout=5) for index in range(2)]
    try:
        time.sleep(15)
        assert processes[0].poll() is None, processes[0].communicate()
        processes[1].send_signal(signal.SIGKILL)
        killed = time.monotonic()
        [(status, _, err)] = finish(processes[:1], timeout=60)
        waited = time.monotonic() - killed
    finally:
        finish(processes, timeout=1)
    assert status == 4, err
    assert "process 1 of 2 stopped responding" in err and "Traceback" not in err
    # The 5 s timeout, and a heartbeat or two.
    assert waited < 20


def namespace(**values) -> argparse.Namespace:
    defaults = {"coordinator": None, "num_processes": None, "process_id": None, "process_timeout": 60,
                "coordinator_bind": None}
    return argparse.Namespace(**(defaults | values))


@pytest.fixture
def clean_environment(monkeypatch):
    for name in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID", "SLURM_NTASKS", "SLURM_PROCID"):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def test_the_request_comes_from_the_flags_or_the_environment(clean_environment):
    assert cluster.requested(namespace()) is None
    assert cluster.requested(namespace(coordinator="h:1", num_processes=1, process_id=0)) is None
    assert cluster.requested(namespace(coordinator="h:1", num_processes=3, process_id=2)) == cluster.Processes(
        "h:1", 3, 2, 60, "h:1")
    clean_environment.setenv("JAX_COORDINATOR_ADDRESS", "node7:2345")
    clean_environment.setenv("JAX_NUM_PROCESSES", "4")
    clean_environment.setenv("JAX_PROCESS_ID", "1")
    assert cluster.requested(namespace()) == cluster.Processes("node7:2345", 4, 1, 60, "node7:2345")
    # The flags win over the environment.
    assert cluster.requested(namespace(process_id=3)).index == 3


def test_the_coordinator_listens_on_the_host_it_was_given_unless_a_wider_bind_is_asked(clean_environment,
                                                                                       monkeypatch):
    asked = {}
    monkeypatch.setattr(cluster.jax.distributed, "initialize", lambda *args, **kwargs: asked.update(kwargs))
    monkeypatch.setattr(cluster.threading, "Thread", lambda *args, **kwargs: argparse.Namespace(start=lambda: None))
    monkeypatch.setattr(cluster.jax.config, "update", lambda *args: None)  # this process stays a single one
    cluster.join(cluster.requested(namespace(coordinator="127.0.0.1:23456", num_processes=2, process_id=0)))
    assert asked["coordinator_bind_address"] == "127.0.0.1:23456"
    cluster.join(cluster.requested(namespace(coordinator="127.0.0.1:23456", num_processes=2, process_id=0,
                                             coordinator_bind="0.0.0.0")))
    assert asked["coordinator_bind_address"] == "0.0.0.0:23456"


def test_a_slurm_step_of_several_tasks_is_found_and_one_task_is_not(clean_environment):
    clean_environment.setenv("SLURM_NTASKS", "1")
    assert cluster.requested(namespace()) is None
    clean_environment.setenv("SLURM_NTASKS", "4")
    clean_environment.setenv("SLURM_PROCID", "2")
    # JAX finds the coordinator in the SLURM node list itself.
    assert cluster.requested(namespace()) == cluster.Processes("", 4, 2, 60, None)


@pytest.mark.parametrize("values, fragment", [
    ({"num_processes": 2, "process_id": 0}, "--coordinator HOST:PORT"),
    ({"coordinator": "h:1", "process_id": 0}, "--process-id needs --num-processes N"),
    ({"process_id": 1}, "--process-id needs --num-processes N"),
    ({"coordinator": "h:1"}, "--coordinator needs --num-processes N"),
    ({"coordinator": "h:1", "num_processes": 2}, "--num-processes 2 needs --process-id I"),
    ({"coordinator": "127.0.0.1:99999", "num_processes": 2, "process_id": 0}, "port 99999 is not allowed"),
    ({"coordinator": "h:0", "num_processes": 2, "process_id": 0}, "port 0 is not allowed"),
    ({"coordinator": "h:1", "num_processes": 2, "process_id": 2}, "from 0 to 1"),
    ({"coordinator": "nohost", "num_processes": 2, "process_id": 0}, "is not HOST:PORT"),
    ({"coordinator": "h:1", "num_processes": 2, "process_id": 0, "process_timeout": 0}, "--process-timeout 0"),
    ({"coordinator": "h:1", "num_processes": 2, "process_id": 0, "coordinator_bind": "0.0.0.0:5"}, "without a port"),
])
def test_an_incomplete_request_names_what_is_missing(clean_environment, values, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        cluster.requested(namespace(**values))


def test_one_process_holds_the_whole_fleet():
    assert process_block(7) == (0, 7)
    block = {"ise": np.arange(9.0), "stable": np.ones(9, bool)}
    assert {name: value.tolist() for name, value in gather_blocks(block, 7).items()} == {
        "ise": list(range(7)), "stable": [True] * 7}
