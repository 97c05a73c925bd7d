"""Batches in pieces of one fixed size, so one compiled program serves a batch of any size.

A jitted function of a batch compiles once per batch size. A tune trims, linearises and takes the
margins of fleets of 1, 16, 256, 272, 1000 and 10,000 vehicles, and each size would cost a compile of a
few seconds. `in_chunks` runs such a function on pieces of exactly `size` vehicles, the last padded with
copies of its last vehicle, and drops the padding from the result. It works on concrete batches, on the
host; inside a traced function, call the batched function itself.
"""

from __future__ import annotations

import os
from typing import Callable, TypeVar

import jax
import numpy as np

Result = TypeVar("Result")

CHUNK = 256
"""The piece size the 6-DOF trim, linearisation and margins use."""
CORES = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
"""The cores this process may run on: what a native kernel call spreads its vehicles over
(`remus_jax.native.THREADS`) and what host work in pieces is split over (`remus_jax.analysis.closed_loop`)."""


def padded_piece(start: int, size: int, total: int) -> np.ndarray:
    """The indices start .. start + size - 1 of a batch of `total`, those past its end repeating its last one: a
    piece of exactly `size`, so that one compiled program serves every piece."""
    return np.minimum(np.arange(start, start + size), total - 1)


def in_chunks(function: Callable[..., Result], batch, size: int = CHUNK) -> Result:
    """`function(batch)` for a `function` that maps each vehicle of `batch` (a pytree whose leaves lead
    with the batch axis) on its own, computed on pieces of exactly `size` vehicles and joined."""
    leaves = jax.tree_util.tree_leaves(batch)
    total = int(np.shape(leaves[0])[0])
    if total == 0:
        return function(batch)
    host = jax.tree_util.tree_map(np.asarray, batch)
    results = []
    for start in range(0, total, size):
        index = padded_piece(start, size, total)
        piece = jax.tree_util.tree_map(lambda leaf: jax.device_put(leaf[index]), host)
        kept = min(size, total - start)
        results.append(jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[:kept], function(piece)))
    if len(results) == 1:
        return jax.tree_util.tree_map(jax.device_put, results[0])
    return jax.tree_util.tree_map(lambda *parts: jax.device_put(np.concatenate(parts)), *results)
