"""Fin authority: which vehicles any controller could hold at depth in a scenario.

With the depth kinematics fed by the pitch loop's output (Fig. 2, dz/dt = -U (theta +
d)), holding a constant depth after a pitch-loop output disturbance d needs
theta = -d, and holding that pitch needs a steady stern plane that balances the
hydrostatic moment, M_theta theta + M_ds delta_s = 0:

    delta_s = M_theta d / M_ds     (eq. 8 at rest).

A vehicle for which this exceeds the fin limit cannot hold depth with any controller:
no tuning can fix it, so the tuner counts these vehicles, reports them and leaves
them out of its objective. For the paper's unit disturbance (1 rad) this is 6-15 deg
over its uncertainty set, so a few percent of its vehicles are beyond the REMUS's
13.6 deg. With the true pitch in the kinematics, d only corrupts the measurement and
needs no steady fin.

On the 6-DOF plant the balance is the glide's (`glide_envelope`): a positively buoyant vehicle slows
as it descends and its fins lose authority, so the slowest vehicles of the paper's set (0.9 U) hold
no steady descent at the guidance's 0.05 m/s within the fin. `follows_guidance` finds them; the
6-DOF plant counts them as not holdable (`remus_jax.plants.flying.SixDofPlant.holdable`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.plants.depth_plane import Vehicle
from remus_jax.scenario import Scenario
from remus_jax.chunks import in_chunks
from remus_jax.plants.trim import Glides, Trim, residual_tolerance, steady_glides


def steady_fin(vehicles: Vehicle, scenario: Scenario) -> np.ndarray:
    """The stern plane [rad] that holds depth after the scenario's pitch disturbance, per vehicle."""
    coupling = 1.0 if scenario.depth_from_pitch_output else 0.0
    return coupling * np.asarray(vehicles.M_theta, dtype=float) * scenario.pitch_disturbance / np.asarray(
        vehicles.M_ds, dtype=float)


def holdable(vehicles: Vehicle, scenario: Scenario) -> np.ndarray:
    """True for each vehicle whose `steady_fin` lies inside the fin limit (every vehicle without one)."""
    fin = np.atleast_1d(steady_fin(vehicles, scenario))
    if scenario.fin_limit is None:
        return np.ones(fin.shape, dtype=bool)
    return np.abs(fin) < scenario.fin_limit


GLIDE_RATE_STEP = 0.005
"""Spacing [m/s] of the depth rates `glide_envelope` steps through."""


def glide_envelope(vehicles, fin_limit: float, *, top: float = 0.5, step: float = GLIDE_RATE_STEP
                   ) -> dict[str, np.ndarray]:
    """The steady straight descents and climbs a fin limit lets each trimmed 6-DOF vehicle hold.

    The 6-DOF REMUS is about 7 N positively buoyant and runs at a constant thrust. Descending,
    its thrust drives the buoyancy down the path, so it slows and its fins lose authority
    (lift goes as u^2) while the moment to balance does not; climbing it speeds up. Each
    vehicle's steady glides (`remus_jax.plants.trim.steady_glides`) are traced from its level trim in
    steps of `step` m/s up to `top`, each way. A rate counts as held when that glide and every
    slower one exist (a residual within `remus_jax.plants.trim.residual_tolerance`, as the trim's) and
    need fins within `fin_limit`.

    Args:
        vehicles: trimmed vehicles (`remus_jax.plants.flying.fly`), a batch or one.
        fin_limit: |fin| bound [rad].

    Returns:
        "descent", "climb": the largest held rate of each [m/s] (0 where even the first step
        is not held), per vehicle; "descent_fin": the stern plane [rad] of the fastest held
        descent; "rates": the descent rates traced.
    """
    vehicles = _as_batch(vehicles)
    rates = np.arange(1, int(round(top / step)) + 1) * step
    level = Trim(vehicles.x0, vehicles.inputs0)
    result = {"rates": rates}
    for name, sign in (("descent", 1.0), ("climb", -1.0)):
        glides = steady_glides(vehicles.params, level, sign * rates)
        held = _held(glides, fin_limit)
        count = held.sum(axis=1)
        result[name] = count * step
        if name == "descent":
            stern = np.asarray(glides.inputs)[..., 0]
            fastest = np.take_along_axis(stern, np.maximum(count - 1, 0)[:, None], axis=1)[:, 0]
            result["descent_fin"] = np.where(count > 0, fastest, np.asarray(vehicles.inputs0)[:, 0])
    return result


GUIDANCE_GLIDES = 10
"""`follows_guidance` traces this many glides, evenly spaced up to the guided rate (one compiled program for
any rate)."""


def follows_guidance(vehicles, scenario: Scenario) -> np.ndarray | None:
    """True for each trimmed 6-DOF vehicle that can fly the scenario's guided depth change as a steady glide:
    the glide at its commanded depth rate (`reference_rate`, descending for a deeper reference) and every
    slower one exist and need fins within the fin limit (`glide_envelope`'s test, traced at `GUIDANCE_GLIDES`
    rates up to that one). A vehicle that cannot holds no such glide with any controller: it runs out of fin,
    pitches past the glide and dives. None where the scenario has no ramp or no fin limit (not assessed).

    In pieces of `remus_jax.chunks.CHUNK` vehicles, one compiled program for any fleet."""
    rate = scenario.reference_rate
    if rate is None or scenario.fin_limit is None or scenario.reference_depth == 0:
        return None
    vehicles = _as_batch(vehicles)
    rates = np.sign(scenario.reference_depth) * rate * np.arange(1, GUIDANCE_GLIDES + 1) / GUIDANCE_GLIDES

    def held(piece):
        glides = steady_glides(piece.params, Trim(piece.x0, piece.inputs0), jnp.asarray(rates))
        return glides.residual, glides.inputs

    residual, inputs = in_chunks(held, vehicles)
    glides = Glides(rates, None, inputs, residual)
    if not scenario.paced:
        return _held(glides, scenario.fin_limit)[:, -1]
    return _paced_held(glides, scenario, np.abs(np.asarray(vehicles.inputs0)[:, 0]))


def _paced_held(glides: Glides, scenario: Scenario, level_fin: np.ndarray) -> np.ndarray:
    """Whether each vehicle holds the glides a fin-paced guidance asks of it (`Scenario.guidance_reserve`):
    its level trim inside the fin limit, and every glide the pace still asks for (each slower glide's pace,
    min(1, (fin_limit - |fin|) / guidance_reserve), times the rate above that glide's rate) held."""
    fins = np.max(np.abs(np.asarray(glides.inputs)), axis=-1)
    pace = np.clip((scenario.fin_limit - fins) / scenario.guidance_reserve, 0.0, 1.0)
    asked = np.cumprod(scenario.reference_rate * pace > np.abs(glides.depth_rate), axis=1).astype(bool)
    held = _held(glides, scenario.fin_limit)
    return (level_fin < scenario.fin_limit) & np.all(held | ~asked, axis=1)


def _as_batch(vehicles):
    if np.ndim(vehicles.x0) == 1:
        return jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf)[None], vehicles)
    return vehicles


def _held(glides: Glides, fin_limit: float) -> np.ndarray:
    """(n, m): whether each glide and every slower one of its vehicle exist (a residual within
    `remus_jax.plants.trim.residual_tolerance`) and need fins within `fin_limit`."""
    fins = np.max(np.abs(np.asarray(glides.inputs)), axis=-1)
    residual = np.asarray(glides.residual)
    return np.cumprod((residual < residual_tolerance(residual.dtype)) & (fins <= fin_limit), axis=1).astype(bool)
