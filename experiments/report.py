"""Metrics as JSON-ready numbers and as a printed table (degrees appear only here and in plots)."""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from remus_jax.analysis.disk import disk_ranges
from remus_jax.costs import SETTLE_OFFSET, SETTLE_TOLERANCE, is_stable, trajectory_costs
from remus_jax.signals import DIVERGED_PITCH
from remus_jax.analysis.metrics import sample_times, step_figures
from remus_jax.scenario import Scenario
from remus_jax.signals import Trajectory


def stability_report(trajectory: Trajectory, scenario: Scenario) -> dict:
    """Whether one run settles, by the fleets' test (`remus_jax.costs.is_stable`), and why not."""
    costs = trajectory_costs(trajectory, scenario)
    # A paced ramp is slowed by the fin's reserve: the loop may hold a command that never reached its depth.
    commanded = float(np.asarray(trajectory.z_d)[min(scenario.step_index(scenario.settle_from), len(trajectory.t) - 1)])
    arrived = abs(commanded - scenario.reference_depth) <= SETTLE_TOLERANCE
    stable = bool(is_stable(costs)) and arrived
    samples = np.stack([np.asarray(getattr(trajectory, name), float) for name in ("z", "theta", "q", "delta_s")])
    bad = int(np.sum(~np.all(np.isfinite(samples), axis=0)))
    spread, peak = float(costs.tail_spread), float(costs.peak_pitch)
    offset = float(max(abs(costs.tail_high), abs(costs.tail_low)))
    reasons = []
    if bad:
        reasons.append(f"{bad} of {samples.shape[1]} samples are not finite")
    elif not peak < DIVERGED_PITCH:
        reasons.append(f"|theta| or |q| reached {peak:.3g} (limit {DIVERGED_PITCH:g})")
    if not spread <= SETTLE_TOLERANCE:
        reasons.append(f"the depth error moves {spread:.3g} m peak-to-peak over the last part of the run "
                       f"(settled: <= {SETTLE_TOLERANCE:g} m)")
    elif not offset <= SETTLE_OFFSET:
        reasons.append(f"the depth error stays at {offset:.3g} m (settled: within {SETTLE_OFFSET:g} m)")
    if not arrived:
        reasons.append(f"the depth command had reached {commanded:.3g} of {scenario.reference_depth:g} m when the "
                       f"settling window began ({scenario.settle_from:g} s): the guidance slowed the change and it "
                       f"never arrived")
    if not reasons and not stable:
        reasons.append("a cost is not finite")
    return {"stable": stable, "non_finite_samples": bad, "tail_peak_to_peak_m": spread if math.isfinite(spread) else None,
            "why_unstable": "; ".join(reasons) or None}


def metrics_report(trajectory: Trajectory, scenario: Scenario) -> dict:
    """The run's figures (`remus_jax.analysis.metrics.step_figures`) of the paper's scenario, with depth errors
    keyed by their time in s, and the stability verdict (`stability_report`); an unstable run has no settling
    time."""
    figures = step_figures(trajectory, scenario)
    stability = stability_report(trajectory, scenario)
    settling = figures["settling_time_s"]
    return {
        **stability,
        "settling_time_s": settling if math.isfinite(settling) and stability["stable"] else None,
        "overshoot_pct": figures["overshoot_pct"],
        "peak_fin_rad": figures["peak_fin_rad"],
        "depth_error_m": {f"{time:g}": value for time, value in zip(sample_times(scenario), figures["depth_error_m"])},
        "ise_depth": figures["ise_depth"],
        "peak_depth_error_after_pitch_disturbance_m": figures["peak_depth_error_after_pitch_disturbance_m"],
    }


def disk_text(alpha: float) -> str:
    """A disk margin as what it guarantees: e.g. "alpha 0.751: fin gain 0.454 to 2.2 with +-41.2 deg at once"."""
    ranges = disk_ranges(alpha)
    high = "any larger" if math.isinf(ranges["gain_high"]) else f"{ranges['gain_high']:.3g}"
    return f"alpha {alpha:.3f}: fin gain {ranges['gain_low']:.3g} to {high} with +-{ranges['phase_deg']:.1f} deg at once"


def format_table(rows: Mapping[str, dict]) -> str:
    """A fixed-width table of several controllers' `metrics_report` entries."""
    first = next(iter(rows.values()))
    error_times = list(first["depth_error_m"])
    header = ["controller", "stable", "settle s", "overshoot %", "ISE m^2 s", "peak fin deg (3 windows)"]
    header += [f"e_z({time}) m" for time in error_times] + ["peak e_z after d, m"]
    lines = []
    for name, entry in rows.items():
        settle = entry["settling_time_s"]
        fins = "/".join(f"{math.degrees(v):.1f}" for v in entry["peak_fin_rad"])
        cells = [
            name,
            "yes" if entry["stable"] else "NO",
            "never" if settle is None else f"{settle:.1f}",
            f"{entry['overshoot_pct']:.1f}",
            f"{entry['ise_depth']:.1f}",
            fins,
        ]
        cells += [f"{entry['depth_error_m'][time]:+.4f}" for time in error_times]
        cells.append(f"{entry['peak_depth_error_after_pitch_disturbance_m']:.3f}")
        lines.append(cells)
    widths = [max(len(row[i]) for row in [header] + lines) for i in range(len(header))]
    render = lambda row: "  ".join(cell.rjust(width) for cell, width in zip(row, widths))  # noqa: E731
    return "\n".join([render(header), render(["-" * w for w in widths])] + [render(row) for row in lines])


def format_fleet_table(summaries: Mapping[str, dict]) -> str:
    """One line per controller: stability, ISE statistics, fin use and robust margins."""
    header = f"{'controller':>10}  {'stable':>6}  {'ISE mean':>9}  {'p95':>9}  {'max':>9}  {'CVaR10':>9}  " \
             f"{'fin>13.6':>8}  {'pitch |T D|':>11}  {'depth |T D|':>11}"
    lines = [header, "-" * len(header)]
    for name, s in summaries.items():
        number = lambda key: "-" if s[key] is None else f"{s[key]:.1f}"  # noqa: E731
        exceed = "-" if s["fin_limit_exceed_fraction"] is None else f"{s['fin_limit_exceed_fraction']:.3f}"
        lines.append(
            f"{name:>10}  {s['stable_fraction']:>6.3f}  {number('ise_mean'):>9}  {number('ise_p95'):>9}  "
            f"{number('ise_max'):>9}  {number('ise_cvar10'):>9}  {exceed:>8}  "
            f"{s['robust']['pitch_max_T_Delta']:>11.3f}  {s['robust']['depth_max_T_Delta']:>11.3f}"
        )
    return "\n".join(lines)
