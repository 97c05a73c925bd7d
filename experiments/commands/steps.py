"""`remus-jax steps`: depth steps on the 6-DOF REMUS, fin saturating, beside the linear plant."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from experiments.commands import Command
from experiments import outputs
from experiments.arguments import build_run_config, open_recording, out_argument, rerun_argument, scenario_arguments
from experiments.plant_arguments import chosen_plant
from experiments.config import RunConfig
from remus_jax.plants.flying import SixDofPlant


def add(commands) -> argparse.ArgumentParser:
    """The `steps` command and its flags."""
    steps = commands.add_parser("steps", help="depth steps on the nonlinear 6-DOF REMUS, fin saturating, "
                                              "beside the linear plant")
    out_argument(steps, Path("runs/steps"))
    steps.add_argument("--step", type=float, nargs="+", default=[1.0, 5.0, 10.0], help="step sizes [m]")
    steps.add_argument("--tuned", type=float, nargs=2, metavar=("LAM", "LAM_BAR"),
                       help="the tuned H2 values (default 1.82 6.52, where remus-jax tune ends)")
    steps.add_argument("--heave", type=float, nargs=3, metavar=("LAM", "LAM_BAR", "K_Q"),
                       help="the heave-aware H2 cascade's values (default 1 10 1.5)")
    steps.add_argument("--rate-pd", type=float, nargs=3, metavar=("KP", "TAU_D", "GAMMA"),
                       help="the PD on the pitch rate (default 0.3 3 -0.3)")
    scenario_arguments(steps, scenarios=False, plants=(SixDofPlant,), defaults=(0.05, 400.0),
                       limits=("13.6", "none", "30"))
    rerun_argument(steps)
    return steps


def run(args: argparse.Namespace) -> None:
    from experiments.memory import check_memory
    from experiments.steps import HEAVE, RATE_PD, STEP_SCENARIO, TUNED, check_steps, controllers, run_steps, \
        steps_blueprint

    config = build_run_config(args, RunConfig(scenario=STEP_SCENARIO))
    # The cheap checks first: the knobs' bounds (in the specs), the steps, the memory and the delay; then the
    # designs, which trim a 6-DOF vehicle.
    specs = controllers(tuple(args.tuned or TUNED), tuple(args.heave or HEAVE), tuple(args.rate_pd or RATE_PD))
    steps_m = check_steps(args.step, config)
    # Every controller's run on both plants, for each step, is kept whole.
    check_memory(1, 1, scenario=config.scenario, stored=2 * len(specs) * len(steps_m))
    plant = chosen_plant(args, only=SixDofPlant)
    dataclasses.replace(config, plant=plant).check()
    for spec in specs.values():
        spec.build(config.design, config.scenario.dt, plant.design_model)
    out = outputs.ensure_dir(args.out)
    with open_recording(args, out, steps_blueprint(steps_m, tuple(specs))) as recording:
        result = run_steps(out, config, steps_m=steps_m, specs=specs, plant=plant, recording=recording)
    print(result["table"])
    print(f"wrote {out / 'steps.json'} and {out / 'steps.png'}")


COMMAND = Command("steps", add, run)
