"""Hand controllers and models to python-control (an edge: numerics never import it).

`h2_pitch_tf` and `h2_depth_tf` are the continuous eqs. (37) and (49) as printed
polynomials; `sampled_tf` is the discrete controller the simulator runs; `fin_law_to_control` is a whole cascade's
fin law (`remus_jax.controllers.fin_law`), as a tune's result.json records the tuned controller.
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


def model_from_control(system, *, U: float, tau: float | None = None, name: str = "model"):
    """A user's linear model (`remus_jax.plants.user_model.UserModel`) from python-control: a continuous
    `StateSpace` with the stern plane as its one input and the outputs (z, theta, q), or a pair of continuous
    `TransferFunction`s (theta/delta_s, z/theta). Units as `remus_jax.plants.user_model` says."""
    from remus_jax.plants.user_model import from_state_space, from_transfer_functions
    from remus_jax.validation import RemusValueError

    if isinstance(system, control.StateSpace):
        if not system.isctime():
            raise RemusValueError(f"system has dt = {system.dt}; a model of the vehicle must be continuous (dt = 0)")
        if system.ninputs != 1 or system.noutputs != 3:
            raise RemusValueError(f"system has {system.ninputs} inputs and {system.noutputs} outputs; it needs the "
                                  f"stern plane as its one input and the outputs (z, theta, q)")
        return from_state_space(system.A, np.ravel(system.B), system.C, D=np.ravel(system.D), U=U, tau=tau,
                                name=name)
    if isinstance(system, tuple | list) and len(system) == 2 and all(
            isinstance(part, control.TransferFunction) for part in system):
        pairs = []
        for label, part in zip(("theta/delta_s", "z/theta"), system):
            if not part.isctime() or part.ninputs != 1 or part.noutputs != 1:
                raise RemusValueError(f"{label} must be a continuous single-input, single-output TransferFunction")
            pairs.append((np.ravel(part.num[0][0]), np.ravel(part.den[0][0])))
        return from_transfer_functions(pairs[0], pairs[1], U=U, tau=tau, name=name)
    raise RemusValueError(f"system = {type(system).__name__} is not allowed; it takes a control.StateSpace with "
                          f"outputs (z, theta, q), or a pair of control.TransferFunction (theta/delta_s, z/theta)")


def model_to_control(model) -> control.StateSpace:
    """A `UserModel` as a continuous python-control `StateSpace` from the stern plane to (z, theta, q)."""
    A, B = np.asarray(model.A, float), np.asarray(model.B, float)[:, None]
    C = np.eye(A.shape[0])[[1, 2, 0]]
    return control.ss(A, B, C, np.zeros((3, 1)), inputs=["delta_s"], outputs=["z", "theta", "q"])


def fin_law_to_control(law) -> control.StateSpace:
    """A cascade's fin law (`remus_jax.controllers.fin_law.FinLaw`, or the record result.json holds as
    `controller_state_space`) as a discrete python-control `StateSpace` from (theta + d, q, e_z) to the fin command."""
    from remus_jax.controllers.fin_law import INPUTS, OUTPUT, FinLaw

    if isinstance(law, dict):
        law = FinLaw(*(np.asarray(law[key], dtype=float) for key in ("A", "B", "C", "D")), float(law["dt"]))
    A, B = np.atleast_2d(law.A), np.asarray(law.B).reshape(-1, 3)
    n = A.shape[0] if np.size(law.A) else 0
    if n == 0:
        A, B = np.zeros((0, 0)), np.zeros((0, 3))
    return control.ss(A, B, np.asarray(law.C).reshape(1, n), np.asarray(law.D).reshape(1, 3), law.dt,
                      inputs=[name.split(" [")[0] for name in INPUTS], outputs=[OUTPUT.split(" [")[0]])
