"""Recordings for the rerun viewer: where they go (`--rerun`: off, spawn, save, connect), written under a temporary
name until the run finishes. What each command logs into them, and the entity layout, is `experiments.viewer_logs`.
"""

from __future__ import annotations

import dataclasses
import errno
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

APPLICATION_ID = "remus-jax"
DEFAULT_FILE = "run.rrd"
MODES = ("off", "spawn", "save", "connect")
CONNECT_TIMEOUT_S = 1.0
FLUSH_TIMEOUT_S = 20.0
"""A viewer that stops reading cannot hold a finished run longer than this [s]."""
FULL_DISK_BYTES = 1 << 20
"""A device with less free space than this [bytes] counts as full when the recording's flush fails."""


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
