"""A heave-aware H2 cascade: pitch-rate stability augmentation, then the paper's design on the result.

The paper designs on the 3-state depth-plane model, which drops heave. Prestero's
vehicle linearised at trim (the 4-state model x = (w, q, z, theta), `remus_jax.plants.heave.heave_model`)
is open-loop unstable in heave and pitch: the Munk moment M_w > 0 feeds the pitch
back through w. At tau = 0.4 s no (lambda, lambda-bar) of eqs. (37) and (49)
stabilises it (README, "The nonlinear 6-DOF REMUS").

The route here is the standard one of flight control (Stevens, Lewis and Johnson,
"Aircraft Control and Simulation", 3rd ed., sec. 4.4, the pitch-rate damper inside
the outer loops): an inner stability-augmentation loop

    delta_s = delta_c + k_q q,

which with M_ds < 0 adds k_q M_ds of pitch damping, and then the paper's IMC design
(eqs. 37 and 49, knobs lambda and lambda-bar) on the augmented plant's reduced pitch
model. The reduction keeps the augmented (w, q, theta) dynamics' two slowest poles and
their DC gain from delta_c to theta, and writes them as the eq. (9) coefficients
M_q, M_theta, M_ds of a `Vehicle` (the inertia kept), so `h2_cascade` designs on it
unchanged (`augmented_design`). The heave pole, the fastest, is deflated from the
characteristic polynomial by Newton's method (a fixed number of steps, so the
design is differentiable in k_q and jit-able).

On the 3-state model there is no heave: with k_q = 0 the reduced model is the
vehicle itself and the cascade is `h2_cascade` exactly (tests/test_heave.py). The
SAS runs inside the fin's delay, as every command does; the design treats it as
undelayed, which is an approximation that the closed loop's spectral radius
(`remus_jax.analysis.closed_loop`) and the 6-DOF runs check.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.controllers.cascade import Cascade
from remus_jax.controllers.h2 import h2_cascade
from remus_jax.linalg import det, solve
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.plants.linear import LinearPlant, open_loop_poles, with_sas
from remus_jax.validation import RemusValueError, is_concrete, require_finite

HEAVE_K_Q = 1.5
"""The default SAS gain [rad per rad/s]: with it the paper's lambda = 10.2 and lambda-bar =
15.8 stabilise the nominal 4-state model at tau = 0.4 s (spectral radius 0.9986 at dt =
0.05), and lambda = 1, lambda-bar = 10 fly the 6-DOF vehicle's 1-10 m steps (`remus-jax steps`)."""
NEWTON_STEPS = 40


def _pitch_subsystem(plant: LinearPlant, k_q):
    """The augmented dynamics without the depth (which feeds nothing back): (A, B, theta's index)."""
    keep = [i for i in range(plant.A.shape[0]) if i != plant.z]
    A = jnp.asarray(plant.A)[np.ix_(keep, keep)]
    B = jnp.asarray(plant.B)[np.asarray(keep)]
    return with_sas(A, B, keep.index(plant.q), k_q), B, keep.index(plant.theta)


def _slow_pair(A) -> tuple[jax.Array, jax.Array]:
    """(a1, a0) of s^2 + a1 s + a0, the two slowest poles of A (2x2 or 3x3)."""
    if A.shape[0] == 2:
        return -jnp.trace(A), det(A)
    # s^3 + c2 s^2 + c1 s + c0; Newton from far left finds the leftmost real root (the heave pole).
    c2 = -jnp.trace(A)
    c1 = 0.5 * (jnp.trace(A) ** 2 - jnp.trace(A @ A))
    c0 = -det(A)
    start = -(1.0 + jnp.abs(c2) + jnp.abs(c1) + jnp.abs(c0))

    def newton(_, s):
        return s - (((s + c2) * s + c1) * s + c0) / ((3.0 * s + 2.0 * c2) * s + c1)

    root = jax.lax.fori_loop(0, NEWTON_STEPS, newton, start)
    return c2 + root, c1 + root * (c2 + root)


def augmented_design(plant: LinearPlant, base: Vehicle, k_q) -> Vehicle:
    """The reduced pitch model of `plant` under delta_s = delta_c + k_q q, as a design `Vehicle`:
    `base` with M_q, M_theta and M_ds replaced (its inertia, U and tau kept)."""
    A, B, theta = _pitch_subsystem(plant, k_q)
    a1, a0 = _slow_pair(A)
    dc_gain = -solve(A, B)[theta]
    inertia = base.I_yy - base.M_qdot
    return base.replace(M_q=-inertia * a1, M_theta=-inertia * a0, M_ds=inertia * a0 * dc_gain)


def h2_heave_cascade(plant: LinearPlant, base: Vehicle, lam, lam_bar, k_q, dt: float, *,
                     anti_windup: bool = True) -> Cascade:
    """The SAS delta_s = delta_c + k_q q around the paper's H2 cascade designed on
    `augmented_design(plant, base, k_q)`; a k_q whose reduced pitch model is not a stable,
    damped plant is refused (for the nominal 6-DOF vehicle: k_q below about 0.6)."""
    require_finite("k_q", k_q)
    design = augmented_design(plant, base, k_q)
    if is_concrete(design.M_q) and not (float(design.M_q) < 0 and float(design.M_theta) < 0):
        raise RemusValueError(
            f"k_q = {float(k_q):g} leaves the augmented pitch model unstable (reduced M_q = {float(design.M_q):.3g}, "
            f"M_theta = {float(design.M_theta):.3g}; both must be < 0 for eq. (37)); raise k_q "
            f"(open-loop poles {np.round(open_loop_poles(plant, float(k_q)), 3).tolist()})")
    cascade = h2_cascade(design, lam, lam_bar, dt, anti_windup=anti_windup)
    pitch = dataclasses.replace(cascade.pitch, D=cascade.pitch.D.at[1].add(k_q), uses_rate=True)
    return dataclasses.replace(cascade, pitch=pitch)
