"""Is the default 6-DOF tune's phase one at a floor? A trust-region minimax from the same start, on the same plants.

    python benchmarks/sixdof_minimax.py [--iterations 400]     # about 5 minutes a variant on 2 cores

The default 6-DOF tune's phase one (`tuning.start.toward_the_goals`) takes 3000 Adam steps on a smooth surrogate of
the goals' worst violation and stops there, still moving. Here the same problem is solved as what it is, a
minimax: min_theta max_i g_i(theta) over every goal row i of the tune's 272 margin plants, with the Ms goal
written per frequency (|S(j omega)| / bound - 1 on each plant's margin grid, so that the peak's frequency may
move) and the other goals per plant (`tuning.problem.vehicle_goal_function`). Each iteration linearises the rows
(`jax.jacfwd`) and solves min t s.t. g + J d <= t, |d_k| <= Delta, inside the box (`scipy.optimize.linprog`,
HiGHS), accepting the step where the true max falls and adapting Delta by the ratio of the fall to the
prediction (K. Madsen, "An algorithm for minimax solution of overdetermined systems of non-linear equations",
J. Inst. Maths Applics 16, 1975). It stops when Delta falls below 1e-5 (a stationary point: no step of the
linearisation lowers the max) or after `--iterations`.

Two variants, from the phase one's own start (the sweep's rate-PD point, in the recorded result.json):
- "equal": every goal row as it is, the least worst violation (what the tune reports as its violation);
- "noise held": the noise goal's rows weighted 10, so that the margins come down at the noise bound.

Writes benchmarks/results/sixdof_minimax.json (with the CPU): each variant's worst value of every goal, the
normalised violation, iterations and time, beside the recorded point's.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import linprog  # noqa: E402

from machine import cpu  # noqa: E402
from sixdof_point import ROOT, TUNED, tuned_point  # noqa: E402

from experiments import outputs  # noqa: E402
from remus_jax.analysis.frequency import margin_omega  # noqa: E402
from remus_jax.analysis.loop_gain import controller_responses, response_loop_gain  # noqa: E402
from tuning.goals import GOAL, goal_values  # noqa: E402
from tuning.problem import vehicle_goal_function  # noqa: E402

RESULT = ROOT / "benchmarks" / "results" / "sixdof_minimax.json"
NEAR = 0.15
"""Rows within this of the current max enter the linear programme (the others cannot bind inside the region)."""


def goal_rows(problem, plants, dt: float, goals, weights: dict):
    """theta -> every goal row: Ms per plant and frequency, the other goals per plant, each times its weight."""
    others = goals.replace(ms=None)
    rest = vehicle_goal_function(problem, plants, dt, others)
    omega = margin_omega(dt)
    scale = jnp.asarray([weights.get(name, 1.0) for name in others.active])[:, None]

    def rows(theta):
        responses = controller_responses(problem.cascade(theta, dt), dt, omega)
        loop = jax.vmap(lambda response: response_loop_gain(response, responses))(plants.responses)
        peaks = (1.0 / jnp.abs(1.0 + loop) / goals.ms - 1.0) * weights.get("ms", 1.0)
        return jnp.concatenate([peaks.ravel(), (rest(theta) * scale).ravel()])

    return rows


def minimax(rows, box, start, iterations: int):
    """Madsen's trust-region minimax from `start` (natural values): (theta, history, iterations, seconds)."""
    value, jacobian = jax.jit(rows), jax.jit(jax.jacfwd(rows))
    low, high = np.asarray(box.encode(box.lower)), np.asarray(box.encode(box.upper))
    theta = np.asarray(box.encode(start), float)
    g = np.asarray(value(theta))
    worst, delta, history = float(g.max()), 0.05, []
    started = time.perf_counter()
    for iteration in range(iterations):
        near = g > worst - NEAR
        matrix = np.asarray(jacobian(theta))[near]
        cost = np.zeros(theta.size + 1)
        cost[-1] = 1.0
        bounds = [(max(-delta, lo - x), min(delta, hi - x)) for x, lo, hi in zip(theta, low, high)] + [(None, None)]
        step = linprog(cost, A_ub=np.hstack([matrix, -np.ones((matrix.shape[0], 1))]), b_ub=-g[near],
                       bounds=bounds, method="highs").x
        predicted = worst - step[-1]
        trial = theta + step[:-1]
        g_trial = np.asarray(value(trial))
        trial_worst = float(g_trial.max()) if np.all(np.isfinite(g_trial)) else np.inf
        ratio = (worst - trial_worst) / predicted if predicted > 0 else -1.0
        if ratio > 0.01:
            theta, g, worst = trial, g_trial, trial_worst
        delta = delta * 0.5 if ratio < 0.25 else min(2.0 * delta, 0.5) if ratio > 0.75 else delta
        if iteration % 10 == 0:
            history.append({"iteration": iteration, "worst_row": worst, "delta": delta,
                            "seconds": time.perf_counter() - started})
        if delta < 1e-5:
            break
    return theta, history, iteration + 1, time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=400)
    parser.add_argument("--out", type=Path, default=RESULT)
    args = parser.parse_args()
    tuned, config, recorded, plants = tuned_point()
    problem, dt, goals, box = config.problem, config.run.scenario.dt, config.goals_in_use, config.box
    start = tuple(tuned["start"]["toward_the_goals"]["from"])
    check = jax.jit(vehicle_goal_function(problem, plants, dt, goals))

    def judged(point) -> dict:
        violations = np.asarray(check(problem.encode(point))).max(axis=1)
        values = goal_values(violations, goals)
        return {"largest_violation": float(violations.max()),
                "worst": {name: values[name] for name in goals.active},
                "met": {name: bool(GOAL[name].met(values[name], getattr(goals, name))) for name in goals.active}}

    record = {"cpu": cpu(), "tuned": str(TUNED.relative_to(ROOT)), "controller": tuned["controller"],
              "plants": int(np.shape(plants.taus)[0]), "goals": {name: getattr(goals, name) for name in goals.active},
              "start": {"point": dict(zip(problem.names, start)), **judged(start)},
              "recorded_phase_one": {"point": tuned["start"]["params"], **judged(tuple(tuned["start"]["params"]))},
              "recorded_tuned": {"point": dict(zip(problem.names, recorded)), **judged(recorded)}, "variants": {}}
    for name, weights in (("equal", {}), ("noise held", {"noise_fin_rate_deg_s": 10.0})):
        theta, history, iterations, seconds = minimax(goal_rows(problem, plants, dt, goals, weights), box, start,
                                                      args.iterations)
        point = tuple(float(v) for v in box.decode(theta))
        record["variants"][name] = {"weights": weights, "iterations": iterations, "seconds": seconds,
                                    "stationary": bool(history and iterations < args.iterations),
                                    "point": dict(zip(problem.names, point)), **judged(point), "history": history}
        print(name, iterations, f"{seconds:.0f} s", record["variants"][name]["worst"], flush=True)
    outputs.write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
