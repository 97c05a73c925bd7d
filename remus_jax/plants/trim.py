"""Trim and linearise the 6-DOF REMUS at straight, level flight (`jax.jacfwd` on the model).

Straight and level: p = q = r = 0, constant depth (z_n dot = 0), constant heading.
The unknowns are u, v, w, phi, theta, delta_s, delta_r; the equations are the six
body accelerations and the depth rate, all zero. With Prestero's propeller torque
K_prop the vehicle trims at a small roll angle (his measured -5.3 deg offset).

`steady_glides` solves the same equations with the depth rate held at a given value
instead of 0: the steady, straight descents (> 0) and climbs (< 0) of the vehicle at
its constant thrust, and the stern plane each one needs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.chunks import in_chunks
from remus_jax.linalg import solve
from remus_jax.plants.sixdof import STATE, SixDofParams, derivative, forces, mass_matrix
from remus_jax.validation import RemusValueError

TRIM_TOLERANCE = 1e-9
"""Largest |acceleration| or |depth rate| a trim may leave (SI units)."""
TRIM_ITERATIONS = 25
"""Newton steps, a fixed count so that fleets trim in one vmapped loop."""


class Trim(NamedTuple):
    """A straight, level equilibrium: the 12-state `x` and the inputs [delta_s, delta_r]."""

    x: jax.Array
    inputs: jax.Array

    @property
    def speed(self) -> jax.Array:
        return self.x[..., STATE["u"]]


def _unpack(unknowns: jax.Array) -> tuple[jax.Array, jax.Array]:
    u, v, w, phi, theta, delta_s, delta_r = (unknowns[i] for i in range(7))
    zero = jnp.zeros_like(u)
    x = jnp.stack([u, v, w, zero, zero, zero, zero, zero, zero, phi, theta, zero])
    return x, jnp.stack([delta_s, delta_r])


def _residual(params: SixDofParams, unknowns: jax.Array, depth_rate=0.0) -> jax.Array:
    x, inputs = _unpack(unknowns)
    rates = derivative(params, x, inputs)
    # Body accelerations and the depth rate; the Euler-angle rates vanish with p = q = r = 0.
    return jnp.concatenate([rates[:6], rates[8:9] - depth_rate])


def residual_tolerance(dtype) -> float:
    """Largest residual (SI) a Newton solve of steady flight may leave and count as solved, by
    precision: float32 resolves the accelerations of the 300 N weight on 66 kg to about 1e-6 m/s^2."""
    return TRIM_TOLERANCE * 1e3 if dtype == jnp.float64 else 1e-4


def trim(params: SixDofParams, *, fin_limit: float | None = None) -> Trim:
    """One vehicle's trim: `trim_fleet` of a batch of one.

    Raises:
        RemusValueError: the thrust cannot hold the vehicle in straight, level flight
            (no forward speed, no convergence, or a trim fin beyond `fin_limit`).
    """
    batch = jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf, dtype=float)[None], params)
    point = trim_fleet(batch, fin_limit=fin_limit)
    return Trim(point.x[0], point.inputs[0])


def trim_fleet(params: SixDofParams, *, fin_limit: float | None = None) -> Trim:
    """Trim a batch of vehicles at once: Newton's method (Jacobian by `jax.jacfwd`), vmapped,
    from straight flight at the drag-balance speed.

    Raises:
        RemusValueError: for the first vehicle that cannot trim (the others that
            cannot are listed when there are several).
    """
    thrust, drag = np.asarray(params.X_prop), np.asarray(params.coefficients["X_uu"])

    def fail(index: np.ndarray, reason: str) -> RemusValueError:
        where = f" (vehicles {index[:5].tolist()})" if thrust.shape[0] > 1 else ""
        return RemusValueError(f"X_prop = {thrust[index[0]]:g} N {reason}{where}")

    bad = np.flatnonzero(~((thrust > 0) & (drag < 0)))
    if bad.size:
        raise fail(bad, f"cannot trim the vehicle: straight, level flight needs a forward thrust > 0 against "
                        f"the axial drag X_u|u| = {drag[bad[0]]:g}")
    guess = jnp.zeros((thrust.shape[0], 7)).at[:, 0].set(jnp.sqrt(thrust / -drag))
    unknowns, residual = in_chunks(lambda pair: _newton_fleet(*pair), (params, guess))
    worst = np.max(np.abs(np.asarray(residual)), axis=1)
    failed = np.flatnonzero(~(worst < residual_tolerance(unknowns.dtype)) | ~(np.asarray(unknowns[:, 0]) > 0))
    if failed.size:
        raise fail(failed, f"cannot trim the vehicle in straight, level flight (Newton's method left a residual "
                           f"of {worst[failed[0]]:.3g} at u = {float(unknowns[failed[0], 0]):.3g} m/s)")
    x, inputs = jax.vmap(_unpack)(unknowns)
    if fin_limit is not None:
        fins = np.max(np.abs(np.asarray(inputs)), axis=1)
        over = np.flatnonzero(fins > fin_limit)
        if over.size:
            raise fail(over, f"needs fins of {np.degrees(fins[over[0]]):.1f} deg to trim, beyond the limit of "
                             f"{np.degrees(fin_limit):.1f} deg")
    return Trim(x, inputs)


def _newton(params: SixDofParams, start: jax.Array, depth_rate=0.0):
    """Newton's method on one vehicle's steady-flight equations: (unknowns, residual)."""
    function = lambda z: _residual(params, z, depth_rate)  # noqa: E731

    def iteration(_, z):
        return z - solve(jax.jacfwd(function)(z), function(z))

    solution = jax.lax.fori_loop(0, TRIM_ITERATIONS, iteration, start)
    return solution, function(solution)


@jax.jit
def _newton_fleet(params: SixDofParams, guess: jax.Array):
    return jax.vmap(_newton)(params, guess)


class Glides(NamedTuple):
    """Steady straight flight at given depth rates, per vehicle and rate (leading axes n, m).

    Attributes:
        depth_rate: the rates [m/s], > 0 descending (m).
        x, inputs: the 12-state equilibrium and the fins (n, m, 12) and (n, m, 2).
        residual: the largest |acceleration| or depth-rate error Newton's method left (n, m);
            past the largest steady rate the thrust can hold, no equilibrium exists and this is
            large (or not finite).
    """

    depth_rate: jax.Array
    x: jax.Array
    inputs: jax.Array
    residual: jax.Array


@jax.jit
def steady_glides(params: SixDofParams, level: Trim, depth_rates: jax.Array) -> Glides:
    """The steady glides of a batch of vehicles at each of `depth_rates` (increasing away from 0, one
    sign), by continuation: each rate's Newton solve starts from the previous rate's solution, the
    first from the level `trim` (`trim_fleet`)."""

    def one(params, x, inputs):
        start = jnp.stack([*(x[STATE[name]] for name in ("u", "v", "w", "phi", "theta")), inputs[0], inputs[1]])

        def advance(z, rate):
            solution, residual = _newton(params, z, rate)
            return solution, (solution, jnp.max(jnp.abs(residual)))

        _, (solutions, residuals) = jax.lax.scan(advance, start, depth_rates)
        states, fins = jax.vmap(_unpack)(solutions)
        return states, fins, residuals

    x, inputs, residual = jax.vmap(one)(params, level.x, level.inputs)
    return Glides(depth_rates, x, inputs, residual)


class Linearisation(NamedTuple):
    """dx/dt = A (x - x0) + B (inputs - inputs0) at a trim."""

    A: jax.Array
    B: jax.Array


def linearise(params: SixDofParams, point: Trim) -> Linearisation:
    """The Jacobians of `derivative` in the state and the inputs (`jax.jacfwd`)."""
    A = jax.jacfwd(lambda x: derivative(params, x, point.inputs))(point.x)
    B = jax.jacfwd(lambda inputs: derivative(params, point.x, inputs))(point.inputs)
    return Linearisation(A, B)


DEPTH_PLANE = {
    "Z_w": (2, "w"), "Z_q": (2, "q"), "Z_ds": (2, "delta_s"),
    "M_w": (4, "w"), "M_q": (4, "q"), "M_theta": (4, "theta"), "M_ds": (4, "delta_s"),
    "X_u": (0, "u"), "X_theta": (0, "theta"),
}
"""Linear depth-plane derivative -> (force row, variable), as in Prestero's Table 9.3."""


def depth_plane_coefficients(params: SixDofParams, point: Trim) -> dict[str, float]:
    """Prestero-style dimensional derivatives at the trim: d(force)/d(variable), plus the added masses.

    Forces here include the rigid body's Coriolis terms (Z_q then holds m U, as
    in the thesis's eq. 9.28 the term (m U + Z_q) q does), so Z_q is reported as
    dZ/dq + m U; the added-mass terms come from the mass matrix.
    """
    variables = {"u": 0, "w": 2, "q": 4, "theta": 10}

    def force(x, inputs):
        return forces(params, x, inputs)

    by_state = jax.jacfwd(force, argnums=0)(point.x, point.inputs)
    by_input = jax.jacfwd(force, argnums=1)(point.x, point.inputs)
    result = {}
    for name, (row, variable) in DEPTH_PLANE.items():
        value = by_input[row, 0] if variable == "delta_s" else by_state[row, variables[variable]]
        result[name] = float(value)
    speed = float(point.x[STATE["u"]])
    # The rigid body's -m(-u q) in Z and m x_g u q in M belong to the left-hand side of eq. 9.28-9.29.
    result["Z_q"] -= params.m * speed
    result["M_q"] -= params.m * params.x_g * speed
    mass = mass_matrix(params)
    result["Z_wdot"] = float(params.m - mass[2, 2])
    result["M_qdot"] = float(params.I_yy - mass[4, 4])
    result["U"] = speed
    result["theta_trim_deg"] = float(np.degrees(point.x[STATE["theta"]]))
    result["delta_s_trim_deg"] = float(np.degrees(point.inputs[0]))
    return result


PRESTERO_TABLE_9_3 = {"X_u": -13.5, "X_theta": 8.90, "Z_w": -66.6, "Z_q": -9.67, "Z_wdot": -35.5, "Z_ds": -50.6,
                      "M_theta": -5.77, "M_w": 30.7, "M_q": -6.87, "M_qdot": -4.88, "M_ds": -34.6, "U": 1.54}
"""Prestero's linearised depth-plane coefficients (Table 9.3 / D.2), at U = 1.54 m/s."""

