"""Rerun recordings: written where `--rerun` says, read back with rerun's own reader, bad input handled."""

import collections
import json
import socket
import subprocess
import sys
import time

import pytest
import rerun as rr

from experiments import viewer, viewer_logs
from experiments.cli import main
from tiny import TINY

SHORT = ["--dt", 0.4]
# The paper's 1300 s at dt = 0.4 (the longest step a 0.4 s delay allows): 3250 samples per signal; fleet
# bands keep every step while num_steps < 4000.
STEPS = 3250


def run(argv, capsys):
    status = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def read(path):
    """{entity path: (rows over all its chunks, timelines)} of the recording, and whether a blueprint came with it."""
    reader = rr.chunk.RrdReader(str(path))
    rows, timelines = collections.Counter(), collections.defaultdict(set)
    for chunk in reader.stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
            timelines[chunk.entity_path] |= set(chunk.timeline_names)
    return rows, timelines, bool(reader.blueprints())


@pytest.mark.parametrize("text, target", [
    ("off", viewer.Target("off")), ("spawn", viewer.Target("spawn")), ("save", viewer.Target("save")),
    ("save:/tmp/x.rrd", viewer.Target("save", "/tmp/x.rrd")),
    ("connect", viewer.Target("connect")),
    ("connect:rerun+http://127.0.0.1:9877/proxy", viewer.Target("connect", "rerun+http://127.0.0.1:9877/proxy")),
])
def test_rerun_values(text, target):
    assert viewer.parse_target(text) == target


@pytest.mark.parametrize("argv, fragment", [
    (["--rerun", "file"], "--rerun 'file' is not allowed; use off, spawn, save"),
    (["--rerun", "save:"], "--rerun 'save:' is not allowed"),
    (["--rerun", "off:now"], "--rerun 'off:now' is not allowed"),
    (["--rerun", "connect:localhost:9876"], "connect URL 'localhost:9876' is not allowed"),
])
def test_malformed_rerun_value_is_a_clear_error(argv, fragment, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "--out", str(tmp_path)] + argv)
    assert exit_.value.code == 2 and fragment in capsys.readouterr().err


@pytest.mark.slow
def test_simulate_records_every_signal_on_sim_time(tmp_path, capsys):
    status, out, _ = run(["simulate", "--out", tmp_path, *SHORT], capsys)
    assert status == 0 and f"rerun {tmp_path / 'run.rrd'}" in out
    rows, timelines, has_blueprint = read(tmp_path / "run.rrd")
    assert has_blueprint and not (tmp_path / "run.rrd.partial").exists()
    for signal in ("depth/z", "depth/z_d", "pitch/theta", "pitch/theta_d", "fin/command", "fin/applied",
                   "disturbance/d", "disturbance/d1"):
        assert rows[f"/vehicle/h2/{signal}"] == STEPS
        assert timelines[f"/vehicle/h2/{signal}"] == {"sim_time"}
    assert rows["/vehicle/h2/fin/limit"] == 2


@pytest.mark.slow
def test_batch_records_bands_worst_and_a_columnar_subsample(tmp_path, capsys):
    status, _, _ = run(["batch", "--samples", 80, "--controller", "pd_rate", "--out", tmp_path, *SHORT], capsys)
    assert status == 0
    rows, timelines, _ = read(tmp_path / "run.rrd")
    for signal in ("depth", "pitch", "fin"):
        # One row per sample time, each row holding all series (3 percentiles, 64 vehicles).
        assert rows[f"/fleet/pd_rate/{signal}/band"] == STEPS
        assert rows[f"/fleet/pd_rate/{signal}/vehicles"] == STEPS
        assert rows[f"/fleet/pd_rate/{signal}/worst"] == STEPS
    assert rows["/nominal/pd_rate/depth/z"] == STEPS
    chunks = [chunk for chunk in rr.chunk.RrdReader(str(tmp_path / "run.rrd")).stream()
              if chunk.entity_path == "/fleet/pd_rate/depth/vehicles" and not chunk.is_static]
    batch = chunks[0].to_record_batch()
    scalars = [name for name in batch.schema.names if name.endswith("Scalars:scalars")]
    assert len(batch.column(scalars[0])[0]) == viewer_logs.FLEET_SUBSAMPLE


@pytest.mark.slow
def test_tune_records_each_iteration_for_the_time_slider(tiny_tune):
    folder, result, _ = tiny_tune
    iterations = len(json.loads((folder / "checkpoint.json").read_text())["history"])
    assert iterations == result["iterations"] > 1
    rows, timelines, has_blueprint = read(folder / "run.rrd")
    assert has_blueprint
    for name in ("loss", "lam", "lam_bar", "grad_norm", "nominal/depth"):
        assert rows[f"/tuning/{name}"] == iterations
        assert "iteration" in timelines[f"/tuning/{name}"]
    # The nominal runs at the start and at the tuned point, every step of the tiny scenario.
    steps = TINY.run.scenario.num_steps
    assert rows["/nominal/tuned/depth/z"] == steps and rows["/nominal/start/depth/z"] == steps


@pytest.mark.slow
def test_unwritable_save_path_warns_and_the_run_still_writes(tmp_path, capsys):
    blocked = tmp_path / "blocked"
    blocked.mkdir()
    status, _, err = run(["simulate", "--out", tmp_path / "out", *SHORT, "--rerun", f"save:{blocked}"], capsys)
    assert status == 0 and "cannot write the rerun recording" in err and "it is a folder" in err
    assert (tmp_path / "out" / "metrics.json").exists()
    status, _, err = run(["simulate", "--out", tmp_path / "out", *SHORT, "--rerun", "save:/no/such/folder/x.rrd",
                          "--overwrite"], capsys)
    assert status == 0 and "folder '/no/such/folder' does not exist" in err


def free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_connect_with_nothing_listening_warns_and_saves(tmp_path, capsys):
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    status, _, err = run(["simulate", "--out", tmp_path, *SHORT, "--rerun", f"connect:{url}"], capsys)
    assert status == 0 and f"nothing is listening at {url}" in err
    assert read(tmp_path / "run.rrd")[0]["/vehicle/h2/depth/z"] == STEPS


def test_spawn_without_a_display_says_why_and_saves(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    status, _, err = run(["simulate", "--out", tmp_path, *SHORT, "--rerun", "spawn"], capsys)
    assert status == 0 and "no display" in err and "no viewer was started" in err
    assert (tmp_path / "run.rrd").exists()


def test_connect_streams_to_a_listening_viewer(tmp_path, capsys):
    port = free_port()
    server = subprocess.Popen([sys.executable, "-c", (
        "import rerun as rr, time; rr.init('viewer'); "
        f"print(rr.serve_grpc(grpc_port={port}), flush=True); time.sleep(120)")],
        stdout=subprocess.PIPE, text=True)
    try:
        url = server.stdout.readline().strip()
        assert url.endswith(f":{port}/proxy")
        started = time.perf_counter()
        status, _, err = run(["simulate", "--out", tmp_path, *SHORT, "--rerun", f"connect:{url}"], capsys)
        assert status == 0 and "warning" not in err
        assert time.perf_counter() - started < viewer.FLUSH_TIMEOUT_S
        assert read(tmp_path / "run.rrd")[0]["/vehicle/h2/depth/z"] == STEPS
    finally:
        server.kill()


def test_off_writes_no_recording(tmp_path, capsys):
    status, _, _ = run(["simulate", "--out", tmp_path, *SHORT, "--rerun", "off"], capsys)
    assert status == 0 and not (tmp_path / "run.rrd").exists()


@pytest.mark.slow
@pytest.mark.skipif(__import__("shutil").which("chromium") is None, reason="no chromium on PATH: the web viewer's "
                    "first view can only be looked at in a browser (Debian: apt-get install chromium)")
def test_the_web_viewer_draws_the_batch_and_tune_recordings(tmp_path):
    # benchmarks/viewer_screenshots.py: the recordings opened in rerun's web viewer in headless chromium.
    import subprocess
    import sys

    import matplotlib.image

    done = subprocess.run([sys.executable, "benchmarks/viewer_screenshots.py", "--out", str(tmp_path), "--wait", "45"],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    for name in ("batch", "tune"):
        pixels = matplotlib.image.imread(tmp_path / f"{name}.png")
        # Drawn, not the loading page (pixel std 0.02): the plots' lines and labels (0.07 and 0.12 when recorded).
        assert pixels.shape[0] >= 800 and pixels.shape[1] >= 1500 and float(pixels.std()) > 0.04
