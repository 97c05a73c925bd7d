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
"""

from __future__ import annotations

import numpy as np

from remus_jax.plant import Vehicle
from remus_jax.scenario import Scenario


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
