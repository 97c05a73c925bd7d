"""The `remus-jax` command line: argument parsing and wiring, nothing numerical."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path
from typing import Sequence

import jax

from experiments import outputs
from experiments.config import CONTROLLER_NAMES, RunConfig, load_config, parse_assignment
from remus_jax.plant import with_overrides
from remus_jax.validation import RemusValueError


def _scenario_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("scenario")
    group.add_argument("--config", type=Path, help="TOML configuration file (see experiments/config.py)")
    group.add_argument("--dt", type=float, help="step [s] (default 0.01)")
    group.add_argument("--horizon", type=float, help="simulated time [s] (default 1300)")
    group.add_argument("--tau", type=float, help="input delay [s] of the vehicle and of the H2 design (default 0.4)")
    group.add_argument("--fin-limit-deg", type=float, help="stern-plane saturation [deg]; REMUS: 13.6 (default off)")
    group.add_argument("--fin-rate-limit-deg-s", type=float, help="stern-plane rate limit [deg/s] (default off)")
    group.add_argument("--true-pitch-kinematics", action="store_true",
                       help="integrate depth from the true pitch instead of the pitch-loop output theta + d")
    group.add_argument("--exact-delay", action="store_true", help="require tau to be a whole number of steps")
    group.add_argument("--float32", action="store_true",
                       help="simulate in float32 (default float64: single runs are cheap, and float32 leaves "
                            "about 4e-4 m of rounding in the H2 integrators after 130,000 steps)")
    group.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the simulated vehicle (repeatable)")
    group.add_argument("--design-set", action="append", default=[], metavar="NAME=VALUE",
                       help="override a coefficient of the design model (repeatable)")


def _controller_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("controller")
    group.add_argument("--controller", choices=CONTROLLER_NAMES, help="cascade to simulate (default h2)")
    group.add_argument("--lam", type=float, help="H2 pitch performance degree lambda [s] (default 10.2)")
    group.add_argument("--lam-bar", type=float, help="H2 depth performance degree lambda-bar [s] (default 15.8)")
    group.add_argument("--kp", type=float, help="PD proportional gain Kp (default 0.21)")
    group.add_argument("--tau-d", type=float, help="PD derivative time [s] (default 2)")
    group.add_argument("--gamma", type=float, help="depth-loop gain gamma [rad/m] (default -1.3)")
    group.add_argument("--filter-n", type=float, help="PD derivative filter N for pd_filtered (default 20)")


def build_run_config(args: argparse.Namespace) -> RunConfig:
    """Defaults, then the configuration file, then the flags."""
    config = load_config(args.config) if args.config else RunConfig()
    scenario_changes = {
        key: value
        for key, value in (("dt", args.dt), ("horizon", args.horizon))
        if value is not None
    }
    if args.fin_limit_deg is not None:
        scenario_changes["fin_limit"] = math.radians(args.fin_limit_deg)
    if args.fin_rate_limit_deg_s is not None:
        scenario_changes["fin_rate_limit"] = math.radians(args.fin_rate_limit_deg_s)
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
        controller=dataclasses.replace(config.controller, **controller_changes),
    )


def _simulate(args: argparse.Namespace) -> None:
    from experiments.report import format_table, metrics_report
    from remus_jax.simulate import simulate

    config = build_run_config(args)
    out = outputs.ensure_dir(args.out)
    trajectory = simulate(config.vehicle, config.cascade(), config.scenario)
    metrics = metrics_report(trajectory, config.scenario)
    outputs.write_npz(out / "trajectory.npz", **trajectory._asdict())
    outputs.write_json(
        out / "metrics.json",
        {
            "controller": dataclasses.asdict(config.controller),
            "vehicle": dataclasses.asdict(config.vehicle),
            "design": dataclasses.asdict(config.design),
            "scenario": dataclasses.asdict(config.scenario),
            "metrics": metrics,
        },
    )
    print(format_table({config.controller.name: metrics}))
    print(f"wrote {out / 'trajectory.npz'} and {out / 'metrics.json'}")


def _reproduce(args: argparse.Namespace) -> None:
    from experiments.reproduce import reproduce

    reproduce(args.out, build_run_config(args))


def parser() -> argparse.ArgumentParser:
    """The argument parser of `remus-jax`."""
    top = argparse.ArgumentParser(prog="remus-jax", description="Differentiable REMUS depth-autopilot simulator.")
    commands = top.add_subparsers(dest="command", required=True)

    reproduce = commands.add_parser("reproduce", help="the paper's nominal experiment (Fig. 4) with metrics")
    reproduce.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="output folder")
    _scenario_arguments(reproduce)
    reproduce.add_argument("--lam", type=float, help="H2 lambda [s] (default 10.2)")
    reproduce.add_argument("--lam-bar", type=float, help="H2 lambda-bar [s] (default 15.8)")
    reproduce.set_defaults(run=_reproduce)

    simulate = commands.add_parser("simulate", help="simulate one vehicle through one cascade")
    simulate.add_argument("--out", type=Path, default=Path("runs/simulate"), help="output folder")
    _scenario_arguments(simulate)
    _controller_arguments(simulate)
    simulate.set_defaults(run=_simulate)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; bad input ends with a one-line error and exit status 2."""
    args = parser().parse_args(argv)
    jax.config.update("jax_enable_x64", not getattr(args, "float32", False))
    try:
        args.run(args)
    except RemusValueError as error:
        print(f"remus-jax: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
