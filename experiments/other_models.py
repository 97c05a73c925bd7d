"""How far a tuned point travels: the same cascade judged on every built-in plant other than the one it was
tuned on (`remus_jax.plants.run_plant.PLANTS`), at each of the decision report's vehicles.

A depth-plane tune is judged on Prestero's 6-DOF vehicle linearised at its trim (`RunPlant.margin_plants`),
a 6-DOF tune on the paper's depth-plane model. On each: whether the closed loop is stable (the spectral
radius of the sampled, delayed loop, `remus_jax.analysis.closed_loop`), and, where it is, its margins at the
fin input (`remus_jax.analysis.margins.plant_margins`, disk margin included).
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from experiments.config import RunConfig
from experiments.report import disk_text
from remus_jax.analysis.closed_loop import loop_spectral_radius
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.margins import plant_margins
from remus_jax.analysis.loop_gain import controller_responses
from remus_jax.controllers.cascade import Cascade
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.plants.run_plant import PLANTS
from remus_jax.validation import RemusValueError


def judged_elsewhere(run: RunConfig, cascade: Cascade, vehicles: Mapping[str, Vehicle]) -> dict:
    """{plant name: {vehicle name: {"stable", "spectral_radius", "margins" (None where unstable), "why"}}} for
    every built-in plant but `run.plant`; a vehicle that plant cannot trim is reported as such (stable False)."""
    dt = run.scenario.dt
    responses = controller_responses(cascade, dt, margin_omega(dt))
    judged = {}
    for name, kind in PLANTS.items():
        if name == run.plant.name:
            continue
        plant, rows = kind(), {}
        for label, vehicle in vehicles.items():
            tau = float(vehicle.tau)
            steps = round(tau / dt)
            if abs(steps * dt - tau) > 1e-6 * max(tau, dt):  # float32 vehicles hold tau to 1e-7
                rows[label] = {"stable": False, "spectral_radius": None, "margins": None,
                               "why": f"tau = {tau:g} s is not a whole number of steps of dt = {dt:g} s"}
                continue
            try:
                linear = plant.margin_plants(plant.fly(vehicle, fin_limit=run.scenario.fin_limit))
            except RemusValueError as error:
                rows[label] = {"stable": False, "spectral_radius": None, "margins": None, "why": str(error)}
                continue
            radius = loop_spectral_radius(linear, cascade, dt, steps)
            stable = math.isfinite(radius) and radius < 1.0
            margins = plant_margins(linear, tau, responses) if stable else None
            rows[label] = {"stable": bool(stable), "spectral_radius": radius,
                           "margins": None if margins is None else {key: float(np.asarray(value)) for key, value
                                                                    in margins._asdict().items()},
                           "why": None if stable else f"the closed loop is unstable (spectral radius {radius:.5g} "
                                                      f">= 1 at tau = {tau:g} s)"}
        judged[name] = rows
    return judged


def verdict_lines(judged: Mapping[str, Mapping[str, dict]]) -> list[str]:
    """One plain sentence per plant and vehicle: holds (with its margins) or does not (and why)."""
    lines = []
    for name, rows in judged.items():
        title = PLANTS[name].title
        for label, row in rows.items():
            if row["stable"]:
                m = row["margins"]
                lines.append(f"On {title}, the {label} vehicle's loop is stable: Ms {m['ms']:.2f}, PM "
                             f"{m['phase_margin_deg']:.1f} deg, DM {m['delay_margin_s']:.2f} s, disk margin "
                             f"{disk_text(m['disk_margin'])}.")
            else:
                lines.append(f"On {title}, the tuned point does NOT hold the {label} vehicle: {row['why']}.")
    return lines
