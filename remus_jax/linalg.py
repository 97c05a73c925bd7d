"""Small dense linear algebra written as explicit multiply-adds, with no LAPACK call.

The simulator's matrices are 3x3 or smaller. Written with `@`, `jnp.sum` or einsum,
a product of a vmapped batch of such matrices becomes a batched dot or a reduction
that XLA:CPU runs through slow generic kernels at large batch sizes; as explicit
multiply-adds over the (static) small dimension it fuses into elementwise loops.
`expm` is the matrix exponential the exact sampling uses, and `zoh` the zero-order-hold
sampling built on it; `solve` and `det` are Gaussian elimination with partial pivoting, and `inverse` the closed
form of a matrix of up to three states.

No traced program calls LAPACK. jaxlib 0.10.2's CPU LAPACK kernels split a batched call
into tasks on XLA:CPU's intra-op thread pool and block their own pool thread until the
tasks are done; when every pool thread is inside such a call (two concurrent batched
solves on a 2-core machine), none is left to run the tasks and the program waits
forever at 0% CPU. A default 6-DOF tune of the heave H2 hung that way in its frequency
responses' complex solves (`lapack_ctrsm_ffi` under `ParallelBatchMap` on both pool
threads). The eigenvalues `remus_jax.analysis.closed_loop.decay_rate` needs come from
numpy on the host instead (`spectral_radius`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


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


def matmul(a: jax.Array, b: jax.Array) -> jax.Array:
    """a @ b for small matrices, as a broadcast product and a sum over the inner dimension."""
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
        result = identity + matmul(scaled, result) / order

    def square(value, count):
        squared = matmul(value, value)
        keep = count < squarings
        return jnp.where(keep, squared, value), None

    # A fixed-length scan with masked steps (not a while loop) keeps reverse mode available.
    result, _ = jax.lax.scan(square, result, jnp.arange(MAX_SQUARINGS))
    return result


def solve(A: jax.Array, B: jax.Array) -> jax.Array:
    """A^-1 B for a small square A (n static) and B of shape (n,) or (n, k), real or complex: Gaussian
    elimination with partial pivoting (LAPACK's getrf + getrs, unblocked), unrolled over n; vmap it over
    a batch. Differentiable everywhere but where the pivot order changes (there it is one-sided)."""
    n = A.shape[-1]
    dtype = jnp.result_type(A, B)
    columns = B.reshape(n, -1)
    work, _ = _eliminate(jnp.concatenate([A.astype(dtype), columns.astype(dtype)], axis=1), n)
    upper, right = work[:, :n], work[:, n:]
    solution = [None] * n
    for k in reversed(range(n)):
        row = right[k]
        for j in range(k + 1, n):
            row = row - upper[k, j] * solution[j]
        solution[k] = row / upper[k, k]
    return jnp.stack(solution).reshape(B.shape)


def inverse(A: jax.Array) -> jax.Array:
    """A^-1 of a small square A, real or complex: the adjugate over the determinant in closed form for n <= 3 (the
    H2, PD and IMC controllers' 1 to 3 states), else `solve` against the identity. Against the elimination the closed form is a few
    dozen multiply-adds with no pivot selects: tracing a design through it (its Tustin sampling, its frequency
    responses) makes a program a fifth the size, which compiles five times faster."""
    n = A.shape[-1]
    if n == 1:
        return 1.0 / A
    if n == 2:
        a, b, c, d = A[0, 0], A[0, 1], A[1, 0], A[1, 1]
        return jnp.stack([jnp.stack([d, -b]), jnp.stack([-c, a])]) / (a * d - b * c)
    if n == 3:
        # cofactor[i][j] of A, by the cyclic form of the 2 x 2 minors.
        cofactor = [[A[(i + 1) % 3, (j + 1) % 3] * A[(i + 2) % 3, (j + 2) % 3]
                     - A[(i + 1) % 3, (j + 2) % 3] * A[(i + 2) % 3, (j + 1) % 3] for j in range(3)] for i in range(3)]
        determinant = A[0, 0] * cofactor[0][0] + A[0, 1] * cofactor[0][1] + A[0, 2] * cofactor[0][2]
        return jnp.stack([jnp.stack([cofactor[j][i] for j in range(3)]) for i in range(3)]) / determinant
    return solve(A, jnp.eye(n, dtype=A.dtype))


def det(A: jax.Array) -> jax.Array:
    """The determinant of a small square A (n static), by the elimination of `solve`."""
    n = A.shape[-1]
    work, product = _eliminate(A, n)
    for k in range(n):
        product = product * work[k, k]
    return product


def _eliminate(work: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """Forward elimination with partial pivoting on the first n columns of `work` (n rows): the upper
    triangle, with the rows' right-hand sides alongside, and the sign of the row permutation."""
    rows = jnp.arange(n)
    sign = jnp.ones((), work.dtype)
    for k in range(n):
        work, moved = _pivot(work, rows, k)
        sign = jnp.where(moved, -sign, sign)
        factors = jnp.where(rows > k, work[:, k] / work[k, k], 0.0)
        work = work - factors[:, None] * work[k][None, :]
    return work, sign


def _pivot(work: jax.Array, rows: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """`work` with row k swapped for the row at or below k with the largest |entry| in column k, and
    whether it moved (selects, not gathers, so a vmapped batch stays elementwise)."""
    magnitude = jnp.where(rows >= k, jnp.abs(work[:, k]), -1.0)
    index = jnp.argmax(magnitude)
    chosen = rows == index
    pivot_row = jnp.sum(jnp.where(chosen[:, None], work, 0.0), axis=0)
    swapped = jnp.where(chosen[:, None], work[k][None, :], work)
    return jnp.where((rows == k)[:, None], pivot_row[None, :], swapped), index != k


def zoh(A: jax.Array, B: jax.Array, h) -> tuple[jax.Array, jax.Array]:
    """Zero-order-hold sampling over h: (e^{A h}, integral_0^h e^{A s} ds B), for B of shape
    (n,) or (n, m), from the exponential of the augmented matrix [[A, B], [0, 0]]."""
    n = A.shape[0]
    columns = B.reshape(n, -1)
    m = columns.shape[1]
    augmented = jnp.zeros((n + m, n + m), dtype=jnp.result_type(A, columns)).at[:n, :n].set(A).at[:n, n:].set(columns)
    exponential = expm(augmented * h)
    return exponential[:n, :n], exponential[:n, n:].reshape(B.shape)


@jax.custom_jvp
def spectral_radius(matrix: jax.Array) -> jax.Array:
    """max |eigenvalue| of a real square matrix (vmap it over a batch), traceable and differentiable.

    The eigenvalues come from numpy on the host (`jax.pure_callback`), never from jaxlib's LAPACK kernels
    (see the module notes). The derivative is first-order perturbation theory of the dominant eigenvalue
    lambda with right and left eigenvectors v, w (w^T v = 1): d lambda = w^T dA v, so
    d|lambda| = Re(conj(lambda) / |lambda| w^T dA v); it is checked against finite differences in
    tests/test_linalg.py. A defective dominant eigenvalue (w^T v = 0) gets a zero derivative.
    """
    return _dominant(matrix)[0]


@spectral_radius.defjvp
def _spectral_radius_jvp(primals, tangents):
    (matrix,), (tangent,) = primals, tangents
    radius, gradient = _dominant(matrix)
    return radius, jnp.sum(gradient * tangent, axis=(-2, -1))


def _dominant(matrix: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(spectral radius, its gradient with respect to the matrix), from the host."""
    shapes = (jax.ShapeDtypeStruct(matrix.shape[:-2], matrix.dtype), jax.ShapeDtypeStruct(matrix.shape, matrix.dtype))
    return jax.pure_callback(_dominant_on_host, shapes, matrix, vmap_method="expand_dims")


def _dominant_on_host(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dtype = matrix.dtype
    matrix = np.asarray(matrix, np.float64)
    n = matrix.shape[-1]
    if n == 0:
        return np.zeros(matrix.shape[:-2], dtype), np.zeros(matrix.shape, dtype)
    values, right = np.linalg.eig(matrix)
    index = np.argmax(np.abs(values), axis=-1)[..., None]
    value = np.take_along_axis(values, index, axis=-1)[..., 0]
    v = np.take_along_axis(right, index[..., None, :], axis=-1)[..., 0]
    # The left eigenvector: the eigenvector of A^T whose eigenvalue is nearest lambda.
    values_t, left = np.linalg.eig(np.swapaxes(matrix, -1, -2))
    nearest = np.argmin(np.abs(values_t - value[..., None]), axis=-1)[..., None]
    w = np.take_along_axis(left, nearest[..., None, :], axis=-1)[..., 0]
    scale = np.sum(w * v, axis=-1)
    radius = np.abs(value)
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = np.conj(value) / radius / scale
        gradient = np.real(factor[..., None, None] * w[..., :, None] * v[..., None, :])
    gradient = np.where(np.isfinite(gradient), gradient, 0.0)
    return radius.astype(dtype), gradient.astype(dtype)
