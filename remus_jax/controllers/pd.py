"""Prestero's baseline cascade: a PD pitch loop inside a proportional depth loop, and the same fin law
written as its three loop gains (`gains_cascade`), regular where the pitch feedback goes to zero."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from remus_jax.controllers.cascade import Cascade, LinearController, tustin
from remus_jax.validation import RemusValueError, require_finite, require_positive

PRESTERO_KP = 0.21
"""Prestero PD proportional gain as used by the paper [rad/rad]."""
PRESTERO_TAU_D = 2.0
"""Prestero PD derivative time as used by the paper [s]."""
PRESTERO_GAMMA = -1.3
"""Depth-loop proportional gain [rad/m]; negative so that the cascade is stable with K < 0."""
DERIVATIVES = ("error", "rate", "filtered")
"""How the PD pitch loop forms d(e_theta)/dt."""


def pd_pitch(Kp, tau_d, dt: float, *, derivative: str = "error", N: float = 20.0,
             rate_filter: float = 0.0) -> LinearController:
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
        rate_filter: for "rate", the time constant T_f [s] of a first-order low-pass on the measured
            rate (`rate_feedback`); 0: none.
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
        return rate_feedback(-Kp, Kp * tau_d, rate_filter, dt)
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


def rate_feedback(error_gain, rate_gain, rate_filter: float, dt: float) -> LinearController:
    """The pitch loop u = error_gain e + rate_gain q_f on the error e and the measured rate q, where
    q_f = q / (T_f s + 1) is q through a first-order low-pass of time constant T_f = `rate_filter` [s],
    sampled by Tustin (one state), or q itself for T_f = 0 (no state).

    The rate gyro's white noise reaches the fin through the rate gain; the filter cuts the fin's noise
    by about sqrt(dt / (2 T_f)) at the price of a phase lag atan(w T_f) at the loop's crossover w
    (e.g. 0.2 s: 6 deg at 0.5 rad/s).
    """
    require_positive("rate_filter", rate_filter, allow_zero=True)
    error_gain, rate_gain = jnp.asarray(error_gain, dtype=float), jnp.asarray(rate_gain, dtype=float)
    zero = jnp.zeros_like(rate_gain)
    if not float(rate_filter) > 0:
        empty = (jnp.zeros((0, 0), rate_gain.dtype), jnp.zeros((0, 2), rate_gain.dtype), jnp.zeros((0,), rate_gain.dtype))
        return LinearController(*empty, D=jnp.stack([error_gain, rate_gain]), uses_rate=True)
    pole = 1.0 / float(rate_filter)
    sampled = tustin(A=jnp.stack([jnp.stack([zero - pole])]), B=jnp.stack([jnp.stack([zero, zero + pole])]),
                     C=jnp.stack([rate_gain]), D=jnp.stack([error_gain, zero]), dt=dt)
    return dataclasses.replace(sampled, uses_rate=True)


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
    rate_filter: float = 0.0,
) -> Cascade:
    """Prestero's cascade: PD pitch loop inside a proportional depth loop."""
    return Cascade(pitch=pd_pitch(Kp, tau_d, dt, derivative=derivative, N=N, rate_filter=rate_filter),
                   depth=p_depth(gamma), dt=dt)


def gains_cascade(k_theta, k_q, k_z, *, rate_filter: float = 0.0, dt: float | None = None) -> Cascade:
    """The rate-PD inside a P depth loop written as its three loop gains,

        delta_s = k_theta (theta + d) + k_q q + k_z e_z,

    q optionally through the low-pass of `rate_feedback` (time constant `rate_filter` [s], sampled at `dt`),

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
    if float(rate_filter) > 0 and dt is None:
        raise RemusValueError(f"a rate filter of {rate_filter} s needs the step dt to be sampled at")
    pitch = rate_feedback(-jnp.ones_like(k_q), k_q, rate_filter, dt)
    return Cascade(pitch=pitch, depth=p_depth(-k_z), pitch_weight=k_theta, dt=dt)


def gains_of_pd(Kp, tau_d, gamma) -> tuple[float, float, float]:
    """(k_theta, k_q, k_z) of the rate-PD cascade (Kp, tau_d, gamma): the same fin law."""
    return Kp, Kp * tau_d, -Kp * gamma


def pd_of_gains(k_theta, k_q, k_z) -> tuple[float, float, float] | None:
    """(Kp, tau_d, gamma) of the loop gains, or None where k_theta <= 0 (no such PD)."""
    if not k_theta > 0:
        return None
    return k_theta, k_q / k_theta, -k_z / k_theta
