"""Which held-out vehicles the default 6-DOF PD holds, against the guidance's descent rate.

    python benchmarks/guidance_rate.py     # about a minute on 2 cores

The 6-DOF tune flies its 5 m depth change ramped at 0.05 m/s (`experiments.tune_config.GUIDANCE_RATE`). A vehicle that
holds no steady descent at that rate within the 13.6 deg fin cannot follow it with any controller
(`remus_jax.plants.authority.follows_guidance`): the tune counts it as not holdable. At the default 6-DOF PD
tune's point (benchmarks/results/tune_time.json, "nonlinear cold"), on the tune's held-out fleet (10,000 vehicles
of the paper's set, seed 1), in the deployment scenario ramped at each rate:
- how many vehicles are not holdable;
- of the holdable ones, how many do not settle noise-free, and how many lose their depth under the deployment
  noise (a band over 1 m in the last 60 s), with the depth band they hold;
- the speed U and the level-trim fin of the vehicles that fail, against the fleet's.
Writes benchmarks/results/guidance_rate.json.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu  # noqa: E402

from experiments.outputs import write_json  # noqa: E402
from remus_jax import DEPLOYMENT, PAPER_UNCERTAINTY, REMUS_NOMINAL, sample_vehicles  # noqa: E402
from remus_jax.controllers.pd import gains_cascade  # noqa: E402
from remus_jax.fleet import evaluate_fleet  # noqa: E402
from remus_jax.plants.flying import NonlinearPlant  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "benchmarks" / "results" / "guidance_rate.json"
RATES = (0.05, 0.04, 0.03, 0.02)
VEHICLES, SEED = 10_000, 1
LOST_BAND_M = 1.0


def spread(values: np.ndarray) -> dict | None:
    return None if values.size == 0 else {"min": float(values.min()), "max": float(values.max())}


def main() -> None:
    knobs = json.loads((ROOT / "benchmarks" / "results" / "tune_time.json").read_text())["runs"]["nonlinear cold"]["knobs"]
    cascade = gains_cascade(knobs["k_theta"], knobs["k_q"], knobs["k_z"])
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(SEED), VEHICLES)
    plant = NonlinearPlant()
    flying = plant.fly(vehicles, fin_limit=DEPLOYMENT.fin_limit)
    trim_fin = np.degrees(np.abs(np.asarray(flying.inputs0)[:, 0]))
    speed = np.asarray(vehicles.U, float)
    rows = []
    for rate in RATES:
        noisy = DEPLOYMENT.replace(reference_rate=rate)
        quiet = noisy.replace(noise_depth=0.0, noise_pitch=0.0, noise_rate=0.0)
        holdable = plant.holdable(flying, noisy)
        settles = np.asarray(evaluate_fleet(flying, cascade, quiet)["stable"], bool)
        loud = evaluate_fleet(flying, cascade, noisy)
        band = np.asarray(loud["tail_high"], float) - np.asarray(loud["tail_low"], float)
        unsettled, lost = ~settles & holdable, (band > LOST_BAND_M) & holdable
        failing = ~holdable | unsettled | lost
        rows.append({
            "reference_rate_m_s": rate,
            "not_holdable": int(np.sum(~holdable)),
            "not_holdable_that_settle_noise_free": int(np.sum(settles & ~holdable)),
            "holdable_not_settling_noise_free": int(np.sum(unsettled)),
            "holdable_losing_depth_under_noise": int(np.sum(lost)),
            "holdable_depth_band_m": {key: float(np.percentile(band[holdable], q))
                                      for key, q in (("p50", 50), ("p95", 95), ("max", 100))},
            "failing_speed_m_s": spread(speed[failing]),
            "failing_trim_fin_deg": spread(trim_fin[failing]),
        })
        print(f"{rate:g} m/s: {rows[-1]['not_holdable']} not holdable; of the holdable, "
              f"{rows[-1]['holdable_not_settling_noise_free']} do not settle noise-free and "
              f"{rows[-1]['holdable_losing_depth_under_noise']} lose their depth under noise")
    write_json(RESULT, {
        "cpu": cpu(), "point": {name: knobs[name] for name in ("k_theta", "k_q", "k_z")},
        "vehicles": VEHICLES, "seed": SEED, "fin_limit_deg": float(np.degrees(DEPLOYMENT.fin_limit)),
        "fleet_speed_m_s": spread(speed), "fleet_trim_fin_deg": {"p50": float(np.median(trim_fin)),
                                                                  "p99": float(np.percentile(trim_fin, 99)),
                                                                  "max": float(trim_fin.max())},
        "rows": rows})
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
