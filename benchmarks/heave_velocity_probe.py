"""Would heave-velocity feedback buy the default 6-DOF PD margin? A probe on the tune's own linear models.

    python benchmarks/heave_velocity_probe.py     # a few minutes on 2 cores

The fin law of the default 6-DOF tune is delta_s = k_theta theta + k_q q + k_z e_z
(`remus_jax.controllers.pd.gains_cascade`). With a DVL, the heave velocity w could join the rate term:
delta_s = k_theta theta + k_q (q + c w) + k_z e_z, that is k_w = c k_q. The rate path reads its plant output
by the state's index, so the probe gives it q + c w by a change of coordinates of each linear model
(x_q -> x_q + c x_w; theta, z and the spectrum are unchanged): the margins, the delay and the sampled
controller are the tune's own, with no new code in the loop.

For each c, on the default 6-DOF tune's margin models (the full linearisations at trim of its first 256
training vehicles and the paper set's 16 corners, `experiments.tune.fleet.sample_fleet`), the three loop gains are
moved toward the tune's hard goals (Ms <= 2, PM >= 30 deg, DM >= 0.2 s, decay >= 0.015 1/s) by the tune's own
phase one (`tuning.start.toward_the_goals`, 40 L-BFGS iterations), from the default tune's point
(benchmarks/results/tune_time.json, "nonlinear cold"). Recorded: the largest normalised goal violation, the
worst Ms, PM, DM and decay there, and the knobs. Linear models only: no simulation, no noise.
Writes benchmarks/results/heave_velocity_probe.json.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu  # noqa: E402

from experiments.cli import parser  # noqa: E402
from experiments.commands.tune import tune_config  # noqa: E402
from experiments.outputs import write_json  # noqa: E402
from experiments.tune.fleet import sample_fleet  # noqa: E402
from remus_jax.analysis.frequency import tuning_omega  # noqa: E402
from remus_jax.plants.flight_model import FLIGHT_STATES  # noqa: E402
from remus_jax.plants.judging import margin_plants  # noqa: E402
from tuning.problem import goal_function  # noqa: E402
from tuning.start import toward_the_goals  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "benchmarks" / "results" / "heave_velocity_probe.json"
RATIOS = (-1.0, -0.5, -0.2, 0.0, 0.2, 0.5, 1.0)
"""c = k_w / k_q [rad/m]: the heave velocity's weight beside the pitch rate's."""
HEAVE = FLIGHT_STATES.index(2)
"""w in the full linearisation's states."""
ITERATIONS = 40


def with_heave_in_rate(plants, ratio: float):
    """The linear models in coordinates whose rate state is q + ratio w."""
    q = int(np.asarray(plants.q).ravel()[0])
    n = plants.A.shape[-1]
    T = np.eye(n)
    T[q, HEAVE] = ratio
    T, T_inv = jnp.asarray(T, plants.A.dtype), jnp.asarray(np.linalg.inv(T), plants.A.dtype)
    return dataclasses.replace(plants, A=T @ plants.A @ T_inv, B=jnp.einsum("ij,...j->...i", T, plants.B))


def main() -> None:
    jax.config.update("jax_enable_x64", True)
    config = tune_config(parser().parse_args(["tune", "--plant", "nonlinear", "--controller", "pd"]))
    train = sample_fleet(config, config.seed, config.training_samples)
    base = train.margin_vehicles
    problem, dt, goals = config.problem, config.run.scenario.dt, config.goals_in_use
    knobs = json.loads((ROOT / "benchmarks" / "results" / "tune_time.json").read_text())["runs"]["nonlinear cold"]["knobs"]
    start = tuple(float(knobs[name]) for name in problem.names)
    rows = []
    for ratio in RATIOS:
        plants = margin_plants(with_heave_in_rate(base.plants, ratio), base.taus, dt)
        violations = jax.jit(goal_function(problem, plants, dt, goals, tuning_omega()))
        before = float(jnp.max(violations(problem.encode(start))))
        point, worst = toward_the_goals(violations, config.box, start, ITERATIONS)
        values = np.asarray(violations(problem.encode(point)))
        margins = _worst_margins(problem, plants, dt, point)
        gains = dict(zip(problem.names, point))
        rows.append({"ratio_rad_per_m": ratio, "k_w_rad_per_m_s": ratio * gains["k_q"],
                     "knobs": gains, "largest_violation_at_start": before,
                     "largest_violation": worst, "violations": values.tolist(), **margins})
        print(f"c = {ratio:+.1f} rad/m: largest violation {before:.3g} -> {worst:.3g}; worst Ms {margins['ms']:.2f}, "
              f"PM {margins['phase_margin_deg']:.1f} deg, DM {margins['delay_margin_s']:.2f} s, decay "
              f"{margins['decay_rate_per_s']:.4f} 1/s at {dict(zip(problem.names, np.round(point, 4)))}")
    write_json(RESULT, {"cpu": cpu(), "start": dict(zip(problem.names, start)), "margin_models": int(base.taus.shape[0]),
                        "iterations": ITERATIONS, "rows": rows})
    print(f"wrote {RESULT}")


def _worst_margins(problem, plants, dt: float, point) -> dict:
    from remus_jax.analysis.closed_loop import decay_rate
    from remus_jax.analysis.margins import fleet_response_margins, worst_margins
    from remus_jax.analysis.frequency import margin_omega
    from remus_jax.plants.judging import whole_steps

    cascade = problem.cascade(problem.encode(point), dt)
    worst = worst_margins(fleet_response_margins(plants.responses, cascade, dt, margin_omega(dt)))
    steps = whole_steps(plants.taus, dt)
    decay = jnp.min(jax.vmap(lambda plant: decay_rate(plant, cascade, dt, steps))(plants.plants))
    return {"ms": float(worst["ms"]), "phase_margin_deg": float(worst["phase_margin_deg"]),
            "delay_margin_s": float(worst["delay_margin_s"]), "decay_rate_per_s": float(decay)}


if __name__ == "__main__":
    main()
