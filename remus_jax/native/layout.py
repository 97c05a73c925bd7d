"""The arrays and static attributes the kernels take: every vehicle's plant as one row, the cascade's
coefficients as one vector, the noise of every step, and the scenario as attributes, in the order
cascade_kernel.cc and sixdof_kernel.cc read them."""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.controllers.cascade import Cascade
from remus_jax.costs import RunningCosts
from remus_jax.delay import DelayLine
from remus_jax.plants.flying import FlyingVehicle
from remus_jax.plants.sixdof_loop import TUMBLE_MARK, TUMBLE_PITCH
from remus_jax.plants.sixdof import COEFFICIENT_NAMES, SixDofParams
from remus_jax.plants.depth_plane import Vehicle, discretize
from remus_jax.native.loading import THREADS
from remus_jax.scenario import GUIDANCE_FILTER, Scenario
from remus_jax.loop import measurement_noise, scenario_steps


SHAPES = ((2, 3, 2), (2, 3, 0), (4, 0, 0), (2, 0, 0), (1, 0, 0), (0, 0, 0))
"""(pitch, depth, IMC model) state sizes the kernel is compiled for: the H2 cascade with and without
anti-windup, the dynamic controllers of order 4 and 2 (`remus_jax.controllers.dynamic`; order 3 runs on the scan),
the PD on the error or filtered and the first-order dynamic controller (one state) and the PD on the measured rate (none)."""


MAX_TAPS = 5
"""Delayed-command taps the kernel is compiled for (`remus_jax.delay.DelayLine.taps`): a 0.4 s delay
uncertain by up to +-15% at dt = 0.05 s."""


MAX_DIRECTIONS = 3
"""Tangent directions per kernel pass; more are split into passes of this many."""


COSTS = len(RunningCosts._fields)
"""Running costs per vehicle the kernel returns, in `RunningCosts` order."""


def shape_of(cascade: Cascade) -> tuple[int, int, int]:
    """(pitch, depth, model) state sizes of a cascade."""
    model = 0 if cascade.model is None else int(cascade.model.C.shape[-1])
    return int(cascade.pitch.C.shape[-1]), int(cascade.depth.C.shape[-1]), model


def control_vector(cascade: Cascade, dtype) -> jax.Array:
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
    pitch = cascade.pitch
    parts.append(jnp.zeros_like(pitch.C) if pitch.hold is None else pitch.hold)
    return jnp.concatenate([jnp.asarray(part, dtype).ravel() for part in parts])


def plant_matrix(vehicles: Vehicle, scenario: Scenario, delay: DelayLine) -> jax.Array:
    """Every vehicle's sampled plant (Phi, Gamma, Gamma_d, U) as one row, (n, 13 + 3 taps)."""

    def row(vehicle):
        plant = discretize(vehicle, scenario.dt, delay, depth_from_pitch_output=scenario.depth_from_pitch_output)
        return jnp.concatenate([plant.Phi.ravel(), plant.Gamma.ravel(), plant.Gamma_d,
                                jnp.asarray(vehicle.U, plant.Phi.dtype)[None]])

    return jax.vmap(row)(vehicles)


def flight_matrix(vehicles: FlyingVehicle) -> jax.Array:
    """Every 6-DOF vehicle as one row, (n, 108): its 44 coefficients (`COEFFICIENT_NAMES` order), its 14
    rigid-body values (`SixDofParams`' field order), its inverse mass (row-major), trim state and fins."""
    params, (n, dtype) = vehicles.params, (vehicles.x0.shape[0], vehicles.x0.dtype)
    values = [params.coefficients[name] for name in COEFFICIENT_NAMES]
    values += [getattr(params, field.name) for field in dataclasses.fields(SixDofParams) if field.name != "coefficients"]
    columns = jnp.stack([jnp.broadcast_to(jnp.asarray(value, dtype), (n,)) for value in values], axis=1)
    return jnp.concatenate([columns, vehicles.inverse_mass.reshape(n, 36).astype(dtype), vehicles.x0,
                            vehicles.inputs0.astype(dtype)], axis=1)


def step_noise(scenario: Scenario, dtype) -> jax.Array:
    """The measurement noise of every step, (steps, 3): the simulator's own sequence."""
    return jax.vmap(lambda k: measurement_noise(scenario, k, dtype))(jnp.arange(scenario.num_steps))


@functools.lru_cache(maxsize=None)
def kernel_attributes(scenario: Scenario, delay: DelayLine, fold, shape: tuple[int, int, int], flight=None) -> tuple:
    """The kernel's static attributes, as (name, value) pairs; `flight` is the 6-DOF plant's
    `remus_jax.plants.flying.SixDofPlant` (None for the linear plant, which does not read them)."""
    (ref, ref_index), (pitch, pitch_index), (depth, depth_index) = scenario_steps(scenario)
    infinite = math.inf
    values = {
        "steps": scenario.num_steps, "delay": delay.steps,
        "ref_amp": ref, "ref_index": ref_index, "ref_step": scenario.reference_step,
        "guidance_reserve": float(scenario.guidance_reserve) if scenario.paced else 0.0,
        "guidance_filter": scenario.dt / GUIDANCE_FILTER, "pitch_amp": pitch, "pitch_index": pitch_index,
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
