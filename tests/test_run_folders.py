"""Output folders: a finished run's results are never overwritten unless asked, one run writes a folder at a
time, a full disk is one line with no partial results, and SIGTERM stops a run as Ctrl-C does."""

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from experiments import outputs, run_folder
from cli_runs import attempt_printing as attempt

SHORT = ["--dt", "0.1", "--horizon", "1000", "--rerun", "off"]
"""A simulate or batch run of a second or so: the paper's scenario cut to 1000 s at dt = 0.1, no recording."""


def fingerprint(folder):
    """{file: (sha256, mtime_ns)} of every file under `folder`."""
    return {str(path.relative_to(folder)): (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns)
            for path in sorted(folder.rglob("*")) if path.is_file()}


@pytest.mark.parametrize("marker, owner", run_folder.FINISHED)
@pytest.mark.parametrize("command", [["simulate"], ["batch", "--samples", "4"], ["steps"], ["reproduce"], ["tune"]])
def test_every_command_refuses_a_folder_that_holds_any_finished_results(tmp_path, capsys, marker, owner, command):
    (tmp_path / marker).write_bytes(b"finished")
    (tmp_path / "other.txt").write_text("a user's notes")
    before = fingerprint(tmp_path)
    status, _, err = attempt([*command, "--out", tmp_path], capsys)
    assert status == 2 and err.count("\n") == 1, err
    assert f"holds the finished results of a {owner} ({marker}); choose another --out, or add --overwrite" in err
    assert fingerprint(tmp_path) == before


@pytest.mark.slow
def test_a_batch_into_its_own_finished_folder_is_refused_and_overwrite_replaces_it(tmp_path, capsys):
    status, _, _ = attempt(["batch", "--samples", "4", *SHORT, "--out", tmp_path], capsys)
    assert status == 0 and (tmp_path / "summary.json").exists()
    before = fingerprint(tmp_path)
    status, _, err = attempt(["batch", "--samples", "4", *SHORT, "--out", tmp_path], capsys)
    assert status == 2 and "finished results of a batch (summary.json)" in err
    assert fingerprint(tmp_path) == before
    status, _, _ = attempt(["batch", "--samples", "4", *SHORT, "--overwrite", "--out", tmp_path], capsys)
    assert status == 0 and fingerprint(tmp_path)["summary.json"] != before["summary.json"]
    assert run_folder.LOCK_FILE not in fingerprint(tmp_path)


@pytest.mark.slow
def test_resuming_a_finished_tune_says_so_and_changes_nothing(tiny_tune, capsys):
    folder, _, _ = tiny_tune
    before = fingerprint(folder)
    status, out, err = attempt(["tune", "--config", folder.parent / "tiny.toml", "--precision", "64", "--resume",
                                "--out", folder], capsys)
    assert status == 0 and "is finished (result.json); there is nothing to resume" in out, err
    assert fingerprint(folder) == before


@pytest.mark.slow
def test_a_folder_in_use_is_refused_at_once_naming_the_process_that_holds_it(tmp_path, capsys):
    with run_folder.held(tmp_path, "tune"):
        started = time.monotonic()
        status, _, err = attempt(["simulate", *SHORT, "--out", tmp_path], capsys)
        assert time.monotonic() - started < 5
        assert status == 2 and err.count("\n") == 1, err
        assert f"is in use by remus-jax tune (process {os.getpid()}); wait for it to finish" in err
        assert set(fingerprint(tmp_path)) == {run_folder.LOCK_FILE}
    # Released: the lock file is gone, and a killed holder's file would be taken over (flock, not the file).
    assert not (tmp_path / run_folder.LOCK_FILE).exists()
    (tmp_path / run_folder.LOCK_FILE).write_text("remus-jax tune (process 1)\n")
    status, _, err = attempt(["simulate", *SHORT, "--out", tmp_path], capsys)
    assert status == 0, err


def _fail_after(monkeypatch, count):
    """Make every atomic write after the first `count` fail as a full disk does."""
    written = []
    real = outputs.os.fsync

    def fsync(descriptor):
        if len(written) >= count:
            raise OSError(errno.ENOSPC, "No space left on device")
        written.append(descriptor)
        real(descriptor)

    monkeypatch.setattr(outputs.os, "fsync", fsync)


@pytest.mark.parametrize("command, count", [(["simulate"], 1),
                                            pytest.param(["batch", "--samples", "4"], 1, marks=pytest.mark.slow),
                                            pytest.param(["batch", "--samples", "4"], 2, marks=pytest.mark.slow)])
def test_a_full_disk_is_one_line_and_leaves_no_partial_results(tmp_path, capsys, monkeypatch, command, count):
    _fail_after(monkeypatch, count)
    status, _, err = attempt([*command, *SHORT[:-2], "--out", tmp_path / "out"], capsys)
    assert status == 1 and err.count("\n") == 1 and "Traceback" not in err, err
    assert f"no space left on the device of --out {str(tmp_path / 'out')!r}" in err and "MiB free" in err
    assert "this run had written is removed" in err or "this run had written are removed" in err
    # Nothing half-done is left: the files written before the failure are gone, and so is the recording.
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def _small_disk(path):
    path.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(path)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {mounted.stderr.decode().strip()}")
    return path


@pytest.mark.parametrize("command", [["simulate"], ["batch", "--samples", "4"]])
def test_a_real_full_disk_with_its_recording_is_one_line(tmp_path, capsys, command):
    disk = _small_disk(tmp_path / "disk")
    try:
        # 600 s at dt = 0.05: the trajectory (about 1 MB) or the recording cannot fit in 64 kB.
        status, _, err = attempt([*command, "--scenario", "deployment", "--out", disk / "run"], capsys)
        assert status == 1 and err.count("\n") == 1 and "Traceback" not in err, err
        assert "no space left on the device of --out" in err
        assert not (disk / "run").exists() or list((disk / "run").iterdir()) == []
    finally:
        subprocess.run(["umount", str(disk)], check=False)


@pytest.mark.slow
def test_two_runs_into_one_folder_at_once_the_second_refused_and_the_first_unharmed(tmp_path):
    folder = tmp_path / "run"
    argv = [sys.executable, "-m", "experiments.cli", "batch", "--samples", "20000", "--dt", "0.05", "--out",
            str(folder)]
    first = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not (folder / run_folder.LOCK_FILE).exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    second = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert second.returncode == 2 and f"is in use by remus-jax batch (process {first.pid})" in second.stderr
    out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert json.loads((folder / "summary.json").read_text())["n"] == 20000
    assert (folder / "run.rrd").exists() and not (folder / run_folder.LOCK_FILE).exists()


@pytest.mark.slow
def test_sigterm_exits_143_with_one_line_like_ctrl_c(tmp_path):
    process = subprocess.Popen([sys.executable, "-m", "experiments.cli", "batch", "--samples", "2000000", "--out",
                                str(tmp_path / "run")], stderr=subprocess.PIPE, text=True,
                               env=dict(os.environ, PYTHONUNBUFFERED="1"))
    time.sleep(8)
    assert process.poll() is None, process.stderr.read()
    process.send_signal(signal.SIGTERM)
    status = process.wait(timeout=30)
    err = process.stderr.read()
    assert status == 143, err
    assert err.count("\n") == 1 and "remus-jax: terminated (SIGTERM); the run did not finish" in err, err


def test_an_exit_that_skips_the_folders_clean_up_still_removes_its_lock(tmp_path):
    # What the interrupt watcher calls before it ends the process while XLA runs (experiments.interrupts).
    from experiments.run_folder import LOCK_FILE, held, release_held

    with held(tmp_path / "run", "tune"):
        assert (tmp_path / "run" / LOCK_FILE).exists()
        release_held()
        assert not (tmp_path / "run" / LOCK_FILE).exists()
    release_held()
