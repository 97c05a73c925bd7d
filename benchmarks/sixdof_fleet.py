"""Validation on the truth model: depth steps over 1000 uncertain 6-DOF vehicles.

For each controller (the heave-aware H2 cascade and a PD on the pitch rate, at the values
given below or on the command line) and each depth change (1, 5 and 10 m), the paper's
uncertainty set is sampled (seed 0), every vehicle is trimmed and flown as Prestero's
6-DOF REMUS with tau = 0.4 s, the 13.6 deg fin and 30 deg pitch-command limits,
anti-windup on and no disturbances (`experiments.steps.STEP_SCENARIO` at dt = 0.05, run for
`FLEET_HORIZON` = 1200 s), and the fleet is summarised: stable fraction (`remus_jax.costs.is_stable`),
vehicles that tumble (and the first 10 unstable ones: speed factor U and trim fin), the RMS fin rate, the
peak-to-peak depth error over the last 60 s (p50, p95, max),
ISE, the fin's time at its limit, and the worst vehicle (largest tail peak-to-peak, then
largest ISE) with its own step report (settling time, overshoot, peak pitch). Beside it, the nominal
vehicle's own 1, 5 and 10 m steps (guided, `nominal_steps`), and
the closed loop's spectral radius on the nominal vehicle's 4-state model and the largest
delay it tolerates.

Each change is flown twice: ramped at `GUIDANCE_RATE` and paced by the fin's reserve
(`GUIDANCE_RESERVE`, the steps' and the 6-DOF tune's default, "guided") and as a bare step
("step", the paper's command). Before that, the steady descents each
vehicle's fin can hold (`remus_jax.plants.authority.glide_envelope`) are recorded for the fleet
and the uncertainty box's 16 corners.

    python benchmarks/sixdof_fleet.py [--heave LAM LAM_BAR K_Q] [--pd KP TAU_D GAMMA] [--tuned RESULT.json]
                                      [--samples 1000] [--out FILE]

writes benchmarks/results/sixdof_fleet.json (or FILE).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from typing import NamedTuple
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import outputs  # noqa: E402
from experiments.config import RunConfig  # noqa: E402
from experiments.controller_spec import ControllerSpec  # noqa: E402
from experiments.steps import HEAVE, RATE_PD, STEP_SCENARIO, linearised_report, step_report  # noqa: E402
from remus_jax.controllers.families import FAMILIES  # noqa: E402
from remus_jax.plants.authority import glide_envelope  # noqa: E402
from remus_jax.fleet import evaluate_fleet  # noqa: E402
from remus_jax.plants.flying import FlyingVehicle, SixDofPlant, fly  # noqa: E402
from remus_jax.plants.sixdof_loop import TUMBLE_MARK  # noqa: E402
from remus_jax.plants.depth_plane import REMUS_NOMINAL, Vehicle  # noqa: E402
from remus_jax.scenario import DEPLOYMENT, GUIDANCE_RATE, Scenario  # noqa: E402
from remus_jax.uncertainty import PAPER_UNCERTAINTY, batch_size, corner_vehicles, sample_vehicles, take  # noqa: E402

RESULT = Path(__file__).resolve().parent / "results" / "sixdof_fleet.json"
FLEET_HORIZON = 1200.0
"""Each fleet run's length [s]: the pace slows the slowest vehicles' change to a third of the guidance rate or
less, so their 10 m change takes several times the 200 s it takes at the full rate, and the nominal steps'
400 s would end some runs with the command still moving (not settled, for want of time)."""
COMMANDS = {"guided": STEP_SCENARIO.replace(horizon=FLEET_HORIZON),
            "step": STEP_SCENARIO.replace(reference_rate=None, horizon=FLEET_HORIZON),
            "noisy": STEP_SCENARIO.replace(horizon=FLEET_HORIZON, fin_rate_limit=DEPLOYMENT.fin_rate_limit,
                                           noise_depth=DEPLOYMENT.noise_depth, noise_pitch=DEPLOYMENT.noise_pitch,
                                           noise_rate=DEPLOYMENT.noise_rate)}
"""The depth change ramped at GUIDANCE_RATE and paced by the fin's reserve, the bare step, and the guided change
under the deployment's sensor noise and its 30 deg/s fin rate limit (`remus_jax.scenario.DEPLOYMENT`): there the
tail's peak-to-peak is the depth band the noise leaves, and the RMS fin rate what it costs the actuator."""


class Fleet(NamedTuple):
    """The sampled vehicles (seed 0) and the same trimmed as 6-DOF vehicles, built once per run."""

    vehicles: Vehicle
    flying: FlyingVehicle


def sample_fleet(samples: int) -> Fleet:
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), samples)
    return Fleet(vehicles, fly(vehicles, SixDofPlant(), fin_limit=STEP_SCENARIO.fin_limit))


def envelope_record(fleet: Fleet) -> dict:
    """The steady descent rates the 13.6 deg fin lets the fleet and the box's corners hold."""
    plant, limit = SixDofPlant(), STEP_SCENARIO.fin_limit
    descents = glide_envelope(fleet.flying, limit)["descent"]
    corners = glide_envelope(fly(corner_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL), plant, fin_limit=limit),
                             limit)["descent"]
    nominal = float(glide_envelope(fly(REMUS_NOMINAL, plant, fin_limit=limit), limit)["descent"][0])
    return {"guidance_rate_m_s": GUIDANCE_RATE, "nominal_descent_m_s": nominal,
            "fleet_descent_m_s": {"min": float(descents.min()), "p1": float(np.percentile(descents, 1)),
                                  "p5": float(np.percentile(descents, 5)), "p50": float(np.median(descents)),
                                  "max": float(descents.max())},
            "fleet_below": {f"{rate:g}": int((descents < rate).sum()) for rate in (GUIDANCE_RATE, 0.1, 0.2)},
            "corner_descent_m_s": corners.tolist(),
            "corners_below_guidance": int((corners < GUIDANCE_RATE).sum())}


def fleet_steps(spec: ControllerSpec, fleet: Fleet, base: Scenario, steps_m=(1.0, 5.0, 10.0)) -> dict:
    """The fleet's summary per step size, each change flown in `base` (guided or a bare step)."""
    plant, (vehicles, flying) = SixDofPlant(), fleet
    samples = batch_size(vehicles)
    results = {}
    for step in steps_m:
        scenario = base.replace(reference_depth=step)
        cascade = spec.build(REMUS_NOMINAL, scenario.dt, plant.design_model)
        started = time.perf_counter()
        costs = evaluate_fleet(flying, cascade, scenario, chunk_size=samples)
        elapsed = time.perf_counter() - started
        stable = np.asarray(costs["stable"], bool)
        spread = np.asarray(costs["tail_high"] - costs["tail_low"], float)
        tumbled = np.asarray(costs["peak_pitch"]) >= 0.99 * TUMBLE_MARK
        worst = int(np.lexsort((np.asarray(costs["ise"]), spread))[-1])
        rms_rate = np.degrees(np.sqrt(np.asarray(costs["fin_activity"], float) / scenario.horizon))
        config = RunConfig(scenario=scenario, vehicle=take(vehicles, worst), design=REMUS_NOMINAL, controller=spec,
                           plant=plant)
        results[f"{step:g} m"] = {
            "n": samples, "stable_fraction": float(stable.mean()), "unstable": int((~stable).sum()),
            "tumbled": int(tumbled.sum()),
            "tail_peak_to_peak_m": {"p50": float(np.median(spread)), "p95": float(np.percentile(spread, 95)),
                                    "max": float(spread.max())},
            "unstable_vehicles": [{"index": int(i), "U": float(np.asarray(vehicles.U)[i]),
                                   "trim_fin_deg": float(np.degrees(np.asarray(flying.inputs0)[i, 0]))}
                                  for i in np.flatnonzero(~stable)[:10]],
            "ise_mean": float(np.mean(costs["ise"])), "ise_max": float(np.max(costs["ise"])),
            "saturated_time_mean_s": float(np.mean(costs["saturated_time"])),
            "fin_rate_rms_deg_s": {"p50": float(np.median(rms_rate)), "max": float(rms_rate.max())},
            "worst_vehicle": {"index": worst, **{name: float(np.asarray(getattr(vehicles, name))[worst])
                                                 for name in ("M_q", "M_theta", "M_ds", "U")},
                              **step_report(config.simulate(), scenario)},
            "seconds": elapsed,
        }
    return results


def controller_record(spec: ControllerSpec, fleet: Fleet) -> dict:
    linear = linearised_report(RunConfig(scenario=STEP_SCENARIO), {"nominal": spec}, SixDofPlant())["nominal"]
    nominal = {}
    for step in (1.0, 5.0, 10.0):
        scenario = STEP_SCENARIO.replace(reference_depth=step)
        run = RunConfig(scenario=scenario, vehicle=REMUS_NOMINAL, design=REMUS_NOMINAL, controller=spec,
                        plant=SixDofPlant())
        nominal[f"{step:g} m"] = step_report(run.simulate(), scenario)
    return {"controller": dataclasses.asdict(spec), "nominal_steps": nominal,
            **{command: fleet_steps(spec, fleet, base) for command, base in COMMANDS.items()},
            "nominal_four_state_spectral_radius": linear["four_state_spectral_radius"],
            "nominal_four_state_largest_delay_s": linear["four_state_largest_delay_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--heave", type=float, nargs=3, default=HEAVE, metavar=("LAM", "LAM_BAR", "K_Q"))
    parser.add_argument("--pd", type=float, nargs=3, default=RATE_PD, metavar=("KP", "TAU_D", "GAMMA"))
    parser.add_argument("--tuned", type=Path, action="append", default=[], metavar="RESULT",
                        help="a tune's result.json: its tuned controller is flown too (repeatable)")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=RESULT)
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", True)
    specs = {"H2 heave": ControllerSpec.of("h2_heave", lam=args.heave[0], lam_bar=args.heave[1], k_q=args.heave[2]),
             "PD (rate)": ControllerSpec.of("pd_rate", Kp=args.pd[0], tau_d=args.pd[1], gamma=args.pd[2])}
    for path in args.tuned:
        result = json.loads(path.read_text())
        family = FAMILIES[result["controller"]]
        specs[f"{result['controller']} (tuned)"] = ControllerSpec.of(
            family.name, **{name: result[name] for name in family.knob_names if name in result})
    fleet = sample_fleet(args.samples)
    envelope = envelope_record(fleet)
    print(f"steady descent the 13.6 deg fin holds: {envelope['fleet_descent_m_s']['min']:.3g} to "
          f"{envelope['fleet_descent_m_s']['max']:.3g} m/s over the fleet (median "
          f"{envelope['fleet_descent_m_s']['p50']:.3g}); {envelope['corners_below_guidance']} of 16 corners below "
          f"the guidance's {GUIDANCE_RATE:g} m/s")
    record = {name: controller_record(spec, fleet) for name, spec in specs.items()}
    outputs.write_json(args.out, {"horizon_s": FLEET_HORIZON, "glide_envelope": envelope, **record})
    for name, entry in record.items():
        for command in COMMANDS:
            for step, r in entry[command].items():
                w = r["worst_vehicle"]
                settles = "never" if w["settling_s"] == float("inf") else f"{w['settling_s']:.1f} s"
                print(f"{name:>10} {command:>6} {step:>5}: stable {r['stable_fraction']:.3f} ({r['unstable']} "
                      f"unstable, {r['tumbled']} tumbled), tail p2p p95 {r['tail_peak_to_peak_m']['p95']:.3g} m, "
                      f"max {r['tail_peak_to_peak_m']['max']:.3g} m; RMS fin rate max "
                      f"{r['fin_rate_rms_deg_s']['max']:.3g} deg/s; worst vehicle settles in {settles}, "
                      f"overshoot {w['overshoot_pct']:.1f}%")
        print(f"{name:>10}: nominal 4-state spectral radius {entry['nominal_four_state_spectral_radius']:.5f}, "
              f"largest delay {entry['nominal_four_state_largest_delay_s']:.2f} s")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
