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

import ctypes
import dataclasses
import functools
import importlib.metadata
import importlib.util
import math
import os
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero

from remus_jax.controllers.cascade import Cascade
from remus_jax.costs import RunningCosts
from remus_jax.delay import DelayLine
from remus_jax.plants.flying import FlyingVehicle, TUMBLE_MARK, TUMBLE_PITCH
from remus_jax.plants.sixdof import COEFFICIENT_NAMES, SixDofParams
from remus_jax.plants.depth_plane import Vehicle, discretize
from remus_jax.scenario import Scenario
from remus_jax.loop import measurement_noise, scenario_steps
from remus_jax.simulate import rollout

SHAPES = ((2, 3, 2), (2, 3, 0), (1, 0, 0), (0, 0, 0))
"""(pitch, depth, IMC model) state sizes the kernel is compiled for: the H2 cascade with and without
anti-windup, the PD on the error or filtered (one state) and the PD on the measured rate (none)."""
MAX_TAPS = 5
"""Delayed-command taps the kernel is compiled for (`remus_jax.delay.DelayLine.taps`): a 0.4 s delay
uncertain by up to +-15% at dt = 0.05 s."""
MAX_DIRECTIONS = 3
"""Tangent directions per kernel pass; more are split into passes of this many."""
COSTS = len(RunningCosts._fields)
"""Running costs per vehicle the kernel returns, in `RunningCosts` order."""


def _library() -> str | None:
    """The built kernel: beside this module (an editable install), or in the installed package when
    this module is imported from a source tree (e.g. the tests run from a checkout)."""
    spec = importlib.util.find_spec("remus_jax._cascade_kernel")
    if spec is not None and spec.origin is not None:
        return spec.origin
    for distribution in importlib.metadata.distributions(name="remus-jax"):
        for file in distribution.files or []:
            if file.parent.name == "remus_jax" and file.name.startswith("_cascade_kernel."):
                return str(file.locate())
    return None


def _cpu_flags() -> frozenset[str] | None:
    """The instruction-set flags of this CPU (/proc/cpuinfo), or None where they cannot be read."""
    try:
        with open("/proc/cpuinfo") as info:
            for line in info:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return None


def _load() -> tuple[bool, str, str, int]:
    """Register the kernels' FFI targets; (loaded, why not, the instruction set the build assumed, its
    SIMD register width in bytes)."""
    path = _library()
    if path is None:
        return False, "the native kernel was not built (no C++ compiler when the package was installed?)", "", 0
    try:
        library = ctypes.CDLL(path)
        library.remus_kernel_isa.restype = ctypes.c_char_p
        isa, width = library.remus_kernel_isa().decode(), int(library.remus_kernel_vector_bytes())
    except (OSError, AttributeError) as error:
        return False, f"the native kernel at {path} could not be loaded: {error}", "", 0
    flags = _cpu_flags()
    if flags is not None and isa != "sse2" and isa not in flags:
        # Built with -march=native on another machine: its instructions would fault here.
        return False, (f"the native kernel at {path} was built for {isa}, which this CPU lacks; "
                       "reinstall the package on this machine (pip install .) to rebuild it"), isa, width
    try:
        for name, symbol in (("remus_cascade", "RemusCascade"), ("remus_cascade_tangents", "RemusCascadeTangents"),
                             ("remus_sixdof", "RemusSixDof"), ("remus_sixdof_tangents", "RemusSixDofTangents")):
            jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(library, symbol)), platform="cpu")
    except AttributeError as error:
        return False, f"the native kernel at {path} could not be loaded: {error}", isa, width
    return True, "", isa, width


LOADED, UNAVAILABLE_REASON, KERNEL_ISA, VECTOR_BYTES = _load()
"""Whether the kernels are loaded, why not, and what their build assumed of the CPU: the instruction set
("avx512f", "avx2", "avx" or "sse2") and the SIMD register width in bytes (vehicles per register:
VECTOR_BYTES / 4 in float32, / 8 in float64)."""


THREADS = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
"""CPU threads a kernel call spreads its vehicles over: every core this process may run on. A call runs
on one device; fleets are laid over several host devices only for the `lax.scan` path
(`remus_jax.fleet`), so the kernel never shares the cores with a copy of itself."""


def shape_of(cascade: Cascade) -> tuple[int, int, int]:
    """(pitch, depth, model) state sizes of a cascade."""
    model = 0 if cascade.model is None else int(cascade.model.C.shape[-1])
    return int(cascade.pitch.C.shape[-1]), int(cascade.depth.C.shape[-1]), model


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
    dtype = jnp.result_type(kernel.leaf(vehicles))
    if dtype not in (jnp.float32, jnp.float64):
        return f"no kernel for {dtype}"
    if fold is None or fold.dt != scenario.dt:
        return "the kernel folds the costs at the scenario's dt"
    return None


def _control_vector(cascade: Cascade, dtype) -> jax.Array:
    """The cascade's coefficients in the kernel's order (rate columns of a controller that does not
    read its rate are zero, as the simulator skips them)."""

    def coefficients(controller):
        B, D = controller.B, controller.D
        if not controller.uses_rate:
            B, D = B.at[:, 1].set(0.0), D.at[1].set(0.0)
        return [controller.A.ravel(), B.ravel(), controller.C, D]

    weight = jnp.ones(()) if cascade.pitch_weight is None else cascade.pitch_weight
    parts = coefficients(cascade.pitch) + [weight] + coefficients(cascade.depth)
    depth = cascade.depth
    parts.append(jnp.zeros_like(depth.C) if depth.windup is None else depth.windup)
    parts.append(jnp.zeros_like(depth.C) if depth.hold is None else depth.hold)
    if cascade.model is not None:
        parts += [cascade.model.Phi.ravel(), cascade.model.Gamma, cascade.model.C]
    return jnp.concatenate([jnp.asarray(part, dtype).ravel() for part in parts])


def _plant_matrix(vehicles: Vehicle, scenario: Scenario, delay: DelayLine) -> jax.Array:
    """Every vehicle's sampled plant (Phi, Gamma, Gamma_d, U) as one row, (n, 13 + 3 taps)."""

    def row(vehicle):
        plant = discretize(vehicle, scenario.dt, delay, depth_from_pitch_output=scenario.depth_from_pitch_output)
        return jnp.concatenate([plant.Phi.ravel(), plant.Gamma.ravel(), plant.Gamma_d,
                                jnp.asarray(vehicle.U, plant.Phi.dtype)[None]])

    return jax.vmap(row)(vehicles)


def _flight_matrix(vehicles: FlyingVehicle) -> jax.Array:
    """Every 6-DOF vehicle as one row, (n, 108): its 44 coefficients (`COEFFICIENT_NAMES` order), its 14
    rigid-body values (`SixDofParams`' field order), its inverse mass (row-major), trim state and fins."""
    params, (n, dtype) = vehicles.params, (vehicles.x0.shape[0], vehicles.x0.dtype)
    values = [params.coefficients[name] for name in COEFFICIENT_NAMES]
    values += [getattr(params, field.name) for field in dataclasses.fields(SixDofParams) if field.name != "coefficients"]
    columns = jnp.stack([jnp.broadcast_to(jnp.asarray(value, dtype), (n,)) for value in values], axis=1)
    return jnp.concatenate([columns, vehicles.inverse_mass.reshape(n, 36).astype(dtype), vehicles.x0,
                            vehicles.inputs0.astype(dtype)], axis=1)


def _noise(scenario: Scenario, dtype) -> jax.Array:
    """The measurement noise of every step, (steps, 3): the simulator's own sequence."""
    return jax.vmap(lambda k: measurement_noise(scenario, k, dtype))(jnp.arange(scenario.num_steps))


@functools.lru_cache(maxsize=None)
def _attributes(scenario: Scenario, delay: DelayLine, fold, shape: tuple[int, int, int], flight=None) -> tuple:
    """The kernel's static attributes, as (name, value) pairs; `flight` is the 6-DOF plant's
    `remus_jax.plants.flying.NonlinearPlant` (None for the linear plant, which does not read them)."""
    (ref, ref_index), (pitch, pitch_index), (depth, depth_index) = scenario_steps(scenario)
    infinite = math.inf
    values = {
        "steps": scenario.num_steps, "delay": delay.steps,
        "ref_amp": ref, "ref_index": ref_index, "ref_step": scenario.reference_step, "pitch_amp": pitch, "pitch_index": pitch_index,
        "depth_amp": depth, "depth_index": depth_index,
        "fin_limit": infinite if scenario.fin_limit is None else scenario.fin_limit,
        "rate_bound": infinite if scenario.fin_rate_limit is None else scenario.fin_rate_limit * scenario.dt,
        "pitch_limit": infinite if scenario.pitch_command_limit is None else scenario.pitch_command_limit,
        "coupling": 1.0 if scenario.depth_from_pitch_output else 0.0, "dt": scenario.dt,
        "fold_limit": fold.fin_limit, "settle": fold.settle_from is not None,
        "settle_from": 0.0 if fold.settle_from is None else fold.settle_from,
        "np": shape[0], "nd": shape[1], "nm": shape[2], "taps": delay.taps,
        "substeps": 1 if flight is None else flight.substeps,
        "heading_gain": math.nan if flight is None or flight.heading_gain is None else float(flight.heading_gain),
        "tumble_pitch": TUMBLE_PITCH, "tumble_mark": TUMBLE_MARK, "threads": THREADS,
    }
    kinds = {bool: np.bool_, int: np.int64, float: np.float64}
    return tuple((name, kinds[type(value)](value)) for name, value in values.items())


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
    control = _control_vector(cascade, plant.dtype)
    return plant, jnp.broadcast_to(control, (plant.shape[0],) + control.shape), _noise(scenario, plant.dtype)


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
    """

    primal: str
    tangents: str
    directions: int | None
    rows: Callable
    leaf: Callable
    refuses: Callable[[DelayLine], str | None]
    flight: Callable


KERNELS = {
    Vehicle: Kernel("remus_cascade", "remus_cascade_tangents", MAX_DIRECTIONS, _plant_matrix,
                    lambda vehicles: vehicles.M_q,
                    lambda delay: None if 1 <= delay.taps <= MAX_TAPS else
                    f"no kernel for {delay.taps} delay taps (at most {MAX_TAPS})",
                    lambda vehicles: None),
    FlyingVehicle: Kernel("remus_sixdof", "remus_sixdof_tangents", None,
                          lambda vehicles, scenario, delay: _flight_matrix(vehicles), lambda vehicles: vehicles.x0,
                          lambda delay: "the 6-DOF kernel needs the delay to be one whole number of steps"
                          if delay.fractional or delay.spread else None,
                          lambda vehicles: vehicles.plant),
}
"""The kernel of each plant's vehicles, by their type."""


def reference_costs(vehicles, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold) -> RunningCosts:
    """What `fleet_costs` computes, by `jax.vmap` of the `lax.scan` rollout of the vehicles' plant (the
    reference; `remus_jax.fleet`'s "scan" engine)."""
    return jax.vmap(lambda vehicle: rollout(vehicle, cascade, scenario, delay, fold))(vehicles)


def _costs(matrix: jax.Array) -> RunningCosts:
    return RunningCosts(*(matrix[..., i] for i in range(COSTS)))


@functools.partial(jax.custom_jvp, nondiff_argnums=(2, 3, 4))
def fleet_costs(vehicles: Vehicle | FlyingVehicle, cascade: Cascade, scenario: Scenario, delay: DelayLine,
                fold) -> RunningCosts:
    """`RunningCosts` of every vehicle (leading axis n) under one cascade, by the native kernel.

    The same result as `jax.vmap` of `remus_jax.simulate.rollout` with `fold`, to rounding; call only where `why_not` is None
    (`remus_jax.fleet` does the choosing).
    """
    kernel = KERNELS[type(vehicles)]
    plant, control, noise = _arrays(vehicles, cascade, scenario, delay)
    attributes = _attributes(scenario, delay, fold, shape_of(cascade), kernel.flight(vehicles))
    return _costs(_primal(plant, control, noise, attributes, kernel.primal))


def _is_zero(tree) -> bool:
    return all(isinstance(leaf, SymbolicZero) for leaf in
               jax.tree_util.tree_leaves(tree, is_leaf=lambda leaf: isinstance(leaf, SymbolicZero)))


def _instantiate(tree, like):
    return jax.tree_util.tree_map(lambda t, p: jnp.zeros_like(p) if isinstance(t, SymbolicZero) else t, tree, like,
                                  is_leaf=lambda leaf: isinstance(leaf, SymbolicZero))


def _fleet_jvp(scenario, delay, fold, primals, tangents):
    vehicles, cascade = primals
    vehicle_tangent, cascade_tangent = tangents
    if _is_zero(vehicle_tangent) and _is_zero(cascade_tangent):
        costs = fleet_costs(vehicles, cascade, scenario, delay, fold)
        return costs, jax.tree_util.tree_map(jnp.zeros_like, costs)
    if not _is_zero(vehicle_tangent):
        # A tangent of the plant: the lax.scan reference carries it.
        return jax.jvp(lambda v, c: reference_costs(v, c, scenario, delay, fold), primals,
                       (_instantiate(vehicle_tangent, vehicles), _instantiate(cascade_tangent, cascade)))
    kernel = KERNELS[type(vehicles)]
    plant, control, noise = _arrays(vehicles, cascade, scenario, delay)
    attributes = _attributes(scenario, delay, fold, shape_of(cascade), kernel.flight(vehicles))
    _, direction = jax.jvp(lambda c: _control_vector(c, plant.dtype), (cascade,),
                           (_instantiate(cascade_tangent, cascade),))
    costs, dcosts = _tangent_function(attributes, kernel)(plant, control, jnp.broadcast_to(direction, control.shape),
                                                          noise)
    return _costs(costs), _costs(dcosts)


fleet_costs.defjvp(_fleet_jvp, symbolic_zeros=True)
