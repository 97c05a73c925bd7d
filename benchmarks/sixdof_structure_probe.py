"""Can a rate-PD with a P depth loop meet the 6-DOF goals, and where? A grid over the three loop gains.

    python benchmarks/sixdof_structure_probe.py     # about 3 minutes on 2 cores

The fin law delta_s = k_theta theta + k_q q - k_z e_z (plus the trim fin), the state feedback a rate-PD
inside a P depth loop gives, written with gains that stay regular at k_theta = 0 (where today's
(Kp, tau_d, gamma) box, with Kp = k_theta > 0 on a log scale, cannot go). It is built inside the
present cascade: a pitch loop of unit gain on (theta_d - theta) with rate gain k_q, and a depth loop
theta_d = k_z e_z + h (-U0 theta) whose depth-rate term (the cascade's depth-rate input, -U theta)
sets k_theta = 1 + h U0 on a vehicle of trim speed U0, the nominal one's.

For each grid point, on each vehicle's full linearisation at trim (`remus_jax.plants.flight_model`), the
tuner's goal measures: Ms, phase and delay margin in the stable-loop form, and the decay rate
(`remus_jax.analysis.closed_loop.decay_rate`); first on the nominal vehicle, then the worst over a fleet of the
paper's uncertainty set. Writes benchmarks/results/sixdof_structure_probe.json: the best points by
worst Ms among the stable ones, and which meet Ms <= 2, PM >= 30 deg, DM >= 0.2 s and decay >= 0.015 1/s.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu  # noqa: E402

from remus_jax.analysis.closed_loop import decay_rate  # noqa: E402
from remus_jax.controllers.cascade import Cascade, LinearController  # noqa: E402
from remus_jax.plants.flight_model import flight_fleet  # noqa: E402
from remus_jax.analysis.frequency import margin_omega  # noqa: E402
from remus_jax.analysis.margins import plant_margins  # noqa: E402
from remus_jax.analysis.loop_gain import controller_responses  # noqa: E402
from remus_jax.plants.flying import fly  # noqa: E402
from remus_jax.plants.depth_plane import REMUS_NOMINAL  # noqa: E402
from remus_jax.scenario import REMUS_FIN_LIMIT  # noqa: E402
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles  # noqa: E402

RESULT = Path(__file__).resolve().parent / "results" / "sixdof_structure_probe.json"
DT, DELAY_STEPS = 0.05, 8
GOALS = {"ms": 2.0, "phase_margin_deg": 30.0, "delay_margin_s": 0.2, "decay_rate_per_s": 0.015}
K_THETA = np.linspace(-0.2, 0.3, 11)
K_Q = np.geomspace(0.2, 10.0, 12)
K_Z = -np.geomspace(0.003, 0.3, 10)


def cascade(k_theta, k_q, k_z, speed: float) -> Cascade:
    """The fin law of the module notes as the present cascade (no controller states)."""
    none_a, none_b, none_c = jnp.zeros((0, 0)), jnp.zeros((0, 2)), jnp.zeros((0,))
    pitch = LinearController(none_a, none_b, none_c, jnp.stack([-1.0 + 0 * k_q, k_q]), uses_rate=True)
    depth = LinearController(none_a, none_b, none_c, jnp.stack([k_z, (k_theta - 1.0) / speed]), uses_rate=True)
    return Cascade(pitch=pitch, depth=depth)


def measures(plants, taus, speed: float):
    """gains -> (worst Ms, PM, DM, decay rate) over `plants`."""

    @jax.jit
    def evaluate(gains):
        loop = cascade(gains[0], gains[1], gains[2], speed)
        responses = controller_responses(loop, DT, margin_omega(DT))
        margins = jax.vmap(lambda plant, tau: plant_margins(plant, tau, responses))(plants, taus)
        rates = jax.vmap(lambda plant: decay_rate(plant, loop, DT, DELAY_STEPS))(plants)
        return (jnp.max(margins.ms), jnp.min(margins.phase_margin_deg), jnp.min(margins.delay_margin_s),
                jnp.min(rates))

    return evaluate


def sweep(evaluate) -> list[dict]:
    rows = []
    for gains in itertools.product(K_THETA, K_Q, K_Z):
        ms, pm, dm, rate = (float(value) for value in evaluate(jnp.asarray(gains)))
        if rate > 0:  # a stable loop: its margins mean something
            row = {"k_theta": float(gains[0]), "k_q": float(gains[1]), "k_z": float(gains[2]), "ms": ms,
                   "phase_margin_deg": pm, "delay_margin_s": dm, "decay_rate_per_s": rate}
            row["meets_goals"] = bool(ms <= GOALS["ms"] and pm >= GOALS["phase_margin_deg"] and
                                      dm >= GOALS["delay_margin_s"] and rate >= GOALS["decay_rate_per_s"])
            rows.append(row)
    return sorted(rows, key=lambda row: row["ms"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=32, help="fleet size for the worst case")
    args = parser.parse_args()
    started = time.perf_counter()
    nominal = fly(REMUS_NOMINAL, fin_limit=REMUS_FIN_LIMIT)
    speed = float(nominal.x0[0])
    fleet = fly(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(1), args.vehicles),
                fin_limit=REMUS_FIN_LIMIT)
    one = jax.tree_util.tree_map(lambda leaf: jnp.asarray(leaf)[None], nominal)
    result = {"cpu": cpu(), "goals": GOALS, "trim_speed_m_s": speed, "dt": DT, "grid_points": int(
        K_THETA.size * K_Q.size * K_Z.size), "grid": {"k_theta": K_THETA.tolist(), "k_q": K_Q.tolist(),
                                                      "k_z": K_Z.tolist()}}
    for name, flying in (("nominal", one), ("fleet", fleet)):
        rows = sweep(measures(flight_fleet(flying), jnp.asarray(flying.tau), speed))
        result[name] = {"vehicles": int(np.shape(flying.tau)[0]), "stable_points": len(rows),
                        "meeting_goals": sum(row["meets_goals"] for row in rows), "best": rows[:10],
                        "smallest_stable_k_theta": min((row["k_theta"] for row in rows), default=None)}
        print(name, {key: value for key, value in result[name].items() if key != "best"}, flush=True)
        print("  best", rows[:3], flush=True)
    result["seconds"] = round(time.perf_counter() - started, 1)
    RESULT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
