"""Classical loop margins of the cascade, broken at the fin input, per vehicle and differentiable.

Break the loop where the stern-plane command enters the actuator. With the
references and disturbances at zero, a fin angle delta entering the vehicle returns
as -L delta, with

    L(jw) = H(jw) G(jw) [C_e (1 + C1 G1 + U C1_r) - jw C_r],   G1 = -U / (jw),

where G is the vehicle's pitch plant with its delay (eq. 12), C_e and C_r are the
sampled pitch controller's error and rate paths at z = e^{jw dt}, C1 and C1_r are the
depth controller's error path and its path from the depth-rate estimate -U theta (zero for
the paper's and Prestero's depth loops), and H(jw) = (1 - e^{-jw dt}) / (jw dt) is the zero-order hold (half a
sample of delay). On a log frequency grid this gives, per vehicle:

- `gain_margin`: the factor by which the loop gain may grow, the smallest 1/|L| > 1 at
  the phase crossovers (L real and negative);
- `gain_reduction_margin`: the factor to which it may shrink, the largest 1/|L| < 1 at
  the phase crossovers (the cascade has three integrators in L, so it is conditionally
  stable and has one);
- `phase_margin_deg`: 180 deg + arg L at the gain crossovers |L| = 1, the smallest;
- `delay_margin_s`: the extra input delay the loop tolerates beyond the vehicle's own,
  min over gain crossovers of phase margin / crossover frequency;
- `ms`: the peak sensitivity max |1 / (1 + L)| (1/ms is the distance of L from -1);
- `noise_to_fin_pitch`: max |w C_e / (1 + L)| [rad/rad], pitch-measurement noise to fin (w the pitch
  weight, 1 but for the loop-gain form);
- `noise_to_fin_depth`: max |C_e C1 / (1 + L)| [rad/m], depth-measurement noise to fin;
- `noise_fin_rate_deg_s`: the RMS fin rate the deployment's sensor noise puts on the fin through the loop
  (`noise_fin_rate`), mostly the rate gyro's through the fin law's high-frequency gain on q;
- `noise_fin_deg`: the RMS fin deflection the same noise puts on the fin (`noise_fin`): what it takes from the
  fin's reserve beside the trim, which the slowest vehicles, trimmed near the limit, do not have to spare;
- `pitch_offset_depth_m`: the steady depth error [m] the deployment's pitch-loop offset
  (`remus_jax.scenario.DEPLOYMENT.pitch_disturbance`, 5 deg) leaves (`pitch_offset_depth`): in level flight at trim
  the fin and the pitch are back at their trim, so the pitch path's pull w C_e d must be met by the depth path's
  C_e C1 e_z, and |e_z| = |w / C1| d at s = 0 (taken at the grid's lowest frequency, 1e-3 rad/s: exact for a
  proportional depth loop, an upper bound for one with an integrator, which leaves none). That is the offset on the
  measurement, as the 6-DOF vehicle and its linear models see it; eq. (8) flown with the paper's output disturbance
  in the depth kinematics (`Scenario.depth_from_pitch_output`) settles at another error. A depth loop opened toward
  better margins at the fin leaves the vehicle off its depth;
- `disk_margin`: the symmetric disk margin alpha, simultaneous gain and phase variations at the fin
  (`remus_jax.analysis.disk`).

Crossings are found between grid points and placed by linear interpolation, so the
margins are piecewise smooth in the knobs and carry gradients (`jax.grad` works
through them). A grid of 1500 points per decade-spanning range resolves them to
well under a percent against python-control (tests/test_margins.py). A fleet takes arg L only at its loops'
gain crossovers (`GAIN_CROSSINGS`, `_exactly`), the rest of the grid needing none.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.plants.linear import LinearPlant
from remus_jax.controllers.cascade import Cascade, require_cascade
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.analysis.disk import disk_margin
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.loop_gain import (ControllerResponses, PlantResponse, controller_responses, loop_gain,
                                          plant_response_on, response_loop_gain)
from remus_jax.scenario import DEPLOYMENT
from remus_jax.validation import require_step, require_vehicle

NO_CROSSING = 1e3
"""Reported for a margin whose crossing the grid does not contain (e.g. |L| < 1 everywhere):
phase margin in deg, delay margin in s, gain margin as a factor."""


class Margins(NamedTuple):
    """Per-vehicle classical margins (each a scalar, or (n,) for a fleet); see the module notes."""

    gain_margin: jax.Array
    gain_reduction_margin: jax.Array
    phase_margin_deg: jax.Array
    delay_margin_s: jax.Array
    ms: jax.Array
    noise_to_fin_pitch: jax.Array
    noise_to_fin_depth: jax.Array
    disk_margin: jax.Array
    noise_fin_rate_deg_s: jax.Array
    noise_fin_deg: jax.Array
    pitch_offset_depth_m: jax.Array


def _wrap(angle: jax.Array) -> jax.Array:
    return jnp.angle(jnp.exp(1j * angle))


GAIN_CROSSINGS = 8
"""Gain crossovers per loop at which a fleet's margins take the phase (arg L, two thirds of their cost on the whole
grid); a batch with a loop that has more takes it on the whole grid (`_exactly`), so the numbers are the same."""


def margins_from_loop(L: jax.Array, omega: jax.Array, *, stable_loop: bool = False,
                      crossings: int | None = None) -> tuple[jax.Array, ...]:
    """(gain margin, gain-reduction margin, phase margin [deg], delay margin [s]) of a loop gain on `omega`, and
    whether the loop has more gain crossovers than `crossings`.

    By default the phase margin is the smallest 180 deg + arg L over the gain crossovers, and a negative
    one (a delay margin < 0) marks an unstable loop, as it does around an open-loop stable plant. With
    `stable_loop`, the closed loop is taken as stable (the caller checks it, e.g. by the spectral radius,
    `remus_jax.analysis.closed_loop`), as it must be around an open-loop unstable plant, whose stable loop
    encircles -1 and can cross |L| = 1 with 180 deg + arg L < 0: the phase margin is then the smallest
    |180 deg + arg L| (the phase either way that brings L to -1) and the delay margin the smallest extra
    delay that does, (180 deg + arg L mod 360 deg) / w over the crossovers. Where every crossover has
    0 < 180 deg + arg L < 180 deg, both forms agree.

    With `crossings`, the phase is taken at the first `crossings` gain crossovers only, the same numbers as on the
    whole grid where the loop has no more (else the flag is set and the caller takes the whole grid, `_exactly`)."""
    log_omega = jnp.log(omega)
    # Gain crossovers: log|L| changes sign between neighbours.
    level = jnp.log(jnp.abs(L))
    a, b = level[:-1], level[1:]
    gain_cross = (a * b <= 0) & (a != b)
    t = jnp.where(gain_cross, a / jnp.where(gain_cross, a - b, 1.0), 0.0)
    if crossings is None:
        phase = jnp.angle(-L)  # phase margin at a point where |L| = 1, in (-pi, pi]
        low, high, at, more = phase[:-1], phase[1:], gain_cross, jnp.asarray(False)
        frequencies = (log_omega[:-1], log_omega[1:])
    else:
        # The same arithmetic at the crossovers alone (the others are masked out of every minimum below).
        # top_k of the mask: every crossover where there are at most `crossings` (a cheaper pass than nonzero).
        index = jax.lax.top_k(gain_cross.astype(level.dtype), min(crossings, gain_cross.shape[-1]))[1]
        low, high, t = jnp.angle(-L[index]), jnp.angle(-L[index + 1]), t[index]
        at, more = gain_cross[index], jnp.sum(gain_cross) > crossings
        frequencies = (log_omega[index], log_omega[index + 1])
    crossing_phase = low + t * _wrap(high - low)
    crossing_omega = jnp.exp(frequencies[0] + t * (frequencies[1] - frequencies[0]))
    if stable_loop:
        pm = jnp.min(jnp.where(at, jnp.abs(crossing_phase), jnp.radians(NO_CROSSING)))
        dm = jnp.min(jnp.where(at, jnp.mod(crossing_phase, 2 * jnp.pi) / crossing_omega, NO_CROSSING))
    else:
        pm = jnp.min(jnp.where(at, crossing_phase, jnp.radians(NO_CROSSING)))
        # A crossing with negative phase margin gives a negative delay margin: the loop is unstable there.
        dm = jnp.min(jnp.where(at, crossing_phase / crossing_omega, NO_CROSSING))
    # Phase crossovers: Im L changes sign where Re L < 0.
    im, re = L.imag, L.real
    phase_cross = (im[:-1] * im[1:] <= 0) & (im[:-1] != im[1:])
    u = jnp.where(phase_cross, im[:-1] / jnp.where(phase_cross, im[:-1] - im[1:], 1.0), 0.0)
    real_at = re[:-1] + u * (re[1:] - re[:-1])
    negative = phase_cross & (real_at < 0)
    gm_all = 1.0 / jnp.where(negative, -real_at, 1.0)
    gm = jnp.min(jnp.where(negative & (gm_all > 1.0), gm_all, NO_CROSSING))
    reduction = jnp.max(jnp.where(negative & (gm_all < 1.0), gm_all, 0.0))
    return gm, reduction, jnp.degrees(pm), dm, more


def _margins(L: jax.Array, responses: ControllerResponses, stable_loop: bool = False,
             crossings: int | None = None) -> tuple[Margins, jax.Array]:
    """The loop's `Margins`, and whether it has more gain crossovers than `crossings` (`margins_from_loop`). Every
    measure of the sensitivity S = 1 / (1 + L) takes its magnitude |S| = 1 / |1 + L|, computed once."""
    gm, reduction, pm, dm, more = margins_from_loop(L, responses.omega, stable_loop=stable_loop, crossings=crossings)
    distance = jnp.abs(1.0 + L)
    # max 1 / |1 + L| is 1 / min |1 + L|, to the bit (the reciprocal is rounded monotonically).
    ms = 1.0 / jnp.min(distance)
    pitch_noise = jnp.max(jnp.abs(responses.pitch_weight * responses.pitch_error) / distance)
    depth_noise = jnp.max(jnp.abs(responses.pitch_error * responses.depth) / distance)
    sensitivity_squared = 1.0 / (distance * distance)
    return Margins(gm, reduction, pm, dm, ms, pitch_noise, depth_noise, disk_margin(L, distance),
                   noise_fin_rate(responses, sensitivity_squared), noise_fin(responses, sensitivity_squared),
                   pitch_offset_depth(responses)), more


def _exactly(margins_of, *loops) -> Margins:
    """`margins_of(*one loop's arguments, crossings)` (a `_margins`) over a batch (leading axis of `loops`): with the
    phase at the first `GAIN_CROSSINGS` gain crossovers of every loop, or on the whole grid where a loop of the
    batch has more; the same numbers either way. The whole grid's branch is rematerialised (`jax.checkpoint`): a
    gradient through the conditional would otherwise carry that branch's intermediates, zeros on the crossovers'
    branch, and take twice as long (the 6-DOF phase one's, `tuning.start`)."""
    fast, more = jax.vmap(lambda *one: margins_of(*one, GAIN_CROSSINGS))(*loops)
    whole = jax.checkpoint(lambda *loops: jax.vmap(lambda *one: margins_of(*one, None)[0])(*loops))
    return jax.lax.cond(jnp.any(more), lambda: whole(*loops), lambda: fast)


def pitch_offset_depth(responses: ControllerResponses) -> jax.Array:
    """The steady depth error [m] the deployment's pitch-loop offset leaves (module notes): |w / C1| d at the grid's
    lowest frequency. It depends on the cascade alone."""
    return DEPLOYMENT.pitch_disturbance * jnp.abs(responses.pitch_weight / responses.depth[0])


def noise_fin_rate(responses: ControllerResponses, sensitivity_squared: jax.Array) -> jax.Array:
    """The RMS fin rate [deg/s] the deployment's sensor noise (`remus_jax.scenario.DEPLOYMENT`: white, per step)
    puts on the fin through the loop: per sensor i of standard deviation sigma_i, whose noise reaches the fin through
    T_i (w C_e S for the pitch, C_e C1 S for the depth, C_r S for the rate gyro; S = 1 / (1 + L), given as |S|^2),
    the fin's difference per step has the variance sigma_i^2 (1/pi) int_0^pi |T_i|^2 |1 - e^{-j W}|^2 dW,
    W = omega dt. The integral is taken on the margins' grid, and from its top (0.9 of the Nyquist frequency) to the
    Nyquist frequency with |T_i| held at its last value (exact for a fin law flat there, as a static gain is), where
    |1 - e^{-j W}|^2 = 2 - 2 cos W is largest."""
    omega, dt = responses.omega, responses.dt
    top = omega[-1]
    # int_top^{pi/dt} (2 - 2 cos(omega dt)) / dt^2 d omega
    tail = (2.0 * (jnp.pi / dt - top) + 2.0 * jnp.sin(top * dt) / dt) / dt**2
    return _noise_rms(responses, sensitivity_squared, (jnp.abs(responses.hold) * omega) ** 2, tail)


def noise_fin(responses: ControllerResponses, sensitivity_squared: jax.Array) -> jax.Array:
    """The RMS fin deflection [deg] the deployment's sensor noise puts on the fin through the loop:
    `noise_fin_rate`'s sum without the difference's weight, sigma_i^2 (1/pi) int_0^pi |T_i|^2 dW."""
    omega, dt = responses.omega, responses.dt
    return _noise_rms(responses, sensitivity_squared, jnp.ones_like(omega), jnp.pi / dt - omega[-1])


def _noise_rms(responses: ControllerResponses, sensitivity_squared: jax.Array, weight: jax.Array, tail) -> jax.Array:
    """sqrt(sum_i sigma_i^2 (dt/pi) int_0^{pi/dt} |T_i|^2 weight d omega) in degrees, over the three sensors; `tail`
    is the weight's integral from the grid's top to the Nyquist frequency (|T_i| held there). |T_i|^2 is the
    controller's |path_i|^2 (the same for every loop of a fleet) times |S|^2, so the sensors' sum is one weight on
    the grid, and each loop's integral one pass over its |S|^2."""
    omega, dt = responses.omega, responses.dt
    paths = ((DEPLOYMENT.noise_pitch, responses.pitch_weight * responses.pitch_error),
             (DEPLOYMENT.noise_depth, responses.pitch_error * responses.depth),
             (DEPLOYMENT.noise_rate, responses.pitch_rate))
    noise = sum(sigma**2 * jnp.abs(path) ** 2 for sigma, path in paths)
    variance = jnp.trapezoid(noise * weight * sensitivity_squared, omega) + noise[-1] * sensitivity_squared[-1] * tail
    return jnp.degrees(jnp.sqrt(variance * dt / jnp.pi))


@jax.jit
def vehicle_margins(vehicle: Vehicle, responses: ControllerResponses) -> Margins:
    """Every margin of the module notes for one vehicle (`fleet_margins` for a fleet)."""
    return _margins(loop_gain(vehicle, responses), responses)[0]


@jax.jit
def plant_margins(plant: LinearPlant, tau, responses: ControllerResponses) -> Margins:
    """Every margin of the module notes for one linear plant with input delay tau, in the form for a
    stable closed loop (`margins_from_loop`'s `stable_loop`): the plants here are the 6-DOF vehicle's
    linearisations, open-loop unstable in heave and pitch (the Munk moment), so the margins hold only
    beside the loop's own stability, which the spectral radius gives (`remus_jax.analysis.closed_loop`)."""
    return response_margins(plant_response_on(plant, tau, responses.omega), responses)


@jax.jit
def response_margins(response: PlantResponse, responses: ControllerResponses) -> Margins:
    """`plant_margins` from the plant's `PlantResponse` on the controllers' grid."""
    return _response_margins(response, responses)[0]


def _response_margins(response: PlantResponse, responses: ControllerResponses, crossings: int | None = None):
    return _margins(response_loop_gain(response, responses), responses, stable_loop=True, crossings=crossings)


def fleet_margins(vehicles: Vehicle, cascade: Cascade, dt: float, omega: jax.Array | None = None) -> Margins:
    """`vehicle_margins` of every vehicle of a batch, (n,) each (jitted when called from outside a trace)."""
    require_vehicle("vehicles", vehicles, batched=True)
    require_step("dt", dt)
    require_cascade("cascade", cascade, dt)
    return _fleet_margins(vehicles, cascade, dt, margin_omega(dt) if omega is None else omega)


@functools.partial(jax.jit, static_argnames=("dt",))
def _fleet_margins(vehicles: Vehicle, cascade: Cascade, dt: float, omega: jax.Array) -> Margins:
    responses = controller_responses(cascade, dt, omega)
    return _exactly(lambda vehicle, crossings: _margins(loop_gain(vehicle, responses), responses,
                                                        crossings=crossings), vehicles)


def fleet_plant_margins(plants: LinearPlant, taus, cascade: Cascade, dt: float,
                        omega: jax.Array | None = None) -> Margins:
    """`plant_margins` of a batch of linear plants (e.g. `remus_jax.plants.heave.heave_fleet`), (n,) each."""
    return _fleet_plant_margins(plants, jnp.asarray(taus), cascade, dt, margin_omega(dt) if omega is None else omega)


@functools.partial(jax.jit, static_argnames=("dt",))
def _fleet_plant_margins(plants: LinearPlant, taus, cascade: Cascade, dt: float, omega: jax.Array) -> Margins:
    responses = controller_responses(cascade, dt, omega)
    return _exactly(lambda plant, tau, crossings: _response_margins(plant_response_on(plant, tau, omega), responses,
                                                                    crossings), plants, taus)


def fleet_response_margins(responses_of_plants: PlantResponse, cascade: Cascade, dt: float,
                           omega: jax.Array) -> Margins:
    """`fleet_plant_margins` from the plants' `fleet_plant_responses` on `omega`: the same numbers,
    with no linear solve per frequency (what a tuning run evaluates at every point)."""
    responses = controller_responses(cascade, dt, omega)
    return _exactly(lambda response, crossings: _response_margins(response, responses, crossings), responses_of_plants)


@jax.jit
def worst_margins(margins: Margins) -> dict[str, jax.Array]:
    """The fleet's worst case of each margin: the smallest gain, phase and delay margins,
    the largest gain-reduction margin, Ms and noise gains, the smallest disk margin."""
    return {
        "gain_margin": jnp.min(margins.gain_margin),
        "gain_reduction_margin": jnp.max(margins.gain_reduction_margin),
        "phase_margin_deg": jnp.min(margins.phase_margin_deg),
        "delay_margin_s": jnp.min(margins.delay_margin_s),
        "ms": jnp.max(margins.ms),
        "noise_to_fin_pitch": jnp.max(margins.noise_to_fin_pitch),
        "noise_to_fin_depth": jnp.max(margins.noise_to_fin_depth),
        "disk_margin": jnp.min(margins.disk_margin),
        "noise_fin_rate_deg_s": jnp.max(margins.noise_fin_rate_deg_s),
        "noise_fin_deg": jnp.max(margins.noise_fin_deg),
        "pitch_offset_depth_m": jnp.max(margins.pitch_offset_depth_m),
    }
