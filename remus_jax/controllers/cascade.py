"""The cascade of Fig. 2 and the controllers it is built of, behind one init/step interface.

Every controller is a discrete linear system with two inputs, the loop error
e and the measured rate r of the loop's output (q for the pitch loop), and one
output:

    x[k+1] = A x[k] + B [e, r],    u[k] = C x[k] + D [e, r].

The H2 controllers of eqs. (37) and (49) (`remus_jax.controllers.h2`), the Prestero PD
variants and the proportional depth loop (`remus_jax.controllers.pd`) are all built as such a
`LinearController`, so the cascade simulator has one code path and a batch of settings is a
batched pytree. Continuous controllers are sampled by Tustin on the state space (`tustin`).

Anti-windup (`Cascade.command` and `Cascade.applied`):

- The H2 pitch loop is run in its IMC form (Zheng, Kothare and Morari, "Anti-windup
  design for internal model control", Int. J. Control 60(5), 1994). With the internal
  model M = G~ e^{-tau s} and Q = C / (1 + M C), the IMC law u = Q (r - y + M u_applied)
  is the same as u = C [e + M (u_applied - u)]. The pitch controller is therefore fed
  e_theta plus the design model's pitch response to the fin the actuator did not
  deliver (applied minus commanded, both at the plant's time, so the delay is the
  plant's own). Unsaturated the correction is exactly zero and the loop is today's
  eq. (37) to the last bit; saturated, the controller never integrates what the fin
  did not do.
- The depth loop's pitch command theta_d may be limited; its controller then uses
  back-calculation in the conditioning form of Hanus, Kinnaert and Henrotte
  (Automatica 23(6), 1987): x[k+1] = A x + B (e + (theta_d - theta_d_raw) / D), the
  state the controller would have had if its error had produced the limited output.
  That needs the controller's zeros inside the unit circle (eq. 49's are at -1/lam,
  -1/tau and -1/(3 lam_bar + 2 tau), all stable).
- The depth loop's integrator is held while the fin is saturated (conditional
  integration, e.g. Astrom and Hagglund, "Advanced PID Control", 2006, sec. 3.5):
  the IMC form keeps the pitch loop from winding up on the fin's limit, but the
  depth error still grows while the pitch cannot follow, and eq. (49)'s integrator
  would store it and overshoot when the fin comes back. The step after a fin that
  was not delivered as commanded (saturated or rate-limited) leaves that state
  where it was (in proportion to the shortfall below `HOLD_BAND`, so the cost stays
  continuous in the knobs); unsaturated nothing changes.
- Prestero's PD/P cascade holds no integrator, so it has nothing to wind up: the
  limits act on it as they are, and its `windup` is empty.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.linalg import dot, inverse, matmul, matvec, solve
from remus_jax.validation import RemusValueError

@functools.partial(jax.tree_util.register_dataclass, data_fields=["A", "B", "C", "D", "windup", "hold"],
                   meta_fields=["uses_rate"])
@dataclasses.dataclass(frozen=True)
class LinearController:
    """x[k+1] = A x + B [e, r]; u = C x + D [e, r], with n states.

    Attributes:
        A: (n, n) state matrix.
        B: (n, 2) input matrix, columns for the error and the measured rate.
        C: (n,) output row.
        D: (2,) feedthrough for the error and the measured rate.
        windup: (n,) back-calculation gain, or None: when the output u is limited to
            u_lim, the next state gains windup * (u_lim - u) (see the module notes).
        hold: (n,) 1 for each state held where it is while the fin is saturated (an integrator:
            conditional integration, see the module notes), 0 elsewhere; None: none is held.
        uses_rate: static; False when the rate column of B and D is zero by
            construction, so the simulator skips it (values stay traced).
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    D: jax.Array
    windup: jax.Array | None = None
    hold: jax.Array | None = None
    uses_rate: bool = False

    def init(self) -> jax.Array:
        """The zero initial state (the loops start at rest)."""
        return jnp.zeros(self.C.shape[-1:], dtype=self.C.dtype)

    def step(self, state: jax.Array, error: jax.Array, rate: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Advance one step; return the next state and the output u[k]."""
        output = dot(self.C, state) + self.D[0] * error
        state = matvec(self.A, state) + self.B[:, 0] * error
        if self.uses_rate:
            output = output + self.D[1] * rate
            state = state + self.B[:, 1] * rate
        return state, output


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class InternalModel:
    """The delay-free design pitch model of the IMC anti-windup, sampled by ZOH.

    m[k+1] = Phi m + Gamma v, theta_hat = C m, for m = (q, theta) and v the fin
    shortfall (applied minus commanded) [rad].
    """

    Phi: jax.Array
    Gamma: jax.Array
    C: jax.Array

    def init(self) -> jax.Array:
        return jnp.zeros(self.C.shape[-1:], dtype=self.C.dtype)

    def step(self, state: jax.Array, shortfall: jax.Array) -> jax.Array:
        return matvec(self.Phi, state) + self.Gamma * shortfall


HOLD_BAND = 1e-3
"""The fin shortfall [rad] (applied minus commanded) from which a held depth state is held in full;
below it the hold is proportional (`Cascade.applied`). 0.06 deg, under 0.5% of the fin limit."""
HOLD_GAIN = 1000.0
"""1 / HOLD_BAND, exactly: the kernels multiply by it, as the scan does."""


class CascadeState(NamedTuple):
    """The controllers' states: pitch, depth, the IMC model's (empty without one), and how far the
    last step's fin fell short of its command (saturated or rate-limited), from 0 to 1 (`HOLD_BAND`)."""

    pitch: jax.Array
    depth: jax.Array
    model: jax.Array
    saturated: jax.Array


@functools.partial(jax.tree_util.register_dataclass, data_fields=["pitch", "depth", "model", "pitch_weight"],
                   meta_fields=["dt"])
@dataclasses.dataclass(frozen=True)
class Cascade:
    """The inner pitch loop C and the outer depth loop C1 of Fig. 2, with their anti-windup.

    Attributes:
        pitch, depth: the two controllers.
        model: the IMC anti-windup model of the pitch loop, or None (no anti-windup).
        pitch_weight: w in the pitch error e_theta = theta_d - w (theta + d), or None for 1. The
            loop-gain form (`gains_cascade`) sets it to k_theta, so its depth loop's output is a
            fin demand and the pitch feedback may go to zero without a gain growing without bound;
            a pitch command limit then bounds theta_d at |w| times the limit.
        dt: the step [s] the controllers were discretised at (static), or None for a cascade of static
            gains, which runs at any step; a run at another step is refused (`check_step`).
    """

    pitch: LinearController
    depth: LinearController
    model: InternalModel | None = None
    pitch_weight: jax.Array | None = None
    dt: float | None = None

    def check_step(self, dt: float) -> None:
        """Raise `RemusValueError` unless the cascade may run at step `dt` [s]: the one it was built at."""
        if self.dt is not None and abs(float(dt) - self.dt) > 1e-12 * self.dt:
            raise RemusValueError(f"the cascade was built at dt = {self.dt:g} s and cannot run at dt = {float(dt):g} s "
                                  f"(its discrete controllers would act at the wrong rate); build it at the "
                                  f"scenario's dt, e.g. h2_cascade(design, lam, lam_bar, scenario.dt)")

    def weighted(self, pitch_output):
        """w (theta + d): what the pitch error subtracts from theta_d."""
        return pitch_output if self.pitch_weight is None else self.pitch_weight * pitch_output

    def init(self, dtype) -> CascadeState:
        """Every loop at rest."""
        model = jnp.zeros((0,), dtype) if self.model is None else self.model.init().astype(dtype)
        return CascadeState(self.pitch.init().astype(dtype), self.depth.init().astype(dtype), model,
                            jnp.zeros((), dtype))

    def command(self, state: CascadeState, e_z, depth_rate, pitch_output, q, pitch_limit: float | None):
        """One controller step: (state, theta_d, e_theta, fin command).

        Args:
            state: the loops' states.
            e_z: depth error as measured [m]; depth_rate: the depth loop's rate input.
            pitch_output: the pitch the loop sees, theta + d (+ noise) [rad]; q: pitch rate [rad/s].
            pitch_limit: static |theta_d| bound [rad], or None.
        """
        depth_state, theta_d = self.depth.step(state.depth, e_z, depth_rate)
        if pitch_limit is not None:
            # A weighted pitch loop's theta_d is w times a pitch command: its bound is |w| times the limit.
            bound = pitch_limit if self.pitch_weight is None else pitch_limit * jnp.abs(self.pitch_weight)
            limited = jnp.clip(theta_d, -bound, bound)
            if self.depth.windup is not None:
                depth_state = depth_state + self.depth.windup * (limited - theta_d)
            theta_d = limited
        if self.depth.hold is not None:
            # Conditional integration: the held states stay put while the last fin was saturated.
            depth_state = depth_state + self.depth.hold * state.saturated * (state.depth - depth_state)
        e_theta = theta_d - self.weighted(pitch_output)
        seen = e_theta if self.model is None else e_theta + dot(self.model.C, state.model)
        pitch_state, command = self.pitch.step(state.pitch, seen, q)
        if self.pitch.hold is not None:
            # The same for a dynamic pitch controller's held states (`remus_jax.controllers.dynamic`).
            pitch_state = pitch_state + self.pitch.hold * state.saturated * (state.pitch - pitch_state)
        return CascadeState(pitch_state, depth_state, state.model, state.saturated), theta_d, e_theta, command

    def applied(self, state: CascadeState, shortfall: jax.Array) -> CascadeState:
        """Tell the IMC model the fin shortfall (applied minus commanded) of this step, and the held states
        (the depth loop's, a dynamic pitch controller's) whether the fin was saturated."""
        if self.depth.hold is not None or self.pitch.hold is not None:
            # How far the fin fell short, as a weight from 0 to 1 over HOLD_BAND: continuous in the knobs
            # (a 0/1 switch makes the cost jump wherever a step starts or stops saturating), and a constant
            # to the gradient, as the saturation's own switch is.
            weight = jnp.minimum(jnp.abs(shortfall) * HOLD_GAIN, 1.0)
            state = state._replace(saturated=jax.lax.stop_gradient(weight).astype(state.saturated.dtype))
        if self.model is None:
            return state
        return state._replace(model=self.model.step(state.model, shortfall))


def require_cascade(name: str, value, dt: float) -> None:
    """Raise `RemusValueError` unless `value` is a `Cascade` that may run at step `dt` (`Cascade.check_step`)."""
    if not isinstance(value, Cascade):
        raise RemusValueError(f"{name} = {repr(value)[:40]} ({type(value).__name__}) is not a Cascade; it takes the "
                              f"controllers of a builder such as h2_cascade or pd_cascade")
    value.check_step(dt)


def tustin(A, B, C, D, dt: float) -> LinearController:
    """Bilinear (Tustin) sampling of a continuous state-space controller.

    Same formulas as `scipy.signal.cont2discrete(..., method="bilinear")`:
    with M = I - A dt/2, Ad = M^-1 (I + A dt/2), Bd = M^-1 B dt,
    Cd = C M^-1 and Dd = D + C Bd / 2.
    """
    n = A.shape[0]
    if n == 0:
        return LinearController(A=A, B=B, C=C, D=D)
    identity = jnp.eye(n, dtype=A.dtype)
    if n <= 3:
        # M^-1 in closed form (`remus_jax.linalg.inverse`): a fifth of the elimination's program.
        left = inverse(identity - 0.5 * dt * A)
        Ad = matmul(left, identity + 0.5 * dt * A)
        Bd = matmul(left, dt * B)
        Cd = matvec(left.T, C)
    else:
        left = identity - 0.5 * dt * A
        Ad = solve(left, identity + 0.5 * dt * A)
        Bd = solve(left, dt * B)
        Cd = solve(left.T, C)
    Dd = D + 0.5 * (C @ Bd)
    return LinearController(A=Ad, B=Bd, C=Cd, D=Dd)


def error_only(column: jax.Array) -> jax.Array:
    """An (n, 2) input matrix that reads the error and ignores the rate."""
    return jnp.stack([column, jnp.zeros_like(column)], axis=1)
