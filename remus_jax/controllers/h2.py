"""The paper's H2 cascade: the pitch loop of eq. (37) inside the depth loop of eq. (49), with anti-windup.

The continuous H2 controllers are realised in well-conditioned forms (parallel
integrator plus a modal or companion section) and then sampled by Tustin on the
state space: forming z-domain polynomials first would put three poles within
1e-3 of z = 1 at dt = 0.01, which float32 coefficients cannot resolve. The pitch loop
runs in IMC form with the design model's pitch dynamics (`internal_model`); see
`remus_jax.controllers.cascade` for the anti-windup.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from remus_jax.controllers.cascade import Cascade, InternalModel, LinearController, error_only, tustin
from remus_jax.linalg import zoh
from remus_jax.plants.depth_plane import Vehicle, design_constants
from remus_jax.validation import RemusValueError, is_concrete, require_positive

PAPER_LAM = 10.2
"""lambda of the paper's section 4.1 [s]."""
PAPER_LAM_BAR = 15.8
"""lambda-bar of the paper's section 4.1 [s]."""
PRINTED_PITCH_GAIN = -1.0 / 0.602
"""The gain eq. (53) prints in place of 1/K = -1/5.9965 (0.602 is Re(tau1), not -K)."""


def internal_model(design: Vehicle, dt: float) -> InternalModel:
    """ZOH sampling of the design model's pitch dynamics (eq. 8 without depth and delay)."""
    inertia = design.I_yy - design.M_qdot
    A = jnp.array([[design.M_q / inertia, design.M_theta / inertia], [1.0, 0.0]], dtype=float)
    B = jnp.array([design.M_ds / inertia, 0.0], dtype=float)
    Phi, Gamma = zoh(A, B, dt)
    return InternalModel(Phi=Phi, Gamma=Gamma, C=jnp.array([0.0, 1.0], dtype=float))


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
    B = error_only(jnp.stack([zero + 1.0, zero + 1.0]))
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
    B = error_only(jnp.stack([zero + 1.0, zero, zero + 1.0]))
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
        return Cascade(pitch=h2_pitch(design, lam, dt, gain=pitch_gain), depth=depth, dt=dt)
    # Hanus conditioning: the error that would have produced the limited output; the integrator
    # (state 0 of eq. 49's realisation, which Tustin keeps apart) held while the fin is saturated.
    hold = jnp.zeros_like(depth.C).at[0].set(1.0)
    depth = dataclasses.replace(depth, windup=depth.B[:, 0] / depth.D[0], hold=hold)
    return Cascade(pitch=h2_pitch(design, lam, dt, gain=pitch_gain), depth=depth, model=internal_model(design, dt),
                   dt=dt)
