"""Tiny dense products written as explicit multiply-adds.

The simulator's matrices are 3x3 or smaller. Written with `@`, `jnp.sum` or einsum,
a product of a vmapped batch of such matrices becomes a batched dot or a reduction
that XLA:CPU runs through slow generic kernels at large batch sizes; as explicit
multiply-adds over the (static) small dimension it fuses into elementwise loops.
`expm` is the matrix exponential the exact sampling uses, free of LAPACK calls, and
`zoh` the zero-order-hold sampling built on it.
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


MAX_SQUARINGS = 30
TAYLOR_TERMS = 12


def _matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)


def expm(matrix: jax.Array) -> jax.Array:
    """Matrix exponential of a small square matrix: scaling, Taylor series, squaring.

    Replaces `jax.scipy.linalg.expm`, which calls LAPACK's LU (getrf/trsm): XLA:CPU
    was seen to deadlock running those batched over 2,048 or more vehicles beside
    the simulation's loops (jax 0.10.2), and batched tiny LAPACK calls are slow. Here
    s = ceil(log2 |M|_1) + 2 (at least 0) makes |M / 2^s| <= 1/4, where 12 Taylor
    terms (Horner form) are accurate to (1/4)^13 / 13! ~ 2e-18; then s <= 30
    squarings (|M|_1 up to 2^28), masked in a fixed-length scan. It runs once per
    vehicle, outside the time loop. Differentiable: s is piecewise constant.
    """
    n = matrix.shape[0]
    norm = jnp.max(jnp.sum(jnp.abs(matrix), axis=0))
    squarings = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-30))) + 2, 0, MAX_SQUARINGS).astype(jnp.int32)
    scaled = matrix / (2.0 ** squarings.astype(matrix.dtype))
    identity = jnp.eye(n, dtype=matrix.dtype)
    result = identity
    for order in range(TAYLOR_TERMS, 0, -1):
        result = identity + _matmul(scaled, result) / order

    def square(value, count):
        squared = _matmul(value, value)
        keep = count < squarings
        return jnp.where(keep, squared, value), None

    # A fixed-length scan with masked steps (not a while loop) keeps reverse mode available.
    result, _ = jax.lax.scan(square, result, jnp.arange(MAX_SQUARINGS))
    return result


def zoh(A: jax.Array, B: jax.Array, h) -> tuple[jax.Array, jax.Array]:
    """Zero-order-hold sampling over h: (e^{A h}, integral_0^h e^{A s} ds B), for B of shape
    (n,) or (n, m), from the exponential of the augmented matrix [[A, B], [0, 0]]."""
    n = A.shape[0]
    columns = B.reshape(n, -1)
    m = columns.shape[1]
    augmented = jnp.zeros((n + m, n + m), dtype=jnp.result_type(A, columns)).at[:n, :n].set(A).at[:n, n:].set(columns)
    exponential = expm(augmented * h)
    return exponential[:n, :n], exponential[:n, n:].reshape(B.shape)
