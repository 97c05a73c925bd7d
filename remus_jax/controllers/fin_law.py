"""A cascade's whole fin law as one discrete state space: from what the vehicle measures to the fin it commands.

The loop (`remus_jax.loop.loop_step`) feeds a cascade three measured signals,

    y = (theta + d + n_theta [rad], q + n_q [rad/s], e_z = z_d - (z + d1 + n_z) [m]),

and the depth loop's rate input -U (theta + d) where it reads one (the fin law takes it as -U times the first input;
the loop feeds it the pitch without the sensor's noise, so there the two differ by that noise). Away from the limits (no saturation, no pitch
command limit, so no anti-windup acts) the cascade is linear in them, and

    x[k+1] = A x[k] + B y[k],    delta_s_cmd[k] = C x[k] + D y[k],

with x the pitch controller's states, then the depth controller's. delta_s_cmd is the command before the delay line
and the actuator (a deviation from the trim fin on the 6-DOF plant). The IMC model of an anti-windup cascade is
driven only by the fin's shortfall, zero away from the limits, so it is not among the states.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from remus_jax.controllers.cascade import Cascade
from remus_jax.validation import RemusValueError

INPUTS = ("theta + d [rad]", "q [rad/s]", "e_z [m]")
"""The fin law's inputs, in order, with their units."""
OUTPUT = "delta_s_cmd [rad]"
"""Its output."""


class FinLaw(NamedTuple):
    """x[k+1] = A x + B y, u = C x + D y at step dt [s], y = `INPUTS`, u = `OUTPUT` (numpy, float64)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def response(self, omega) -> np.ndarray:
        """Its frequency response from each input to the fin, (3, len(omega)) complex: C (e^{j omega dt} I - A)^-1 B + D."""
        omega = np.asarray(omega, dtype=float)
        z = np.exp(1j * omega * self.dt)
        n = self.A.shape[0]
        if n == 0:
            return np.repeat(self.D[:, None].astype(complex), omega.size, axis=1)
        solved = np.linalg.solve(z[:, None, None] * np.eye(n) - self.A, np.broadcast_to(self.B, (omega.size, n, 3)))
        return (np.einsum("i,wij->jw", self.C, solved) + self.D[:, None])

    def record(self) -> dict:
        """The fin law as a result file records it: the matrices, the step, the inputs and the output."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
                "dt": self.dt, "inputs": list(INPUTS), "output": OUTPUT,
                "states": f"{self.A.shape[0]}: the pitch controller's, then the depth controller's"}


def fin_law(cascade: Cascade, U: float = 1.0) -> FinLaw:
    """The cascade's fin law away from the limits, for a vehicle at speed U [m/s] (which only a depth loop that reads
    its rate input -U (theta + d) depends on). The cascade must have been built at a step (`Cascade.dt`)."""
    if cascade.dt is None:
        raise RemusValueError("a cascade of static gains runs at any step; build it at one (dt) to write its fin law")
    p = [np.asarray(value, dtype=float) for value in (cascade.pitch.A, cascade.pitch.B, cascade.pitch.C, cascade.pitch.D)]
    d = [np.asarray(value, dtype=float) for value in (cascade.depth.A, cascade.depth.B, cascade.depth.C, cascade.depth.D)]
    if not cascade.pitch.uses_rate:
        p[1], p[3] = p[1] * [1.0, 0.0], p[3] * [1.0, 0.0]
    if not cascade.depth.uses_rate:
        d[1], d[3] = d[1] * [1.0, 0.0], d[3] * [1.0, 0.0]
    w = 1.0 if cascade.pitch_weight is None else float(cascade.pitch_weight)
    (Ap, Bp, Cp, Dp), (Ad, Bd, Cd, Dd) = p, d
    n_p, n_d = Ap.shape[0], Ad.shape[0]
    # The depth loop: its inputs (e_z, -U y_theta) as rows of y = (y_theta, q, e_z).
    depth_in = np.array([[0.0, 0.0, 1.0], [-U, 0.0, 0.0]])
    theta_d_x = Cd                      # theta_d = Cd x_d + (Dd depth_in) y
    theta_d_y = Dd @ depth_in
    # The pitch loop's inputs: e_theta = theta_d - w y_theta, and q.
    e_theta_x = theta_d_x
    e_theta_y = theta_d_y - np.array([w, 0.0, 0.0])
    q_y = np.array([0.0, 1.0, 0.0])
    A = np.zeros((n_p + n_d, n_p + n_d))
    B = np.zeros((n_p + n_d, 3))
    A[:n_p, :n_p] = Ap
    A[:n_p, n_p:] = np.outer(Bp[:, 0], e_theta_x)
    B[:n_p] = np.outer(Bp[:, 0], e_theta_y) + np.outer(Bp[:, 1], q_y)
    A[n_p:, n_p:] = Ad
    B[n_p:] = Bd @ depth_in
    C = np.concatenate([Cp, Dp[0] * e_theta_x])
    D = Dp[0] * e_theta_y + Dp[1] * q_y
    return FinLaw(A, B, C, D, float(cascade.dt))
