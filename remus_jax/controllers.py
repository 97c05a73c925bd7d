"""Pitch and depth controllers behind one init/step interface.

Every controller here is a discrete linear system with two inputs, the loop error
e and the measured rate r of the loop's output (q for the pitch loop), and one
output:

    x[k+1] = A x[k] + B [e, r],    u[k] = C x[k] + D [e, r].

The H2 controllers of eqs. (37) and (49), the Prestero PD variants and the
proportional depth loop are all built as such a `LinearController`, so the
cascade simulator has one code path and a batch of settings is a batched pytree.
The continuous H2 controllers are realised in well-conditioned forms (parallel
integrator plus a modal or companion section) and then sampled by Tustin on the
state space: forming z-domain polynomials first would put three poles within
1e-3 of z = 1 at dt = 0.01, which float32 coefficients cannot resolve.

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

from remus_jax.linalg import dot, matvec, zoh
from remus_jax.plant import Vehicle, design_constants
from remus_jax.validation import RemusValueError, is_concrete, require_finite, require_positive

PAPER_LAM = 10.2
"""lambda of the paper's section 4.1 [s]."""
PAPER_LAM_BAR = 15.8
"""lambda-bar of the paper's section 4.1 [s]."""
PRINTED_PITCH_GAIN = -1.0 / 0.602
"""The gain eq. (53) prints in place of 1/K = -1/5.9965 (0.602 is Re(tau1), not -K)."""
PRESTERO_KP = 0.21
"""Prestero PD proportional gain as used by the paper [rad/rad]."""
PRESTERO_TAU_D = 2.0
"""Prestero PD derivative time as used by the paper [s]."""
PRESTERO_GAMMA = -1.3
"""Depth-loop proportional gain [rad/m]; negative so that the cascade is stable with K < 0."""
DERIVATIVES = ("error", "rate", "filtered")
"""How the PD pitch loop forms d(e_theta)/dt."""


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


def internal_model(design: Vehicle, dt: float) -> InternalModel:
    """ZOH sampling of the design model's pitch dynamics (eq. 8 without depth and delay)."""
    inertia = design.I_yy - design.M_qdot
    A = jnp.array([[design.M_q / inertia, design.M_theta / inertia], [1.0, 0.0]], dtype=float)
    B = jnp.array([design.M_ds / inertia, 0.0], dtype=float)
    Phi, Gamma = zoh(A, B, dt)
    return InternalModel(Phi=Phi, Gamma=Gamma, C=jnp.array([0.0, 1.0], dtype=float))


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


@jax.tree_util.register_dataclass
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
    """

    pitch: LinearController
    depth: LinearController
    model: InternalModel | None = None
    pitch_weight: jax.Array | None = None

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
        return CascadeState(pitch_state, depth_state, state.model, state.saturated), theta_d, e_theta, command

    def applied(self, state: CascadeState, shortfall: jax.Array) -> CascadeState:
        """Tell the IMC model the fin shortfall (applied minus commanded) of this step, and the depth
        loop's held states whether the fin was saturated."""
        if self.depth.hold is not None:
            # How far the fin fell short, as a weight from 0 to 1 over HOLD_BAND: continuous in the knobs
            # (a 0/1 switch makes the cost jump wherever a step starts or stops saturating), and a constant
            # to the gradient, as the saturation's own switch is.
            weight = jnp.minimum(jnp.abs(shortfall) * HOLD_GAIN, 1.0)
            state = state._replace(saturated=jax.lax.stop_gradient(weight).astype(state.saturated.dtype))
        if self.model is None:
            return state
        return state._replace(model=self.model.step(state.model, shortfall))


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
    left = identity - 0.5 * dt * A
    Ad = jnp.linalg.solve(left, identity + 0.5 * dt * A)
    Bd = jnp.linalg.solve(left, dt * B)
    Cd = jnp.linalg.solve(left.T, C)
    Dd = D + 0.5 * (C @ Bd)
    return LinearController(A=Ad, B=Bd, C=Cd, D=Dd)


def _error_only(column: jax.Array) -> jax.Array:
    """An (n, 2) input matrix that reads the error and ignores the rate."""
    return jnp.stack([column, jnp.zeros_like(column)], axis=1)


def h2_pitch(design: Vehicle, lam, dt: float, *, gain=None) -> LinearController:
    """Eq. (37): C(s) = (1/K) (tau1 s + 1)(tau2 s + 1) / (lam tau s^2 + (lam + 2 tau) s).

    Realised as d + r0/s + r1/(s - p) with p = -(lam + 2 tau)/(lam tau), then
    sampled by Tustin.

    Args:
        design: nominal design model (Table 1 by default); its tau is the known delay.
        lam: performance degree lambda [s], > 0.
        dt: controller step [s].
        gain: replaces 1/K; `PRINTED_PITCH_GAIN` gives eq. (53) as printed.
    """
    require_positive("lam", lam)
    design.validate_design()
    constants = design_constants(design)
    g = 1.0 / constants.K if gain is None else gain
    tau = design.tau
    a2, a1 = constants.tau1_tau2, constants.tau1_plus_tau2
    lam = jnp.asarray(lam, dtype=float)
    pole = -(lam + 2.0 * tau) / (lam * tau)
    feedthrough = g * a2 / (lam * tau)
    residue_integrator = g / (lam + 2.0 * tau)
    residue_pole = g * (a2 * pole**2 + a1 * pole + 1.0) / (lam * tau * pole)
    zero = jnp.zeros_like(pole)
    A = jnp.stack([jnp.stack([zero, zero]), jnp.stack([zero, pole])])
    B = _error_only(jnp.stack([zero + 1.0, zero + 1.0]))
    C = jnp.stack([residue_integrator, residue_pole])
    D = jnp.stack([feedthrough, zero])
    return tustin(A, B, C, D, dt)


def h2_depth(design: Vehicle, lam, lam_bar, dt: float) -> LinearController:
    """Eq. (49): C1(s) = (1/K') (lam s+1)(tau s+1)(a s+1) / (s (b2 s^2 + b1 s + b0)).

    a = 3 lam_bar + 2 tau, b2 = lam_bar^3 tau, b1 = 3 lam_bar^2 tau + lam_bar^3,
    b0 = 6 lam_bar tau + 3 lam_bar^2 + 2 tau^2 and K' = -U. Realised as
    D + r0/s + (e2 s + e1)/(b2 s^2 + b1 s + b0) (the quadratic in companion form,
    valid whether its roots are real, lam_bar > 8 tau, or complex) and sampled by
    Tustin.
    """
    require_positive("lam", lam)
    require_positive("lam_bar", lam_bar)
    design.validate_design()
    tau = design.tau
    g = -1.0 / design.U
    lam = jnp.asarray(lam, dtype=float)
    lb = jnp.asarray(lam_bar, dtype=float)
    a = 3.0 * lb + 2.0 * tau
    n3 = lam * tau * a
    n2 = lam * tau + a * (lam + tau)
    n1 = lam + tau + a
    b2 = lb**3 * tau
    b1 = 3.0 * lb**2 * tau + lb**3
    b0 = 6.0 * lb * tau + 3.0 * lb**2 + 2.0 * tau**2
    feedthrough = g * n3 / b2
    residue_integrator = g / b0
    e2 = g * n2 - feedthrough * b1 - residue_integrator * b2
    e1 = g * n1 - feedthrough * b0 - residue_integrator * b1
    zero = jnp.zeros_like(b2)
    A = jnp.stack(
        [
            jnp.stack([zero, zero, zero]),
            jnp.stack([zero, zero, zero + 1.0]),
            jnp.stack([zero, -b0 / b2, -b1 / b2]),
        ]
    )
    B = _error_only(jnp.stack([zero + 1.0, zero, zero + 1.0]))
    C = jnp.stack([residue_integrator, e1 / b2, e2 / b2])
    D = jnp.stack([feedthrough, zero])
    return tustin(A, B, C, D, dt)


def _require_finite_coefficients(cascade: Cascade, knobs: str) -> Cascade:
    """Raise when concrete knobs give a cascade non-finite coefficients (e.g. lam = 1e-300)."""
    leaves = [leaf for leaf in jax.tree_util.tree_leaves(cascade) if is_concrete(leaf)]
    if not all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in leaves):
        raise RemusValueError(f"{knobs} give controller coefficients that are not finite at this dt; "
                              f"choose knobs of a sensible size (the paper's: lam = 10.2, lam_bar = 15.8)")
    return cascade


def h2_cascade(design: Vehicle, lam, lam_bar, dt: float, *, pitch_gain=None, anti_windup: bool = True) -> Cascade:
    """The paper's H2 cascade: eq. (37) inside eq. (49), both on the design model.

    With `anti_windup` (the default) the pitch loop runs in IMC form and the depth
    loop back-calculates a limited theta_d (see the module notes); without limits
    acting, both are exactly eqs. (37) and (49).

    Called with concrete knobs it runs as one compiled program per design, dt and options
    (`_compiled_h2`), the same computation a traced call inlines, instead of some forty
    single-operation programs.
    """
    require_positive("lam", lam)
    require_positive("lam_bar", lam_bar)
    design.validate_design()
    if not (is_concrete(lam) and is_concrete(lam_bar)):
        return _h2_cascade(design, lam, lam_bar, dt, pitch_gain, anti_windup)
    knobs = f"lam = {lam:g} and lam_bar = {lam_bar:g}"
    try:
        build = _compiled_h2(design, dt, pitch_gain, anti_windup)
    except TypeError:  # a design of arrays is not hashable: build it operation by operation
        return _require_finite_coefficients(_h2_cascade(design, lam, lam_bar, dt, pitch_gain, anti_windup), knobs)
    return _require_finite_coefficients(build(jnp.asarray(lam, float), jnp.asarray(lam_bar, float)), knobs)


@functools.lru_cache(maxsize=32)
def _compiled_h2(design: Vehicle, dt: float, pitch_gain, anti_windup: bool):
    """`_h2_cascade` as a jitted function of the two knobs, the design's numbers constants as in a traced call."""
    return jax.jit(lambda lam, lam_bar: _h2_cascade(design, lam, lam_bar, dt, pitch_gain, anti_windup))


def _h2_cascade(design: Vehicle, lam, lam_bar, dt: float, pitch_gain, anti_windup: bool) -> Cascade:
    depth = h2_depth(design, lam, lam_bar, dt)
    if not anti_windup:
        return Cascade(pitch=h2_pitch(design, lam, dt, gain=pitch_gain), depth=depth)
    # Hanus conditioning: the error that would have produced the limited output; the integrator
    # (state 0 of eq. 49's realisation, which Tustin keeps apart) held while the fin is saturated.
    hold = jnp.zeros_like(depth.C).at[0].set(1.0)
    depth = dataclasses.replace(depth, windup=depth.B[:, 0] / depth.D[0], hold=hold)
    return Cascade(pitch=h2_pitch(design, lam, dt, gain=pitch_gain), depth=depth, model=internal_model(design, dt))


def pd_pitch(Kp, tau_d, dt: float, *, derivative: str = "error", N: float = 20.0) -> LinearController:
    """Prestero's pitch loop, delta_s = -Kp (e_theta + tau_d d(e_theta)/dt).

    Args:
        Kp: proportional gain [rad/rad].
        tau_d: derivative time [s], >= 0.
        dt: step [s].
        derivative: how d(e_theta)/dt is formed:
            "error": backward difference of the error (the paper's). A step in
                theta_d or d kicks the fin by -Kp tau_d (step)/dt, so the kick grows
                as 1/dt.
            "rate": -q, the measured pitch rate (no kick; exact for a constant theta_d).
            "filtered": tau_d s / (1 + tau_d s / N) on the error, sampled by Tustin.
                At Kp = 0.21, tau_d = 2 and gamma = -1.3 with the 0.4 s delay this
                destabilises the nominal cascade for N below about 12-13 (the
                continuous loop loses stability at N = 12.2; see
                tests/test_controllers.py); the default N = 20 is stable.
        N: derivative filter coefficient for "filtered", > 0.
    """
    require_finite("Kp", Kp)
    require_positive("tau_d", tau_d, allow_zero=True)
    require_positive("dt", dt)
    if derivative not in DERIVATIVES:
        raise RemusValueError(f"derivative = {derivative!r} is unknown; choose one of {', '.join(DERIVATIVES)}")
    Kp = jnp.asarray(Kp, dtype=float)
    tau_d = jnp.asarray(tau_d, dtype=float)
    zero = jnp.zeros_like(Kp)
    if derivative == "error":
        # State: the previous error; u = -Kp (e + tau_d (e - e_prev)/dt).
        return LinearController(
            A=jnp.zeros((1, 1), dtype=Kp.dtype),
            B=jnp.stack([jnp.stack([zero + 1.0, zero])]),
            C=jnp.stack([Kp * tau_d / dt]),
            D=jnp.stack([-Kp * (1.0 + tau_d / dt), zero]),
        )
    if derivative == "rate":
        return LinearController(
            A=jnp.zeros((0, 0), dtype=Kp.dtype),
            B=jnp.zeros((0, 2), dtype=Kp.dtype),
            C=jnp.zeros((0,), dtype=Kp.dtype),
            D=jnp.stack([-Kp, Kp * tau_d]),
            uses_rate=True,
        )
    require_positive("N", N)
    # -Kp (1 + tau_d s/(T_f s + 1)) = -Kp (1 + N) + Kp N / (T_f s + 1), T_f = tau_d / N.
    T_f = tau_d / N
    return tustin(
        A=jnp.stack([jnp.stack([-1.0 / T_f])]),
        B=jnp.stack([jnp.stack([1.0 / T_f, zero])]),
        C=jnp.stack([Kp * N]),
        D=jnp.stack([-Kp * (1.0 + N), zero]),
        dt=dt,
    )


def p_depth(gamma) -> LinearController:
    """Prestero's depth loop, theta_d = gamma e_z (no state)."""
    require_finite("gamma", gamma)
    gamma = jnp.asarray(gamma, dtype=float)
    return LinearController(
        A=jnp.zeros((0, 0), dtype=gamma.dtype),
        B=jnp.zeros((0, 2), dtype=gamma.dtype),
        C=jnp.zeros((0,), dtype=gamma.dtype),
        D=jnp.stack([gamma, jnp.zeros_like(gamma)]),
    )


def pd_cascade(
    dt: float,
    Kp=PRESTERO_KP,
    tau_d=PRESTERO_TAU_D,
    gamma=PRESTERO_GAMMA,
    *,
    derivative: str = "error",
    N: float = 20.0,
) -> Cascade:
    """Prestero's cascade: PD pitch loop inside a proportional depth loop."""
    return Cascade(pitch=pd_pitch(Kp, tau_d, dt, derivative=derivative, N=N), depth=p_depth(gamma))


def gains_cascade(k_theta, k_q, k_z) -> Cascade:
    """The rate-PD inside a P depth loop written as its three loop gains,

        delta_s = k_theta (theta + d) + k_q q + k_z e_z,

    regular where the pitch feedback k_theta goes to zero or below (the (Kp, tau_d, gamma) form has
    k_theta = Kp, k_q = Kp tau_d, k_z = -Kp gamma, so gamma grows as 1/Kp there). It is the cascade
    with a unit pitch loop on theta_d - k_theta (theta + d), rate gain k_q, and a depth loop
    theta_d = -k_z e_z whose output is a fin demand [rad] (k_z > 0 with gamma < 0). A pitch command limit L
    bounds that demand at |k_theta| L (`Cascade.command`), which is the PD form's |theta_d| <= L: the fin
    law, limit included, is Prestero's cascade's wherever k_theta > 0. With no pitch feedback nothing
    holds the pitch, and a pitch command limit leaves the depth loop no authority at k_theta = 0.
    """
    for name, value in (("k_theta", k_theta), ("k_q", k_q), ("k_z", k_z)):
        require_finite(name, value)
    k_theta, k_q, k_z = (jnp.asarray(value, dtype=float) for value in (k_theta, k_q, k_z))
    empty = (jnp.zeros((0, 0), k_q.dtype), jnp.zeros((0, 2), k_q.dtype), jnp.zeros((0,), k_q.dtype))
    pitch = LinearController(*empty, D=jnp.stack([-jnp.ones_like(k_q), k_q]), uses_rate=True)
    return Cascade(pitch=pitch, depth=p_depth(-k_z), pitch_weight=k_theta)


def gains_of_pd(Kp, tau_d, gamma) -> tuple[float, float, float]:
    """(k_theta, k_q, k_z) of the rate-PD cascade (Kp, tau_d, gamma): the same fin law."""
    return Kp, Kp * tau_d, -Kp * gamma


def pd_of_gains(k_theta, k_q, k_z) -> tuple[float, float, float] | None:
    """(Kp, tau_d, gamma) of the loop gains, or None where k_theta <= 0 (no such PD)."""
    if not k_theta > 0:
        return None
    return k_theta, k_q / k_theta, -k_z / k_theta
