"""How the default 6-DOF tune's held-out vehicles lose their depth under the noise: each one flown again, with and
without the deployment's sensor noise.

    python benchmarks/sixdof_lost.py     # about a minute on 2 cores

The vehicles are those the recorded tune counts as losing their depth (`held_out.losing_depth.first_indices` of
benchmarks/results/tuning/sixdof-dynamic/result.json), drawn again from the tune's own held-out fleet (seed 1) and
flown with its point in its scenario (the deployment's, guided and paced). For each: its speed (a fraction of the nominal), level trim fin and
the reserve the fin has left beyond it, and for the noisy and the noise-free run the depth command and the depth at
the end, the mean pitch, commanded fin and applied fin over the last 100 s, and the fraction of that time at the fin
limit.

Writes benchmarks/results/sixdof_lost.json (with the CPU).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from machine import cpu  # noqa: E402
from sixdof_point import ROOT, TUNED, tuned_point  # noqa: E402

from experiments import outputs  # noqa: E402
from experiments.tune.fleet import sample_fleet  # noqa: E402
from remus_jax.analysis.metrics import SATURATED  # noqa: E402
from remus_jax.uncertainty import take  # noqa: E402

RESULT = ROOT / "benchmarks" / "results" / "sixdof_lost.json"
TAIL = 100.0
"""The last seconds of each run summarised [s]."""


def flight(run, vehicle, cascade) -> dict:
    """The end of one run: where the command and the vehicle are, and how it flies over its last `TAIL` s."""
    trajectory = run.simulate(vehicle, cascade)
    t = np.asarray(trajectory.t)
    tail = t >= t[-1] - TAIL
    fin = np.asarray(trajectory.delta_s)[tail]
    return {"depth_command_end_m": float(np.asarray(trajectory.z_d)[-1]), "depth_end_m": float(np.asarray(trajectory.z)[-1]),
            "pitch_mean_deg": math.degrees(float(np.mean(np.asarray(trajectory.theta)[tail]))),
            "fin_command_mean_deg": math.degrees(float(np.mean(np.asarray(trajectory.delta_s_cmd)[tail]))),
            "fin_mean_deg": math.degrees(float(np.mean(fin))),
            "at_limit_fraction": float(np.mean(np.abs(fin) >= SATURATED * run.scenario.fin_limit))}


def main() -> None:
    tuned, config, point, _ = tuned_point()
    lost = tuned["held_out"]["losing_depth"]["first_indices"]
    held = sample_fleet(config, config.held_out_seed, config.held_out_samples)
    problem, scenario = config.problem, config.run.scenario
    cascade = problem.cascade(problem.encode(point), scenario.dt)
    limit = math.degrees(scenario.fin_limit)
    vehicles = []
    for index in lost:
        vehicle, flown = take(held.vehicles, index), take(held.simulated, index)
        trim = math.degrees(float(np.asarray(flown.inputs0)[0]))
        run = dataclasses.replace(config.run, vehicle=vehicle)
        entry = {"index": int(index), "U_of_nominal": float(vehicle.U), "level_trim_fin_deg": trim,
                 "fin_reserve_deg": limit - abs(trim)}
        for name, chosen in (("noisy", scenario), ("noise_free", scenario.noise_free())):
            entry[name] = flight(dataclasses.replace(run, scenario=chosen), vehicle, cascade)
        vehicles.append(entry)
        print(index, f"U {entry['U_of_nominal']:.3f} of nominal, reserve {entry['fin_reserve_deg']:.2f} deg: noisy ends at "
              f"{entry['noisy']['depth_end_m']:.1f} m (pitch {entry['noisy']['pitch_mean_deg']:.1f} deg, "
              f"{entry['noisy']['at_limit_fraction']:.0%} at the limit), noise-free at "
              f"{entry['noise_free']['depth_end_m']:.2f} m", flush=True)
    record = {"cpu": cpu(), "tuned": str(TUNED.relative_to(ROOT)), "controller": tuned["controller"],
              "fin_limit_deg": limit, "horizon_s": scenario.horizon, "tail_s": TAIL, "vehicles": vehicles}
    outputs.write_json(RESULT, record)
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
