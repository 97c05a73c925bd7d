"""The cascade's loop gain broken at the fin input, L(jw), on a frequency grid: the controllers' responses
(`controller_responses`), a plant's responses from the fin (`plant_response`, by the adjugate for small plants),
and their product for a depth-plane vehicle (`loop_gain`) or any linear plant (`plant_loop_gain`,
`response_loop_gain`). `remus_jax.analysis.margins` reads the margins off it; the formula is in its notes.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.controllers.cascade import Cascade
from remus_jax.linalg import solve
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.plants.linear import LinearPlant
from remus_jax.analysis.robust import controller_response, pitch_plant_response


class ControllerResponses(NamedTuple):
    """C_e, C_r and C1 on a frequency grid: they do not depend on the vehicle, so compute them once.
    `depth_rate` is the depth controller's response to its rate input, the depth-rate estimate -U theta
    (None for a depth loop that does not read it); `pitch_weight` the cascade's weight on the pitch it
    feeds back (`remus_jax.controllers.cascade.Cascade.pitch_weight`, 1 unless set)."""

    omega: jax.Array
    pitch_error: jax.Array
    pitch_rate: jax.Array
    depth: jax.Array
    hold: jax.Array
    depth_rate: jax.Array | None = None
    pitch_weight: jax.Array | float = 1.0
    dt: float = 0.0


@functools.partial(jax.jit, static_argnames=("dt",))
def controller_responses(cascade: Cascade, dt: float, omega: jax.Array) -> ControllerResponses:
    """The cascade's controller responses and the zero-order hold on `omega`."""
    effective = controller_response(cascade.pitch, omega, dt, rate_gain=-1.0)
    error = controller_response(cascade.pitch, omega, dt)
    # controller_response returns C_e - jw C_r for rate_gain = -1.
    rate = (error - effective) / (1j * omega)
    s_dt = 1j * omega * dt
    depth = controller_response(cascade.depth, omega, dt)
    depth_rate = None
    if cascade.depth.uses_rate:
        depth_rate = (controller_response(cascade.depth, omega, dt, rate_gain=1.0) - depth) / (1j * omega)
    weight = 1.0 if cascade.pitch_weight is None else cascade.pitch_weight
    return ControllerResponses(omega, error, rate, depth, (1.0 - jnp.exp(-s_dt)) / s_dt, depth_rate, weight, dt)


def loop_gain(vehicle: Vehicle, responses: ControllerResponses) -> jax.Array:
    """L(jw) of the cascade broken at the fin input, for one vehicle."""
    omega = responses.omega
    G = pitch_plant_response(vehicle, omega)
    G1 = -vehicle.U / (1j * omega)
    depth = responses.pitch_weight + responses.depth * G1
    if responses.depth_rate is not None:
        depth = depth + vehicle.U * responses.depth_rate
    controller = responses.pitch_error * depth - 1j * omega * responses.pitch_rate
    return responses.hold * G * controller


def resolvent_rows(A: jax.Array, B: jax.Array, rows: tuple[int, ...], s: jax.Array) -> tuple[jax.Array, ...]:
    """Rows of (sI - A)^-1 B at every s, by the adjugate: Faddeev-LeVerrier gives the characteristic
    polynomial det(sI - A) = sum_k c_k s^k and adj(sI - A) = sum_k s^(n-1-k) M_k once per plant, then each
    row is two polynomials evaluated by Horner's rule. n matrix products instead of an LU solve per
    frequency (1500 of them per vehicle on the margins' grid); tests/test_margins.py checks it against
    `jnp.linalg.solve` and python-control."""
    n = A.shape[-1]
    identity = jnp.eye(n, dtype=A.dtype)
    M, numerators, coefficients = identity, [], [jnp.ones((), A.dtype)]
    for k in range(1, n + 1):
        numerators.append(M @ B)
        product = A @ M
        c = -jnp.trace(product) / k
        coefficients.append(c)
        M = product + c * identity
    # det(sI - A) = s^n + c_1 s^(n-1) + ... + c_n; adj(sI - A) B = sum_k s^(n-1-k) numerators[k].
    denominator = jnp.zeros_like(s)
    for c in coefficients:
        denominator = denominator * s + c
    result = []
    for row in rows:
        numerator = jnp.zeros_like(s)
        for vector in numerators:
            numerator = numerator * s + vector[row]
        result.append(numerator / denominator)
    return tuple(result)


def plant_loop_gain(plant: LinearPlant, tau, responses: ControllerResponses) -> jax.Array:
    """L(jw) at the fin input for any linear plant (e.g. the 6-DOF vehicle's linearisation at trim,
    `remus_jax.plants.flight_model`), with input delay tau:

        L = H e^{-jw tau} [C_e (w P_theta + C1 P_z + U C1_r P_theta) - C_r P_q],

    P_theta, P_z, P_q the plant's responses from the fin to theta, z and the measured rate q, w the
    cascade's pitch weight (1 but for the loop-gain form, `remus_jax.controllers.pd.gains_cascade`). The
    3-state model has P_q = jw P_theta and P_z = -U P_theta / (jw), which is `loop_gain`; a rolled
    vehicle's q is not theta' (see `remus_jax.plants.flight_model`).
    """
    return response_loop_gain(plant_response_on(plant, tau, responses.omega), responses)


class PlantResponse(NamedTuple):
    """A linear plant's side of the loop gain on a frequency grid: its responses from the fin to theta,
    z and q, its input delay e^{-jw tau} (each (W,)) and its speed U. None of it depends on the
    controller, so a tuning run computes it once per margin plant (`fleet_plant_responses`)."""

    theta: jax.Array
    z: jax.Array
    q: jax.Array
    delay: jax.Array
    U: jax.Array


def plant_response_on(plant: LinearPlant, tau, omega: jax.Array) -> PlantResponse:
    """`PlantResponse` of `plant` with input delay `tau` on `omega`."""
    s = 1j * omega
    P_theta, P_z, P_q = plant_response(plant, s)
    return PlantResponse(P_theta, P_z, P_q, jnp.exp(-s * tau), plant.U)


def response_loop_gain(response: PlantResponse, responses: ControllerResponses) -> jax.Array:
    """`plant_loop_gain` from the plant's `PlantResponse` on the controllers' grid."""
    pitch_reference = responses.pitch_weight * response.theta + responses.depth * response.z
    if responses.depth_rate is not None:
        pitch_reference = pitch_reference + response.U * responses.depth_rate * response.theta
    controller = responses.pitch_error * pitch_reference - responses.pitch_rate * response.q
    return responses.hold * response.delay * controller


ADJUGATE_STATES = 4
"""Plants of up to this many states have their responses by the adjugate (`resolvent_rows`); larger
ones by a solve per frequency, whose accuracy does not fall with the characteristic polynomial's
conditioning (a 10-state vehicle's coefficients span many decades, beyond float32)."""


def plant_response(plant: LinearPlant, s: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(P_theta, P_z, P_q) of `plant` at every s: its responses from the fin to theta, z and q."""
    rows = (plant.theta, plant.z, plant.q)
    if plant.A.shape[-1] <= ADJUGATE_STATES:
        return resolvent_rows(plant.A, plant.B, rows, s)
    identity = jnp.eye(plant.A.shape[-1], dtype=s.dtype)
    solved = jax.vmap(lambda sk: solve(sk * identity - plant.A, plant.B.astype(s.dtype)))(s)
    return tuple(solved[:, row] for row in rows)


@jax.jit
def fleet_plant_responses(plants: LinearPlant, taus, omega: jax.Array) -> PlantResponse:
    """`plant_response_on` of a batch of linear plants, (n, W) each."""
    return jax.vmap(lambda plant, tau: plant_response_on(plant, tau, omega))(plants, jnp.asarray(taus))
