"""Prestero's nonlinear 6-DOF REMUS 100 (his thesis, 2001, eqs. 6.1-6.12; the paper's eqs. 1-3).

State x = [u v w p q r x_n y_n z_n phi theta psi] (body velocities in m/s and rad/s,
then the position in a north-east-down frame in m, then ZYX Euler angles in rad).
Input [delta_s, delta_r] (stern plane and rudder, rad). The body frame has its
origin at the centre of buoyancy, x forward and z down (SNAME); a positive stern
plane gives a negative pitching moment, so the nose goes down.

`derivative(params, x, inputs)` is the pure model; the integrator lives in
`remus_jax.integrate`. The coefficients are Prestero's, with his adjusted set
(Appendix B/C, validated against sea data) as the default and the unadjusted set
(Tables 4.2/4.3) as an option; see the reference notes for where sources differ.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping

import jax
import jax.numpy as jnp

from remus_jax.linalg import matvec
from remus_jax.validation import RemusValueError

STATE_NAMES = ("u", "v", "w", "p", "q", "r", "x_n", "y_n", "z_n", "phi", "theta", "psi")
STATE = {name: index for index, name in enumerate(STATE_NAMES)}
"""The index of each state in x, by name (`STATE_NAMES`)."""

COEFFICIENT_NAMES = (
    "X_uu", "X_udot", "X_wq", "X_qq", "X_vr", "X_rr",
    "Y_vv", "Y_rr", "Y_uv", "Y_vdot", "Y_rdot", "Y_ur", "Y_wp", "Y_pq", "Y_uudr",
    "Z_ww", "Z_qq", "Z_uw", "Z_wdot", "Z_qdot", "Z_uq", "Z_vp", "Z_rp", "Z_uuds",
    "K_pp", "K_pdot",
    "M_ww", "M_qq", "M_uw", "M_wdot", "M_qdot", "M_uq", "M_vp", "M_rp", "M_uuds",
    "N_vv", "N_rr", "N_uv", "N_vdot", "N_rdot", "N_ur", "N_wp", "N_pq", "N_uudr",
)
"""Hydrodynamic coefficients (Prestero's names; X_uu is X_u|u|, X_udot is X_u-dot, Z_uuds is Z_uu-delta_s)."""

UNADJUSTED = {
    "X_uu": -1.62, "X_udot": -0.930, "X_wq": -35.5, "X_qq": -1.93, "X_vr": 35.5, "X_rr": -1.93,
    "Y_vv": -131.0, "Y_rr": 0.632, "Y_uv": -28.6, "Y_vdot": -35.5, "Y_rdot": 1.93, "Y_ur": 5.22,
    "Y_wp": 35.5, "Y_pq": 1.93, "Y_uudr": 9.64,
    "Z_ww": -131.0, "Z_qq": -0.632, "Z_uw": -28.6, "Z_wdot": -35.5, "Z_qdot": -1.93, "Z_uq": -5.22,
    "Z_vp": -35.5, "Z_rp": 1.93, "Z_uuds": -9.64,
    "K_pp": -1.30e-3, "K_pdot": -1.41e-2,
    "M_ww": 3.18, "M_qq": -9.40, "M_uw": 24.0, "M_wdot": -1.93, "M_qdot": -4.88, "M_uq": -2.00,
    "M_vp": -1.93, "M_rp": 4.86, "M_uuds": -6.15,
    "N_vv": -3.18, "N_rr": -9.40, "N_uv": -24.0, "N_vdot": 1.93, "N_rdot": -4.88, "N_ur": -2.00,
    "N_wp": -1.93, "N_pq": -4.86, "N_uudr": -6.15,
}
"""Prestero's Tables 4.2/4.3, as derived (the SCRIMMAGE UUV6DOF set)."""

ADJUSTED = UNADJUSTED | {"Y_vv": -1310.0, "K_pp": -0.130, "K_pdot": -7.04e-2, "M_qq": -188.0, "N_rr": -94.0}
"""Prestero's Appendix B/C, with the correction factors of his Sec. 8.1.2 as printed there
(Z_w|w| keeps -131 although Table 8.2 says x10; M_q|q| is x20, not x12.5)."""

COEFFICIENT_SETS = {"adjusted": ADJUSTED, "unadjusted": UNADJUSTED}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SixDofParams:
    """Rigid-body data (Prestero Tables 2.3-2.6) and the hydrodynamic coefficients.

    Attributes:
        m: mass [kg] (W / g = 299 / 9.81); W, B: weight and buoyancy [N].
        x_g, y_g, z_g: centre of gravity relative to the centre of buoyancy [m].
        x_b, y_b, z_b: centre of buoyancy (the origin) [m].
        I_xx, I_yy, I_zz: inertias about the origin [kg m^2].
        X_prop: constant propeller thrust [N]; K_prop: propeller roll torque [N m].
        coefficients: name -> value, every name of `COEFFICIENT_NAMES`.
    """

    coefficients: Mapping[str, jax.Array]
    m: float = 299.0 / 9.81
    W: float = 299.0
    B: float = 306.0
    x_g: float = 0.0
    y_g: float = 0.0
    z_g: float = 0.0196
    x_b: float = 0.0
    y_b: float = 0.0
    z_b: float = 0.0
    I_xx: float = 0.177
    I_yy: float = 3.45
    I_zz: float = 3.45
    X_prop: float = 3.86
    K_prop: float = -0.543


def coefficient_set(values: Mapping[str, float], source: str = "coefficients") -> dict[str, float]:
    """`values` checked: every name of `COEFFICIENT_NAMES` present, no unknown name, all finite."""
    unknown = sorted(set(values) - set(COEFFICIENT_NAMES))
    if unknown:
        raise RemusValueError(f"{source}: unknown coefficient name(s) {', '.join(unknown)}; "
                              f"valid names are {', '.join(COEFFICIENT_NAMES)}")
    missing = [name for name in COEFFICIENT_NAMES if name not in values]
    if missing:
        raise RemusValueError(f"{source}: missing coefficient(s) {', '.join(missing)}")
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value)):
            raise RemusValueError(f"{source}: {name} = {value!r} is not allowed; it must be a finite number")
    return {name: float(values[name]) for name in COEFFICIENT_NAMES}


def prestero(which: str = "adjusted", **changes: float) -> SixDofParams:
    """Prestero's REMUS with coefficient set `which` ("adjusted" or "unadjusted") and rigid-body `changes`."""
    if which not in COEFFICIENT_SETS:
        raise RemusValueError(f"unknown coefficient set {which!r}; choose one of {', '.join(COEFFICIENT_SETS)}")
    fields = {field.name for field in dataclasses.fields(SixDofParams)} - {"coefficients"}
    unknown = sorted(set(changes) - fields)
    if unknown:
        raise RemusValueError(f"unknown 6-DOF parameter(s) {', '.join(unknown)}; valid ones are {', '.join(sorted(fields))}")
    return SixDofParams(coefficients=coefficient_set(COEFFICIENT_SETS[which], which), **changes)


def mass_matrix(params: SixDofParams) -> jax.Array:
    """M_total of M_total nu_dot = F: rigid body plus added mass (Prestero eq. 6.8)."""
    c, m = params.coefficients, params.m
    x_g, y_g, z_g = params.x_g, params.y_g, params.z_g
    zero = 0.0 * m
    rows = [
        [m - c["X_udot"], zero, zero, zero, m * z_g, -m * y_g],
        [zero, m - c["Y_vdot"], zero, -m * z_g, zero, m * x_g - c["Y_rdot"]],
        [zero, zero, m - c["Z_wdot"], m * y_g, -m * x_g - c["Z_qdot"], zero],
        [zero, -m * z_g, m * y_g, params.I_xx - c["K_pdot"], zero, zero],
        [m * z_g, zero, -m * x_g - c["M_wdot"], zero, params.I_yy - c["M_qdot"], zero],
        [-m * y_g, m * x_g - c["N_vdot"], zero, zero, zero, params.I_zz - c["N_rdot"]],
    ]
    return jnp.array([[jnp.asarray(entry) for entry in row] for row in rows])


def attitude(x: jax.Array) -> tuple[jax.Array, ...]:
    """sin and cos of roll, pitch and yaw: (s_phi, c_phi, s_theta, c_theta, s_psi, c_psi)."""
    phi, theta, psi = x[9], x[10], x[11]
    return jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta), jnp.sin(psi), jnp.cos(psi)


def forces(params: SixDofParams, x: jax.Array, inputs: jax.Array, trig: tuple | None = None) -> jax.Array:
    """The right-hand side F of M_total nu_dot = F: every force and moment but the acceleration terms.

    Hydrostatics (Prestero eq. 4.3), quadratic drag, added-mass and lift cross terms,
    fins, propeller, minus the rigid body's Coriolis and centripetal terms. `trig` is
    `attitude(x)` when the caller has it.
    """
    c, m = params.coefficients, params.m
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    delta_s, delta_r = inputs[0], inputs[1]
    x_g, y_g, z_g = params.x_g, params.y_g, params.z_g
    W, B = params.W, params.B
    s_phi, c_phi, s_theta, c_theta, _, _ = attitude(x) if trig is None else trig

    X = (-(W - B) * s_theta + c["X_uu"] * u * jnp.abs(u) + c["X_wq"] * w * q + c["X_qq"] * q * q
         + c["X_vr"] * v * r + c["X_rr"] * r * r + params.X_prop)
    Y = ((W - B) * c_theta * s_phi + c["Y_vv"] * v * jnp.abs(v) + c["Y_rr"] * r * jnp.abs(r)
         + c["Y_ur"] * u * r + c["Y_wp"] * w * p + c["Y_pq"] * p * q + c["Y_uv"] * u * v
         + c["Y_uudr"] * u * u * delta_r)
    Z = ((W - B) * c_theta * c_phi + c["Z_ww"] * w * jnp.abs(w) + c["Z_qq"] * q * jnp.abs(q)
         + c["Z_uq"] * u * q + c["Z_vp"] * v * p + c["Z_rp"] * r * p + c["Z_uw"] * u * w
         + c["Z_uuds"] * u * u * delta_s)
    K = (-(y_g * W - params.y_b * B) * c_theta * c_phi - (z_g * W - params.z_b * B) * c_theta * s_phi
         + c["K_pp"] * p * jnp.abs(p) + params.K_prop)
    M = (-(z_g * W - params.z_b * B) * s_theta - (x_g * W - params.x_b * B) * c_theta * c_phi
         + c["M_ww"] * w * jnp.abs(w) + c["M_qq"] * q * jnp.abs(q) + c["M_uq"] * u * q + c["M_vp"] * v * p
         + c["M_rp"] * r * p + c["M_uw"] * u * w + c["M_uuds"] * u * u * delta_s)
    N = (-(x_g * W - params.x_b * B) * c_theta * s_phi - (y_g * W - params.y_b * B) * s_theta
         + c["N_vv"] * v * jnp.abs(v) + c["N_rr"] * r * jnp.abs(r) + c["N_ur"] * u * r + c["N_wp"] * w * p
         + c["N_pq"] * p * q + c["N_uv"] * u * v + c["N_uudr"] * u * u * delta_r)

    # Rigid-body terms without accelerations (Prestero eqs. 3.x), moved to the right-hand side.
    X = X - m * (-v * r + w * q - x_g * (q * q + r * r) + y_g * p * q + z_g * p * r)
    Y = Y - m * (-w * p + u * r - y_g * (r * r + p * p) + z_g * q * r + x_g * q * p)
    Z = Z - m * (-u * q + v * p - z_g * (p * p + q * q) + x_g * r * p + y_g * r * q)
    K = K - ((params.I_zz - params.I_yy) * q * r + m * (y_g * (-u * q + v * p) - z_g * (-w * p + u * r)))
    M = M - ((params.I_xx - params.I_zz) * r * p + m * (z_g * (-v * r + w * q) - x_g * (-u * q + v * p)))
    N = N - ((params.I_yy - params.I_xx) * p * q + m * (x_g * (-w * p + u * r) - y_g * (-v * r + w * q)))
    return jnp.stack([X, Y, Z, K, M, N])


def kinematics(x: jax.Array, trig: tuple | None = None) -> jax.Array:
    """d/dt of the position (north-east-down) and the ZYX Euler angles; `trig` as for `forces`."""
    u, v, w, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5]
    s_phi, c_phi, s_theta, c_theta, s_psi, c_psi = attitude(x) if trig is None else trig
    # The body velocity turned by roll, then pitch, then yaw.
    v_roll = c_phi * v - s_phi * w
    w_roll = s_phi * v + c_phi * w
    u_pitch = c_theta * u + s_theta * w_roll
    north = c_psi * u_pitch - s_psi * v_roll
    east = s_psi * u_pitch + c_psi * v_roll
    down = -s_theta * u + c_theta * w_roll
    turn = s_phi * q + c_phi * r
    secant = 1.0 / c_theta
    phi_dot = p + turn * s_theta * secant
    theta_dot = c_phi * q - s_phi * r
    psi_dot = turn * secant
    return jnp.stack([north, east, down, phi_dot, theta_dot, psi_dot])


def derivative(params: SixDofParams, x: jax.Array, inputs: jax.Array, inverse_mass: jax.Array | None = None) -> jax.Array:
    """dx/dt of the 12-state REMUS (pure; jit, vmap and differentiate it).

    Args:
        params: the vehicle.
        x: the 12 states (see `STATE_NAMES`).
        inputs: [delta_s, delta_r] [rad].
        inverse_mass: inv(mass_matrix(params)), when the caller has it (it is constant).
    """
    if inverse_mass is None:
        inverse_mass = invert(mass_matrix(params))
    # The attitude's sines and cosines once for forces and kinematics; an unrolled
    # product, because under vmap a batch of 6x6 dot products is slow on XLA:CPU.
    trig = attitude(x)
    nu_dot = matvec(inverse_mass, forces(params, x, inputs, trig))
    return jnp.concatenate([nu_dot, kinematics(x, trig)])


def invert(matrix: jax.Array) -> jax.Array:
    """Inverse by Gauss-Jordan without pivoting (no LAPACK: it is vmapped over fleets).

    Safe for the mass matrix, whose diagonal dominates (the added masses are small
    beside the rigid body's, and the off-diagonal terms are m times a few cm).
    """
    size = matrix.shape[0]
    augmented = jnp.concatenate([matrix, jnp.eye(size, dtype=matrix.dtype)], axis=1)
    for pivot in range(size):
        row = augmented[pivot] / augmented[pivot, pivot]
        augmented = augmented - jnp.outer(augmented[:, pivot], row)
        augmented = augmented.at[pivot].set(row)
    return augmented[:, size:]
