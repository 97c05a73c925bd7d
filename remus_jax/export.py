"""Hand controllers and models to python-control (an edge: numerics never import it).

`h2_pitch_tf` and `h2_depth_tf` are the continuous eqs. (37) and (49) as printed
polynomials; `sampled_tf` is the discrete controller the simulator runs.
"""

from __future__ import annotations

import control
import numpy as np

from remus_jax.controllers.cascade import LinearController
from remus_jax.plants.depth_plane import Vehicle, design_constants


def h2_pitch_tf(design: Vehicle, lam: float, *, gain: float | None = None) -> control.TransferFunction:
    """Eq. (37), C(s) = (1/K) (tau1 s+1)(tau2 s+1) / (lam tau s^2 + (lam+2 tau) s)."""
    design.validate_design()
    constants = design_constants(design)
    g = 1.0 / float(constants.K) if gain is None else float(gain)
    tau = float(design.tau)
    numerator = g * np.array([float(constants.tau1_tau2), float(constants.tau1_plus_tau2), 1.0])
    return control.tf(numerator, [lam * tau, lam + 2.0 * tau, 0.0])


def h2_depth_tf(design: Vehicle, lam: float, lam_bar: float) -> control.TransferFunction:
    """Eq. (49) with K' = -U."""
    design.validate_design()
    tau, U = float(design.tau), float(design.U)
    numerator = np.polymul(np.polymul([lam, 1.0], [tau, 1.0]), [3.0 * lam_bar + 2.0 * tau, 1.0]) / -U
    denominator = [
        lam_bar**3 * tau,
        3.0 * lam_bar**2 * tau + lam_bar**3,
        6.0 * lam_bar * tau + 3.0 * lam_bar**2 + 2.0 * tau**2,
        0.0,
    ]
    return control.tf(numerator, denominator)


def sampled_tf(controller: LinearController, dt: float, *, rate_input: bool = False) -> control.TransferFunction:
    """The discrete controller, from the error (or the rate) input to its output."""
    column = 1 if rate_input else 0
    A, B, C, D = (np.asarray(value, dtype=float) for value in (controller.A, controller.B, controller.C, controller.D))
    n = A.shape[0]
    if n == 0:
        return control.tf([D[column]], [1.0], dt)
    system = control.ss(A, B[:, column : column + 1], C.reshape(1, n), D[column : column + 1].reshape(1, 1), dt)
    return control.ss2tf(system)
