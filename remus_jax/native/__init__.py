"""Fleet costs from native CPU kernels (XLA FFI): the linear cascade and Prestero's 6-DOF plant, each
with forward tangents of the cascade.

`remus_jax.simulate.rollout` under `vmap` runs time outer and vehicles inner, so on
XLA:CPU every step streams the whole batch's state through memory. The kernels
(`cascade_kernel.cc` for the linear depth-plane plant, `sixdof_kernel.cc` for Prestero's
6-DOF vehicle, `kernel_common.h` what they share; built by `pip install .` with the system's
C++ compiler) run the same recursions, folded into the same `RunningCosts`, with a group of
vehicles' state held in SIMD registers for the whole run. They are called through `jax.ffi`:

- `fleet_costs` is jit-able and vmap-able; one call runs on one device and spreads its vehicles
  over every core (`THREADS`);
- it has a `jax.custom_jvp`: tangents of the cascade (the tuner's knobs enter only there) cost one
  kernel call for all directions of a `vmap`ped jvp (`tuning.objective.value_and_forward_grad`).
  The linear kernel carries them through the same pass as the primal; the 6-DOF kernel takes
  central differences of its own recursion in float64 (`Kernel.directions`). A tangent of the
  vehicles themselves is delegated to the `lax.scan` reference.
- reverse mode is not available through it; `engine="scan"` (`remus_jax.fleet`) is.

The `lax.scan` simulator stays the reference and the path for accelerators, reverse
mode and anything the kernels were not compiled for (`why_not`).
tests/test_native.py checks both paths agree, primal and tangents, on both plants.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from remus_jax.controllers.cascade import Cascade
from remus_jax.costs import RunningCosts
from remus_jax.delay import DelayLine
from remus_jax.plants.flying import FlyingVehicle
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.scenario import Scenario
from remus_jax.native.loading import (  # noqa: F401 (what the kernels' build assumed, for callers)
    KERNEL_ISA, LOADED, THREADS, UNAVAILABLE_REASON, VECTOR_BYTES)
from remus_jax.native.layout import (COSTS, MAX_DIRECTIONS, MAX_TAPS, SHAPES, control_vector, flight_matrix,
                                     kernel_attributes, plant_matrix, shape_of, step_noise)


def why_not(vehicles, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold) -> str | None:
    """None when `fleet_costs` can run this fleet, else the reason it cannot."""
    if not LOADED:
        return UNAVAILABLE_REASON
    if jax.default_backend() != "cpu":
        return f"the kernel runs on the CPU; the default backend is {jax.default_backend()}"
    if jax.process_count() > 1:
        return "the kernel is not laid over several processes"
    kernel = KERNELS.get(type(vehicles))
    if kernel is None:
        return f"no kernel for a plant of type {type(vehicles).__name__}"
    if shape_of(cascade) not in SHAPES or cascade.pitch.A.ndim != 2:
        return f"no kernel for a cascade of state sizes {shape_of(cascade)}"
    reason = kernel.refuses(delay)
    if reason is not None:
        return reason
    if scenario.paced and not kernel.paces:
        return f"no {type(vehicles).__name__} kernel paces a ramp by the fin's reserve (guidance_reserve)"
    dtype = jnp.result_type(kernel.leaf(vehicles))
    if dtype not in (jnp.float32, jnp.float64):
        return f"no kernel for {dtype}"
    if fold is None or fold.dt != scenario.dt:
        return "the kernel folds the costs at the scenario's dt"
    return None


def _primal(plant, control, noise, attributes, target: str):
    def call(plant, control, noise):
        result = jax.ShapeDtypeStruct(plant.shape[:-1] + (COSTS,), plant.dtype)
        return jax.ffi.ffi_call(target, result, vmap_method="broadcast_all")(plant, control, noise, **dict(attributes))

    return call(plant, control, noise)


def _with_tangents(plant, control, tangent, noise, attributes, kernel: "Kernel"):
    """Costs (n, COSTS) and their tangents (n, k, COSTS) for control tangents (n, k, Pc), in passes of at
    most the kernel's directions (`Kernel.directions`)."""
    target, most = kernel.tangents, kernel.directions

    def call(plant, control, tangent, noise):
        n, directions = tangent.shape[0], tangent.shape[1]
        results = (jax.ShapeDtypeStruct((n, COSTS), plant.dtype),
                   jax.ShapeDtypeStruct((n, directions, COSTS), plant.dtype))
        return jax.ffi.ffi_call(target, results, vmap_method="broadcast_all")(
            plant, control, tangent, noise, **dict(attributes))

    costs, pieces = None, []
    for start in range(0, tangent.shape[1], most or max(tangent.shape[1], 1)):
        costs, dcosts = call(plant, control, tangent[:, start:start + (most or tangent.shape[1])], noise)
        pieces.append(dcosts)
    return costs, jnp.concatenate(pieces, axis=1)


@functools.lru_cache(maxsize=None)
def _tangent_function(attributes: tuple, kernel: "Kernel"):
    """(plant, control, control tangent, noise) -> (costs, tangent of the costs), whose `vmap` over
    the tangent alone is one kernel pass for every direction (`jax.custom_batching.custom_vmap`)."""

    @jax.custom_batching.custom_vmap
    def tangents(plant, control, tangent, noise):
        costs, dcosts = _with_tangents(plant, control, tangent[:, None], noise, attributes, kernel)
        return costs, dcosts[:, 0]

    @tangents.def_vmap
    def batched(axis_size, in_batched, plant, control, tangent, noise):
        plant_batched, control_batched, tangent_batched, noise_batched = in_batched
        if noise_batched:
            noise = noise[0]  # the noise depends on the static scenario only: every copy is the same
        if not (plant_batched or control_batched):
            directions = tangent if tangent_batched else jnp.broadcast_to(tangent, (axis_size,) + tangent.shape)
            costs, dcosts = _with_tangents(plant, control, jnp.moveaxis(directions, 0, 1), noise, attributes, kernel)
            return (costs, jnp.moveaxis(dcosts, 1, 0)), (False, True)
        broadcast = lambda a, b: a if b else jnp.broadcast_to(a, (axis_size,) + a.shape)  # noqa: E731
        plant, control, tangent = (broadcast(a, b) for a, b in zip((plant, control, tangent), in_batched[:3]))
        n = plant.shape[1]
        flat = lambda a: a.reshape((axis_size * n,) + a.shape[2:])  # noqa: E731
        costs, dcosts = tangents(flat(plant), flat(control), flat(tangent), noise)
        return (costs.reshape(axis_size, n, COSTS), dcosts.reshape(axis_size, n, COSTS)), (True, True)

    return tangents


def _arrays(vehicles: Vehicle | FlyingVehicle, cascade: Cascade, scenario: Scenario, delay: DelayLine):
    plant = KERNELS[type(vehicles)].rows(vehicles, scenario, delay)
    control = control_vector(cascade, plant.dtype)
    return plant, jnp.broadcast_to(control, (plant.shape[0],) + control.shape), step_noise(scenario, plant.dtype)


@dataclasses.dataclass(frozen=True)
class Kernel:
    """One plant's kernel: its FFI targets, how its vehicles become rows, and what it cannot run.

    Attributes:
        primal, tangents: the FFI targets of the costs and of the costs with control tangents.
        directions: the most tangent directions of one pass (None: any number). The linear kernel carries
            them through its recursion; the 6-DOF one takes central differences of its own recursion in
            float64 (`sixdof_kernel.cc`, `difference_tangents`).
        rows: (vehicles, scenario, delay) -> one row per vehicle.
        leaf: a leaf of the vehicles whose dtype the kernel runs in.
        refuses: the reason a delay line cannot run on it, or None.
        flight: the static 6-DOF settings its attributes read (None for a plant that has none).
        paces: whether its recursion paces a ramp by the fin's reserve (`Scenario.guidance_reserve`).
    """

    primal: str
    tangents: str
    directions: int | None
    rows: Callable
    leaf: Callable
    refuses: Callable[[DelayLine], str | None]
    flight: Callable
    paces: bool


KERNELS = {
    Vehicle: Kernel("remus_cascade", "remus_cascade_tangents", MAX_DIRECTIONS, plant_matrix,
                    lambda vehicles: vehicles.M_q,
                    lambda delay: None if 1 <= delay.taps <= MAX_TAPS else
                    f"no kernel for {delay.taps} delay taps (at most {MAX_TAPS})",
                    lambda vehicles: None, paces=False),
    FlyingVehicle: Kernel("remus_sixdof", "remus_sixdof_tangents", None,
                          lambda vehicles, scenario, delay: flight_matrix(vehicles), lambda vehicles: vehicles.x0,
                          lambda delay: "the 6-DOF kernel needs the delay to be one whole number of steps"
                          if delay.fractional or delay.spread else None,
                          lambda vehicles: vehicles.plant, paces=True),
}
"""The kernel of each plant's vehicles, by their type."""


def _costs(matrix: jax.Array) -> RunningCosts:
    return RunningCosts(*(matrix[..., i] for i in range(COSTS)))


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3, 4, 5))
def fleet_costs(vehicles: Vehicle | FlyingVehicle, cascade: Cascade, scenario: Scenario, delay: DelayLine,
                fold, fallback: Callable) -> RunningCosts:
    """`RunningCosts` of every vehicle (leading axis n) under one cascade, by the native kernel.

    The same result as `jax.vmap` of `remus_jax.simulate.rollout` with `fold`, to rounding; call only where `why_not` is None
    (`remus_jax.fleet` does the choosing). `fallback`, the same function on the `lax.scan` path (`remus_jax.fleet`'s
    "scan" engine, called with the same arguments but itself), carries a tangent of the vehicles, which the kernel
    does not.
    """
    kernel = KERNELS[type(vehicles)]
    plant, control, noise = _arrays(vehicles, cascade, scenario, delay)
    attributes = kernel_attributes(scenario, delay, fold, shape_of(cascade), kernel.flight(vehicles))
    return _costs(_primal(plant, control, noise, attributes, kernel.primal))


def _is_zero(tree) -> bool:
    return all(isinstance(leaf, SymbolicZero) for leaf in
               jax.tree_util.tree_leaves(tree, is_leaf=lambda leaf: isinstance(leaf, SymbolicZero)))


def _instantiate(tree, like):
    return jax.tree_util.tree_map(lambda t, p: jnp.zeros_like(p) if isinstance(t, SymbolicZero) else t, tree, like,
                                  is_leaf=lambda leaf: isinstance(leaf, SymbolicZero))


def _fleet_jvp(scenario, delay, fold, fallback, primals, tangents):
    vehicles, cascade = primals
    vehicle_tangent, cascade_tangent = tangents
    if _is_zero(vehicle_tangent) and _is_zero(cascade_tangent):
        costs = fleet_costs(vehicles, cascade, scenario, delay, fold, fallback)
        return costs, jax.tree_util.tree_map(jnp.zeros_like, costs)
    if not _is_zero(vehicle_tangent):
        # A tangent of the plant: the lax.scan reference carries it.
        return jax.jvp(lambda v, c: fallback(v, c, scenario, delay, fold), primals,
                       (_instantiate(vehicle_tangent, vehicles), _instantiate(cascade_tangent, cascade)))
    kernel = KERNELS[type(vehicles)]
    plant, control, noise = _arrays(vehicles, cascade, scenario, delay)
    attributes = kernel_attributes(scenario, delay, fold, shape_of(cascade), kernel.flight(vehicles))
    _, direction = jax.jvp(lambda c: control_vector(c, plant.dtype), (cascade,),
                           (_instantiate(cascade_tangent, cascade),))
    costs, dcosts = _tangent_function(attributes, kernel)(plant, control, jnp.broadcast_to(direction, control.shape),
                                                          noise)
    return _costs(costs), _costs(dcosts)


fleet_costs.defjvp(_fleet_jvp, symbolic_zeros=True)
