"""`remus-jax reproduce`: the paper's experiments (Figs. 4-6) with their metrics."""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.commands import Command
from experiments import outputs
from experiments.arguments import (build_run_config, count, open_recording, out_argument, rerun_argument,
                                   scenario_arguments, seed)


def add(commands) -> argparse.ArgumentParser:
    """The `reproduce` command and its flags."""
    reproduce = commands.add_parser("reproduce", help="the paper's nominal experiment (Fig. 4) with metrics")
    out_argument(reproduce, Path("runs/reproduce"))
    scenario_arguments(reproduce, scenarios=False, plants=())
    reproduce.add_argument("--lam", type=float, help="H2 lambda [s] (default 10.2)")
    reproduce.add_argument("--lam-bar", type=float, help="H2 lambda-bar [s] (default 15.8)")
    reproduce.add_argument("--samples", type=count, default=1000,
                           help="uncertain vehicles for Figs. 5-6 (default 1000)")
    reproduce.add_argument("--seed", type=seed, default=0, help="PRNG seed of the uncertain vehicles")
    rerun_argument(reproduce)
    return reproduce


def run(args: argparse.Namespace) -> None:
    from experiments.memory import check_memory
    from experiments.reproduce import reproduce, reproduce_blueprint

    config = build_run_config(args)
    # The envelope keeps about 2000 samples of each run; the nominal and the paper's runs are kept whole.
    check_memory(args.samples, min(args.samples, 10_000), "--samples", scenario=config.scenario, stored=4)
    with open_recording(args, outputs.ensure_dir(args.out), reproduce_blueprint()) as recording:
        reproduce(args.out, config, samples=args.samples, seed=args.seed, recording=recording,
                  on_stage=lambda text: print(text, flush=True))


COMMAND = Command("reproduce", add, run)
