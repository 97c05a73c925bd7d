"""Recordings for the rerun viewer: where they go (`--rerun`) and what each command logs.

Entity paths, read top-down:

    run/config                                 the run's settings and results (Markdown)
    <group>/<name>/depth/z, depth/z_d          depth and its reference [m]
    <group>/<name>/pitch/theta, pitch/theta_d  pitch and the depth loop's pitch command [deg]
    <group>/<name>/fin/command, fin/applied    stern plane before and after the limits [deg]
    <group>/<name>/fin/limit                   the fin limit, +-13.6 deg by default
    <group>/<name>/disturbance/d, d1           output disturbances (d in deg, d1 in m)
    fleet/<name>/<signal>/band                 p5, p50, p95 over the fleet (one entity, three series)
    fleet/<name>/<signal>/worst                the vehicle with the largest ISE
    fleet/<name>/<signal>/vehicles             up to 64 vehicles, one multi-series entity
    tuning/loss, lam, lam_bar, grad_norm       per iteration
    tuning/nominal/depth                       the nominal depth response at each iteration
                                               (a line: x in minutes, y the depth in m, down)

<group> is "nominal" (reproduce), "vehicle" (simulate) or "worst" (batch). Timelines:
`sim_time` (a duration, s) for every signal, `iteration` (a sequence) for tuning.
Everything is converted to numpy before it is logged.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import shutil
import socket
import sys
import urllib.parse
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from experiments import outputs
from experiments.cluster import is_writer
from remus_jax.scenario import REMUS_FIN_LIMIT

APPLICATION_ID = "remus-jax"
DEFAULT_FILE = "run.rrd"
FLEET_SUBSAMPLE = 64
"""Fleets log at most this many individual vehicles."""
MODES = ("off", "spawn", "save", "connect")
CONNECT_TIMEOUT_S = 1.0
FLUSH_TIMEOUT_S = 20.0
FULL_DISK_BYTES = 1 << 20
"""A device with less free space than this [bytes] counts as full when the recording's flush fails."""
"""A viewer that stops reading cannot hold a finished run longer than this."""
BAND_COLORS = [(31, 119, 180), (0, 0, 0), (31, 119, 180)]
"""p5, p50, p95 of a fleet in the viewer: bold blue bounds around a bold black median."""
WORST_COLOR = (214, 39, 40)
VEHICLE_COLOR = (170, 170, 170)
FLEET_SIGNALS = {"z": ("depth", 1.0), "theta": ("pitch", np.degrees(1.0)), "delta_s_cmd": ("fin", np.degrees(1.0))}
"""Envelope field -> (entity name, scale to the logged unit)."""


@dataclasses.dataclass(frozen=True)
class Target:
    """Where a recording goes: off, spawn (a viewer), save (a file) or connect (a running viewer).

    `where` is the file of "save" (None: DIR/run.rrd) or the URL of "connect".
    """

    mode: str = "save"
    where: str | None = None


def parse_target(text: str) -> Target:
    """`--rerun` value -> Target: off | spawn | save | save:PATH | connect | connect:URL."""
    mode, _, where = text.partition(":")
    if mode not in MODES or (mode in ("off", "spawn") and where) or (_ and not where):
        raise ValueError(f"--rerun {text!r} is not allowed; use off, spawn, save, save:PATH, connect or connect:URL "
                         f"(e.g. connect:rerun+http://127.0.0.1:9876/proxy)")
    if mode == "connect" and where:
        url = urllib.parse.urlparse(where)
        try:
            port = url.port
        except ValueError:
            port = 0
        if url.scheme not in ("rerun", "rerun+http", "rerun+https") or not url.hostname or port == 0:
            raise ValueError(f"--rerun connect URL {where!r} is not allowed; it must look like "
                             f"rerun+http://HOST:PORT/proxy, PORT a whole number from 1 to 65535")
    return Target(mode, where or None)


def _disk_full(path: Path) -> bool:
    """Whether the device holding `path` has (next to) no space left: the recording's writer reports a failed
    write as a RuntimeError that names no errno."""
    try:
        return shutil.disk_usage(path.parent).free < FULL_DISK_BYTES
    except OSError:
        return False


def warn(message: str) -> None:
    print(f"remus-jax: warning: {message}", file=sys.stderr)


class Recording:
    """An open recording stream, or nothing when `--rerun off` or on any process but the first of
    several (then every call is a no-op).

    Files are written under a temporary name (PATH.partial) and renamed only when the
    run finishes: a run that fails or is interrupted leaves its recording as PATH.partial,
    and never touches the recording of an earlier, finished run at PATH.
    """

    def __init__(self, target: Target, out: Path, blueprint: rrb.Blueprint | None = None) -> None:
        self.stream: rr.RecordingStream | None = None
        self.path: Path | None = None
        self._partial: Path | None = None
        if target.mode == "off" or not is_writer():
            return
        path = Path(target.where) if target.mode == "save" and target.where else Path(out) / DEFAULT_FILE
        problem = _unwritable(path)
        if problem:
            warn(f"cannot write the rerun recording to {str(path)!r} ({problem}); the run goes on without one")
            return
        if _disk_full(path):
            # rerun's file sink blocks when it cannot write its header: refuse before opening it.
            raise OSError(errno.ENOSPC, "no space left for the rerun recording", str(path))
        self.path, self._partial = path, path.with_name(path.name + ".partial")
        sinks = [rr.FileSink(str(self._partial))]
        if target.mode == "spawn":
            sinks += _spawned_viewer(path)
        elif target.mode == "connect":
            sinks += _connected_viewer(target.where, path)
        self.stream = rr.RecordingStream(APPLICATION_ID)
        self.stream.set_sinks(*sinks, default_blueprint=blueprint)

    def close(self, finished: bool = True, quiet: bool = False) -> Path | None:
        """Flush and close; a `finished` run's file moves into place. Returns the file written
        (PATH, or PATH.partial for an unfinished run, named on stderr unless `quiet`; None when
        nothing was written)."""
        if self.stream is None:
            return None
        stream, self.stream = self.stream, None
        try:
            stream.flush(timeout_sec=FLUSH_TIMEOUT_S if finished else 2.0)
        except RuntimeError as error:
            if not finished:
                return self._partial  # the run's own error is the one to report
            if _disk_full(self._partial):
                raise OSError(errno.ENOSPC, "no space left for the rerun recording", str(self._partial)) from error
            raise
        finally:
            stream.disconnect()
        if not finished:
            if not quiet:
                print(f"rerun recording of the unfinished run: {self._partial}", file=sys.stderr)
            return self._partial
        os.replace(self._partial, self.path)
        print(f"rerun recording: {self.path} (open it with: rerun {self.path})")
        return self.path

    @property
    def active(self) -> bool:
        """False when nothing is recorded (`--rerun off`, or not the writing process): logging is then a no-op,
        and what is computed only to be logged can be skipped."""
        return self.stream is not None

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, kind, error, trace) -> None:
        # After Ctrl-C the command line's one line says where the partial recording is; after a full disk, that
        # it is removed.
        quiet = kind is not None and (issubclass(kind, KeyboardInterrupt) or (
            issubclass(kind, OSError) and error.errno in outputs.DISK_FULL))
        self.close(finished=kind is None, quiet=quiet)

    def text(self, entity: str, markdown: str) -> None:
        if self.stream is not None:
            self.stream.log(entity, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)

    def series(self, entity: str, t: np.ndarray, values: np.ndarray, names: Sequence[str] | str | None = None,
               *, colors: Sequence | None = None, widths: Sequence[float] | None = None) -> None:
        """Scalars over `sim_time`: values (T,) for one series, (T, k) for k series in one entity
        (named, and optionally coloured (RGB) and sized, one entry per series)."""
        if self.stream is None:
            return
        values = np.asarray(values, dtype=np.float64)
        if names is not None:
            self.stream.log(entity, rr.SeriesLines(names=[names] if isinstance(names, str) else list(names),
                                                   colors=colors, widths=widths), static=True)
        self.stream.send_columns(entity, indexes=[rr.TimeColumn("sim_time", duration=np.asarray(t, dtype=float))],
                                 columns=rr.Scalars.columns(scalars=values))

    def at_iteration(self, iteration: int, values: Mapping[str, float], curves: Mapping[str, np.ndarray]) -> None:
        """Scalars `values` and 2-D lines `curves` ((n, 2) points) at one `iteration`."""
        if self.stream is None:
            return
        self.stream.set_time("iteration", sequence=iteration)
        for entity, value in values.items():
            self.stream.log(entity, rr.Scalars(float(value)))
        for entity, points in curves.items():
            self.stream.log(entity, rr.LineStrips2D([np.asarray(points, dtype=np.float32)]))


def _unwritable(path: Path) -> str | None:
    """Why `path` cannot take a file, or None."""
    if path.is_dir():
        return "it is a folder"
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        return f"folder {str(parent)!r} does not exist"
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        return "permission denied"
    return None


def _has_display() -> bool:
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _spawned_viewer(path: Path) -> list:
    """A gRPC sink to a freshly started viewer, or none (with the reason) when none can start."""
    if not _has_display():
        warn(f"no display (DISPLAY and WAYLAND_DISPLAY are unset), so no viewer was started; "
             f"the recording is saved to {path}")
        return []
    try:
        rr.spawn(connect=False)
    except Exception as error:  # The viewer binary is an external program: report, do not fail the run.
        warn(f"the rerun viewer did not start ({error}); the recording is saved to {path}")
        return []
    return [rr.GrpcSink()]


def _connected_viewer(url: str | None, path: Path) -> list:
    """A gRPC sink to the viewer at `url`, or none (with the reason) when nothing listens there."""
    parsed = urllib.parse.urlparse(url or "rerun+http://127.0.0.1:9876/proxy")
    address = (parsed.hostname, parsed.port or 9876)
    try:
        socket.create_connection(address, timeout=CONNECT_TIMEOUT_S).close()
    except OSError as error:
        warn(f"nothing is listening at {parsed.geturl()} ({error.strerror or error}); "
             f"the recording is saved to {path} instead")
        return []
    return [rr.GrpcSink(parsed.geturl())]


def log_trajectory(recording: Recording, prefix: str, trajectory, fin_limit: float | None = None) -> None:
    """One vehicle's run under `prefix` (see the module docstring for the layout)."""
    if recording.stream is None:
        return
    run = {name: np.asarray(value) for name, value in trajectory._asdict().items()}
    t = run["t"]
    degrees = np.degrees
    limit = degrees(fin_limit if fin_limit is not None else REMUS_FIN_LIMIT)
    signals = {
        "depth/z": (run["z"], "z"), "depth/z_d": (run["z_d"], "z_d"),
        "pitch/theta": (degrees(run["theta"]), "theta"), "pitch/theta_d": (degrees(run["theta_d"]), "theta_d"),
        "fin/command": (degrees(run["delta_s_cmd"]), "command"), "fin/applied": (degrees(run["delta_s"]), "applied"),
        "disturbance/d": (degrees(run["d"]), "d [deg]"), "disturbance/d1": (run["d1"], "d1 [m]"),
    }
    for entity, (values, name) in signals.items():
        recording.series(f"{prefix}/{entity}", t, values, name)
    # The limit is a constant: its two ends are enough for the viewer to draw it.
    ends = np.array([t[0], t[-1]])
    recording.series(f"{prefix}/fin/limit", ends, np.array([[limit, -limit], [limit, -limit]]), ["+limit", "-limit"])


def log_fleet(recording: Recording, name: str, envelope: Mapping, worst=None) -> None:
    """A fleet's p5/p50/p95 bands, its worst vehicle and a subsample of its vehicles, per signal."""
    if recording.stream is None:
        return
    t = np.asarray(envelope["t"])
    # The worst vehicle's full run, thinned to about the envelope's sampling.
    stride = None if worst is None else max(1, len(np.asarray(worst.t)) // len(t))
    for field, (signal, scale) in FLEET_SIGNALS.items():
        prefix = f"fleet/{name}/{signal}"
        # The vehicles first, thin and grey, so that the band is drawn over them.
        runs = np.asarray(envelope["runs"][field])[:FLEET_SUBSAMPLE]
        recording.series(f"{prefix}/vehicles", t, runs.T * scale, [f"vehicle {i}" for i in range(runs.shape[0])],
                         colors=[VEHICLE_COLOR] * runs.shape[0], widths=[0.5] * runs.shape[0])
        recording.series(f"{prefix}/band", t, np.asarray(envelope[field]).T * scale, ["p5", "p50", "p95"],
                         colors=BAND_COLORS, widths=[2.5, 2.5, 2.5])
        if worst is not None:
            values = np.asarray(getattr(worst, field))
            recording.series(f"{prefix}/worst", np.asarray(worst.t)[::stride], values[::stride] * scale, "worst",
                             colors=[WORST_COLOR], widths=[2.0])


def depth_curve(trajectory) -> np.ndarray:
    """(n, 2) points of the depth response: minutes, metres (the 2-D view's y axis points down, like depth)."""
    t, z = np.asarray(trajectory.t), np.asarray(trajectory.z)
    stride = max(1, len(t) // 2000)
    return np.stack([t[::stride] / 60.0, z[::stride]], axis=1)


def _whole_run(timeline: str) -> rrb.VisibleTimeRange:
    """A view's visible range: the whole timeline (the viewer's default is a window near the cursor)."""
    return rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                                end=rrb.TimeRangeBoundary.infinite())


def _series_view(origin: str, timeline: str, name: str | None = None) -> rrb.TimeSeriesView:
    """A time-series view of the whole run; a view with its own `name` (which says how its series
    are drawn) hides its legend."""
    legend = None if name is None else rrb.PlotLegend(visible=False)
    # Both the data shown (time_ranges) and the x axis's initial view (axis_x) span the whole run: with
    # the data range alone, a fleet's views were seen to open on a window at the run's end.
    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    return rrb.TimeSeriesView(origin=origin, name=name or origin, time_ranges=[_whole_run(timeline)],
                              axis_x=rrb.TimeAxis(view_range=whole), plot_legend=legend)


def blueprint(sections: Mapping[str, Sequence[str]], *, iteration_views: Sequence[str] = (),
              curve_views: Sequence[str] = (), names: Mapping[str, str] | None = None) -> rrb.Blueprint:
    """Tabs of time-series views: {tab title: [entity origins]}, plus the run/config text.

    Every time-series view shows its whole run, against `sim_time` (seconds). With
    `iteration_views` (plotted against the `iteration` timeline) or `curve_views` (2-D
    views: the tuning replay), their "tuning" tab comes first and the viewer opens on it,
    on the `iteration` timeline. `names` gives views titles other than their origin.
    """
    names = names or {}
    tabs = [rrb.Vertical(*(_series_view(origin, "sim_time", names.get(origin)) for origin in origins), name=title)
            for title, origins in sections.items()]
    panels = []
    if iteration_views or curve_views:
        views = [_series_view(origin, "iteration") for origin in iteration_views]
        views += [rrb.Spatial2DView(origin=origin, name=f"{origin} (x: min, y: m down)") for origin in curve_views]
        tabs.insert(0, rrb.Grid(*views, name="tuning"))
        panels.append(rrb.TimePanel(state="collapsed", timeline="iteration"))
    tabs.append(rrb.TextDocumentView(origin="run/config", name="config and results"))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), *panels, collapse_panels=True)


def trajectory_views(prefix: str) -> list[str]:
    """The origins of one vehicle's time-series views."""
    return [f"{prefix}/{signal}" for signal in ("depth", "pitch", "fin", "disturbance")]


def fleet_views(name: str) -> list[str]:
    return [f"fleet/{name}/{signal}" for signal, _ in FLEET_SIGNALS.values()]


def fleet_view_names(name: str) -> dict[str, str]:
    """Titles of a fleet's views, which say how each series is drawn (their legends are hidden:
    64 vehicle names would fill them)."""
    return {origin: f"{origin}: p5/p95 blue, p50 black, worst red, {FLEET_SUBSAMPLE} vehicles grey"
            for origin in fleet_views(name)}


def config_document(title: str, settings: Mapping, results: Sequence[str]) -> str:
    """Markdown for run/config: the settings as JSON and the printed results tables."""
    text = json.dumps(outputs.jsonable(settings), indent=2, default=str)
    blocks = "\n\n".join(f"```\n{table}\n```" for table in results)
    return f"# {title}\n\n## Settings\n\n```json\n{text}\n```\n\n## Results\n\n{blocks}\n"
