"""`remus-jax tune`: auto-select a family's knobs against an uncertain fleet, with hard goals."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from experiments.commands import Command
from experiments import cluster, outputs
from experiments.run_folder import LOCK_FILE
from experiments.arguments import (count, landscape, limit_arguments, limit_changes, open_recording, out_argument,
                                   rerun_argument, scenario_choice, seed, uncertain_argument, uncertainty_changes)
from experiments.plant_arguments import chosen_plant, plant_arguments, with_plant_delay
from remus_jax.controllers.families import FIXED_KNOBS, TUNABLE
from remus_jax.scenario import SETTLE_WINDOW
from remus_jax.validation import RemusValueError


def add(commands) -> argparse.ArgumentParser:
    """The `tune` command and its flags."""
    tune_parser = commands.add_parser("tune", help="auto-select lambda and lambda-bar against an uncertain fleet")
    tune_parser.add_argument("--config", type=Path,
                             help="TOML file: [scenario], [vehicle], [design], [tuning], [goals]")
    out_argument(tune_parser, None, "runs/tune-<timestamp>")
    tune_parser.add_argument("--resume", action="store_true", help="continue the run checkpointed in --out")
    tune_parser.add_argument("--samples", type=count, help="training vehicles (default 1000)")
    tune_parser.add_argument("--held-out", type=count, help="held-out vehicles (default 10000)")
    tune_parser.add_argument("--landscape", type=landscape, metavar="off|N",
                             help="landscape.png: N grid points per knob, or off for none (default 15; 9 on the "
                                  "6-DOF plant)")
    tune_parser.add_argument("--seed", type=seed, help="training seed (default 0; held-out uses 1)")
    tune_parser.add_argument("--controller", choices=TUNABLE,
                             help="h2: lambda, lambda-bar (default); pd: the rate-PD inside a P depth loop by its "
                                  "loop gains k_theta, k_q, k_z (reported also as Prestero's Kp, tau_d, gamma); "
                                  "h2_heave (with --plant nonlinear): lambda, lambda-bar and the pitch-rate SAS k_q")
    tune_parser.add_argument("--method", choices=("lbfgs", "adam", "paper-grid"),
                             help="optimiser (default lbfgs), or paper-grid: the paper's manual 0.01 tau stepping")
    tune_parser.add_argument("--max-iterations", type=count, help="iterations at most per outer iteration "
                                                                   "(default 15)")
    tune_parser.add_argument("--dt", type=float, help="step [s] (default 0.05)")
    tune_parser.add_argument("--horizon", type=float,
                             help="simulated time [s] (default: the scenario's, 600 deployment, 1300 paper)")
    tune_parser.add_argument("--precision", type=int, choices=(32, 64), help="floating-point bits (default 32)")
    scenario_choice(tune_parser, default="deployment")
    limit_arguments(tune_parser, defaults=("13.6 in both scenarios", "30 in the deployment scenario, none in the "
                                            "paper's", "30 in the deployment scenario, none in the paper's"))
    uncertain_argument(tune_parser)
    for knob in FIXED_KNOBS.values():
        tune_parser.add_argument(knob.flag, type=float, dest=f"fixed_{knob.name}", metavar=knob.name.upper(),
                                 help=f"{knob.help}; held, not searched")
    tune_parser.add_argument("--front", action="store_true",
                             help="sweep the Ms goal (1.3 to 3) and tune at each level: front.csv, front.png")
    plant_arguments(tune_parser)
    rerun_argument(tune_parser)
    cluster.add_arguments(tune_parser)
    return tune_parser


def tune_config(args: argparse.Namespace):
    """The `TuneConfig` of the flags: the scenario's defaults, the TOML file, then the flags."""
    from experiments.config import read_toml
    from experiments.tune.config import load_tune_config, method_changes, scenario_base, with_plant_defaults

    base = scenario_base(args.scenario)
    config = load_tune_config(args.config, base) if args.config else base
    changes = {key: value for key, value in (("training_samples", args.samples), ("held_out_samples", args.held_out),
                                             ("seed", args.seed)) if value is not None}
    settings = {"max_iterations": args.max_iterations} if args.max_iterations is not None else {}
    if args.method is not None:
        method = method_changes(args.method)
        changes["search"] = method.pop("search")
        settings.update(method)
    if args.controller is not None:
        changes["controller"] = args.controller
    fixed = {name: getattr(args, f"fixed_{name}") for name in FIXED_KNOBS
             if getattr(args, f"fixed_{name}", None) is not None}
    if fixed:
        changes["fixed"] = tuple((dict(config.fixed) | fixed).items())
    if args.landscape is not None:
        changes["reporting"] = dataclasses.replace(config.reporting, landscape_points=args.landscape)
    scenario = {key: value for key, value in (("dt", args.dt), ("horizon", args.horizon)) if value is not None}
    scenario |= limit_changes(args)
    config = dataclasses.replace(
        config,
        run=dataclasses.replace(config.run, scenario=config.run.scenario.replace(**scenario),
                                plant=chosen_plant(args, default=config.run.plant, nominal=config.run.vehicle),
                                engine=getattr(args, "engine", "auto"),
                                uncertainty=uncertainty_changes(args, config.run.uncertainty)),
        settings=dataclasses.replace(config.settings, **settings),
        **changes,
    )
    config = dataclasses.replace(config, run=with_plant_delay(config.run))
    config.run.check()
    tables = read_toml(args.config) if args.config else {}
    given = set(tables.get("tuning", {})) | set(tables.get("scenario", {})) | set(tables.get("goals", {}))
    given |= {"training_samples"} if args.samples is not None else set()
    given |= {"max_iterations"} if args.max_iterations is not None else set()
    named = args.controller is not None or "controller" in tables.get("tuning", {})
    given |= {"controller"} if named else set()
    config = dataclasses.replace(config, controller_named=named)
    given |= {name for name in ("reference_rate", "guidance_reserve_deg") if hasattr(args, name)}
    return with_plant_defaults(config, given)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from experiments.memory import check_memory
    from experiments.tune.pipeline import binding_goal, expected_iterations, preflight, tune
    from experiments.tune.search import NoStablePoint
    from experiments.tune.figures import tune_blueprint

    config = tune_config(args)
    out = args.out
    # The viewer's nominal replay of every iteration is one whole run.
    check_memory(max(config.training_samples, config.held_out_samples), min(config.training_samples, 10_000),
                 "--samples/--held-out", scenario=config.run.scenario, stored=2)
    if args.front:
        from experiments.tune.front import run_front

        if args.resume:
            raise RemusValueError("--resume does not apply to --front; rerun the front into a new --out")
        if out.exists() and not args.overwrite and any(path.name != LOCK_FILE for path in out.iterdir()):
            raise RemusValueError(f"{str(out)!r} is not an empty folder; a front needs a new --out folder (or "
                                  f"--overwrite to replace the front there)")
        with open_recording(args, outputs.ensure_dir(out), None) as recording:
            front = run_front(out, config, recording=recording, overwrite=args.overwrite, on_level=lambda row: print(
                f"Ms <= {row['ms_bound']:g}: {row['knobs']}, held-out ISE mean {row['held_out_ise_mean']:.1f}, "
                f"feasible {row['feasible']}", flush=True))
        print(front["table"])
        print(f"wrote front.csv, front.json and front.png to {out}")
        return 0
    previous = preflight(out, config, args.resume, overwrite=args.overwrite)
    if args.resume and (out / "result.json").exists():
        print(f"remus-jax: the tune in {out} is finished (result.json); there is nothing to resume, and its files "
              f"are left as they are (a new tune needs another --out, or --overwrite)")
        return 0
    done = len(previous["history"]) if previous else 0
    total = expected_iterations(config)
    with open_recording(args, outputs.ensure_dir(out), tune_blueprint(config)) as recording, \
            tqdm(total=None if total is None else max(total, done), initial=done, desc=f"tune ({config.method})",
                 unit="it", disable=None if cluster.is_writer() else True) as bar:
        def show(record):
            if bar.total is not None and bar.n + 1 > bar.total:
                bar.total = bar.n + 1
            bar.update(1)
            bar.set_postfix(loss=f"{record.loss:.4g}", **{name: f"{value:.3g}" for name, value in
                                                            zip(config.problem.names, record.params)})

        def stage(text):
            if not cluster.is_writer():
                return
            bar.clear()
            print(text, file=sys.stderr, flush=True)
            bar.refresh()

        try:
            result = tune(out, config, resume=args.resume, overwrite=args.overwrite, on_iteration=show,
                          on_stage=stage, recording=recording)
        except NoStablePoint as error:
            print(f"remus-jax: error: {error}", file=sys.stderr)
            return 3
    print(summary_lines(config, result))
    print(f"wrote result.json, report.md, history.csv and figures to {out}")
    if not result["feasible"]:
        binding = binding_goal(result["constraints"])
        print(f"remus-jax: error: no point in the box meets every hard goal; the least-violating point is printed "
              f"above (largest violation {100 * result['violation']:.1f}% of its bound"
              + ("" if binding is None else f"; the goal that binds most: {binding}") + ")", file=sys.stderr)
        return 3
    return 0


def shown(value, spec: str) -> str:
    """`value` formatted by `spec` (e.g. ">9.4g"), or "-" as wide where there is none (no stable vehicle)."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        width = spec.lstrip("<>").split(".")[0]
        return "-".rjust(int(width or 0))
    return format(value, spec)


def summary_lines(config, result: dict) -> str:
    """The console summary of a tuning run: knobs, authority, goals table, decision report."""
    held, paper = result["held_out"], result["paper_values"]["held_out"]
    knobs = ", ".join(f"{name} = {result[name]:.4g}" for name in config.problem.names)
    if result.get("as_pd"):
        knobs += " (as Prestero's PD: " + ", ".join(f"{name} = {value:.4g}" for name, value in result["as_pd"].items()) + ")"
    elif "as_pd" in result:
        knobs += " (no (Kp, tau_d, gamma) form: k_theta <= 0)"
    lines = [f"{knobs} after {result['iterations']} iterations in {len(result['outer'])} outer iterations "
             f"(converged: {result['converged']}, every goal met on training: {result['feasible']}), "
             f"{result['primal_equivalent_simulations']} vehicle trajectories in the search (tangents included; "
             f"{result['work']['total']} in the whole run), "
             f"{result['wall_time_s']:.1f} s"]
    if result["active_bounds"]:
        lines.append(f"remus-jax: warning: the tuned point is on the box: {'; '.join(result['active_bounds'])}")
    for fleet, entry in result["authority"].items():
        if not entry["assessed"]:
            lines.append(f"{fleet}: which vehicles the fin can hold is not assessed on this plant (a linear model, "
                         f"or the 6-DOF one with no guided depth change or no fin limit)")
        elif entry["fin_limit_deg"] is not None:
            lines.append(f"{fleet}: {entry['unholdable']} of {entry['n']} vehicles ({100 * entry['fraction']:.1f}%) "
                         f"cannot hold depth with any controller ({entry['why']})"
                         + ("; left out of the objective" if entry["unholdable"] else ""))
    peak = held["peak_applied_fin_max_rad"]
    subset = "" if paper["n"] == held["n"] else f" (on the first {paper['n']})"
    lines.append(f"held-out ({held['n']} vehicles): objective {shown(held['objective'], '.4g')} against "
                 f"{shown(paper['objective'], '.4g')} at the paper's values{subset}; ISE mean {shown(held['ise_mean'], '.1f')} "
                 f"against {shown(paper['ise_mean'], '.1f')}; holdable vehicles stable "
                 f"{shown(held['holdable_stable_fraction'], '.4f')}; peak applied fin "
                 f"{shown(None if peak is None else math.degrees(peak), '.1f')} deg, at the limit "
                 f"{shown(held['saturated_time_mean_s'], '.1f')} s on average (over the stable vehicles; '-': none)")
    disk = held.get("margins", {}).get("disk_margin")
    if disk is not None:
        from experiments.report import disk_text

        lines.append(f"held-out worst disk margin at the fin input: {disk_text(disk)}")
    band, rate = held.get("depth_band_m"), held.get("fin_rate_rms_deg_s")
    if band and rate:
        lines.append(f"held-out depth band over the run's last {SETTLE_WINDOW:g} s (peak-to-peak, noise included): "
                     f"p50 {band['p50']:.3f} m, p95 {band['p95']:.3f} m, max {band['max']:.3f} m; RMS applied fin rate "
                     f"p50 {rate['p50']:.2f} deg/s, p95 {rate['p95']:.2f} deg/s")
    lost = held.get("losing_depth")
    if lost and band:
        lines.append(f"held-out vehicles that settle noise-free but lose their depth under the noise (a band over "
                     f"{lost['band_over_m']:g} m): {lost['count']}")
    lines.append(f"{'hard goal':>38}  {'bound':>8}  {'train':>9}  {'held-out':>9}  met")
    for row in result["constraints"]["goals"]:
        lines.append(f"{row['name']:>38}  {row['sense']} {row['bound']:<5g}  {shown(row['train'], '>9.4g')}  "
                     f"{shown(row['held_out'], '>9.4g')}  {'yes' if row['met'] else 'NO'}")
    beside = result["constraints"].get("depth_plane_bounds")
    if beside:
        lines.append("held-out worst against the depth plane's bounds: " + "; ".join(
            f"{row['name']} {shown(row['held_out'], '.4g')} ({row['sense']} {row['bound']:g}: "
            f"{'met' if row['met'] else 'not met'})" for row in beside))
    for name, model in result["constraints"].get("models", {}).items():
        lines.append(f"{'model ' + name:>38}")
        for row in model["goals"]:
            lines.append(f"{row['name']:>38}  {row['sense']} {row['bound']:<5g}  {shown(row['train'], '>9.4g')}  "
                         f"{shown(row['held_out'], '>9.4g')}  {'yes' if row['met'] else 'NO'}")
    lines.append(result["report"]["table"])
    return "\n".join(lines)


COMMAND = Command("tune", add, run, default_precision=32, cluster=True, stamped_out="runs/tune")
