"""Which held-out vehicles the default 6-DOF PD holds, against the guidance: its rate, fixed or paced by the fin.

    python benchmarks/guidance_rate.py     # about 4 minutes on 2 cores

The 6-DOF tune flies its 5 m depth change ramped at 0.05 m/s (`remus_jax.scenario.GUIDANCE_RATE`), paced by
the fin's reserve (`GUIDANCE_RESERVE`, `Scenario.guidance_reserve`): the ramp slows where a vehicle's low-passed
fin comes within 2 deg of the 13.6 deg limit. At a fixed rate, a vehicle that holds no steady descent at that
rate within the fin cannot follow it with any controller (`remus_jax.plants.authority.follows_guidance`); the
tune counts it as not holdable. At the default 6-DOF PD tune's point (benchmarks/results/tune_time.json,
"nonlinear cold"), on the tune's held-out fleet (10,000 vehicles of the paper's set, seed 1), in the
deployment scenario ramped at each rate, fixed and paced:
- how many vehicles are not holdable;
- of the holdable ones, how many do not settle noise-free, and how many lose their depth under the deployment
  noise (a band over 1 m in the last 60 s), with the depth band they hold;
- the speed U and the level-trim fin of the vehicles that fail, against the fleet's;
- paced: how long the command takes to reach 5 m (noise-free), over the vehicles it slows, and for each
  vehicle lost under the noise, its depth band with the deployment's sensor offsets taken out, with a wider
  reserve and with the measured rate low-passed;
- paced, at the default point and at stiffer ones (`STIFFER`): the worst held-out classical margins on the
  vehicles' full linearisations at trim, and the vehicles that do not settle or lose their depth.
Writes benchmarks/results/guidance_rate.json.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu  # noqa: E402

from experiments.outputs import write_json  # noqa: E402
from remus_jax import DEPLOYMENT, PAPER_UNCERTAINTY, REMUS_NOMINAL, sample_vehicles  # noqa: E402
from experiments.batch import margin_count  # noqa: E402
from remus_jax.chunks import in_chunks  # noqa: E402
from remus_jax.costs import LOST_BAND  # noqa: E402
from remus_jax.controllers.pd import gains_cascade  # noqa: E402
from remus_jax.fleet import evaluate_fleet, fleet_delay_line  # noqa: E402
from remus_jax.plants.flying import SixDofPlant  # noqa: E402
from remus_jax.scenario import GUIDANCE_RESERVE  # noqa: E402
from remus_jax.simulate import rollout  # noqa: E402
from remus_jax.uncertainty import take  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "benchmarks" / "results" / "guidance_rate.json"
GUIDES = ((0.05, None), (0.04, None), (0.03, None), (0.02, None), (0.05, GUIDANCE_RESERVE))
"""(rate m/s, fin reserve rad or None for a fixed rate) of each row."""
STIFFER = ((0.15, 1.05, 0.08), (0.2, 1.05, 0.08), (0.2, 1.05, 0.1))
"""(k_theta, k_q, k_z) of stiffer pitch and depth loops than the default point's, flown with the paced guidance
to see what holding the vehicles it loses under the noise costs in margin."""
VEHICLES, SEED = 10_000, 1


@dataclasses.dataclass(frozen=True)
class Reached:
    """A `remus_jax.simulate.Fold`: the first time [s] the depth command reaches `depth` (inf: never)."""

    depth: float

    def init(self, dtype):
        return jnp.full((), jnp.inf, dtype)

    def update(self, first, sample, t):
        return jnp.where(jnp.isinf(first) & (jnp.abs(sample.z_d) >= abs(self.depth)), t, first)


def reach_times(flying, cascade, scenario) -> np.ndarray:
    """When each vehicle's command reaches the scenario's depth, by the `lax.scan` rollout (the kernel folds only
    the costs)."""
    delay, fold = fleet_delay_line(flying, scenario), Reached(scenario.reference_depth)
    run = jax.jit(jax.vmap(lambda vehicle: rollout(vehicle, cascade, scenario, delay, fold)))
    return np.asarray(in_chunks(run, flying), float)


def spread(values: np.ndarray) -> dict | None:
    return None if values.size == 0 else {"min": float(values.min()), "max": float(values.max())}


def paced_reach(flying, cascade, scenario, trim_fin: np.ndarray) -> dict:
    """When the paced command reaches its depth: the fixed ramp's time for a vehicle it does not slow, later for
    one it does. Flown for the vehicles trimmed past 9 deg of fin (the others never come within the reserve)."""
    fixed_s = abs(scenario.reference_depth) / scenario.reference_rate
    some = np.flatnonzero(trim_fin > 9.0)
    times = reach_times(jax.tree_util.tree_map(lambda leaf: leaf[some] if np.ndim(leaf) else leaf, flying),
                        cascade, scenario)
    slowed = times > fixed_s + 1.0
    return {"fixed_ramp_s": fixed_s, "flown": int(some.size), "slowed": int(slowed.sum()),
            "never": int(np.sum(~np.isfinite(times))),
            "slowed_s": {key: float(np.percentile(times[slowed], q)) for key, q in (("p50", 50), ("p95", 95),
                                                                                   ("max", 100))}
            if slowed.any() else None,
            "slowed_trim_fin_deg": spread(trim_fin[some][slowed])}


LOST_FILTERS = (0.05, 0.1, 0.2, 0.4)
"""Time constants [s] of the low-pass on the measured pitch rate tried on the vehicles lost under the noise."""
LOST_RESERVE = math.radians(3.0)
"""A wider fin reserve tried on them."""


def lost_causes(flying, gains, noisy, lost: np.ndarray) -> list[dict]:
    """For each vehicle lost under the noise: its depth band [m] in the same noisy run with the deployment's
    sensor offsets (the 5 deg pitch offset at 200 s, the 0.5 m depth offset at 400 s) each taken out, and both;
    with the ramp paced by a wider reserve (`LOST_RESERVE`); and with the measured rate low-passed
    (`LOST_FILTERS`)."""
    plain = gains_cascade(*gains)
    variants = {"as_deployed": (plain, noisy), "no_pitch_offset": (plain, noisy.replace(pitch_disturbance=0.0)),
                "no_depth_offset": (plain, noisy.replace(depth_disturbance=0.0)),
                "no_offsets": (plain, noisy.replace(pitch_disturbance=0.0, depth_disturbance=0.0)),
                f"reserve_{math.degrees(LOST_RESERVE):g}_deg": (plain, noisy.replace(guidance_reserve=LOST_RESERVE))}
    variants |= {f"rate_filter_{time_constant:g}_s": (gains_cascade(*gains, rate_filter=time_constant, dt=noisy.dt),
                                                       noisy) for time_constant in LOST_FILTERS}
    some = jax.tree_util.tree_map(lambda leaf: leaf[lost] if np.ndim(leaf) else leaf, flying)
    bands = {}
    for name, (cascade, scenario) in variants.items():
        costs = evaluate_fleet(some, cascade, scenario)
        bands[name] = np.asarray(costs["tail_high"], float) - np.asarray(costs["tail_low"], float)
    return [{"index": int(index), **{f"band_m_{name}": float(band[i]) for name, band in bands.items()}}
            for i, index in enumerate(lost)]


def flown(flying, cascade, noisy) -> tuple[np.ndarray, np.ndarray]:
    """Per vehicle: whether it settles noise-free, and the depth band [m] it holds over the last 60 s under the
    noise."""
    settles = np.asarray(evaluate_fleet(flying, cascade, noisy.noise_free())["stable"], bool)
    loud = evaluate_fleet(flying, cascade, noisy)
    return settles, np.asarray(loud["tail_high"], float) - np.asarray(loud["tail_low"], float)


def band_spread(band: np.ndarray, holdable: np.ndarray) -> dict:
    """p50, p95 and max of the depth band over the holdable vehicles."""
    return {key: float(np.percentile(band[holdable], q)) for key, q in (("p50", 50), ("p95", 95), ("max", 100))}


def point_row(gains, vehicles, flying, plant, noisy, runs=None) -> dict:
    """One point flown with the paced guidance: its worst classical margins over the held-out fleet's margin
    models (the tune's held-out goals: the first `margin_count` vehicles' full linearisations at trim), and how
    many holdable vehicles do not settle noise-free or lose their depth under the noise (`runs`: its `flown`
    result where already flown)."""
    cascade = gains_cascade(*gains)
    holdable = plant.holdable(flying, noisy)
    chosen = np.arange(margin_count(vehicles, plant))
    margins = plant.margins(take(flying, chosen), cascade, noisy.dt)
    judged = holdable[chosen]
    settles, band = flown(flying, cascade, noisy) if runs is None else runs
    return {"k_theta": gains[0], "k_q": gains[1], "k_z": gains[2],
            "worst_ms": float(np.max(np.asarray(margins.ms)[judged])),
            "worst_phase_margin_deg": float(np.min(np.asarray(margins.phase_margin_deg)[judged])),
            "worst_delay_margin_s": float(np.min(np.asarray(margins.delay_margin_s)[judged])),
            "margin_vehicles": int(judged.sum()),
            "holdable_not_settling_noise_free": int(np.sum(~settles & holdable)),
            "holdable_losing_depth_under_noise": int(np.sum((band > LOST_BAND) & holdable)),
            "holdable_depth_band_m": band_spread(band, holdable)}


def main() -> None:
    knobs = json.loads((ROOT / "benchmarks" / "results" / "tune_time.json").read_text())["runs"]["nonlinear cold"]["knobs"]
    gains = (knobs["k_theta"], knobs["k_q"], knobs["k_z"])
    cascade = gains_cascade(*gains)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(SEED), VEHICLES)
    plant = SixDofPlant()
    flying = plant.fly(vehicles, fin_limit=DEPLOYMENT.fin_limit)
    trim_fin = np.degrees(np.abs(np.asarray(flying.inputs0)[:, 0]))
    speed = np.asarray(vehicles.U, float)
    rows, paced = [], None
    for rate, reserve in GUIDES:
        noisy = DEPLOYMENT.replace(reference_rate=rate, guidance_reserve=reserve)
        holdable = plant.holdable(flying, noisy)
        settles, band = runs = flown(flying, cascade, noisy)
        unsettled, lost = ~settles & holdable, (band > LOST_BAND) & holdable
        failing = ~holdable | unsettled | lost
        rows.append({
            "reference_rate_m_s": rate,
            "guidance_reserve_deg": None if reserve is None else float(np.degrees(reserve)),
            "not_holdable": int(np.sum(~holdable)),
            "not_holdable_that_settle_noise_free": int(np.sum(settles & ~holdable)),
            "holdable_not_settling_noise_free": int(np.sum(unsettled)),
            "holdable_losing_depth_under_noise": int(np.sum(lost)),
            "holdable_depth_band_m": band_spread(band, holdable),
            "failing_speed_m_s": spread(speed[failing]),
            "failing_trim_fin_deg": spread(trim_fin[failing]),
        })
        if reserve is not None:
            paced = noisy, runs
            rows[-1]["reach_s"] = paced_reach(flying, cascade, noisy.noise_free(), trim_fin)
            rows[-1]["lost_under_noise"] = lost_causes(flying, gains, noisy, np.flatnonzero(lost))
        print(f"{rate:g} m/s {'paced' if reserve else 'fixed'}: {rows[-1]['not_holdable']} not holdable; of the holdable, "
              f"{rows[-1]['holdable_not_settling_noise_free']} do not settle noise-free and "
              f"{rows[-1]['holdable_losing_depth_under_noise']} lose their depth under noise")
    scenario, runs = paced
    points = [point_row(gains, vehicles, flying, plant, scenario, runs),
              *(point_row(stiffer, vehicles, flying, plant, scenario) for stiffer in STIFFER)]
    for row in points:
        print(f"({row['k_theta']:.4g}, {row['k_q']:.4g}, {row['k_z']:.4g}) paced: worst held-out Ms {row['worst_ms']:.2f}, "
              f"PM {row['worst_phase_margin_deg']:.1f} deg, DM {row['worst_delay_margin_s']:.3f} s; "
              f"{row['holdable_not_settling_noise_free']} do not settle noise-free, "
              f"{row['holdable_losing_depth_under_noise']} lose their depth under noise")
    write_json(RESULT, {
        "cpu": cpu(), "point": {name: knobs[name] for name in ("k_theta", "k_q", "k_z")},
        "vehicles": VEHICLES, "seed": SEED, "fin_limit_deg": float(np.degrees(DEPLOYMENT.fin_limit)),
        "fleet_speed_m_s": spread(speed), "fleet_trim_fin_deg": {"p50": float(np.median(trim_fin)),
                                                                  "p99": float(np.percentile(trim_fin, 99)),
                                                                  "max": float(trim_fin.max())},
        "rows": rows, "points_paced": points})
    print(f"wrote {RESULT}")


if __name__ == "__main__":
    main()
