"""The linear closed loop as one matrix: a linear plant, the whole-step input delay and a cascade.

With every limit out of the loop and no references, disturbances or noise, one
step of the simulated cascade is a linear map of the loop's state

    s = (plant x, pitch controller, depth controller, the n delayed commands),

and the loop is stable exactly when that map's spectral radius is below 1. The
map is assembled from the undelayed loop's blocks (`loop_blocks`: `jax.jacfwd` of the simulator's
own step, `remus_jax.loop.loop_step`, with every limit statically off; the IMC anti-windup model
is driven only by the fin shortfall, which is zero without limits, so it is left out). The plant is any continuous (A, B),
sampled by zero-order hold: the paper's 3-state depth-plane model
(`depth_plane_model`), the 4-state heave-and-pitch model of the 6-DOF vehicle
linearised at trim (`remus_jax.plants.heave.heave_model`) or its full linearisation
(`remus_jax.plants.flight_model`). `decay_rate` is the same test as a differentiable
number, for a tuning goal.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.chunks import CORES
from remus_jax.controllers.cascade import Cascade, CascadeState
from remus_jax.delay import DelayLine
from remus_jax.linalg import spectral_radius as radius_of
from remus_jax.loop import LoopState, loop_step, quiet
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.plants.linear import LinearPlant, depth_plane_model


class LoopBlocks(NamedTuple):
    """The undelayed loop's pieces: core' = A core + b applied, command = c core, with core = (plant x,
    pitch controller, depth controller). Every delay's one-step map is assembled from them."""

    A: jax.Array
    b: jax.Array
    c: jax.Array


def loop_blocks(plant: LinearPlant, cascade: Cascade, dt: float) -> LoopBlocks:
    """`LoopBlocks` of the unlimited loop: `jax.jacfwd` of the simulator's step (`remus_jax.loop.loop_step`)
    with no reference, disturbance, noise or limit."""
    scenario = quiet(dt)
    sampled = plant.loop_plant(scenario, DelayLine(0, fractional=False))
    dtype = sampled.dtype
    n_x, n_p, n_d = sampled.Phi.shape[0], cascade.pitch.C.shape[-1], cascade.depth.C.shape[-1]
    sizes = np.cumsum([n_x, n_p])
    rest = cascade.init(dtype)
    k, last = jnp.zeros((), jnp.int32), jnp.zeros((), dtype)

    def core(state, applied):
        x, pitch, depth = jnp.split(state, sizes)
        controls = CascadeState(pitch, depth, rest.model, rest.saturated)
        carry, command, _ = loop_step(sampled, cascade, scenario, LoopState(x, controls, last, None), k, applied)
        return jnp.concatenate([carry.plant, carry.controls.pitch, carry.controls.depth]), command

    zero = jnp.zeros(n_x + n_p + n_d, dtype=dtype)
    nothing = jnp.zeros((), dtype)
    return LoopBlocks(jax.jacfwd(lambda s: core(s, nothing)[0])(zero),
                      jax.jacfwd(lambda u: core(zero, u)[0])(nothing),
                      jax.jacfwd(lambda s: core(s, nothing)[1])(zero))


_blocks = jax.jit(loop_blocks, static_argnames=("dt",))
"""`loop_blocks` compiled once per shape (called eagerly, its jacobians would compile op by op)."""


def _host_blocks(plant: LinearPlant, cascade: Cascade, dt: float) -> LoopBlocks:
    """`loop_blocks` from its compiled program, on the host in float64 (for `assemble(..., xp=np)`)."""
    return LoopBlocks(*(np.asarray(block, float) for block in _blocks(plant, cascade, dt)))


def assemble(blocks: LoopBlocks, delay_steps: int, xp=jnp):
    """The one-step map of the loop with a delay of `delay_steps` whole steps: the state is (core, the
    pending commands, newest first); `xp` is jax.numpy (traceable) or numpy (no compile per size)."""
    A, b, c = blocks
    m, n = A.shape[0], delay_steps
    if n == 0:
        return A + xp.outer(b, c)
    top = xp.concatenate([A, xp.zeros((m, n - 1), A.dtype), b[:, None]], axis=1)
    newest = xp.concatenate([c, xp.zeros(n, A.dtype)])[None]
    older = xp.concatenate([xp.zeros((n - 1, m), A.dtype), xp.eye(n - 1, n, dtype=A.dtype)], axis=1)
    return xp.concatenate([top, newest, older])


def closed_loop_matrix(plant: LinearPlant, cascade: Cascade, dt: float, delay_steps: int) -> jax.Array:
    """The one-step map of the unlimited loop, for a delay of `delay_steps` whole steps."""
    return assemble(_blocks(plant, cascade, dt), delay_steps)


def spectral_radius(matrix) -> float:
    """max |eigenvalue| (< 1: the loop is stable)."""
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(matrix, dtype=float)))))


def loop_spectral_radius(plant: LinearPlant, cascade: Cascade, dt: float, delay_steps: int) -> float:
    """`spectral_radius` of `closed_loop_matrix`, the matrix assembled on the host (assembled eagerly by jax.numpy,
    each delay and size would compile operations of their own)."""
    return spectral_radius(assemble(_host_blocks(plant, cascade, dt), delay_steps, np))


NOT_FINITE_RADIUS = 2.0
"""The spectral radius `decay_rate` gives a loop whose one-step map is not finite: growing, so flagged."""


def decay_rate(plant: LinearPlant, cascade: Cascade, dt: float, delay_steps: int) -> jax.Array:
    """The loop's slowest decay rate [1/s], -ln(spectral radius) / dt: > 0 stable, and e.g. >= 0.015
    keeps every mode's time constant under 67 s (differentiable: `remus_jax.linalg.spectral_radius`)."""
    matrix = closed_loop_matrix(plant, cascade, dt, delay_steps)
    # A loop with non-finite coefficients (a design that failed at this point) counts as growing; the
    # eigenvalue routine never sees it.
    finite = jnp.all(jnp.isfinite(matrix))
    safe = jnp.where(finite, matrix, NOT_FINITE_RADIUS * jnp.eye(matrix.shape[-1], dtype=matrix.dtype))
    return decay_of_radius(radius_of(safe), dt)


def decay_of_radius(radius, dt: float):
    """The decay rate [1/s] of a sampled loop whose one-step map has spectral radius `radius`: -ln(radius) / dt
    (numpy or JAX, as `radius` is)."""
    return -(jnp.log(radius) if isinstance(radius, jax.Array) else np.log(radius)) / dt


def largest_delay(plant: LinearPlant, cascade: Cascade, dt: float, max_delay: float) -> float:
    """The largest input delay, in whole steps of dt up to `max_delay`, at which the loop is still
    stable (spectral radius < 1) at every delay from 0 up to it; 0.0 when even none is."""
    blocks = _host_blocks(plant, cascade, dt)
    stable_up_to = None
    for steps in range(int(round(max_delay / dt)) + 1):
        if spectral_radius(assemble(blocks, steps, np)) >= 1.0:
            break
        stable_up_to = steps * dt
    return 0.0 if stable_up_to is None else float(stable_up_to)


@functools.partial(jax.jit, static_argnames=("dt", "delay_steps"))
def _matrices(plants: LinearPlant, cascade: Cascade, dt: float, delay_steps: int) -> jax.Array:
    return jax.vmap(lambda plant: closed_loop_matrix(plant, cascade, dt, delay_steps))(plants)


def spectral_radii(plants: LinearPlant, cascade: Cascade, dt: float, delay_steps: int) -> np.ndarray:
    """`spectral_radius` of the loop around every plant of a batch (leading axis n), (n,); inf for a loop whose
    one-step map is not finite (a design that failed), which has no eigenvalues."""
    matrices = np.asarray(_matrices(plants, cascade, dt, delay_steps), dtype=float)
    finite = np.all(np.isfinite(matrices), axis=(-2, -1))
    radii = np.full(matrices.shape[0], np.inf)
    if finite.any():
        radii[finite] = _largest_moduli(matrices[finite])
    return radii


EIGEN_PIECE = 512
"""Fewer matrices than this are not split over the cores."""


def _largest_moduli(matrices: np.ndarray) -> np.ndarray:
    """max |eigenvalue| of each matrix of a stack, split over the cores (`remus_jax.chunks.CORES`): numpy's LAPACK
    loop releases the GIL and runs one small matrix at a time, so one thread a core gives the same numbers sooner
    (40,000 H2 loops of 16 states: 0.94 s against 2.30 s on 2 cores)."""
    def moduli(part):
        return np.max(np.abs(np.linalg.eigvals(part)), axis=-1)

    parts = min(CORES, len(matrices) // EIGEN_PIECE)
    if parts < 2:
        return moduli(matrices)
    with ThreadPoolExecutor(parts) as pool:
        return np.concatenate(list(pool.map(moduli, np.array_split(matrices, parts))))


_plant_models = jax.jit(jax.vmap(depth_plane_model))


def fleet_spectral_radii(vehicles: Vehicle, cascade: Cascade, dt: float, delay_steps: int,
                         chunk_size: int = 10_000) -> np.ndarray:
    """`spectral_radii` of every depth-plane vehicle of a batch (`depth_plane_model`), in chunks, (n,)."""
    host = jax.tree_util.tree_map(np.asarray, vehicles)
    total = int(np.shape(host.tau)[0])
    chunks = [_plant_models(jax.tree_util.tree_map(lambda leaf: leaf[start:start + chunk_size], host))
              for start in range(0, total, chunk_size)]
    return np.concatenate([spectral_radii(plants, cascade, dt, delay_steps) for plants in chunks])
