"""Who may write an output folder: finished results are kept unless `--overwrite` asks otherwise, and one
run writes a folder at a time (a lock file, held for the run).

A folder holds finished results when it holds a file that only a command's finished run writes
(`FINISHED`). Every command refuses such a folder up front, naming what is there, unless it is given
`--overwrite`; a resumed tune (`--resume`) checks its own folder (`experiments.tune.pipeline.preflight`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from pathlib import Path
from typing import Iterator

from remus_jax.validation import RemusValueError

FINISHED = (
    ("result.json", "tune"),
    ("front.json", "tune --front"),
    ("summary.json", "batch"),
    ("steps.json", "steps"),
    ("trajectory.npz", "simulate"),
    ("metrics.json", "reproduce"),
    ("run.rrd", "run (its rerun recording)"),
)
"""(file, the command whose finished run writes it), in the order a folder's owner is named: each file is
written last, or only, by a run that finished (a failed or interrupted one leaves run.rrd.partial)."""

LOCK_FILE = ".remus-jax.lock"
"""The lock file a running command holds in its output folder (it names the process)."""

RESUMABLE = ("checkpoint.json", "checkpoint_state.npz", "history.csv")
"""A tune's checkpoint files: a run that fails keeps them, so that `--resume` can continue it."""


def finished_results(out: Path) -> tuple[str, str] | None:
    """(file, command) of the finished results `out` holds, or None."""
    if not out.is_dir():
        return None
    for name, command in FINISHED:
        if (out / name).exists():
            return name, command
    return None


def refuse_finished(out: Path, overwrite: bool) -> None:
    """Raise `RemusValueError` when `out` holds a finished run's results and `overwrite` is not asked."""
    found = finished_results(out)
    if found is None or overwrite:
        return
    name, command = found
    raise RemusValueError(f"--out {str(out)!r} holds the finished results of a {command} ({name}); choose another "
                          f"--out, or add --overwrite to replace them")


@contextlib.contextmanager
def held(out: Path, command: str) -> Iterator[None]:
    """Hold `out`'s lock file for the duration (creating the folder); a folder another live process holds is a
    `RemusValueError` naming that process. The lock is an advisory `flock`, so a run that was killed leaves
    no stale lock: its file is taken over."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RemusValueError(f"cannot create output folder {str(out)!r}: {error.strerror}") from None
    path = out / LOCK_FILE
    while True:
        try:
            descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as error:
            raise RemusValueError(f"output folder {str(out)!r} is not writable: {error.strerror}") from None
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            holder = os.read(descriptor, 200).decode(errors="replace").strip() or "another process"
            os.close(descriptor)
            if error.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            raise RemusValueError(f"--out {str(out)!r} is in use by {holder}; wait for it to finish, or choose "
                                  f"another --out") from None
        # The holder before us may have removed the file between our open and our lock: lock the one in place.
        try:
            if os.fstat(descriptor).st_ino == os.stat(path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(descriptor)
    try:
        os.ftruncate(descriptor, 0)
        os.write(descriptor, f"remus-jax {command} (process {os.getpid()})\n".encode())
        HELD.add(path)
        yield
    finally:
        HELD.discard(path)
        with contextlib.suppress(OSError):
            path.unlink()
        os.close(descriptor)


HELD: set[Path] = set()
"""The lock files this process holds (`held`)."""


def release_held() -> None:
    """Remove every lock file this process holds: for an exit that skips `held`'s own clean-up (an interrupt
    that `os._exit`s while XLA runs, `experiments.interrupts`)."""
    for path in list(HELD):
        with contextlib.suppress(OSError):
            path.unlink()
