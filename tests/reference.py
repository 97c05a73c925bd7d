"""Independent python-control models of the paper's loops, built from Table 1 directly.

Nothing here imports remus_jax: the tests compare the package against these.
"""

from __future__ import annotations

import control as ct
import numpy as np

TABLE1 = dict(I_yy=3.45, M_qdot=-4.88, M_q=-6.87, M_theta=-5.77, M_ds=-34.6)


def plant_ss(I_yy, M_qdot, M_q, M_theta, M_ds, U, coupling=1.0):
    """Eq. (8) with inputs (delta_s, d) and outputs (q, z, theta)."""
    m = I_yy - M_qdot
    A = [[M_q / m, 0, M_theta / m], [0, 0, -U], [1, 0, 0]]
    B = [[M_ds / m, 0], [0, -coupling * U], [0, 0]]
    return ct.ss(A, B, np.eye(3), np.zeros((3, 2)), inputs=["delta", "d"], outputs=["q", "z", "theta"])


def eq37(lam, tau, **table):
    m = table["I_yy"] - table["M_qdot"]
    w2 = -table["M_theta"] / m
    K = (table["M_ds"] / m) / w2
    two_xi_over_w = -table["M_q"] / m / w2
    return ct.tf(np.array([1 / w2, two_xi_over_w, 1.0]) / K, [lam * tau, lam + 2 * tau, 0])


def eq49(lam, lam_bar, tau, U):
    num = np.polymul(np.polymul([lam, 1], [tau, 1]), [3 * lam_bar + 2 * tau, 1]) / -U
    den = [lam_bar**3 * tau, 3 * lam_bar**2 * tau + lam_bar**3, 6 * lam_bar * tau + 3 * lam_bar**2 + 2 * tau**2, 0]
    return ct.tf(num, den)


def cascade(plant, delay, pitch, depth, pitch_rate_gain=0.0):
    """Fig. 2 as an interconnection with inputs (z_d, d, d1) and outputs (z, theta, delta).

    `pitch` maps e_theta to delta; `pitch_rate_gain` adds that gain times q to delta.
    """
    delay = ct.ss(delay, inputs=["delta_cmd"], outputs=["delta"], name="delay")
    pitch = ct.ss(pitch, inputs=["e_theta"], outputs=["u_e"], name="pitch")
    depth = ct.ss(depth, inputs=["e_z"], outputs=["theta_d"], name="depth")
    plant = ct.ss(plant, inputs=["delta", "d"], outputs=["q", "z", "theta"], name="plant")
    sum_z = ct.summing_junction(inputs=["z_d", "-z", "-d1"], output="e_z", dt=plant.dt, name="sz")
    sum_t = ct.summing_junction(inputs=["theta_d", "-theta", "-d"], output="e_theta", dt=plant.dt, name="st")
    rate = ct.ss([], [], [], [[pitch_rate_gain, 1.0]], inputs=["q", "u_e"], outputs=["delta_cmd"], dt=plant.dt, name="rate")
    return ct.interconnect(
        [plant, delay, pitch, depth, sum_z, sum_t, rate],
        inplist=["z_d", "d", "d1"],
        outlist=["z", "theta", "delta_cmd"],
    )


def discrete_delay(steps, dt):
    return ct.tf([1.0], [1.0] + [0.0] * steps, dt)


def pitch_tf(I_yy, M_qdot, M_q, M_theta, M_ds):
    """Eq. (9): theta/delta_s without the delay."""
    m = I_yy - M_qdot
    return ct.tf([M_ds / m], [1.0, -M_q / m, -M_theta / m])
