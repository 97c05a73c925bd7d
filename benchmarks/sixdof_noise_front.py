"""The 6-DOF dynamic controller's margins against the noise bound: a front of the phase one over `noise_fin_rate_deg_s`.

    python benchmarks/sixdof_noise_front.py [--bounds 20 25] [--steps 1500]     # about 3 minutes a bound on 2 cores

From the default 6-DOF tune's point (benchmarks/results/tuning/sixdof-dynamic/result.json), the phase one
(`tuning.start.toward_the_goals`, the tune's own start) runs again toward the default 6-DOF goals (Ms <= 2.2,
PM >= 27 deg, DM >= 0.2 s, the decay floor) with the noise's RMS fin rate bounded at each of `--bounds` instead of
17 deg/s, on the tune's 272 margin plants. For each bound: the point it reached, and its worst Ms, PM, DM, decay
rate and the noise's RMS fin rate and fin deflection there (`remus_jax.plants.judging.MarginPlants.margins`). Only the
linearised loops are judged; flying a point (`benchmarks/sixdof_noise_holds.py --tuned`) says what it costs.

Writes benchmarks/results/sixdof_noise_front.json (with the CPU).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine import cpu  # noqa: E402

from sixdof_point import ROOT, TUNED, tuned_point  # noqa: E402

from experiments import outputs  # noqa: E402
from remus_jax.analysis.margins import worst_margins  # noqa: E402
from tuning.problem import vehicle_goal_function  # noqa: E402
from tuning.start import toward_the_goals  # noqa: E402

RESULT = ROOT / "benchmarks" / "results" / "sixdof_noise_front.json"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bounds", type=float, nargs="+", default=[20.0, 25.0])
    parser.add_argument("--steps", type=int, default=1500, help="the phase one's Adam steps at most, per bound")
    parser.add_argument("--out", type=Path, default=RESULT)
    args = parser.parse_args()
    tuned, config, start, plants = tuned_point()
    problem, dt = config.problem, config.run.scenario.dt
    record = {"cpu": cpu(), "tuned": str(TUNED.relative_to(ROOT)), "controller": tuned["controller"],
              "steps": args.steps, "front": []}

    def worst(point) -> dict:
        margins = plants.margins(problem.cascade(problem.encode(point), dt), dt)
        return {name: float(value) for name, value in worst_margins(margins).items()}

    record["start"] = {"point": dict(zip(problem.names, start)), "worst": worst(start)}
    for bound in args.bounds:
        goals = config.goals_in_use.replace(noise_fin_rate_deg_s=bound)
        started = time.perf_counter()
        point, violation = toward_the_goals(vehicle_goal_function(problem, plants, dt, goals), config.box, start,
                                            goals.slack, max_iterations=args.steps,
                                            cheap=vehicle_goal_function(problem, plants, dt, goals.without("decay")))
        entry = {"noise_bound_deg_s": bound, "largest_violation": violation, "point": dict(zip(problem.names, point)),
                 "worst": worst(point), "wall_s": time.perf_counter() - started}
        record["front"].append(entry)
        print(f"noise <= {bound:g} deg/s: largest violation {violation:.3g}; worst Ms {entry['worst']['ms']:.3f}, "
              f"PM {entry['worst']['phase_margin_deg']:.2f} deg, DM {entry['worst']['delay_margin_s']:.3f} s, noise "
              f"{entry['worst']['noise_fin_rate_deg_s']:.2f} deg/s and {entry['worst']['noise_fin_deg']:.2f} deg "
              f"({entry['wall_s']:.0f} s)")
        outputs.write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
