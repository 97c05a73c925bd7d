"""`remus-jax tune --front`: the trade-off between robustness and performance, not just a point.

The Ms goal is swept over `MS_LEVELS`; at each level the tuner runs with every other
goal as configured, warm-started from the previous level's answer (the levels run one
after another: each is a constrained search of its own, so they cannot share one
batch). One more run with every goal off gives the unconstrained optimum. Each row
holds the held-out performance (ISE mean), fin activity, time at the fin limit, the
pitch-noise-to-fin gain and the achieved worst Ms; front.png draws them against Ms
with the paper's values, the PD baseline and the unconstrained optimum marked, so an
engineer can pick the knee. Every level's own run folder (result.json, report.md, ...)
is kept under `levels/`.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

from experiments import outputs, plots, viewer
from experiments.tune import plots as tune_plots
from experiments.tune.pipeline import tune
from experiments.tune.config import TuneConfig
from tuning.goals import GOAL_NAMES

MS_LEVELS = (1.3, 1.5, 1.75, 2.0, 2.5, 3.0)
"""The Ms bounds of the front."""
COLUMNS = ("ms_bound", "feasible", "knobs", "held_out_ms", "held_out_ise_mean", "held_out_fin_activity_mean",
           "held_out_saturated_time_mean_s", "held_out_noise_to_fin_pitch", "held_out_phase_margin_deg",
           "held_out_delay_margin_s", "held_out_holdable_stable_fraction")


def _row(bound, result: dict, names) -> dict:
    held = result["held_out"]
    return {
        "ms_bound": bound,
        "feasible": result["feasible"],
        "knobs": " ".join(f"{name}={result[name]:.4g}" for name in names),
        "held_out_ms": held["margins"]["ms"],
        "held_out_ise_mean": held["ise_mean"],
        "held_out_fin_activity_mean": held["fin_activity_mean"],
        "held_out_saturated_time_mean_s": held["saturated_time_mean_s"],
        "held_out_noise_to_fin_pitch": held["margins"]["noise_to_fin_pitch"],
        "held_out_phase_margin_deg": held["margins"]["phase_margin_deg"],
        "held_out_delay_margin_s": held["margins"]["delay_margin_s"],
        "held_out_holdable_stable_fraction": held["holdable_stable_fraction"],
    }


def _reference(summary: dict, label: str) -> dict:
    return {"label": label, "held_out_ms": summary["margins"]["ms"], "held_out_ise_mean": summary["ise_mean"],
            "held_out_fin_activity_mean": summary["fin_activity_mean"],
            "held_out_saturated_time_mean_s": summary["saturated_time_mean_s"],
            "held_out_noise_to_fin_pitch": summary["margins"]["noise_to_fin_pitch"]}


def plot_front(out: str | Path) -> None:
    """front.png from the folder's front.json."""
    record = json.loads((Path(out) / "front.json").read_text())
    figure = tune_plots.front_figure(record["rows"], record["references"],
                                f"{record['controller'].upper()} front over the Ms goal "
                                f"({record.get('scenario', 'deployment')} scenario, held-out fleet)")
    outputs.write_figure(Path(out) / "front.png", figure)
    plots.close(figure)


def run_front(out: str | Path, config: TuneConfig, *, levels=MS_LEVELS, recording: viewer.Recording | None = None,
              on_level: Callable[[dict], None] | None = None, overwrite: bool = False) -> dict:
    """Tune at every Ms level and once unconstrained; write front.csv, front.json and front.png (`overwrite`:
    over an earlier front's files)."""
    out = outputs.ensure_dir(out)
    names = list(config.problem.names)
    rows, start = [], config.start
    result = None
    for index, bound in enumerate(levels):
        level = dataclasses.replace(config, goals=config.goals.replace(ms=bound), start=start)
        result = tune(out / "levels" / f"ms-{bound:g}", level, overwrite=overwrite)
        row = _row(bound, result, names)
        rows.append(row)
        if result["feasible"]:
            start = tuple(result[name] for name in config.problem.names)
        if recording is not None:
            recording.at_iteration(index + 1, {f"front/{key}": row[key] for key in COLUMNS[3:]}, {})
        if on_level is not None:
            on_level(row)
    free = dataclasses.replace(config, goals=config.goals.replace(**{name: None for name in GOAL_NAMES}))
    unconstrained = tune(out / "levels" / "unconstrained", free, overwrite=overwrite)
    search = config.problem.search
    other = f"baseline_{search.baseline}"
    references = [
        _reference(unconstrained["held_out"], "unconstrained optimum"),
        _reference(result["paper_values"]["held_out"], "paper's values" if search.compared_with == "h2" else
                   "Prestero's gains"),
        _reference(result[other]["held_out"], "Prestero PD (paper gains)" if other == "baseline_pd" else
                   "H2 at the paper's values"),
    ]
    lines = [",".join(COLUMNS)] + [",".join(str(row[key]) for key in COLUMNS) for row in rows]
    outputs.write_bytes(out / "front.csv", ("\n".join(lines) + "\n").encode())
    outputs.write_json(out / "front.json", {"controller": config.controller, "scenario": config.scenario_name,
                                            "rows": rows, "references": references})
    plot_front(out)
    header = f"{'Ms <=':>6}  {'feasible':>8}  {'knobs':>36}  {'Ms':>5}  {'ISE mean':>9}  {'fin activity':>12}  " \
             f"{'noise->fin':>10}"
    table = [header, "-" * len(header)] + [
        f"{row['ms_bound']:>6g}  {str(row['feasible']):>8}  {row['knobs']:>36}  {row['held_out_ms']:>5.2f}  "
        f"{row['held_out_ise_mean']:>9.1f}  {row['held_out_fin_activity_mean']:>12.3f}  "
        f"{row['held_out_noise_to_fin_pitch']:>10.3f}" for row in rows]
    return {"rows": rows, "references": references, "table": "\n".join(table)}
