"""The command line's shared pieces: flag groups, their parsers, and the `RunConfig` they build.

Each command (`experiments.commands`) adds its own flags from these groups and reads them back through
`build_run_config`; nothing here computes.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from experiments import viewer
from experiments.config import RunConfig, SEED_LIMIT, load_config, parse_assignment, parse_uncertain
from experiments.plant_arguments import chosen_plant, plant_arguments, with_plant_delay
from remus_jax.controllers.families import FAMILIES, KNOBS, family
from remus_jax.plants.depth_plane import with_overrides
from remus_jax.scenario import DEPLOYMENT
from remus_jax.uncertainty import PAPER_UNCERTAINTY
from remus_jax.validation import RemusValueError

ENGINE_VARIABLE = "REMUS_JAX_ENGINE"
"""Set to "scan" to keep every fleet of a command on the `lax.scan` path, or "native" to insist on the kernel
(`remus_jax.fleet.ENGINES`; default "auto"). Read once, when the command starts."""

def limit(text: str) -> float | None:
    """A limit (in degrees) or a rate, or none/off for none."""
    if text.strip().lower() in ("none", "off"):
        return None
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or 'none'") from None


def folder(text: str) -> Path:
    """An output folder; an empty name (which would mean the current folder) is refused."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty folder name is not allowed; name a folder, e.g. --out runs/mine")
    return Path(text)


def out_argument(parser: argparse.ArgumentParser, default: Path | None, described: str | None = None) -> None:
    """--out (the output folder, `default` or as `described`) and --overwrite (`experiments.run_folder`)."""
    parser.add_argument("--out", type=folder, default=default,
                        help=f"output folder (default {described or default})")
    parser.add_argument("--overwrite", action="store_true",
                        help="write into an --out that holds a finished run's results, replacing the files of the "
                             "same name (without it such a folder is refused)")


def seed(text: str) -> int:
    """A PRNG seed: a whole number from 0 to 2**32 - 1."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; a seed is a whole number from 0 to "
                                         f"{SEED_LIMIT - 1}")
    return value


def whole_number(text: str, low: int, allowed: str) -> int:
    """`text` as a whole number >= `low`, or an argparse error naming it and `allowed`."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < low:
        raise argparse.ArgumentTypeError(f"{text!r} is not allowed; {allowed}")
    return value


def count(text: str) -> int:
    """A whole number >= 1 (vehicles, iterations, a chunk size)."""
    return whole_number(text, 1, "it must be a whole number >= 1")


def landscape(text: str) -> int:
    """landscape.png's grid points per knob: off (none, 0), or a whole number >= 2."""
    return 0 if text == "off" else whole_number(text, 2, "use off or a whole number of points >= 2")


def limit_arguments(group, *, defaults: tuple[str, str, str]) -> None:
    """The actuator and pitch-command limits; `defaults`: the help's default of each, in that order."""
    fin, rate, pitch = defaults
    group.add_argument("--fin-limit-deg", type=limit, default=argparse.SUPPRESS,
                       help=f"stern-plane saturation [deg], or none; REMUS: 13.6 (default: {fin})")
    group.add_argument("--fin-rate-limit-deg-s", type=limit, default=argparse.SUPPRESS,
                       help=f"stern-plane rate limit [deg/s], or none (default: {rate})")
    group.add_argument("--pitch-limit-deg", type=limit, default=argparse.SUPPRESS,
                       help=f"limit on the depth loop's pitch command theta_d [deg], or none (default: {pitch})")
    group.add_argument("--reference-rate", type=limit, default=argparse.SUPPRESS, metavar="M_S",
                       help="ramp the depth command at this rate [m/s], or none for a step (default: a step, "
                            "except `steps`, which ramps at remus_jax.scenario.GUIDANCE_RATE)")
    group.add_argument("--guidance-reserve-deg", type=limit, default=argparse.SUPPRESS, metavar="DEG",
                       help="slow the ramp where the fin's low-passed angle comes within this of its limit [deg], "
                            "or none for a fixed rate (default: none, except a 6-DOF tune and `steps`, which pace "
                            "their ramp within remus_jax.scenario.GUIDANCE_RESERVE, 2 deg)")


def scenario_choice(group, *, default: str) -> None:
    group.add_argument("--scenario", choices=("paper", "deployment"), default=default,
                       help="paper: the paper's section 4 (unit steps, 1 rad pitch disturbance, no limits); "
                            "deployment: a 5 m step, disturbances inside the fin's authority, measurement noise "
                            f"and the REMUS limits in the loop (remus_jax.scenario.DEPLOYMENT) (default {default})")


LIMIT_DEFAULTS = ("none in the paper's scenario, 13.6 in the deployment one", "none in the paper's scenario, 30 in the "
                  "deployment one", "none in the paper's scenario, 30 in the deployment one")
"""The fin, fin-rate and noise defaults' help of a command with --scenario."""


def scenario_arguments(parser: argparse.ArgumentParser, *, scenarios: bool = True, plants: tuple | None = None,
                        defaults: tuple[float, float] = (0.01, 1300.0),
                        limits: tuple[str, str, str] = LIMIT_DEFAULTS) -> None:
    """The scenario's flags. `plants`: None (--plant, --model and every plant's settings), or the plant classes the
    command flies without a choice: one (its settings only) or none (the paper's model alone). `limits`: the help's
    default fin limit [deg], fin rate limit [deg/s] and noise."""
    group = parser.add_argument_group("scenario")
    group.add_argument("--config", type=Path, help="TOML configuration file (see experiments/config.py)")
    if scenarios:
        scenario_choice(group, default="paper")
    group.add_argument("--dt", type=float, help=f"step [s] (default {defaults[0]:g})")
    group.add_argument("--horizon", type=float, help=f"simulated time [s] (default {defaults[1]:g})")
    group.add_argument("--tau", type=float, help="input delay [s] of the vehicle and of the H2 design (default 0.4)")
    limit_arguments(group, defaults=limits)
    group.add_argument("--no-anti-windup", action="store_true",
                       help="run the H2 controllers without their anti-windup (as eqs. 37 and 49 alone)")
    group.add_argument("--true-pitch-kinematics", action="store_true",
                       help="integrate depth from the true pitch instead of the pitch-loop output theta + d")
    group.add_argument("--exact-delay", action="store_true", help="require tau to be a whole number of steps")
    group.add_argument("--precision", type=int, choices=(32, 64),
                       help="floating-point bits (default 64 for single runs, where float32 leaves about 4e-4 m "
                            "of rounding in the H2 integrators after 130,000 steps; 32 for fleets)")
    if plants is None or plants:
        plant_arguments(group, only=None if plants is None else plants[0])
    group.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the simulated vehicle (repeatable)")
    group.add_argument("--design-set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the design model (repeatable)")


def controller_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("controller")
    group.add_argument("--controller", choices=tuple(FAMILIES), help="cascade to simulate (default h2): " + "; ".join(
        f"{name}: {found.doc}" for name, found in FAMILIES.items()))
    for knob in KNOBS.values():
        group.add_argument(knob.flag, type=float, dest=f"knob_{knob.name}",
                           metavar=knob.flag[2:].upper().replace("-", "_"), help=knob.help)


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
    if "fin_limit" in changes and changes["fin_limit"] is None and "guidance_reserve" not in changes:
        # With no fin there is no reserve to pace by: the ramp keeps its fixed rate.
        changes["guidance_reserve"] = None
    return changes


_SCENARIO_FLAGS = (("fin_limit_deg", "fin_limit", math.radians, "no limit"),
                   ("fin_rate_limit_deg_s", "fin_rate_limit", math.radians, "no limit"),
                   ("pitch_limit_deg", "pitch_command_limit", math.radians, "no limit"),
                   ("reference_rate", "reference_rate", float, "a step"),
                   ("guidance_reserve_deg", "guidance_reserve", math.radians, "a fixed rate"))
"""(flag, Scenario field, conversion to SI, what 'none' means) of the flags `limit_changes` reads."""


def controller_changes(args: argparse.Namespace, config: RunConfig) -> dict:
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
    run = RunConfig(
        scenario=config.scenario.replace(**scenario_changes),
        vehicle=with_overrides(config.vehicle, vehicle_changes),
        design=with_overrides(config.design, design_changes),
        controller=config.controller.changed(**controller_changes(args, config),
                                             **({"anti_windup": False} if args.no_anti_windup else {})),
        plant=chosen_plant(args, default=config.plant, nominal=with_overrides(config.vehicle, vehicle_changes)),
        uncertainty=uncertainty_changes(args, config.uncertainty),
        engine=getattr(args, "engine", "auto"),
    )
    # A model file's delay, unless the flags give one.
    return (run if "tau" in vehicle_changes else with_plant_delay(run)).check()


def uncertain_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--uncertain", action="append", metavar="NAME=SPREAD[:DIST]",
                        help="a parameter of the fleet's uncertainty set, e.g. M_q=0.25 (+-25%%, uniform) or "
                             "U=0.05:truncated_normal; repeat for each; given, it replaces the paper's set "
                             "(M_ds 0.2, M_q 0.25, M_theta 0.25, U 0.1), and merges into the set of a --config "
                             "file's [uncertainty], overriding the entries it names")


def uncertainty_changes(args: argparse.Namespace, current: tuple) -> tuple:
    """The fleets' uncertainty set: `current` (the paper's, or a configuration file's [uncertainty]) with the
    `--uncertain` entries. They replace the paper's set, and merge into a file's other set, each flag
    overriding the entry of its parameter; a parameter given twice is an error."""
    entries = [parse_uncertain(text) for text in getattr(args, "uncertain", None) or ()]
    names = [name for name, _ in entries]
    for name in names:
        if names.count(name) > 1:
            raise RemusValueError(f"--uncertain gives {name} {names.count(name)} times; give each parameter once")
    if not entries:
        return current
    if dict(current) == PAPER_UNCERTAINTY:
        return tuple(entries)
    return tuple((dict(current) | dict(entries)).items())


def rerun_target(text: str):
    try:
        return viewer.parse_target(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def rerun_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rerun", type=rerun_target, default=viewer.Target(),
                        metavar="off|spawn|save[:PATH]|connect[:URL]",
                        help="the rerun recording: off; spawn a viewer; save to PATH (default OUT/run.rrd); or "
                             "connect to a running viewer (default rerun+http://127.0.0.1:9876/proxy). "
                             "spawn and connect also save OUT/run.rrd")


def open_recording(args: argparse.Namespace, out: Path, blueprint) -> "viewer.Recording":
    return viewer.Recording(args.rerun, out, blueprint)
