"""The `remus-jax` command line: argument parsing and wiring, nothing numerical."""

from __future__ import annotations

import os

# XLA:CPU runs one computation on one thread; as many host "devices" as cores lets
# fleets shard their vehicle axis over all cores (remus_jax.fleet). This must be set
# before JAX starts, and a user's own XLA_FLAGS setting wins.
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}"
    ).strip()

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import Sequence

import jax

from experiments import outputs, viewer
from experiments.config import CONTROLLER_NAMES, RunConfig, load_config, parse_assignment
from remus_jax.plant import with_overrides
from remus_jax.scenario import DEPLOYMENT
from remus_jax.validation import RemusValueError


def _limit(text: str) -> float | None:
    """A limit in degrees, or none/off for no limit."""
    if text.strip().lower() in ("none", "off"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of degrees or 'none'") from None


def _limit_arguments(group, *, default: str) -> None:
    group.add_argument("--fin-limit-deg", type=_limit, default=argparse.SUPPRESS,
                       help=f"stern-plane saturation [deg], or none; REMUS: 13.6 ({default})")
    group.add_argument("--fin-rate-limit-deg-s", type=_limit, default=argparse.SUPPRESS,
                       help=f"stern-plane rate limit [deg/s], or none ({default})")
    group.add_argument("--pitch-limit-deg", type=_limit, default=argparse.SUPPRESS,
                       help=f"limit on the depth loop's pitch command theta_d [deg], or none ({default})")


def _scenario_choice(group, *, default: str) -> None:
    group.add_argument("--scenario", choices=("paper", "deployment"), default=default,
                       help="paper: the paper's section 4 (unit steps, 1 rad pitch disturbance, no limits); "
                            "deployment: a 5 m step, disturbances inside the fin's authority, measurement noise "
                            f"and the REMUS limits in the loop (remus_jax.scenario.DEPLOYMENT) (default {default})")


def _scenario_arguments(parser: argparse.ArgumentParser, *, scenarios: bool = True) -> None:
    group = parser.add_argument_group("scenario")
    group.add_argument("--config", type=Path, help="TOML configuration file (see experiments/config.py)")
    if scenarios:
        _scenario_choice(group, default="paper")
    group.add_argument("--dt", type=float, help="step [s] (default 0.01)")
    group.add_argument("--horizon", type=float, help="simulated time [s] (default 1300)")
    group.add_argument("--tau", type=float, help="input delay [s] of the vehicle and of the H2 design (default 0.4)")
    _limit_arguments(group, default="default: off in the paper's scenario, the deployment scenario's otherwise")
    group.add_argument("--no-anti-windup", action="store_true",
                       help="run the H2 controllers without their anti-windup (as eqs. 37 and 49 alone)")
    group.add_argument("--true-pitch-kinematics", action="store_true",
                       help="integrate depth from the true pitch instead of the pitch-loop output theta + d")
    group.add_argument("--exact-delay", action="store_true", help="require tau to be a whole number of steps")
    group.add_argument("--precision", type=int, choices=(32, 64),
                       help="floating-point bits (default 64 for single runs, where float32 leaves about 4e-4 m "
                            "of rounding in the H2 integrators after 130,000 steps; 32 for fleets)")
    _plant_arguments(group)
    group.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the simulated vehicle (repeatable)")
    group.add_argument("--design-set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the design model (repeatable)")


def _plant_arguments(group) -> None:
    group.add_argument("--plant", choices=("linear", "nonlinear"), default="linear",
                       help="linear: the paper's depth-plane model (default); nonlinear: Prestero's 6-DOF REMUS")
    group.add_argument("--coefficients", choices=("adjusted", "unadjusted"), default="adjusted",
                       help="Prestero's coefficient set for --plant nonlinear (default adjusted, Appendix B)")
    group.add_argument("--heading-gain", type=float, default=1.0,
                       help="rudder heading hold k for --plant nonlinear (default 1; 0 holds the rudder at trim)")


def _plant(args: argparse.Namespace, *, nonlinear: bool = False):
    """The `NonlinearPlant` the flags ask for (always, with `nonlinear`), or None for the linear plant."""
    from remus_jax.nonlinear import NonlinearPlant

    if args.plant == "linear" and not nonlinear:
        return None
    return NonlinearPlant(coefficients=args.coefficients, heading_gain=args.heading_gain or None)


def _controller_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("controller")
    group.add_argument("--controller", choices=CONTROLLER_NAMES, help="cascade to simulate (default h2)")
    group.add_argument("--lam", type=float, help="H2 pitch performance degree lambda [s] (default 10.2)")
    group.add_argument("--lam-bar", type=float, help="H2 depth performance degree lambda-bar [s] (default 15.8)")
    group.add_argument("--kp", type=float, help="PD proportional gain Kp (default 0.21)")
    group.add_argument("--tau-d", type=float, help="PD derivative time [s] (default 2)")
    group.add_argument("--gamma", type=float, help="depth-loop gain gamma [rad/m] (default -1.3)")
    group.add_argument("--filter-n", type=float, help="PD derivative filter N for pd_filtered (default 20)")


def limit_changes(args: argparse.Namespace) -> dict:
    """Scenario changes for the limit flags that were given (in rad; None for 'none')."""
    changes = {}
    for flag, field in (("fin_limit_deg", "fin_limit"), ("fin_rate_limit_deg_s", "fin_rate_limit"),
                        ("pitch_limit_deg", "pitch_command_limit")):
        if hasattr(args, flag):
            value = getattr(args, flag)
            if value is not None and not value > 0:
                raise RemusValueError(f"--{flag.replace('_', '-')} = {value:g} is not allowed; it must be > 0 "
                                      f"(or none for no limit)")
            changes[field] = None if value is None else math.radians(value)
    return changes


def build_run_config(args: argparse.Namespace) -> RunConfig:
    """Defaults (the chosen scenario), then the configuration file, then the flags."""
    base = RunConfig(scenario=DEPLOYMENT) if getattr(args, "scenario", "paper") == "deployment" else RunConfig()
    config = load_config(args.config, base) if args.config else base
    scenario_changes = {
        key: value
        for key, value in (("dt", args.dt), ("horizon", args.horizon))
        if value is not None
    }
    scenario_changes |= limit_changes(args)
    if args.true_pitch_kinematics:
        scenario_changes["depth_from_pitch_output"] = False
    if args.exact_delay:
        scenario_changes["exact_delay"] = True
    vehicle_changes = dict(parse_assignment(text) for text in args.set)
    design_changes = dict(parse_assignment(text) for text in args.design_set)
    if args.tau is not None:
        vehicle_changes["tau"] = args.tau
        design_changes["tau"] = args.tau
    controller_changes = {
        field: value
        for field, value in (
            ("name", getattr(args, "controller", None)),
            ("lam", getattr(args, "lam", None)),
            ("lam_bar", getattr(args, "lam_bar", None)),
            ("Kp", getattr(args, "kp", None)),
            ("tau_d", getattr(args, "tau_d", None)),
            ("gamma", getattr(args, "gamma", None)),
            ("N", getattr(args, "filter_n", None)),
        )
        if value is not None
    }
    return RunConfig(
        scenario=config.scenario.replace(**scenario_changes),
        vehicle=with_overrides(config.vehicle, vehicle_changes),
        design=with_overrides(config.design, design_changes),
        controller=dataclasses.replace(config.controller, **controller_changes,
                                       **({"anti_windup": False} if args.no_anti_windup else {})),
        plant=_plant(args),
    )


def _simulate(args: argparse.Namespace) -> None:
    from experiments.report import format_table, metrics_report

    config = build_run_config(args)
    out = outputs.ensure_dir(args.out)
    trajectory = config.simulate()
    metrics = metrics_report(trajectory, config.scenario)
    outputs.write_npz(out / "trajectory.npz", **trajectory._asdict())
    outputs.write_json(
        out / "metrics.json",
        {
            "controller": dataclasses.asdict(config.controller),
            "vehicle": dataclasses.asdict(config.vehicle),
            "design": dataclasses.asdict(config.design),
            "scenario": dataclasses.asdict(config.scenario),
            "plant": "linear" if config.plant is None else dataclasses.asdict(config.plant),
            "metrics": metrics,
        },
    )
    table = format_table({config.controller.name: metrics})
    print(table)
    print(f"wrote {out / 'trajectory.npz'} and {out / 'metrics.json'}")
    name = config.controller.name
    with _recording(args, out, viewer.blueprint({name: viewer.trajectory_views(f"vehicle/{name}")})) as recording:
        viewer.log_trajectory(recording, f"vehicle/{name}", trajectory, config.scenario.fin_limit)
        recording.text("run/config", viewer.config_document(f"remus-jax simulate: {name}",
                                                            dataclasses.asdict(config), [table]))


def _reproduce(args: argparse.Namespace) -> None:
    from experiments.reproduce import reproduce, reproduce_blueprint

    config = build_run_config(args)
    with _recording(args, outputs.ensure_dir(args.out), reproduce_blueprint()) as recording:
        reproduce(args.out, config, samples=args.samples, seed=args.seed, recording=recording)


def _batch(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from experiments.batch import batch_blueprint, run_batch

    if args.samples <= 0:
        raise RemusValueError(f"--samples = {args.samples} is not allowed; it must be > 0")
    config = build_run_config(args)
    out = outputs.ensure_dir(args.out)
    with _recording(args, out, batch_blueprint(config.controller.name)) as recording, \
            tqdm(total=args.samples, unit="vehicle", desc="fleet", disable=None) as bar:
        result = run_batch(out, config, args.samples, args.seed, chunk_size=args.chunk_size, recording=recording,
                           on_chunk=lambda done, total: bar.update(done - bar.n))
    summary = result["summary"]
    number = lambda key, digits: "-" if summary[key] is None else f"{summary[key]:.{digits}f}"  # noqa: E731
    print(f"{summary['n']} vehicles, stable fraction {summary['stable_fraction']:.4f}, "
          f"ISE mean {number('ise_mean', 1)} (p95 {number('ise_p95', 1)}, max {number('ise_max', 1)}), "
          f"robust margins pitch {summary['robust']['pitch_max_T_Delta']:.3f} depth "
          f"{summary['robust']['depth_max_T_Delta']:.3f}, {summary['vehicle_steps_per_s']:.3g} vehicle-steps/s")
    print(f"wrote {out / 'summary.json'}, {out / 'histogram.png'} and {out / 'envelope.png'}")


def _tune(args: argparse.Namespace) -> int:
    import time as _time

    from tqdm import tqdm

    from experiments.tune import tune, tune_blueprint
    from experiments.tune_config import load_tune_config, method_changes, scenario_base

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
    scenario = {key: value for key, value in (("dt", args.dt), ("horizon", args.horizon)) if value is not None}
    scenario |= limit_changes(args)
    config = dataclasses.replace(
        config,
        run=dataclasses.replace(config.run, scenario=config.run.scenario.replace(**scenario),
                                plant=_plant(args) or config.run.plant),
        settings=dataclasses.replace(config.settings, **settings),
        **changes,
    )
    out = args.out or Path("runs") / _time.strftime("tune-%Y%m%d-%H%M%S")
    if args.front:
        from experiments.front import run_front

        with _recording(args, outputs.ensure_dir(out), None) as recording:
            front = run_front(out, config, recording=recording, on_level=lambda row: print(
                f"Ms <= {row['ms_bound']:g}: {row['knobs']}, held-out ISE mean {row['held_out_ise_mean']:.1f}, "
                f"feasible {row['feasible']}", flush=True))
        print(front["table"])
        print(f"wrote front.csv, front.json and front.png to {out}")
        return 0
    # The paper-grid search stops when its requirement is met: its length is not known in advance.
    total = None if config.method == "paper-grid" else config.settings.max_iterations * config.max_outer
    with _recording(args, outputs.ensure_dir(out), tune_blueprint(config)) as recording, \
            tqdm(total=total, desc=f"tune ({config.method})", unit="it", disable=None) as bar:
        def show(record):
            bar.update(1)
            bar.set_postfix(loss=f"{record.loss:.4g}", **{name: f"{value:.3g}" for name, value in
                                                            zip(config.problem.names, record.params)})

        result = tune(out, config, resume=args.resume, on_iteration=show, recording=recording)
    print(summary_lines(config, result))
    print(f"wrote result.json, report.md, history.csv and figures to {out}")
    if not result["feasible"]:
        print(f"remus-jax: error: no point in the box meets every hard goal; the least-violating point is printed "
              f"above (largest violation {100 * result['violation']:.1f}% of its bound)", file=sys.stderr)
        return 3
    return 0


def summary_lines(config, result: dict) -> str:
    """The console summary of a tuning run: knobs, authority, goals table, decision report."""
    held, paper = result["held_out"], result["paper_values"]["held_out"]
    names = [name.replace("minus_gamma", "gamma") for name in config.problem.names]
    knobs = ", ".join(f"{name} = {result[name]:.4g}" for name in names)
    lines = [f"{knobs} after {result['iterations']} iterations in {len(result['outer'])} outer iterations "
             f"(converged: {result['converged']}, every goal met on training: {result['feasible']}), "
             f"{result['primal_equivalent_simulations']} primal-equivalent vehicle simulations, "
             f"{result['wall_time_s']:.1f} s"]
    if result["active_bounds"]:
        lines.append(f"remus-jax: warning: the tuned point is on the box: {'; '.join(result['active_bounds'])}")
    for fleet, entry in result["authority"].items():
        if not entry["assessed"]:
            lines.append(f"{fleet}: which vehicles the fin can hold is not assessed on the 6-DOF plant")
        elif entry["fin_limit_deg"] is not None:
            lines.append(f"{fleet}: {entry['unholdable']} of {entry['n']} vehicles ({100 * entry['fraction']:.1f}%) "
                         f"cannot hold depth with any controller (steady fin up to {entry['steady_fin_max_deg']:.1f} "
                         f"deg against the {entry['fin_limit_deg']:g} deg limit)"
                         + ("; left out of the objective" if entry["unholdable"] else ""))
    lines.append(f"held-out ({held['n']} vehicles): objective {held['objective']:.4g} against {paper['objective']:.4g} "
                 f"at the paper's values; ISE mean {held['ise_mean']:.1f} against {paper['ise_mean']:.1f}; "
                 f"holdable vehicles stable {held['holdable_stable_fraction']:.4f}; peak applied fin "
                 f"{math.degrees(held['peak_applied_fin_max_rad']):.1f} deg, at the limit "
                 f"{held['saturated_time_mean_s']:.1f} s on average")
    lines.append(f"{'hard goal':>38}  {'bound':>8}  {'train':>9}  {'held-out':>9}  met")
    for row in result["constraints"]["goals"]:
        lines.append(f"{row['name']:>38}  {row['sense']} {row['bound']:<5g}  {row['train']:>9.4g}  "
                     f"{row['held_out']:>9.4g}  {'yes' if row['met'] else 'NO'}")
    lines.append(result["report"]["table"])
    return "\n".join(lines)


def _steps(args: argparse.Namespace) -> None:
    from experiments.steps import TUNED, run_steps, steps_blueprint

    # The steps set their own scenario (no disturbances), so the horizon is not the paper's run's.
    horizon, args.horizon = args.horizon or 300.0, None
    config = build_run_config(args)
    tuned = tuple(args.tuned) if args.tuned else TUNED
    plant = _plant(args, nonlinear=True)
    out = outputs.ensure_dir(args.out)
    with _recording(args, out, steps_blueprint(args.step, tuned)) as recording:
        result = run_steps(out, dataclasses.replace(config, plant=None), steps_m=tuple(args.step), tuned=tuned,
                           dt=args.dt or 0.05, horizon=horizon, plant=plant, recording=recording)
    print(result["table"])
    print(f"wrote {out / 'steps.json'} and {out / 'steps.png'}")


def _rerun_target(text: str):
    try:
        return viewer.parse_target(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _rerun_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rerun", type=_rerun_target, default=viewer.Target(),
                        metavar="off|spawn|save[:PATH]|connect[:URL]",
                        help="the rerun recording: off; spawn a viewer; save to PATH (default OUT/run.rrd); or "
                             "connect to a running viewer (default rerun+http://127.0.0.1:9876/proxy). "
                             "spawn and connect also save OUT/run.rrd")


def _recording(args: argparse.Namespace, out: Path, blueprint) -> "viewer.Recording":
    return viewer.Recording(args.rerun, out, blueprint)


def parser() -> argparse.ArgumentParser:
    """The argument parser of `remus-jax`."""
    top = argparse.ArgumentParser(prog="remus-jax", description="Differentiable REMUS depth-autopilot simulator.")
    commands = top.add_subparsers(dest="command", required=True)

    reproduce = commands.add_parser("reproduce", help="the paper's nominal experiment (Fig. 4) with metrics")
    reproduce.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="output folder")
    _scenario_arguments(reproduce, scenarios=False)
    reproduce.add_argument("--lam", type=float, help="H2 lambda [s] (default 10.2)")
    reproduce.add_argument("--lam-bar", type=float, help="H2 lambda-bar [s] (default 15.8)")
    reproduce.add_argument("--samples", type=int, default=1000, help="uncertain vehicles for Figs. 5-6 (default 1000)")
    reproduce.add_argument("--seed", type=int, default=0, help="PRNG seed of the uncertain vehicles")
    _rerun_argument(reproduce)
    reproduce.set_defaults(run=_reproduce, default_precision=64)

    simulate = commands.add_parser("simulate", help="simulate one vehicle through one cascade")
    simulate.add_argument("--out", type=Path, default=Path("runs/simulate"), help="output folder")
    _scenario_arguments(simulate)
    _controller_arguments(simulate)
    _rerun_argument(simulate)
    simulate.set_defaults(run=_simulate, default_precision=64)

    batch = commands.add_parser("batch", help="evaluate one cascade over a fleet of uncertain vehicles")
    batch.add_argument("--samples", type=int, default=1000, help="vehicles to sample (default 1000)")
    batch.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    batch.add_argument("--chunk-size", type=int, default=10_000, help="vehicles per compiled call (default 10000)")
    batch.add_argument("--out", type=Path, default=Path("runs/batch"), help="output folder")
    _scenario_arguments(batch)
    _controller_arguments(batch)
    _rerun_argument(batch)
    batch.set_defaults(run=_batch, default_precision=32)

    steps = commands.add_parser("steps", help="depth steps on the nonlinear 6-DOF REMUS, fin saturating, "
                                              "beside the linear plant")
    steps.add_argument("--out", type=Path, default=Path("runs/steps"), help="output folder")
    steps.add_argument("--step", type=float, nargs="+", default=[1.0, 5.0, 10.0], help="step sizes [m]")
    steps.add_argument("--tuned", type=float, nargs=2, metavar=("LAM", "LAM_BAR"),
                       help="the tuned H2 values (default 1.82 6.52, where remus-jax tune ends)")
    _scenario_arguments(steps, scenarios=False)
    _rerun_argument(steps)
    steps.set_defaults(run=_steps, default_precision=64)

    tune_parser = commands.add_parser("tune", help="auto-select lambda and lambda-bar against an uncertain fleet")
    tune_parser.add_argument("--config", type=Path,
                             help="TOML file: [scenario], [vehicle], [design], [tuning], [goals]")
    tune_parser.add_argument("--out", type=Path, help="output folder (default runs/tune-<timestamp>)")
    tune_parser.add_argument("--resume", action="store_true", help="continue the run checkpointed in --out")
    tune_parser.add_argument("--samples", type=int, help="training vehicles (default 1000)")
    tune_parser.add_argument("--held-out", type=int, help="held-out vehicles (default 10000)")
    tune_parser.add_argument("--seed", type=int, help="training seed (default 0; held-out uses 1)")
    tune_parser.add_argument("--controller", choices=("h2", "pd"),
                             help="h2: lambda, lambda-bar (default); pd: Kp, tau_d, gamma of Prestero's cascade")
    tune_parser.add_argument("--method", choices=("lbfgs", "adam", "paper-grid"),
                             help="optimiser (default lbfgs), or paper-grid: the paper's manual 0.01 tau stepping")
    tune_parser.add_argument("--max-iterations", type=int, help="iterations at most (default 30)")
    tune_parser.add_argument("--dt", type=float, help="step [s] (default 0.05)")
    tune_parser.add_argument("--horizon", type=float,
                             help="simulated time [s] (default: the scenario's, 600 deployment, 1300 paper)")
    tune_parser.add_argument("--precision", type=int, choices=(32, 64), help="floating-point bits (default 32)")
    _scenario_choice(tune_parser, default="deployment")
    _limit_arguments(tune_parser, default="default: the scenario's; 13.6 deg for the fin in both")
    tune_parser.add_argument("--front", action="store_true",
                             help="sweep the Ms goal (1.3 to 3) and tune at each level: front.csv, front.png")
    _plant_arguments(tune_parser)
    _rerun_argument(tune_parser)
    tune_parser.set_defaults(run=_tune, default_precision=32)
    return top


def _compilation_cache() -> None:
    """Keep XLA's compiled programs between runs (a second `remus-jax tune` skips most of its compile time).

    The folder is $REMUS_JAX_CACHE, by default ~/.cache/remus-jax/xla; an empty value switches it off.
    """
    folder = os.environ.get("REMUS_JAX_CACHE", str(Path.home() / ".cache" / "remus-jax" / "xla"))
    if folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; bad input ends with a one-line error and exit status 2."""
    args = parser().parse_args(argv)
    jax.config.update("jax_enable_x64", (args.precision or args.default_precision) == 64)
    _compilation_cache()
    try:
        return args.run(args) or 0
    except RemusValueError as error:
        print(f"remus-jax: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
