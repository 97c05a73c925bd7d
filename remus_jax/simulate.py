"""The delayed depth cascade of Fig. 2, simulated for one vehicle with `lax.scan`.

`rollout` scans `remus_jax.loop.loop_step` over a scenario around any plant that follows
`remus_jax.loop.LoopPlant`: the depth-plane `Vehicle` (eq. 8, sampled exactly) or Prestero's
6-DOF `remus_jax.plants.flying.FlyingVehicle`. Fleets are `jax.vmap` of `rollout`; see `remus_jax.fleet`.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp

from remus_jax.controllers.cascade import Cascade, require_cascade
from remus_jax.delay import DelayLine, delay_line, delayed_scan
from remus_jax.loop import LoopState, guidance_init, loop_step, scenario_steps, step_signal
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.scenario import Scenario, require_scenario
from remus_jax.signals import Sample, Trajectory
from remus_jax.validation import RemusValueError, is_concrete, require_vehicle

class Fold(Protocol):
    """Reduces the samples of a run inside the scan instead of storing them.

    Implementations are hashable (frozen dataclasses), because they are static.
    """

    def init(self, dtype) -> Any: ...

    def update(self, accumulator: Any, sample: Sample, t: jax.Array) -> Any: ...


def rollout(vehicle, cascade: Cascade, scenario: Scenario, delay: DelayLine, fold: Fold | None = None) -> Trajectory | Any:
    """Simulate one vehicle (pure, jit-able, differentiable; no input checks).

    Args:
        vehicle: the simulated vehicle, tau included: a `Vehicle`, a `remus_jax.plants.flying.FlyingVehicle`
            or anything with a `loop_plant(scenario, delay)` (`remus_jax.loop.LoopPlant`).
        cascade: pitch and depth controllers, sampled at `scenario.dt`.
        scenario: static run settings.
        delay: static delay line (`remus_jax.delay.delay_line`) covering `vehicle.tau`.
        fold: static reducer; when given, the run returns its final accumulator and
            stores no trajectory (what fleets use).

    Returns:
        The `Trajectory`, or the fold's accumulator.
    """
    plant = vehicle.loop_plant(scenario, delay)
    dtype = plant.dtype

    def step(carry, delayed):
        loop, k, accumulator = carry
        loop, command, sample = loop_step(plant, cascade, scenario, loop, k, delayed)
        if fold is not None:
            accumulator = fold.update(accumulator, sample, k * scenario.dt)
            sample = None
        return (loop, k + 1, accumulator), command, sample

    carry = (
        LoopState(plant.init(), cascade.init(dtype), plant.initial_fin(), guidance_init(plant, scenario)),
        jnp.zeros((), jnp.int32),
        None if fold is None else fold.init(dtype),
    )
    carry, samples = delayed_scan(step, carry, scenario.num_steps, delay.steps, dtype)
    if fold is not None:
        return carry[-1]
    k = jnp.arange(scenario.num_steps)
    _, pitch_disturbance, depth_disturbance = scenario_steps(scenario)
    return Trajectory(
        t=(k * scenario.dt).astype(dtype),
        d=step_signal(k, *pitch_disturbance).astype(dtype),
        d1=step_signal(k, *depth_disturbance).astype(dtype),
        **samples._asdict(),
    )


rollout_jit = jax.jit(rollout, static_argnames=("delay", "fold"))
"""`rollout`, compiled once per scenario shape (its values are traced), delay line and fold."""


def vehicle_delay_line(vehicle: Vehicle, scenario: Scenario) -> DelayLine:
    """The static delay line of one concrete vehicle."""
    if not is_concrete(vehicle.tau):
        raise RemusValueError("vehicle.tau is traced; call rollout with a DelayLine (remus_jax.delay.delay_line)")
    tau = float(vehicle.tau)
    return delay_line(tau, tau, scenario.dt, exact=scenario.exact_delay)


def simulate(vehicle: Vehicle, cascade: Cascade, scenario: Scenario = Scenario()) -> Trajectory:
    """Validate the inputs and simulate one vehicle through the delayed cascade.

    Args:
        vehicle: simulated vehicle (coefficients and tau).
        cascade: controllers from `h2_cascade` or `pd_cascade`, built with `scenario.dt`.
        scenario: run settings.

    Returns:
        The `Trajectory`.
    """
    require_vehicle("vehicle", vehicle, batched=False)
    require_scenario("scenario", scenario)
    require_cascade("cascade", cascade, scenario.dt)
    vehicle.validate()
    # Python numbers as arrays of the default float type: a vehicle of numbers and one of arrays
    # (e.g. one taken from a fleet) then share one compiled rollout.
    vehicle = jax.tree_util.tree_map(
        lambda value: jnp.asarray(value, jnp.result_type(float)) if isinstance(value, int | float) else value, vehicle)
    return rollout_jit(vehicle, cascade, scenario, vehicle_delay_line(vehicle, scenario))
