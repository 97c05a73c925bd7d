"""The REMUS depth-plane plant: parameters, eq. (8) state space, exact sampling.

Symbols (SI units, SNAME signs; a positive stern plane pitches the nose down):

=========  =========  ==========================================================
symbol     unit       meaning
=========  =========  ==========================================================
I_yy       kg m^2     pitch moment of inertia
M_qdot     kg m^2     added inertia in pitch (negative)
M_q        kg m^2/s   combined pitch damping (negative)
M_theta    kg m^2/s^2 hydrostatic pitch stiffness (negative)
M_ds       kg m^2/s^2 stern-plane moment per radian (negative)
U          m/s        forward speed
tau        s          input delay on delta_s
=========  =========  ==========================================================

The state is x = (q, z, theta): pitch rate [rad/s], depth [m, positive down] and
pitch [rad, positive nose up]. Inputs are the delayed stern plane delta_s [rad] and
the pitch-loop output disturbance d [rad] that enters the depth kinematics (Fig. 2).
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.delay import DelayLine
from remus_jax.linalg import matvec, zoh
from remus_jax.signals import STATE_BOUND
from remus_jax.validation import (
    RemusValueError,
    require_finite,
    require_negative,
    require_positive,
)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Vehicle:
    """Depth-plane coefficients of one vehicle (Table 1) and its input delay."""

    I_yy: jax.Array | float = 3.45
    M_qdot: jax.Array | float = -4.88
    M_q: jax.Array | float = -6.87
    M_theta: jax.Array | float = -5.77
    M_ds: jax.Array | float = -34.6
    U: jax.Array | float = 1.0
    tau: jax.Array | float = 0.4

    def validate(self) -> "Vehicle":
        """Raise `RemusValueError` for values the simulator cannot use; return self."""
        for field in dataclasses.fields(self):
            require_finite(field.name, getattr(self, field.name))
        require_positive("I_yy - M_qdot (pitch inertia with added mass)", self.I_yy - self.M_qdot)
        require_positive("U", self.U)
        require_positive("tau", self.tau, allow_zero=True)
        return self

    def loop_plant(self, scenario, delay: DelayLine) -> "DepthPlaneLoop":
        """This vehicle sampled for a run of the cascade (`remus_jax.loop.LoopPlant`)."""
        plant = discretize(self, scenario.dt, delay, depth_from_pitch_output=scenario.depth_from_pitch_output)
        return DepthPlaneLoop(plant, self.U, delay.taps)

    def validate_design(self) -> "Vehicle":
        """Raise unless eq. (10) and eq. (23) are defined (a design model needs them)."""
        self.validate()
        require_negative("M_theta", self.M_theta, "eq. (10) needs a restoring hydrostatic moment")
        require_negative("M_q", self.M_q, "eq. (23) needs a stable, damped pitch plant")
        require_positive("tau", self.tau)
        return self

    def replace(self, **changes) -> "Vehicle":
        """A copy with some coefficients changed (see `with_overrides` for user input)."""
        return dataclasses.replace(self, **changes)


REMUS_NOMINAL = Vehicle()
"""Table 1 with U = 1 m/s and tau = 0.4 s, as in the paper's section 4."""

VEHICLE_PARAMETERS = tuple(field.name for field in dataclasses.fields(Vehicle))
"""Names a user may override, in declaration order."""


def with_overrides(vehicle: Vehicle, overrides: Mapping[str, float]) -> Vehicle:
    """Return `vehicle` with named coefficients replaced, rejecting unknown names."""
    unknown = sorted(set(overrides) - set(VEHICLE_PARAMETERS))
    if unknown:
        raise RemusValueError(
            f"unknown vehicle parameter {unknown[0]!r}; valid names are {', '.join(VEHICLE_PARAMETERS)}"
        )
    return vehicle.replace(**{name: float(value) for name, value in overrides.items()}).validate()


class PitchParameters(NamedTuple):
    """Eq. (9)-(10): theta/delta_s = k / (s^2 + 2 xi varpi s + varpi^2)."""

    k: jax.Array
    varpi: jax.Array
    xi: jax.Array


class DesignConstants(NamedTuple):
    """Eq. (23): G(s) = K e^{-tau s} / ((tau1 s + 1)(tau2 s + 1)).

    tau1 and tau2 are complex conjugates for the REMUS (xi < 1); the controllers
    only use their real symmetric functions tau1*tau2 = 1/varpi^2 and
    tau1 + tau2 = 2 xi / varpi, so no complex arithmetic enters the simulation.
    """

    K: jax.Array
    tau1: jax.Array
    tau2: jax.Array
    tau1_tau2: jax.Array
    tau1_plus_tau2: jax.Array


def pitch_parameters(vehicle: Vehicle) -> PitchParameters:
    """k, varpi and xi of eqs. (9)-(10)."""
    inertia = vehicle.I_yy - vehicle.M_qdot
    k = vehicle.M_ds / inertia
    varpi = jnp.sqrt(-vehicle.M_theta / inertia)
    xi = -vehicle.M_q / (2.0 * jnp.sqrt(-vehicle.M_theta * inertia))
    return PitchParameters(k=k, varpi=varpi, xi=xi)


def design_constants(vehicle: Vehicle) -> DesignConstants:
    """K, tau1 and tau2 of eq. (23), with tau1 tau2 and tau1 + tau2 as real numbers."""
    k, varpi, xi = pitch_parameters(vehicle)
    root = jnp.sqrt(jnp.asarray(xi**2 - 1.0, dtype=jnp.result_type(float, 1j)))
    return DesignConstants(
        K=k / varpi**2,
        tau1=xi / varpi - root / varpi,
        tau2=xi / varpi + root / varpi,
        tau1_tau2=1.0 / varpi**2,
        tau1_plus_tau2=2.0 * xi / varpi,
    )


class StateSpace(NamedTuple):
    """Continuous eq. (8): dx/dt = A x + B delta_s + B_d d, for x = (q, z, theta)."""

    A: jax.Array
    B: jax.Array
    B_d: jax.Array


def state_space(vehicle: Vehicle, *, depth_from_pitch_output: bool = True) -> StateSpace:
    """Eq. (8) with the output disturbance d routed into the depth kinematics.

    Args:
        vehicle: the simulated vehicle.
        depth_from_pitch_output: True (the paper's Fig. 2) integrates
            dz/dt = -U (theta + d): the depth loop's plant G1 is fed by the pitch
            loop's output, disturbance included. False integrates the true pitch,
            dz/dt = -U theta, so d only corrupts the pitch measurement.
    """
    inertia = vehicle.I_yy - vehicle.M_qdot
    zero = jnp.zeros_like(jnp.asarray(inertia, dtype=float))
    one = zero + 1.0
    A = jnp.stack(
        [
            jnp.stack([vehicle.M_q / inertia, zero, vehicle.M_theta / inertia]),
            jnp.stack([zero, zero, -vehicle.U + zero]),
            jnp.stack([one, zero, zero]),
        ]
    )
    B = jnp.stack([vehicle.M_ds / inertia, zero, zero])
    coupling = 1.0 if depth_from_pitch_output else 0.0
    B_d = jnp.stack([zero, -coupling * vehicle.U + zero, zero])
    return StateSpace(A=A, B=B, B_d=B_d)


class DiscretePlant(NamedTuple):
    """x[k+1] = Phi x[k] + sum_j Gamma[j] u[k-n-j] + Gamma_d d[k].

    u is the stern plane held constant over each step and n the delay line's whole
    steps. Gamma has one row per tap (`DelayLine.taps`); at most two rows are
    non-zero, and only one when tau is a whole number of steps.
    """

    Phi: jax.Array
    Gamma: jax.Array
    Gamma_d: jax.Array


def _sampled(model: StateSpace, h: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Phi(h) = e^{A h} and the ZOH input matrices integral_0^h e^{A s} ds [B, B_d]."""
    Phi, Gamma = zoh(model.A, jnp.stack([model.B, model.B_d], axis=1), h)
    return Phi, Gamma[:, 0], Gamma[:, 1]


def discretize(
    vehicle: Vehicle, dt: float, delay: DelayLine, *, depth_from_pitch_output: bool = True
) -> DiscretePlant:
    """Exact zero-order-hold sampling of eq. (8) with the input delay tau.

    Write tau = (n + i + f) dt with n = `delay.steps`, a whole i in [0, spread] and
    0 <= f < 1. Over one step the plant sees u[k-n-i-1] for the first f dt and
    u[k-n-i] for the rest, so tap i is int_0^{(1-f)dt} e^{As} ds B and tap i + 1 is
    e^{A(1-f)dt} int_0^{f dt} e^{As} ds B (the modified z-transform; Astrom &
    Wittenmark, Computer-Controlled Systems, sec. 2.3). This is exact for the
    piecewise-constant command and differentiable in tau; f = 0 is the whole-sample
    delay. tau outside the line's range is clipped to it: callers build the line
    from the same tau (`remus_jax.delay.delay_line`). A line without the fractional
    tap (every tau a whole number of steps) samples once, with no fraction.
    """
    model = state_space(vehicle, depth_from_pitch_output=depth_from_pitch_output)
    taps = jnp.arange(delay.taps)[:, None]
    if not delay.fractional:
        Phi, Gamma_step, Gamma_d = _sampled(model, dt)
        whole = jnp.clip(jnp.round(vehicle.tau / dt - delay.steps), 0, delay.spread)
        return DiscretePlant(Phi=Phi, Gamma=jnp.where(taps == whole, Gamma_step, 0.0), Gamma_d=Gamma_d)
    extra = jnp.clip(vehicle.tau / dt - delay.steps, 0.0, delay.spread + 1.0)
    whole = jnp.clip(jnp.floor(extra), 0, delay.spread)
    fraction = extra - whole
    Phi_late, Gamma_late, Gamma_d_late = _sampled(model, (1.0 - fraction) * dt)
    Phi_early, Gamma_early, Gamma_d_early = _sampled(model, fraction * dt)
    Gamma = jnp.where(taps == whole, Gamma_late, 0.0) + jnp.where(taps == whole + 1, Phi_late @ Gamma_early, 0.0)
    return DiscretePlant(
        Phi=Phi_late @ Phi_early,
        Gamma=Gamma,
        Gamma_d=Gamma_d_late + Phi_late @ Gamma_d_early,
    )


@dataclasses.dataclass(frozen=True)
class DepthPlaneLoop:
    """Eq. (8) sampled at the scenario's dt, as the cascade's loop drives it (`remus_jax.loop.LoopPlant`).

    Its state is x = (q, z, theta) and the fins applied on the `taps - 1` steps before (the older taps of
    a fractional or uncertain delay, `discretize`).
    """

    sampled: DiscretePlant
    speed: jax.Array
    taps: int

    @property
    def dtype(self):
        return self.sampled.Phi.dtype

    def init(self):
        return jnp.zeros(3, self.dtype), jnp.zeros((self.taps - 1,), self.dtype)

    def outputs(self, state):
        x = state[0]
        return x[1], x[2], x[0]

    def fin(self, command):
        return command

    def initial_fin(self):
        return jnp.zeros((), self.dtype)

    def advance(self, state, fin, d):
        x, older = state
        plant = self.sampled
        x_next = matvec(plant.Phi, x) + plant.Gamma[0] * fin + plant.Gamma_d * d
        for tap in range(1, self.taps):
            x_next = x_next + plant.Gamma[tap] * older[tap - 1]
        if self.taps > 1:
            older = jnp.concatenate([fin[None], older[:-1]])
        return jnp.clip(x_next, -STATE_BOUND, STATE_BOUND), older

    def pitch_sample(self, theta, state):
        return theta
