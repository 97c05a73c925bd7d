"""What a low-pass on the measured pitch rate buys the default 6-DOF PD, and what it costs.

    python benchmarks/rate_filter.py     # about a minute on 2 cores

The rate-fed PD's fin noise is mostly the rate gyro's (0.5 deg/s white in the deployment scenario) through
k_q. `remus-jax tune --rate-filter T_f` (and `batch --controller pd_rate --rate-filter T_f`) puts
q / (T_f s + 1) in its place (`remus_jax.controllers.pd.rate_feedback`). At the default 6-DOF PD tune's point
(read from benchmarks/results/tune_time.json, "nonlinear cold"), for each T_f:
- the margins on the nominal vehicle's full linearisation at trim (Ms, phase and delay margin);
- 1000 vehicles of the paper's set (seed 0), 6-DOF, in the deployment scenario ramped at 0.05 m/s and
  paced by the fin's reserve (`GUIDANCE_RESERVE`), as the 6-DOF tune flies it: how
  many settle noise-free, the depth band each holds over the last 60 s under the noise, the RMS applied
  fin rate, and the vehicles that lose their depth under the noise (band over 1 m) with their trim fin.
Writes benchmarks/results/rate_filter.json.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}")

import jax  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu  # noqa: E402

from remus_jax import DEPLOYMENT, PAPER_UNCERTAINTY, REMUS_NOMINAL, sample_vehicles  # noqa: E402
from remus_jax.analysis.frequency import margin_omega  # noqa: E402
from remus_jax.analysis.margins import plant_margins  # noqa: E402
from remus_jax.analysis.loop_gain import controller_responses  # noqa: E402
from remus_jax.analysis.statistics import fleet_summary  # noqa: E402
from remus_jax.controllers.pd import gains_cascade  # noqa: E402
from remus_jax.costs import LOST_BAND  # noqa: E402
from remus_jax.fleet import evaluate_fleet  # noqa: E402
from remus_jax.plants.flight_model import flight_model  # noqa: E402
from remus_jax.plants.flying import SixDofPlant, fly  # noqa: E402
from remus_jax.scenario import GUIDANCE_RATE, GUIDANCE_RESERVE  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "benchmarks" / "results" / "rate_filter.json"
TIME_CONSTANTS = (0.0, 0.05, 0.1, 0.2)
VEHICLES = 1000


def main() -> None:
    knobs = json.loads((ROOT / "benchmarks" / "results" / "tune_time.json").read_text())["runs"]["nonlinear cold"]["knobs"]
    gains = (knobs["k_theta"], knobs["k_q"], knobs["k_z"])
    noisy = DEPLOYMENT.replace(reference_rate=GUIDANCE_RATE, guidance_reserve=GUIDANCE_RESERVE)
    quiet = noisy.noise_free()
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), VEHICLES)
    flying = SixDofPlant().fly(vehicles, fin_limit=noisy.fin_limit)
    trim_fin = np.degrees(np.asarray(flying.inputs0)[:, 0])
    nominal = fly(REMUS_NOMINAL)
    model = flight_model(nominal)
    rows = []
    for time_constant in TIME_CONSTANTS:
        cascade = gains_cascade(*gains, rate_filter=time_constant, dt=noisy.dt)
        margins = plant_margins(model, nominal.tau, controller_responses(cascade, noisy.dt, margin_omega(noisy.dt)))
        calm = evaluate_fleet(flying, cascade, quiet)
        loud = evaluate_fleet(flying, cascade, noisy)
        summary = fleet_summary(loud, vehicles, noisy.fin_limit, noisy.horizon)
        band = np.asarray(loud["tail_high"], float) - np.asarray(loud["tail_low"], float)
        lost = np.flatnonzero(band > LOST_BAND)
        rows.append({
            "rate_filter_s": time_constant,
            "nominal_margins": {"ms": float(margins.ms), "phase_margin_deg": float(margins.phase_margin_deg),
                                "delay_margin_s": float(margins.delay_margin_s)},
            "settle_noise_free": int(np.sum(np.asarray(calm["stable"], bool))),
            "depth_band_m": {key: float(np.percentile(band, q)) for key, q in (("p50", 50), ("p95", 95), ("max", 100))},
            "fin_rate_rms_deg_s_p50": float(np.median(np.degrees(np.sqrt(np.asarray(loud["fin_activity"], float)
                                                                          / noisy.horizon)))),
            "noisy_summary_fin_rate": summary["fin_rate_rms_deg_s"],
            "lose_depth_under_noise": [{"index": int(i), "band_m": float(band[i]), "trim_fin_deg": float(trim_fin[i])}
                                       for i in lost],
        })
        print(f"T_f {time_constant:g} s: nominal Ms {float(margins.ms):.2f}, PM {float(margins.phase_margin_deg):.1f} "
              f"deg; {rows[-1]['settle_noise_free']} of {VEHICLES} settle noise-free; band p50 "
              f"{rows[-1]['depth_band_m']['p50']:.3f} m; fin rate p50 {rows[-1]['fin_rate_rms_deg_s_p50']:.2f} "
              f"deg/s; {lost.size} lose their depth under noise", flush=True)
    record = {"cpu": cpu(), "point": {"k_theta": gains[0], "k_q": gains[1], "k_z": gains[2]},
              "fin_limit_deg": math.degrees(noisy.fin_limit), "reference_rate_m_s": noisy.reference_rate,
              "guidance_reserve_deg": math.degrees(noisy.guidance_reserve), "vehicles": VEHICLES, "rows": rows,
              "trim_fin_deg_most": float(np.max(np.abs(trim_fin)))}
    RESULT.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
