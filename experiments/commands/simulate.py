"""`remus-jax simulate`: one vehicle through one cascade; trajectory.npz and metrics.json."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from experiments.commands import Command
from experiments import outputs, viewer, viewer_logs
from experiments.arguments import (build_run_config, controller_arguments, open_recording, out_argument,
                                   rerun_argument, scenario_arguments)


def add(commands) -> argparse.ArgumentParser:
    """The `simulate` command and its flags."""
    simulate = commands.add_parser("simulate", help="simulate one vehicle through one cascade")
    out_argument(simulate, Path("runs/simulate"))
    scenario_arguments(simulate)
    controller_arguments(simulate)
    rerun_argument(simulate)
    return simulate


def run(args: argparse.Namespace) -> None:
    from experiments.report import format_table, metrics_report

    from experiments.memory import check_memory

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
    with open_recording(args, out, viewer_logs.blueprint({name: viewer_logs.trajectory_views(f"vehicle/{name}")})) as recording:
        viewer_logs.log_trajectory(recording, f"vehicle/{name}", trajectory, config.scenario.fin_limit)
        recording.text("run/config", viewer_logs.config_document(f"remus-jax simulate: {name}",
                                                            dataclasses.asdict(config), [table]))


COMMAND = Command("simulate", add, run)
