"""A fixed-order dynamic controller from (theta + d, q, e_z) to the fin, tuned as one set of coefficients.

The rate-PD's three loop gains (`remus_jax.controllers.pd.gains_cascade`),

    delta_s = g_theta (theta + d) + g_q q + g_z e_z,

are joined by a stable linear filter of order n on two of its signals: the loop-gain error
e = -(g_z e_z + g_theta (theta + d)) (what the rate-PD feeds back through its unit pitch loop) and the
measured rate q. The controller is

    delta_s = -(1 - H_e(s)) e + (g_q + H_q(s)) q,

so its pitch and depth paths are K_theta = g_theta (1 - H_e), K_z = g_z (1 - H_e) and K_q = g_q + H_q: on the loop
broken at the fin, where q = s theta, that is a general n-th order controller of the three signals (e_z, theta
and s theta reach the fin through independent numerators over one denominator).

The filter is a chain of sections in observer form, each with its own poles: a first-order section
omega / (s + omega), a second-order one with natural frequency omega and damping zeta,

    H(s) = (b1 s + b0) / (s^2 + 2 zeta omega s + omega^2),  b1 = hf 2 zeta omega,  b0 = dc omega^2,

with `dc` the section's gain at s = 0 and `hf` the in-phase part of its gain at s = j omega, where it is
hf - j dc / (2 zeta) (a first-order section has dc only).
omega > 0 and zeta > 0 keep every pole in the left half plane, so the Tustin-sampled controller has its poles
inside the unit circle by construction, whatever values the search visits; the numerators enter linearly.
At dc = hf = 0 the filter is zero and the controller is the rate-PD exactly, the point a tune starts from.

Anti-windup: the controller holds no integrator (the depth loop is proportional), and its filter is stable, so
its states stay bounded while the fin is saturated and nothing winds up. Holding them there (conditional
integration, `hold_filter=True`, as the H2 depth loop's integrator is held) is not the default, because it breaks the
controller under the deployment's sensor noise: the gyro's noise rate-limits the fin many times a second, each time
the filter freezes, and the lead the loop was tuned with is gone. Flown on the first 1000 held-out 6-DOF vehicles
in the deployment scenario, the order-4 point tuned on the margins alone lost 266 of them with its filter held and
3 without (`benchmarks/sixdof_noise_holds.py`; docs/sixdof.md, "A dynamic controller").
"""

from __future__ import annotations

import jax.numpy as jnp

from remus_jax.controllers.cascade import Cascade, LinearController, tustin
from remus_jax.controllers.pd import p_depth
from remus_jax.validation import RemusValueError, require_finite, require_positive

ORDERS = (1, 2, 3, 4)
"""The orders a dynamic controller is built at."""


def sections(order: int) -> tuple[int, ...]:
    """The filter's section sizes at an order: second-order sections, and one first-order section for an odd order."""
    if order not in ORDERS:
        raise RemusValueError(f"order = {order!r} is not allowed; choose one of {', '.join(map(str, ORDERS))}")
    return (2,) * (order // 2) + (1,) * (order % 2)


def knob_names(order: int) -> tuple[str, ...]:
    """The controller's knobs at an order, in the order `dynamic_cascade` takes them: the three loop gains, then per
    section its poles (omega_i, and zeta_i for a second-order one) and its numerators on e and q (e_dc_i, e_hf_i,
    q_dc_i, q_hf_i; the hf ones for a second-order section only)."""
    names = ["g_theta", "g_q", "g_z"]
    for index, size in enumerate(sections(order), start=1):
        poles = ("omega", "zeta") if size == 2 else ("omega",)
        numerators = ("e_dc", "e_hf", "q_dc", "q_hf") if size == 2 else ("e_dc", "q_dc")
        names += [f"{name}_{index}" for name in poles + numerators]
    return tuple(names)


def _section(size: int, values) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """(A, B, C) of one section in observer form: B's columns are its numerators on e and on q."""
    if size == 1:
        omega, e_dc, q_dc = values
        A = jnp.reshape(-omega, (1, 1))
        B = jnp.stack([jnp.stack([e_dc * omega, q_dc * omega])])
        return A, B, jnp.ones((1,), A.dtype)
    omega, zeta, e_dc, e_hf, q_dc, q_hf = values
    a1, a0 = 2.0 * zeta * omega, omega * omega
    zero, one = jnp.zeros_like(omega), jnp.ones_like(omega)
    A = jnp.stack([jnp.stack([-a1, one]), jnp.stack([-a0, zero])])
    B = jnp.stack([jnp.stack([e_hf * a1, q_hf * a1]), jnp.stack([e_dc * a0, q_dc * a0])])
    return A, B, jnp.stack([one, zero])


def dynamic_cascade(values, order: int, dt: float, *, hold_filter: bool = False) -> Cascade:
    """The dynamic controller at `values` (`knob_names(order)` order), sampled by Tustin at `dt`; `hold_filter`
    holds the filter's states while the last fin fell short of its command (see the module notes: off by default).

    Raises:
        RemusValueError: a value is not finite, a pole's omega or zeta is not > 0, or the order is not in `ORDERS`.
    """
    names = knob_names(order)
    values = tuple(values)
    if len(values) != len(names):
        raise RemusValueError(f"a dynamic controller of order {order} takes {len(names)} values "
                              f"({', '.join(names)}), not {len(values)}")
    for name, value in zip(names, values):
        if name.startswith(("omega", "zeta")):
            require_positive(name, value)
        else:
            require_finite(name, value)
    require_positive("dt", dt)
    values = [jnp.asarray(value, dtype=float) for value in values]
    g_theta, g_q, g_z = values[:3]
    blocks, at = [], 3
    for size in sections(order):
        count = 3 * size
        blocks.append(_section(size, values[at:at + count]))
        at += count
    n = sum(size for size in sections(order))
    dtype = g_q.dtype
    A = jnp.zeros((n, n), dtype)
    row = 0
    for block, _, _ in blocks:
        size = block.shape[0]
        A = A.at[row:row + size, row:row + size].set(block)
        row += size
    B = jnp.concatenate([block for _, block, _ in blocks], axis=0)
    C = jnp.concatenate([block for _, _, block in blocks])
    D = jnp.stack([-jnp.ones_like(g_q), g_q])
    sampled = tustin(A, B, C, D, dt)
    pitch = LinearController(sampled.A, sampled.B, sampled.C, sampled.D,
                             hold=jnp.ones((n,), dtype) if hold_filter else None, uses_rate=True)
    return Cascade(pitch=pitch, depth=p_depth(-g_z), pitch_weight=g_theta, dt=dt)


def rate_pd_start(k_theta: float, k_q: float, k_z: float, order: int) -> tuple[float, ...]:
    """The point of `knob_names(order)` that is the rate-PD (k_theta, k_q, k_z): the filter zero, its poles at
    omega = 1 rad/s (zeta = 0.7)."""
    point = [k_theta, k_q, k_z]
    for size in sections(order):
        point += [1.0, 0.7, 0.0, 0.0, 0.0, 0.0] if size == 2 else [1.0, 0.0, 0.0]
    return tuple(point)
