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
import signal
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Sequence

import jax

from experiments import cluster, outputs, viewer
from experiments.config import (
    SEED_LIMIT,
    RunConfig,
    load_config,
    parse_assignment,
    parse_uncertain,
)
from remus_jax.families import FAMILIES, KNOBS, TUNABLE, family
from remus_jax.fleet import check_engine
from remus_jax.plant import with_overrides
from remus_jax.plants import DEPTH_PLANE, PLANTS
from remus_jax.scenario import DEPLOYMENT
from remus_jax.validation import RemusValueError


ENGINE_VARIABLE = "REMUS_JAX_ENGINE"
"""Set to "scan" to keep every fleet of a command on the `lax.scan` path, or "native" to insist on the kernel
(`remus_jax.fleet.ENGINES`; default "auto"). Read once, when the command starts."""

def _limit(text: str) -> float | None:
    """A limit (in degrees) or a rate, or none/off for none."""
    if text.strip().lower() in ("none", "off"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or 'none'") from None


def _folder(text: str) -> Path:
    """An output folder; an empty name (which would mean the current folder) is refused."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty folder name is not allowed; name a folder, e.g. --out runs/mine")
    return Path(text)


def _seed(text: str) -> int:
    """A PRNG seed: a whole number from 0 to 2**32 - 1."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; a seed is a whole number from 0 to "
                                         f"{SEED_LIMIT - 1}")
    return value


def _whole(text: str, low: int, allowed: str) -> int:
    """`text` as a whole number >= `low`, or an argparse error naming it and `allowed`."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < low:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; {allowed}")
    return value


def _count(text: str) -> int:
    """A whole number >= 1 (vehicles, iterations, a chunk size)."""
    return _whole(text, 1, "it must be a whole number >= 1")


def _landscape(text: str) -> int:
    """landscape.png's grid points per knob: off (none, 0), or a whole number >= 2."""
    return 0 if text == "off" else _whole(text, 2, "use off or a whole number of points >= 2")


def _limit_arguments(group, *, defaults: tuple[str, str, str]) -> None:
    """The actuator and pitch-command limits; `defaults`: the help's default of each, in that order."""
    fin, rate, pitch = defaults
    group.add_argument("--fin-limit-deg", type=_limit, default=argparse.SUPPRESS,
                       help=f"stern-plane saturation [deg], or none; REMUS: 13.6 (default: {fin})")
    group.add_argument("--fin-rate-limit-deg-s", type=_limit, default=argparse.SUPPRESS,
                       help=f"stern-plane rate limit [deg/s], or none (default: {rate})")
    group.add_argument("--pitch-limit-deg", type=_limit, default=argparse.SUPPRESS,
                       help=f"limit on the depth loop's pitch command theta_d [deg], or none (default: {pitch})")
    group.add_argument("--reference-rate", type=_limit, default=argparse.SUPPRESS, metavar="M_S",
                       help="ramp the depth command at this rate [m/s], or none for a step (default: a step, "
                            "except `steps`, which ramps at remus_jax.scenario.GUIDANCE_RATE)")


def _scenario_choice(group, *, default: str) -> None:
    group.add_argument("--scenario", choices=("paper", "deployment"), default=default,
                       help="paper: the paper's section 4 (unit steps, 1 rad pitch disturbance, no limits); "
                            "deployment: a 5 m step, disturbances inside the fin's authority, measurement noise "
                            f"and the REMUS limits in the loop (remus_jax.scenario.DEPLOYMENT) (default {default})")


def _scenario_arguments(parser: argparse.ArgumentParser, *, scenarios: bool = True, plants: str = "choice",
                        defaults: tuple[float, float] = (0.01, 1300.0)) -> None:
    """The scenario's flags. `plants`: "choice" (--plant linear|nonlinear and the 6-DOF settings),
    "nonlinear" (the 6-DOF settings only: the command always flies it) or "linear" (none)."""
    group = parser.add_argument_group("scenario")
    group.add_argument("--config", type=Path, help="TOML configuration file (see experiments/config.py)")
    if scenarios:
        _scenario_choice(group, default="paper")
    group.add_argument("--dt", type=float, help=f"step [s] (default {defaults[0]:g})")
    group.add_argument("--horizon", type=float, help=f"simulated time [s] (default {defaults[1]:g})")
    group.add_argument("--tau", type=float, help="input delay [s] of the vehicle and of the H2 design (default 0.4)")
    _limit_arguments(group, defaults=(
        ("none in the paper's scenario, 13.6 in the deployment one", "none in the paper's scenario, 30 in the "
         "deployment one", "none in the paper's scenario, 30 in the deployment one") if plants != "nonlinear" else
        ("13.6", "none", "30")))
    group.add_argument("--no-anti-windup", action="store_true",
                       help="run the H2 controllers without their anti-windup (as eqs. 37 and 49 alone)")
    group.add_argument("--true-pitch-kinematics", action="store_true",
                       help="integrate depth from the true pitch instead of the pitch-loop output theta + d")
    group.add_argument("--exact-delay", action="store_true", help="require tau to be a whole number of steps")
    group.add_argument("--precision", type=int, choices=(32, 64),
                       help="floating-point bits (default 64 for single runs, where float32 leaves about 4e-4 m "
                            "of rounding in the H2 integrators after 130,000 steps; 32 for fleets)")
    if plants != "linear":
        _plant_arguments(group, choice=plants == "choice")
    group.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the simulated vehicle (repeatable)")
    group.add_argument("--design-set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the design model (repeatable)")


def _plant_arguments(group, *, choice: bool = True) -> None:
    if choice:
        group.add_argument("--plant", choices=tuple(PLANTS), default="linear",
                           help="linear: the paper's depth-plane model (default); nonlinear: Prestero's 6-DOF REMUS")
    group.add_argument("--coefficients", choices=("adjusted", "unadjusted"),
                       help="Prestero's coefficient set of the 6-DOF plant (default adjusted, Appendix B)")
    group.add_argument("--heading-gain", type=float,
                       help="rudder heading hold k of the 6-DOF plant (default 1; 0 holds the rudder at trim)")


def _plant(args: argparse.Namespace, *, nonlinear: bool = False):
    """The plant the flags ask for (`remus_jax.plants`): the 6-DOF `NonlinearPlant` with its flags (always,
    with `nonlinear`), or the depth-plane one."""
    from remus_jax.nonlinear import NonlinearPlant

    if getattr(args, "plant", "linear") == "linear" and not nonlinear:
        for flag in ("coefficients", "heading_gain"):
            if getattr(args, flag, None) is not None:
                raise RemusValueError(f"--{flag.replace('_', '-')} sets up the 6-DOF plant; it needs --plant nonlinear")
        return DEPTH_PLANE
    gain = 1.0 if args.heading_gain is None else args.heading_gain
    if not (math.isfinite(gain) and gain >= 0):
        raise RemusValueError(f"--heading-gain = {gain:g} is not allowed; it must be >= 0 (0 holds the rudder "
                              f"at trim)")
    return NonlinearPlant(coefficients=args.coefficients or "adjusted", heading_gain=gain or None)


def _controller_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("controller")
    group.add_argument("--controller", choices=tuple(FAMILIES), help="cascade to simulate (default h2): " + "; ".join(
        f"{name}: {found.doc}" for name, found in FAMILIES.items()))
    for knob in KNOBS.values():
        group.add_argument(knob.flag, type=float, dest=f"knob_{knob.name}", help=knob.help)


def limit_changes(args: argparse.Namespace) -> dict:
    """Scenario changes for the limit and reference-rate flags that were given (angles in rad; None for
    'none')."""
    changes = {}
    for flag, field, unit, none in _SCENARIO_FLAGS:
        if hasattr(args, flag):
            value = getattr(args, flag)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise RemusValueError(f"--{flag.replace('_', '-')} = {value:g} is not allowed; it must be a finite "
                                      f"number > 0 (or none for {none})")
            changes[field] = None if value is None else unit(value)
    return changes


_SCENARIO_FLAGS = (("fin_limit_deg", "fin_limit", math.radians, "no limit"),
                   ("fin_rate_limit_deg_s", "fin_rate_limit", math.radians, "no limit"),
                   ("pitch_limit_deg", "pitch_command_limit", math.radians, "no limit"),
                   ("reference_rate", "reference_rate", float, "a step"))
"""(flag, Scenario field, conversion to SI, what 'none' means) of the flags `limit_changes` reads."""


def _controller_changes(args: argparse.Namespace, config: RunConfig) -> dict:
    """The controller flags given, refusing a knob the chosen cascade does not have."""
    name = getattr(args, "controller", None) or config.controller.name
    changes = {"name": name} if getattr(args, "controller", None) else {}
    knobs = family(name).knob_names
    for knob in KNOBS.values():
        value = getattr(args, f"knob_{knob.name}", None)
        if value is None:
            continue
        if knob.name not in knobs:
            raise RemusValueError(f"{knob.flag} is not a knob of controller {name!r}, whose knobs are "
                                  f"{', '.join(KNOBS[other].flag for other in knobs)}")
        changes[knob.name] = value
    return changes


def build_run_config(args: argparse.Namespace, base: RunConfig | None = None) -> RunConfig:
    """Defaults (`base`, or the chosen scenario's), then the configuration file, then the flags;
    checked (`RunConfig.check`) before anything runs."""
    if base is None:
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
        if not (math.isfinite(args.tau) and args.tau > 0):
            raise RemusValueError(f"--tau = {args.tau:g} is not allowed; it must be > 0 (it is the delay of the "
                                  f"vehicle and of the H2 design)")
        for flag, changes in (("--set", vehicle_changes), ("--design-set", design_changes)):
            if "tau" in changes:
                raise RemusValueError(f"--tau and {flag} tau={changes['tau']:g} both set the delay; give one "
                                      f"(--tau sets the vehicle's and the design's)")
        vehicle_changes["tau"] = args.tau
        design_changes["tau"] = args.tau
    return RunConfig(
        scenario=config.scenario.replace(**scenario_changes),
        vehicle=with_overrides(config.vehicle, vehicle_changes),
        design=with_overrides(config.design, design_changes),
        controller=config.controller.changed(**_controller_changes(args, config),
                                             **({"anti_windup": False} if args.no_anti_windup else {})),
        plant=_plant(args),
        uncertainty=uncertainty_changes(args) or config.uncertainty,
        engine=getattr(args, "engine", "auto"),
    ).check()


def _uncertain_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--uncertain", action="append", metavar="NAME=SPREAD[:DIST]",
                        help="a parameter of the fleet's uncertainty set, e.g. M_q=0.25 (+-25%%, uniform) or "
                             "U=0.05:truncated_normal; repeat for each; given, it replaces the paper's set "
                             "(M_ds 0.2, M_q 0.25, M_theta 0.25, U 0.1); also [uncertainty] in --config")


def uncertainty_changes(args: argparse.Namespace) -> tuple | None:
    """The `--uncertain` set, or None where none is given; a parameter given twice is an error."""
    entries = [parse_uncertain(text) for text in getattr(args, "uncertain", None) or ()]
    names = [name for name, _ in entries]
    for name in names:
        if names.count(name) > 1:
            raise RemusValueError(f"--uncertain gives {name} {names.count(name)} times; give each parameter once")
    return tuple(entries) or None


def _simulate(args: argparse.Namespace) -> None:
    from experiments.report import format_table, metrics_report

    from experiments.batch import check_memory

    config = build_run_config(args)
    check_memory(1, 1, scenario=config.scenario, stored=1)
    out = outputs.ensure_dir(args.out)
    trajectory = config.simulate()
    metrics = metrics_report(trajectory, config.scenario)
    outputs.write_npz(out / "trajectory.npz", **trajectory._asdict())
    outputs.write_json(
        out / "metrics.json",
        {
            "controller": config.controller.describe(),
            "vehicle": dataclasses.asdict(config.vehicle),
            "design": dataclasses.asdict(config.design),
            "scenario": dataclasses.asdict(config.scenario),
            "plant": config.plant.describe(),
            "metrics": metrics,
        },
    )
    table = format_table({config.controller.name: metrics})
    print(table)
    if not metrics["stable"]:
        viewer.warn(f"the run is not stable: {metrics['why_unstable']}; its metrics describe a loop that "
                    f"does not settle")
    print(f"wrote {out / 'trajectory.npz'} and {out / 'metrics.json'}")
    name = config.controller.name
    with _recording(args, out, viewer.blueprint({name: viewer.trajectory_views(f"vehicle/{name}")})) as recording:
        viewer.log_trajectory(recording, f"vehicle/{name}", trajectory, config.scenario.fin_limit)
        recording.text("run/config", viewer.config_document(f"remus-jax simulate: {name}",
                                                            dataclasses.asdict(config), [table]))


def _reproduce(args: argparse.Namespace) -> None:
    from experiments.batch import check_memory
    from experiments.reproduce import reproduce, reproduce_blueprint

    config = build_run_config(args)
    # The envelope keeps about 2000 samples of each run; the nominal and the paper's runs are kept whole.
    check_memory(args.samples, min(args.samples, 10_000), "--samples", scenario=config.scenario, stored=4)
    with _recording(args, outputs.ensure_dir(args.out), reproduce_blueprint()) as recording:
        reproduce(args.out, config, samples=args.samples, seed=args.seed, recording=recording,
                  on_stage=lambda text: print(text, flush=True))


def _batch(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from experiments.batch import batch_blueprint, check_memory, run_batch

    config = build_run_config(args)
    check_memory(args.samples, min(args.chunk_size, args.samples), "--samples", scenario=config.scenario, stored=2)
    out = outputs.ensure_dir(args.out)
    with _recording(args, out, batch_blueprint(config.controller.name)) as recording, \
            tqdm(total=args.samples, unit="vehicle", desc="fleet", disable=None if cluster.is_writer() else True) \
            as bar:
        result = run_batch(out, config, args.samples, args.seed, chunk_size=args.chunk_size, recording=recording,
                           on_chunk=lambda done, total: bar.update(done - bar.n))
    summary = result["summary"]
    number = lambda key, digits: "-" if summary[key] is None else f"{summary[key]:.{digits}f}"  # noqa: E731
    print(f"{summary['n']} vehicles, stable fraction {summary['stable_fraction']:.4f} "
          f"({summary['n_unstable']} unstable, left out of the statistics), "
          f"ISE mean {number('ise_mean', 1)} (p95 {number('ise_p95', 1)}, max {number('ise_max', 1)}), "
          f"robust margins pitch {summary['robust']['pitch_max_T_Delta']:.3f} depth "
          f"{summary['robust']['depth_max_T_Delta']:.3f}, {summary['vehicle_steps_per_s']:.3g} vehicle-steps/s "
          f"on the {summary['engine']} engine")
    print(f"wrote {out / 'summary.json'}, {out / 'histogram.png'} and {out / 'envelope.png'}")


def _tune_config(args: argparse.Namespace):
    """The `TuneConfig` of the flags: the scenario's defaults, the TOML file, then the flags."""
    from experiments.config import read_toml
    from experiments.tune_config import load_tune_config, method_changes, scenario_base, with_plant_defaults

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
    if args.landscape is not None:
        changes["reporting"] = dataclasses.replace(config.reporting, landscape_points=args.landscape)
    scenario = {key: value for key, value in (("dt", args.dt), ("horizon", args.horizon)) if value is not None}
    scenario |= limit_changes(args)
    config = dataclasses.replace(
        config,
        run=dataclasses.replace(config.run, scenario=config.run.scenario.replace(**scenario),
                                plant=_plant(args), engine=getattr(args, "engine", "auto"),
                                uncertainty=uncertainty_changes(args) or config.run.uncertainty),
        settings=dataclasses.replace(config.settings, **settings),
        **changes,
    )
    config.run.check()
    tables = read_toml(args.config) if args.config else {}
    given = set(tables.get("tuning", {})) | set(tables.get("scenario", {})) | set(tables.get("goals", {}))
    given |= {"training_samples"} if args.samples is not None else set()
    given |= {"reference_rate"} if hasattr(args, "reference_rate") else set()
    return with_plant_defaults(config, given)


def _tune(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from experiments.batch import check_memory
    from experiments.tune import expected_iterations, preflight, tune, tune_blueprint

    config = _tune_config(args)
    out = args.out
    # The viewer's nominal replay of every iteration is one whole run.
    check_memory(max(config.training_samples, config.held_out_samples), min(config.training_samples, 10_000),
                 "--samples/--held-out", scenario=config.run.scenario, stored=2)
    if args.front:
        from experiments.front import run_front

        if args.resume:
            raise RemusValueError("--resume does not apply to --front; rerun the front into a new --out")
        if out.exists() and (not out.is_dir() or any(out.iterdir())):
            raise RemusValueError(f"{str(out)!r} is not an empty folder; a front needs a new --out folder")
        with _recording(args, outputs.ensure_dir(out), None) as recording:
            front = run_front(out, config, recording=recording, on_level=lambda row: print(
                f"Ms <= {row['ms_bound']:g}: {row['knobs']}, held-out ISE mean {row['held_out_ise_mean']:.1f}, "
                f"feasible {row['feasible']}", flush=True))
        print(front["table"])
        print(f"wrote front.csv, front.json and front.png to {out}")
        return 0
    previous = preflight(out, config, args.resume)
    done = len(previous["history"]) if previous else 0
    total = expected_iterations(config)
    with _recording(args, outputs.ensure_dir(out), tune_blueprint(config)) as recording, \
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

        result = tune(out, config, resume=args.resume, on_iteration=show, on_stage=stage, recording=recording)
    print(summary_lines(config, result))
    print(f"wrote result.json, report.md, history.csv and figures to {out}")
    if not result["feasible"]:
        print(f"remus-jax: error: no point in the box meets every hard goal; the least-violating point is printed "
              f"above (largest violation {100 * result['violation']:.1f}% of its bound)", file=sys.stderr)
        return 3
    return 0


def _shown(value, spec: str) -> str:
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
            lines.append(f"{fleet}: which vehicles the fin can hold is not assessed on the 6-DOF plant")
        elif entry["fin_limit_deg"] is not None:
            lines.append(f"{fleet}: {entry['unholdable']} of {entry['n']} vehicles ({100 * entry['fraction']:.1f}%) "
                         f"cannot hold depth with any controller (steady fin up to {entry['steady_fin_max_deg']:.1f} "
                         f"deg against the {entry['fin_limit_deg']:g} deg limit)"
                         + ("; left out of the objective" if entry["unholdable"] else ""))
    peak = held["peak_applied_fin_max_rad"]
    lines.append(f"held-out ({held['n']} vehicles): objective {_shown(held['objective'], '.4g')} against "
                 f"{_shown(paper['objective'], '.4g')} at the paper's values; ISE mean {_shown(held['ise_mean'], '.1f')} "
                 f"against {_shown(paper['ise_mean'], '.1f')}; holdable vehicles stable "
                 f"{_shown(held['holdable_stable_fraction'], '.4f')}; peak applied fin "
                 f"{_shown(None if peak is None else math.degrees(peak), '.1f')} deg, at the limit "
                 f"{_shown(held['saturated_time_mean_s'], '.1f')} s on average (over the stable vehicles; '-': none)")
    lines.append(f"{'hard goal':>38}  {'bound':>8}  {'train':>9}  {'held-out':>9}  met")
    for row in result["constraints"]["goals"]:
        lines.append(f"{row['name']:>38}  {row['sense']} {row['bound']:<5g}  {_shown(row['train'], '>9.4g')}  "
                     f"{_shown(row['held_out'], '>9.4g')}  {'yes' if row['met'] else 'NO'}")
    lines.append(result["report"]["table"])
    return "\n".join(lines)


def _steps(args: argparse.Namespace) -> None:
    from experiments.batch import check_memory
    from experiments.steps import HEAVE, RATE_PD, STEP_SCENARIO, TUNED, check_steps, controllers, run_steps, \
        steps_blueprint

    config = build_run_config(args, RunConfig(scenario=STEP_SCENARIO))
    # The cheap checks first: the knobs' bounds (in the specs), the steps and the delay; then the designs.
    specs = controllers(tuple(args.tuned or TUNED), tuple(args.heave or HEAVE), tuple(args.rate_pd or RATE_PD))
    plant = _plant(args, nonlinear=True)
    dataclasses.replace(config, plant=plant).check()
    steps_m = check_steps(args.step, specs, config)
    # Every controller's run on both plants, for each step, is kept whole.
    check_memory(1, 1, scenario=config.scenario, stored=2 * len(specs) * len(steps_m))
    out = outputs.ensure_dir(args.out)
    with _recording(args, out, steps_blueprint(steps_m, tuple(specs))) as recording:
        result = run_steps(out, config, steps_m=steps_m, specs=specs, plant=plant, recording=recording)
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
    reproduce.add_argument("--out", type=_folder, default=Path("runs/reproduce"), help="output folder")
    _scenario_arguments(reproduce, scenarios=False, plants="linear")
    reproduce.add_argument("--lam", type=float, help="H2 lambda [s] (default 10.2)")
    reproduce.add_argument("--lam-bar", type=float, help="H2 lambda-bar [s] (default 15.8)")
    reproduce.add_argument("--samples", type=_count, default=1000,
                           help="uncertain vehicles for Figs. 5-6 (default 1000)")
    reproduce.add_argument("--seed", type=_seed, default=0, help="PRNG seed of the uncertain vehicles")
    _rerun_argument(reproduce)
    reproduce.set_defaults(run=_reproduce, default_precision=64)

    simulate = commands.add_parser("simulate", help="simulate one vehicle through one cascade")
    simulate.add_argument("--out", type=_folder, default=Path("runs/simulate"), help="output folder")
    _scenario_arguments(simulate)
    _controller_arguments(simulate)
    _rerun_argument(simulate)
    simulate.set_defaults(run=_simulate, default_precision=64)

    batch = commands.add_parser("batch", help="evaluate one cascade over a fleet of uncertain vehicles")
    batch.add_argument("--samples", type=_count, default=1000, help="vehicles to sample (default 1000)")
    batch.add_argument("--seed", type=_seed, default=0, help="PRNG seed (default 0)")
    batch.add_argument("--chunk-size", type=_count, default=10_000,
                       help="vehicles per compiled call (default 10000)")
    batch.add_argument("--out", type=_folder, default=Path("runs/batch"), help="output folder")
    _scenario_arguments(batch)
    _controller_arguments(batch)
    _uncertain_argument(batch)
    _rerun_argument(batch)
    cluster.add_arguments(batch)
    batch.set_defaults(run=_batch, default_precision=32)

    steps = commands.add_parser("steps", help="depth steps on the nonlinear 6-DOF REMUS, fin saturating, "
                                              "beside the linear plant")
    steps.add_argument("--out", type=_folder, default=Path("runs/steps"), help="output folder")
    steps.add_argument("--step", type=float, nargs="+", default=[1.0, 5.0, 10.0], help="step sizes [m]")
    steps.add_argument("--tuned", type=float, nargs=2, metavar=("LAM", "LAM_BAR"),
                       help="the tuned H2 values (default 1.82 6.52, where remus-jax tune ends)")
    steps.add_argument("--heave", type=float, nargs=3, metavar=("LAM", "LAM_BAR", "K_Q"),
                       help="the heave-aware H2 cascade's values (default 1 10 1.5)")
    steps.add_argument("--rate-pd", type=float, nargs=3, metavar=("KP", "TAU_D", "GAMMA"),
                       help="the PD on the pitch rate (default 0.3 3 -0.3)")
    _scenario_arguments(steps, scenarios=False, plants="nonlinear", defaults=(0.05, 400.0))
    _rerun_argument(steps)
    steps.set_defaults(run=_steps, default_precision=64)

    tune_parser = commands.add_parser("tune", help="auto-select lambda and lambda-bar against an uncertain fleet")
    tune_parser.add_argument("--config", type=Path,
                             help="TOML file: [scenario], [vehicle], [design], [tuning], [goals]")
    tune_parser.add_argument("--out", type=_folder, help="output folder (default runs/tune-<timestamp>)")
    tune_parser.add_argument("--resume", action="store_true", help="continue the run checkpointed in --out")
    tune_parser.add_argument("--samples", type=_count, help="training vehicles (default 1000)")
    tune_parser.add_argument("--held-out", type=_count, help="held-out vehicles (default 10000)")
    tune_parser.add_argument("--landscape", type=_landscape, metavar="off|N",
                             help="landscape.png: N grid points per knob, or off for none (default 15; 9 on the "
                                  "6-DOF plant)")
    tune_parser.add_argument("--seed", type=_seed, help="training seed (default 0; held-out uses 1)")
    tune_parser.add_argument("--controller", choices=TUNABLE,
                             help="h2: lambda, lambda-bar (default); pd: the rate-PD inside a P depth loop by its "
                                  "loop gains k_theta, k_q, k_z (reported also as Prestero's Kp, tau_d, gamma); "
                                  "h2_heave (with --plant nonlinear): lambda, lambda-bar and the pitch-rate SAS k_q")
    tune_parser.add_argument("--method", choices=("lbfgs", "adam", "paper-grid"),
                             help="optimiser (default lbfgs), or paper-grid: the paper's manual 0.01 tau stepping")
    tune_parser.add_argument("--max-iterations", type=_count, help="iterations at most per outer iteration "
                                                                   "(default 15)")
    tune_parser.add_argument("--dt", type=float, help="step [s] (default 0.05)")
    tune_parser.add_argument("--horizon", type=float,
                             help="simulated time [s] (default: the scenario's, 600 deployment, 1300 paper)")
    tune_parser.add_argument("--precision", type=int, choices=(32, 64), help="floating-point bits (default 32)")
    _scenario_choice(tune_parser, default="deployment")
    _limit_arguments(tune_parser, defaults=("13.6 in both scenarios", "30 in the deployment scenario, none in the "
                                            "paper's", "30 in the deployment scenario, none in the paper's"))
    _uncertain_argument(tune_parser)
    tune_parser.add_argument("--front", action="store_true",
                             help="sweep the Ms goal (1.3 to 3) and tune at each level: front.csv, front.png")
    _plant_arguments(tune_parser)
    _rerun_argument(tune_parser)
    cluster.add_arguments(tune_parser)
    tune_parser.set_defaults(run=_tune, default_precision=32)
    return top


def _compilation_cache() -> None:
    """Keep XLA's compiled programs between runs (a second `remus-jax tune` skips its compile time).

    The folder is $REMUS_JAX_CACHE, by default ~/.cache/remus-jax/xla; an empty value switches it off.
    Every program is kept, the small ones too: a tune compiles a few hundred programs of under
    0.1 s each, which together cost more than its largest one (a few MB in all).
    """
    folder = os.environ.get("REMUS_JAX_CACHE", str(Path.home() / ".cache" / "remus-jax" / "xla"))
    if folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


INTERRUPT_GRACE_S = 3.0
"""After Ctrl-C, a run still inside a compiled computation gets this long to stop on its own
before the process exits anyway (every file it has finished is already in place)."""


_WAKEUP: list = []
"""The watcher's socket pair, once per process (the wakeup fd is process-wide)."""
_INTERRUPT: list = []
"""The message of the command now running (a function: it is written when the interrupt comes), and
whether it has been printed."""


def _interrupt_message(args: argparse.Namespace) -> str:
    """What Ctrl-C prints, as things stand now: a tune with a checkpoint can be resumed; one without cannot."""
    if args.command == "tune" and not args.front:
        if (args.out / "checkpoint.json").exists():
            return (f"remus-jax: interrupted; resume with: remus-jax tune --resume --out {args.out} "
                    "(and the same settings)")
        return ("remus-jax: interrupted before the tune's first checkpoint; there is nothing to resume, "
                "so run it again")
    return "remus-jax: interrupted; the run did not finish (its rerun recording, if any, is left as run.rrd.partial)"


def _exit_promptly_on_interrupt(message: Callable[[], str], reported: threading.Event) -> None:
    """Exit with status 130 within `INTERRUPT_GRACE_S` of Ctrl-C even while XLA runs.

    Python raises KeyboardInterrupt only between bytecodes, which a long compiled call
    delays; the signal's wakeup byte reaches this watcher thread at once.
    """
    _INTERRUPT[:] = [message, reported]
    if _WAKEUP or threading.current_thread() is not threading.main_thread():
        return
    receiver, sender = socket.socketpair()
    sender.setblocking(False)
    try:
        signal.set_wakeup_fd(sender.fileno(), warn_on_full_buffer=False)
    except ValueError:
        return

    def watch() -> None:
        while True:
            data = receiver.recv(16)
            if signal.SIGINT in data:
                time.sleep(INTERRUPT_GRACE_S)
                latest, done = _INTERRUPT
                if not done.is_set():
                    print(latest(), file=sys.stderr, flush=True)
                os._exit(130)

    _WAKEUP[:] = [receiver, sender]  # the sockets live as long as the process
    threading.Thread(target=watch, name="remus-jax-interrupt", daemon=True).start()


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; bad input ends with a one-line error and exit status 2, Ctrl-C with status 130.

    Everything is checked before any output is opened; an output folder this run created
    and left empty is removed."""
    args = parser().parse_args(argv)
    # The one place the environment picks the engine; everything below takes it as an argument.
    args.engine = os.environ.get(ENGINE_VARIABLE, "auto")
    try:
        check_engine(args.engine)
        processes = cluster.requested(args) if hasattr(args, "process_timeout") else None
    except RemusValueError as error:
        print(f"remus-jax: error: {error}", file=sys.stderr)
        return 2
    if processes is not None and args.command == "tune" and args.out is None:
        # Each process would stamp its own time: they must agree on the folder.
        print("remus-jax: error: tune with several processes needs --out (the same folder for every process)",
              file=sys.stderr)
        return 2
    if args.command == "tune" and args.out is None:
        args.out = Path("runs") / time.strftime("tune-%Y%m%d-%H%M%S")
    if args.out.exists() and not args.out.is_dir():
        print(f"remus-jax: error: --out {str(args.out)!r} is a file; it must be a folder", file=sys.stderr)
        return 2
    jax.config.update("jax_enable_x64", (args.precision or args.default_precision) == 64)
    _compilation_cache()
    if processes is not None:
        cluster.join(processes)
        if not cluster.is_writer():
            # Process 0 reports; the others only compute (errors still reach their stderr).
            sys.stdout = open(os.devnull, "w")
    created = not args.out.exists()
    reported = threading.Event()
    _exit_promptly_on_interrupt(lambda: _interrupt_message(args), reported)
    status, failure = 1, "an unexpected error (see its output)"
    try:
        status = args.run(args) or 0
        failure = None
        return status
    except RemusValueError as error:
        print(f"remus-jax: error: {error}", file=sys.stderr)
        status, failure = 2, str(error)
        return status
    except KeyboardInterrupt:
        reported.set()
        print(_interrupt_message(args), file=sys.stderr, flush=True)
        status = 130
        if processes is not None:
            cluster.finish("interrupted (Ctrl-C)")
        if created:
            _remove_if_empty(args.out)
        # End here: an interpreter shutdown right after an interrupted XLA call can crash.
        sys.stdout.flush()
        os._exit(130)
    finally:
        if processes is not None:
            cluster.finish(failure)
        if status != 0 and created:
            _remove_if_empty(args.out)


if __name__ == "__main__":
    sys.exit(main())
