"""Which vehicles a tuned 6-DOF dynamic controller loses under the deployment's sensor noise, and why.

    python benchmarks/sixdof_noise_holds.py [--tuned RESULT.json ...]     # about a minute a point on 2 cores

The default 6-DOF tune (`remus-jax tune --plant nonlinear`) reports the held-out vehicles that settle noise-free
but lose their depth under the noise (a band over 1 m over the last 60 s; `losing_depth` in its result.json).
This flies a tuned point (a result.json, or any JSON file with "controller" and its knobs; by default the
default tune's, benchmarks/results/tuning/sixdof-dynamic/result.json, and the order-4 point tuned on the margins
alone, benchmarks/results/sixdof-margins-only/dynamic4/point.json) in the tune's own
deployment scenario (ramped at 0.05 m/s, paced by the fin's reserve) on two sets of the tune's held-out vehicles
(its held-out seed):
- the first 1000 (a plain sample of the paper's set);
- the slowest: every held-out vehicle with its speed factor U below 0.92 among the first 3000, where the
  vehicles that lose their depth are (each trimmed within about 1.3 deg of the 13.6 deg fin limit).

Each set is flown four ways: as tuned; with the filter's states held while the fin falls short of its command
(`dynamic_cascade(..., hold_filter=True)`, conditional integration); noise-free; and with the depth gain g_z
scaled by 1.2 and 1.4 (a stiffer depth loop, the rest unchanged). For each: how many lose their depth, the band
(p50, max), and the mean time at the fin limit. Beside them, each variant's worst Ms and the noise's RMS fin and
fin rate on the tune's 272 margin plants (`remus_jax.plants.judging.MarginPlants.margins`), so the trade is in one table.

Writes benchmarks/results/sixdof_noise_holds.json (with the CPU).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from machine import cpu  # noqa: E402

from experiments import outputs  # noqa: E402
from experiments.cli import parser as cli_parser  # noqa: E402
from experiments.commands.tune import tune_config  # noqa: E402
from experiments.tune.fleet import sample_fleet  # noqa: E402
from remus_jax.analysis.margins import worst_margins  # noqa: E402
from remus_jax.controllers.dynamic import ORDERS, dynamic_cascade, knob_names  # noqa: E402
from remus_jax.costs import LOST_BAND  # noqa: E402
from remus_jax.controllers.families import FAMILIES  # noqa: E402
from remus_jax.fleet import evaluate_fleet  # noqa: E402
from remus_jax.uncertainty import sample_vehicles, take  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TUNED = (ROOT / "benchmarks" / "results" / "tuning" / "sixdof-dynamic" / "result.json",
         ROOT / "benchmarks" / "results" / "sixdof-margins-only" / "dynamic4" / "point.json")
RESULT = ROOT / "benchmarks" / "results" / "sixdof_noise_holds.json"
SLOW_U = 0.92
"""The slowest vehicles: speed factor U below this."""
SLOW_AMONG = 3000
"""...among the first this many held-out vehicles."""


def shown_path(path: Path) -> str:
    """`path` from the repository's root where it is inside it."""
    path = path.resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def flown(simulated, cascade, scenario) -> dict:
    costs = evaluate_fleet(simulated, cascade, scenario)
    band = np.asarray(costs["tail_high"]) - np.asarray(costs["tail_low"])
    return {"n": int(band.size), "lost": int(np.sum(band > LOST_BAND)),
            "band_m": {"p50": float(np.median(band)), "max": float(np.max(band))},
            "saturated_mean_s": float(np.mean(np.asarray(costs["saturated_time"])))}


def point_record(path: Path) -> dict:
    """One tuned point's flights and margins (see the module notes)."""
    result = json.loads(path.read_text())
    family = FAMILIES[result["controller"]]
    order = next(n for n in ORDERS if knob_names(n) == family.knob_names)
    point = [float(result[name]) for name in family.knob_names]
    config = tune_config(cli_parser().parse_args(["tune", "--plant", "nonlinear", "--controller", family.name]))
    scenario = config.run.scenario
    vehicles = sample_vehicles(config.run.uncertainty_set, config.run.vehicle, jax.random.key(config.held_out_seed),
                               SLOW_AMONG)
    slow = np.flatnonzero(np.asarray(vehicles.U) < SLOW_U * float(config.run.vehicle.U))
    sets = {"first 1000": config.run.simulated(take(vehicles, np.arange(1000))),
            f"U < {SLOW_U:g} of nominal": config.run.simulated(take(vehicles, slow))}
    plants = sample_fleet(config, config.seed, config.training_samples).margin_vehicles
    g_z = family.knob_names.index("g_z")

    def scaled(factor: float) -> list[float]:
        return [value * factor if i == g_z else value for i, value in enumerate(point)]

    variants = {
        "as tuned": (dynamic_cascade(point, order, scenario.dt), scenario),
        "filter held while the fin falls short": (dynamic_cascade(point, order, scenario.dt, hold_filter=True),
                                                  scenario),
        "noise-free": (dynamic_cascade(point, order, scenario.dt), scenario.noise_free()),
        "g_z x 1.2": (dynamic_cascade(scaled(1.2), order, scenario.dt), scenario),
        "g_z x 1.4": (dynamic_cascade(scaled(1.4), order, scenario.dt), scenario),
    }
    record = {"controller": family.name, "point": dict(zip(family.knob_names, point)),
              "slow_vehicles": {"count": int(slow.size), "indices": slow.tolist()}, "variants": {}}
    print(shown_path(path))
    for name, (cascade, run_scenario) in variants.items():
        worst = worst_margins(plants.margins(cascade, scenario.dt))
        entry = {"margin_plants": {name: float(value) for name, value in worst.items()}}
        for label, simulated in sets.items():
            entry[label] = flown(simulated, cascade, run_scenario)
        record["variants"][name] = entry
        print(f"{name:>38}: Ms {entry['margin_plants']['ms']:.2f}, noise fin "
              f"{entry['margin_plants']['noise_fin_deg']:.2f} deg; lost "
              + ", ".join(f"{entry[label]['lost']} of {entry[label]['n']} ({label})" for label in sets))
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tuned", type=Path, action="append", metavar="RESULT",
                        help="a tune's result.json or a point's JSON (repeatable; default: the two of the notes)")
    parser.add_argument("--out", type=Path, default=RESULT)
    args = parser.parse_args()
    started = time.perf_counter()
    record = {"cpu": cpu(), "points": {shown_path(path): point_record(path) for path in args.tuned or TUNED}}
    record["wall_s"] = time.perf_counter() - started
    outputs.write_json(args.out, record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
