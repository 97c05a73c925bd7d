"""A linear model of the vehicle that the user brings: identified from trials, or another source's
coefficients, checked and realised here (`UserModel`). It flies through the same loop as the built-in plants (a
`LinearPlant`), as a run's plant (`remus_jax.plants.model_plant.ModelPlant`, the `RunPlant` interface).

Two forms, both in SI units (rad, m, s), the stern plane delta_s [rad] as the one input:

- a state space dx/dt = A x + B delta_s with the outputs y = C x in the order (z, theta, q): depth
  [m, positive down], pitch [rad, positive nose up] and pitch rate [rad/s] (`from_state_space`);
- the depth plane's two transfer functions theta/delta_s [rad/rad] and z/theta [m/rad], as
  numerator and denominator coefficients, highest power first (`from_transfer_functions`):
  the paper's eq. (8) is theta/delta_s = M_ds / ((I_yy - M_qdot) s^2 - M_q s - M_theta) and
  z/theta = -U / s.

Either is realised with x = (q, z, theta, the rest) as its first three states, so that the loop reads
them as it reads eq. (8)'s. A model is refused, with one line, where its matrices have the wrong shape
or a number that is not finite, where its outputs do not see three independent signals, and where an
unstable or marginal mode is one that the fin cannot move or the outputs cannot see (no controller
can then stabilise it). `far_from_built_ins` says where its fin gain or its poles are far from
every built-in model (units or signs are the usual cause).

How a fleet varies it: each sampled vehicle's M_ds scales the model's fin column B by M_ds / -34.6
(Table 1's value), so the run's spread on M_ds is the model's fin-gain spread, and each vehicle's tau
is its delay. The other coefficients of eq. (8) mean nothing to the user's model: a spread on them is
refused (`remus_jax.plants.model_plant.ModelPlant.fleet_uncertainty`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np

from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.plants.linear import LinearPlant, depth_plane_model
from remus_jax.validation import RemusValueError

OUTPUTS = ("z", "theta", "q")
"""The rows of a state-space model's C, in order."""
MAX_STATES = 20
"""The largest model taken: the loop's margins take a linear solve of its size at every frequency."""
def _matrix(name: str, value: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """`value` as a finite float array of `shape` (None: any size), or a one-line error."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise RemusValueError(f"{name} = {str(value)[:60]} is not a {'matrix' if len(shape) == 2 else 'list'} of "
                              f"numbers") from None
    if array.ndim == 2 and len(shape) == 1 and 1 in array.shape:
        array = array.ravel()  # B as a column or a row
    if array.ndim != len(shape) or any(want is not None and got != want for got, want in zip(array.shape, shape)):
        wanted = " x ".join("n" if want is None else str(want) for want in shape)
        raise RemusValueError(f"{name} has shape {' x '.join(map(str, array.shape)) or 'scalar'}; it must be {wanted}")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        index = np.unravel_index(bad[0], array.shape)
        raise RemusValueError(f"{name}{list(map(int, index))} = {array[index]:g} is not a finite number")
    return array


def _positive(name: str, value: Any, meaning: str) -> float:
    """`value` as a finite float > 0, or a one-line error naming `name` and what it is (`meaning`)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer) or not (
            math.isfinite(value) and value > 0):
        raise RemusValueError(f"{name} = {value!r} is not allowed; it must be {meaning}, a finite number > 0")
    return float(value)


def _leading_outputs(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) in the coordinates (q, z, theta, the complement of C's rows): x' = T x, T = [C_q; C_z; C_theta; N]."""
    n = A.shape[0]
    if np.linalg.matrix_rank(C) < 3:
        raise RemusValueError(f"C's rows ({', '.join(OUTPUTS)}) are not independent (rank "
                              f"{np.linalg.matrix_rank(C)} of 3): the model must give depth, pitch and pitch rate "
                              f"as three different signals")
    _, _, vt = np.linalg.svd(C)
    T = np.vstack([C[2], C[0], C[1], vt[3:n]])
    T_inv = np.linalg.inv(T)
    return T @ A @ T_inv, T @ B


def _check_fixable(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    """Refuse a model with an unstable or marginal mode that the fin cannot move (not stabilisable) or the
    outputs cannot see (not detectable), by the Popov-Belevitch-Hautus test."""
    n = A.shape[0]
    scale = max(1.0, float(np.max(np.abs(A))))
    for pole in np.linalg.eigvals(A):
        if pole.real < -1e-9 * scale:
            continue
        shown = f"{pole.real:.4g}" if abs(pole.imag) <= 1e-12 * scale else f"{pole.real:.4g}{pole.imag:+.4g}j"
        shifted = A - pole * np.eye(n)
        if np.linalg.matrix_rank(np.hstack([shifted, B[:, None]]), tol=1e-9 * scale) < n:
            raise RemusValueError(f"the model's mode at s = {shown} is {'unstable' if pole.real > 1e-9 * scale else 'marginal'}"
                                  f" and the fin cannot move it (not stabilisable): no controller can hold this model")
        if np.linalg.matrix_rank(np.vstack([shifted, C]), tol=1e-9 * scale) < n:
            raise RemusValueError(f"the model's mode at s = {shown} is {'unstable' if pole.real > 1e-9 * scale else 'marginal'}"
                                  f" and no output sees it (not detectable): no controller can hold this model")


def _realise(numerator: np.ndarray, denominator: np.ndarray, name: str, relative_degree: int):
    """A controllable-canonical realisation (A, B, c) of numerator / denominator, strictly proper with at least
    `relative_degree`, or a one-line error."""
    numerator = np.trim_zeros(numerator, "f")
    denominator = np.trim_zeros(denominator, "f")
    if denominator.size < 2:
        raise RemusValueError(f"{name}'s denominator {denominator.tolist()} has no s: the model needs dynamics")
    if numerator.size == 0:
        raise RemusValueError(f"{name}'s numerator is zero: the fin would not move the vehicle")
    degree = denominator.size - 1
    if degree - (numerator.size - 1) < relative_degree:
        raise RemusValueError(f"{name} has relative degree {degree - numerator.size + 1}; it must be at least "
                              f"{relative_degree}" + (" (so that q = s theta has no direct feedthrough of the fin)"
                                                      if relative_degree == 2 else " (strictly proper)"))
    numerator, denominator = numerator / denominator[0], denominator / denominator[0]
    A = np.zeros((degree, degree))
    A[0] = -denominator[1:]
    A[1:, :-1] = np.eye(degree - 1)
    B = np.zeros(degree)
    B[0] = 1.0
    c = np.zeros(degree)
    c[degree - numerator.size:] = numerator
    return A, B, c


@dataclasses.dataclass(frozen=True)
class UserModel:
    """A validated linear model: x' = A x + B delta_s with x = (q, z, theta, ...), at speed U [m/s], with its own
    input delay tau [s] or None (the vehicle's). `name` labels it in reports, `source` says where it came from."""

    A: tuple[tuple[float, ...], ...]
    B: tuple[float, ...]
    U: float
    tau: float | None = None
    name: str = "model"
    source: str = "python"

    @property
    def plant(self) -> LinearPlant:
        """The model as a `LinearPlant` (q, z, theta the states 0, 1, 2)."""
        return LinearPlant(jnp.asarray(self.A), jnp.asarray(self.B), 0, 1, 2, jnp.asarray(self.U))

    @property
    def states(self) -> int:
        return len(self.B)

    def describe(self) -> dict:
        return {"name": self.name, "source": self.source, "U": self.U, "tau": self.tau,
                "states": ["q", "z", "theta"] + [f"x{i}" for i in range(3, self.states)],
                "A": [list(row) for row in self.A], "B": list(self.B)}


def from_state_space(A: Any, B: Any, C: Any, *, U: Any, tau: Any = None, D: Any = None, name: str = "model",
                     source: str = "python") -> UserModel:
    """A `UserModel` of dx/dt = A x + B delta_s, (z, theta, q) = C x (units in the module's docstring). D, where
    given, must be zero: the fin moves no output at once."""
    A = np.array(_matrix("A", A, (None, None)))
    n = A.shape[0]
    if A.shape[1] != n:
        raise RemusValueError(f"A has shape {n} x {A.shape[1]}; it must be square (n x n)")
    if not 3 <= n <= MAX_STATES:
        raise RemusValueError(f"A has {n} states; a model of depth, pitch and pitch rate needs 3 to {MAX_STATES}")
    B = _matrix("B", B, (n,))
    C = _matrix("C", C, (3, n))
    if D is not None and np.any(_matrix("D", D, (3,)) != 0):
        raise RemusValueError(f"D = {np.ravel(D).tolist()} is not allowed; it must be zero (the fin moves no output "
                              f"at once)")
    if not np.any(B):
        raise RemusValueError("B is zero: the fin would not move the vehicle")
    U = _positive("U", U, "the model's speed in m/s")
    tau = None if tau is None else _positive("tau", tau, "the input delay in s (leave it out for the vehicle's)")
    _check_fixable(A, B, C)
    A, B = _leading_outputs(A, B, C)
    return UserModel(tuple(map(tuple, A.tolist())), tuple(B.tolist()), U, tau, name, source)


def from_transfer_functions(theta_ds: tuple[Any, Any], z_theta: tuple[Any, Any], *, U: Any, tau: Any = None,
                            name: str = "model", source: str = "python") -> UserModel:
    """A `UserModel` of theta/delta_s and z/theta, each a (numerator, denominator) pair of coefficient lists,
    highest power first. theta/delta_s needs relative degree 2 (q = s theta), z/theta at least 1."""
    pairs = {}
    for label, pair in (("theta_ds", theta_ds), ("z_theta", z_theta)):
        if not (isinstance(pair, tuple | list) and len(pair) == 2):
            raise RemusValueError(f"{label} must be a (numerator, denominator) pair of coefficient lists")
        pairs[label] = tuple(_matrix(f"{label} {part}", value, (None,)) for part, value in zip(("num", "den"), pair))
    A1, B1, c1 = _realise(*pairs["theta_ds"], "theta_ds", 2)
    A2, B2, c2 = _realise(*pairs["z_theta"], "z_theta", 1)
    n1, n2 = len(B1), len(B2)
    A = np.block([[A1, np.zeros((n1, n2))], [np.outer(B2, c1), A2]])
    B = np.concatenate([B1, np.zeros(n2)])
    C = np.vstack([np.concatenate([np.zeros(n1), c2]), np.concatenate([c1, np.zeros(n2)]),
                   np.concatenate([c1 @ A1, np.zeros(n2)])])
    return from_state_space(A, B, C, U=U, tau=tau, name=name, source=source)


def pitch_response(plant: LinearPlant, omega: float) -> complex:
    """theta/delta_s of `plant` at s = j omega."""
    A, B = np.asarray(plant.A, float), np.asarray(plant.B, float)
    solved = np.linalg.solve(1j * omega * np.eye(A.shape[0]) - A, B)
    return complex(solved[plant.theta])


def built_in_models() -> dict[str, LinearPlant]:
    """The built-in linear models a user's is compared with: eq. (8) at Table 1, and Prestero's printed linear
    model with heave (thesis Table 9.3)."""
    from remus_jax.plants.heave import prestero_heave_model

    return {"the paper's eq. (8)": depth_plane_model(REMUS_NOMINAL), "Prestero's Table 9.3": prestero_heave_model()}


CROSSOVER = 0.5
"""rad/s: where the fin gains are compared, near the loops' crossover."""
GAIN_FACTOR = 3.0
POLE_FACTOR = 10.0


def far_from_built_ins(model: UserModel) -> str | None:
    """Why `model` is far from every built-in model (`built_in_models`), or None: its theta/delta_s at
    `CROSSOVER` rad/s more than `GAIN_FACTOR` times larger or smaller than theirs, of the opposite sign at
    low frequency, or its fastest pole more than `POLE_FACTOR` times faster or slower."""
    ours = pitch_response(model.plant, CROSSOVER)
    fastest = float(np.max(np.abs(np.linalg.eigvals(np.asarray(model.A)))))
    reasons = []
    for label, plant in built_in_models().items():
        theirs = pitch_response(plant, CROSSOVER)
        ratio = abs(ours) / abs(theirs)
        same_sign = np.real(pitch_response(model.plant, 0.01) * np.conj(pitch_response(plant, 0.01))) > 0
        their_fastest = float(np.max(np.abs(np.linalg.eigvals(np.asarray(plant.A, float)))))
        pole_ratio = fastest / their_fastest
        if same_sign and 1 / GAIN_FACTOR <= ratio <= GAIN_FACTOR and 1 / POLE_FACTOR <= pole_ratio <= POLE_FACTOR:
            return None
        reasons.append(f"{label}: fin gain {ratio:.3g} times theirs at {CROSSOVER:g} rad/s"
                       + ("" if same_sign else ", of the opposite sign") + f", fastest pole {pole_ratio:.3g} times")
    return (f"model {model.name!r} is far from every built-in model (" + "; ".join(reasons)
            + "); check its units (rad, m, s) and signs (z down, theta nose up)")
