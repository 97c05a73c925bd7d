"""The plant interface the cascade's loop drives, and the loop's one step (Fig. 2).

A plant is prepared for one run by its vehicle (`loop_plant(scenario, delay)`): the depth-plane
`remus_jax.plants.depth_plane.Vehicle`, Prestero's 6-DOF `remus_jax.plants.flying.FlyingVehicle`, or any continuous
linear model (`remus_jax.plants.linear.LinearPlant`). The loop reads the plant's outputs, runs the
controllers and drives the plant with the fin it delivers. `remus_jax.simulate.rollout` scans
`loop_step` over a scenario; `remus_jax.analysis.closed_loop` differentiates it with every limit statically off.

Signals at step k (time t = k dt), in the order they are computed:

    z_d     = the depth command: the scenario's step or ramp, the ramp paced by the fin's reserve
              where the scenario asks for it (`guided_reference`)
    z_meas  = z + d1 + n_z              depth measured through the output disturbance (and noise)
    e_z     = z_d - (z + d1)            depth error (the costs' tracking error, noise-free)
    theta_d = C1[z_d - z_meas]          depth loop output, the pitch reference (limited, if asked)
    e_theta = theta_d - (theta + d)     pitch error against the disturbed pitch output
    delta_s_cmd = C[e_theta - n_theta, q + n_q]   commanded stern plane (IMC-corrected, see controllers)
    delta_s = limits(delta_s_cmd delayed by tau)   stern plane the fin applies
    plant   advanced one step by delta_s and d
    the guidance's low-passed fin advanced by delta_s (`advance_guidance`)
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from remus_jax.scenario import GUIDANCE_FILTER, Scenario
from remus_jax.signals import Sample

from remus_jax.controllers.cascade import Cascade, CascadeState


class Guidance(NamedTuple):
    """What a fin-paced ramp (`Scenario.guidance_reserve`) remembers: the depth command it last issued
    and the delivered fin low-passed over `GUIDANCE_FILTER` (each a scalar; a plain step or ramp carries None)."""

    z_d: jax.Array
    fin: jax.Array


class LoopPlant(Protocol):
    """One vehicle's plant, prepared for a run: what the loop reads and how the fin drives it.

    Attributes:
        dtype: the dtype of its state and signals.
        speed: U, in the depth loop's rate input -U (theta + d).
    """

    dtype: Any
    speed: jax.Array

    def init(self) -> Any:
        """The plant's state at t = 0 (a pytree)."""

    def outputs(self, state) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(z, theta, q) as the controllers see them: deviations from the trim."""

    def fin(self, command: jax.Array) -> jax.Array:
        """The fin angle a command (a deviation from the trim) asks for."""

    def initial_fin(self) -> jax.Array:
        """The fin at t = 0 (what the rate limit starts from)."""

    def advance(self, state, fin: jax.Array, d: jax.Array) -> Any:
        """The state one step later, driven by the delivered fin and the pitch-loop disturbance d."""

    def pitch_sample(self, theta: jax.Array, state) -> jax.Array:
        """The pitch the samples report for this step's theta, given the next state (a tumble mark)."""


def step_signal(k: jax.Array, amplitude: float, index: int) -> jax.Array:
    return jnp.where(k >= index, amplitude, 0.0)


def reference_signal(k: jax.Array, scenario: Scenario) -> jax.Array:
    """The depth command z_d at step k: the scenario's step, or its ramp at `reference_rate`
    (the step through a rate limiter: it moves `reference_step` per step from the step's index)."""
    amplitude, index = scenario.reference_depth, scenario.step_index(scenario.reference_time)
    if scenario.reference_rate is None:
        return step_signal(k, amplitude, index)
    return _ramped(k, scenario, scenario.reference_step * (k - index + 1))


def _ramped(k: jax.Array, scenario: Scenario, travelled: jax.Array) -> jax.Array:
    """The ramp's command once it has `travelled` [m] toward the reference depth, 0 before its start."""
    amplitude, index = scenario.reference_depth, scenario.step_index(scenario.reference_time)
    ramp = jnp.minimum(jnp.abs(amplitude), travelled)
    return jnp.where(k >= index, jnp.where(amplitude < 0, -1.0, 1.0) * ramp, 0.0)


def guidance_init(plant: "LoopPlant", scenario: Scenario) -> Guidance | None:
    """The guidance at t = 0: no command issued yet, the fin at its initial value; None unless the scenario
    is `paced` (nothing to remember, so the scan carries nothing)."""
    if not scenario.paced:
        return None
    return Guidance(jnp.zeros((), plant.dtype), jnp.asarray(plant.initial_fin(), plant.dtype))


def guided_reference(guidance: Guidance | None, k: jax.Array, scenario: Scenario) -> jax.Array:
    """The depth command z_d at step k. Unless the scenario is `paced` it is `reference_signal`. Paced,
    the ramp moves `reference_step` times its pace this step, the pace min(1, max(0, reserve /
    guidance_reserve)) of the fin's reserve, fin_limit - |low-passed delivered fin|: the guidance slows a
    depth change where the vehicle's steady fin nears its limit, and stops it where none is left."""
    if not scenario.paced:
        return reference_signal(k, scenario)
    reserve = scenario.fin_limit - jnp.abs(guidance.fin)
    pace = jnp.clip(reserve / scenario.guidance_reserve, 0.0, 1.0)
    return _ramped(k, scenario, jnp.abs(guidance.z_d) + scenario.reference_step * pace)


def advance_guidance(guidance: Guidance | None, z_d: jax.Array, fin: jax.Array,
                     scenario: Scenario) -> Guidance | None:
    """The guidance after a step that issued z_d and delivered `fin` (unchanged unless the scenario is `paced`)."""
    if not scenario.paced:
        return guidance
    return Guidance(z_d, guidance.fin + (scenario.dt / GUIDANCE_FILTER) * (fin - guidance.fin))


def scenario_steps(scenario: Scenario) -> tuple[tuple[float, int], tuple[float, int], tuple[float, int]]:
    """(amplitude, step index) of the reference z_d, the pitch disturbance d and the depth disturbance d1."""
    return (
        (scenario.reference_depth, scenario.step_index(scenario.reference_time)),
        (scenario.pitch_disturbance, scenario.step_index(scenario.pitch_disturbance_time)),
        (scenario.depth_disturbance, scenario.step_index(scenario.depth_disturbance_time)),
    )


def measurement_noise(scenario: Scenario, k: jax.Array, dtype) -> jax.Array:
    """(n_z, n_theta, n_q) at step k: seeded white noise, the same for every vehicle (zeros without noise)."""
    if not scenario.noisy:
        return jnp.zeros(3, dtype)
    scale = jnp.asarray([scenario.noise_depth, scenario.noise_pitch, scenario.noise_rate], dtype)
    key = jax.random.fold_in(jax.random.key(scenario.noise_seed), k)
    return scale * jax.random.normal(key, (3,), dtype)


def limit_fin(scenario: Scenario, raw: jax.Array, last: jax.Array) -> jax.Array:
    """The fin the actuator delivers for a `raw` demand: saturation, then the rate limit from `last`."""
    applied = raw
    if scenario.fin_limit is not None:
        applied = jnp.clip(applied, -scenario.fin_limit, scenario.fin_limit)
    if scenario.fin_rate_limit is not None:
        bound = scenario.fin_rate_limit * scenario.dt
        applied = last + jnp.clip(applied - last, -bound, bound)
    return applied


def quiet(dt: float) -> Scenario:
    """One step of dt with no reference, disturbance, noise or limit: the loop as a linear map."""
    return Scenario(dt=dt, horizon=dt, reference_depth=0.0, pitch_disturbance=0.0, depth_disturbance=0.0)


class LoopState(NamedTuple):
    """What the loop carries from one step to the next (`loop_step`): the plant's state (a pytree), the controllers'
    (`CascadeState`), the fin the actuator delivered last, and the paced guidance (`Guidance`, None for a plain step
    or ramp)."""

    plant: Any
    controls: CascadeState
    fin: jax.Array
    guidance: Guidance | None


def loop_step(plant: LoopPlant, cascade: Cascade, scenario: Scenario, carry: LoopState, k: jax.Array,
              delayed: jax.Array | None) -> tuple[LoopState, jax.Array, Sample]:
    """One step of the cascade around `plant` at step k: (the next `LoopState`, the command, `Sample`). `delayed` is
    the command issued tau earlier (None: no whole-step delay, this step's own)."""
    state, controls, last_fin, guidance = carry
    coupling = 1.0 if scenario.depth_from_pitch_output else 0.0
    _, pitch_disturbance, depth_disturbance = scenario_steps(scenario)
    z, theta, q = plant.outputs(state)
    z_d = guided_reference(guidance, k, scenario)
    d = step_signal(k, *pitch_disturbance)
    d1 = step_signal(k, *depth_disturbance)
    noise = measurement_noise(scenario, k, plant.dtype)
    z_meas = z + d1 + noise[0]
    controls, theta_d, e_theta, command = cascade.command(
        controls, z_d - z_meas, -plant.speed * (theta + coupling * d), theta + d + noise[1], q + noise[2],
        scenario.pitch_command_limit)
    raw = plant.fin(command if delayed is None else delayed)
    fin = limit_fin(scenario, raw, last_fin)
    controls = cascade.applied(controls, fin - raw)
    state = plant.advance(state, fin, d)
    guidance = advance_guidance(guidance, z_d, fin, scenario)
    sample = Sample(z, z_meas, plant.pitch_sample(theta, state), q, theta_d, z_d - (z + d1), e_theta,
                    plant.fin(command), fin, (fin - last_fin) / scenario.dt, z_d)
    return LoopState(state, controls, fin, guidance), command, sample
