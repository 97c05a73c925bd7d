"""Tiny dense products written as explicit multiply-adds.

The simulator's matrices are 3x3 or smaller. Written with `@`, `jnp.sum` or einsum,
a product of a vmapped batch of such matrices becomes a batched dot or a reduction
that XLA:CPU runs through slow generic kernels at large batch sizes; as explicit
multiply-adds over the (static) small dimension it fuses into elementwise loops.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def matvec(matrix: jax.Array, vector: jax.Array) -> jax.Array:
    """matrix @ vector for a (m, n) matrix and (n,) vector, n static and small."""
    out = jnp.zeros(matrix.shape[:1], dtype=jnp.result_type(matrix, vector))
    for j in range(vector.shape[0]):
        out = out + matrix[:, j] * vector[j]
    return out


def dot(row: jax.Array, vector: jax.Array) -> jax.Array:
    """row . vector for two (n,) vectors, n static and small."""
    out = jnp.zeros((), dtype=jnp.result_type(row, vector))
    for j in range(vector.shape[0]):
        out = out + row[j] * vector[j]
    return out
