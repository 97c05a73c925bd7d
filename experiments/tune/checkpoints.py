"""Checkpoints of a tuning run: checkpoint.json, checkpoint_state.npz and history.csv, each written atomically."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from experiments import outputs
from remus_jax.validation import RemusValueError
from tuning.optimize import Iteration, initial_state


def save_checkpoint(out: Path, fingerprint: str, history: list, wall: list[float], u=None, state=None,
                    outer: dict | None = None) -> None:
    """checkpoint.json (fingerprint, history, wall times, the outer loop's state) and the optimiser state."""
    if u is not None:
        leaves = jax.tree_util.tree_leaves(state)
        buffer = io.BytesIO()
        np.savez(buffer, u=np.asarray(u), **{f"leaf_{i}": np.asarray(leaf) for i, leaf in enumerate(leaves)})
        outputs.write_bytes(out / "checkpoint_state.npz", buffer.getvalue())
    outputs.write_json(out / "checkpoint.json", {
        "fingerprint": fingerprint,
        "history": [record._asdict() for record in history],
        "wall_s": wall,
        "outer": outer,
    })


def load_checkpoint(out: Path, fingerprint: str) -> dict:
    """checkpoint.json of the run in `out`, which must have the same settings."""
    try:
        record = json.loads((out / "checkpoint.json").read_text())
    except FileNotFoundError:
        raise RemusValueError(f"--resume: {str(out)!r} holds no checkpoint of a tuning run") from None
    if record["fingerprint"] != fingerprint:
        raise RemusValueError(
            f"--resume: the run in {str(out)!r} used a different configuration "
            f"(fingerprint {record['fingerprint']}, now {fingerprint}); resume with the same settings"
        )
    return record


def load_optimizer_state(out: Path, settings) -> tuple[jax.Array, Any] | None:
    """(u, optimiser state) of the last checkpoint, or None when none was saved."""
    path = out / "checkpoint_state.npz"
    if not path.exists():
        return None
    arrays = np.load(path)
    u = jnp.asarray(arrays["u"])
    template = initial_state(settings, u)
    leaves, treedef = jax.tree_util.tree_flatten(template)
    state = jax.tree_util.tree_unflatten(
        treedef, [jnp.asarray(arrays[f"leaf_{i}"], dtype=leaf.dtype) for i, leaf in enumerate(leaves)])
    return u, state


def write_history(out: Path, names: tuple[str, ...], history: list[Iteration], wall: list[float]) -> None:
    """history.csv: iteration, loss, the knobs, grad_norm and wall_s."""
    lines = [",".join(("iteration", "loss") + names + ("grad_norm", "wall_s"))]
    lines += [",".join([str(r.iteration), repr(r.loss)] + [repr(v) for v in r.params] + [repr(r.grad_norm), f"{w:.3f}"])
              for r, w in zip(history, wall)]
    outputs.write_bytes(out / "history.csv", ("\n".join(lines) + "\n").encode())


def restored(kind, record: dict):
    """A checkpoint.json record as `kind` (JSON has no tuples)."""
    return kind(**{**record, "params": tuple(record["params"])})
