"""Result files, written atomically: a reader never sees a half-written file.

With several processes (`experiments.cluster`) only process 0 writes; on the others
every function here is a no-op, so the commands need no branches of their own.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from experiments.cluster import is_writer
from remus_jax.validation import RemusValueError

DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
"""The errors of a device (or a quota) with no space left."""

_WRITTEN: list[list[Path]] = []
"""The lists that `written` blocks open: each file written is added to every one."""


def ensure_dir(path: str | Path) -> Path:
    """Create `path` (and parents) and check that it is a writable folder."""
    path = Path(path)
    if not is_writer():
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RemusValueError(f"cannot create output folder {str(path)!r}: {error.strerror}") from None
    if not os.access(path, os.W_OK):
        raise RemusValueError(f"output folder {str(path)!r} is not writable")
    return path


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write `data` to a temporary file beside `path`, then rename it into place."""
    path = Path(path)
    if not is_writer():
        return path
    descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        # mkstemp creates 0600 files; give the result the usual permissions.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    for files in _WRITTEN:
        files.append(path)
    return path


@contextlib.contextmanager
def written() -> Iterator[list[Path]]:
    """The files written inside the block, in order (a run that cannot finish removes them: `discard`)."""
    files: list[Path] = []
    _WRITTEN.append(files)
    try:
        yield files
    finally:
        _WRITTEN.remove(files)


def discard(files: list[Path], keep: tuple[str, ...] = ()) -> list[Path]:
    """Remove `files` (but those named in `keep`), so that a run that could not finish leaves no partial
    results beside complete ones; returns the files removed."""
    removed = []
    for path in dict.fromkeys(files):
        if path.name not in keep and path.exists():
            path.unlink()
            removed.append(path)
    return removed


def jsonable(value: Any) -> Any:
    """Convert arrays and numpy scalars to JSON types; non-finite numbers become None."""
    if isinstance(value, dict):
        return {str(key): jsonable(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(item) for item in value]
    if hasattr(value, "shape") or isinstance(value, np.generic):
        array = np.asarray(value)
        return jsonable(array.tolist()) if array.ndim else jsonable(array.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def write_json(path: str | Path, payload: Any) -> Path:
    """Atomically write `payload` as indented JSON."""
    text = json.dumps(jsonable(payload), indent=2, sort_keys=False) + "\n"
    return write_bytes(path, text.encode())


def write_npz(path: str | Path, **arrays: Any) -> Path:
    """Atomically write numpy arrays to an .npz file."""
    buffer = io.BytesIO()
    np.savez(buffer, **{name: np.asarray(array) for name, array in arrays.items()})
    return write_bytes(path, buffer.getvalue())


def write_figure(path: str | Path, figure) -> Path:
    """Atomically save a matplotlib figure (format from the suffix), laid out by the figure itself (`tight_layout`
    in `experiments.plots`): a tight bounding box here would draw it once more (about 0.2 s a figure)."""
    path = Path(path)
    buffer = io.BytesIO()
    figure.savefig(buffer, format=path.suffix.lstrip(".") or "png", dpi=120)
    return write_bytes(path, buffer.getvalue())
