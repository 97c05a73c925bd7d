"""`remus-jax batch`: one cascade over a fleet of uncertain vehicles; summary.json and the figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from experiments.commands import Command
from experiments import cluster, outputs
from experiments.arguments import (build_run_config, controller_arguments, count, open_recording, out_argument,
                                   rerun_argument, scenario_arguments, seed, uncertain_argument)
from remus_jax.scenario import SETTLE_WINDOW


def add(commands) -> argparse.ArgumentParser:
    """The `batch` command and its flags."""
    batch = commands.add_parser("batch", help="evaluate one cascade over a fleet of uncertain vehicles")
    batch.add_argument("--samples", type=count, default=1000, help="vehicles to sample (default 1000)")
    batch.add_argument("--seed", type=seed, default=0, help="PRNG seed (default 0)")
    batch.add_argument("--chunk-size", type=count, default=10_000,
                       help="vehicles per compiled call (default 10000)")
    out_argument(batch, Path("runs/batch"))
    scenario_arguments(batch)
    controller_arguments(batch)
    uncertain_argument(batch)
    rerun_argument(batch)
    cluster.add_arguments(batch)
    return batch


def run(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from experiments.batch import batch_blueprint, run_batch
    from experiments.memory import check_memory

    config = build_run_config(args)
    check_memory(args.samples, min(args.chunk_size, args.samples), "--samples", scenario=config.scenario, stored=2)
    out = outputs.ensure_dir(args.out)
    with open_recording(args, out, batch_blueprint(config.controller.name)) as recording, \
            tqdm(total=args.samples, unit="vehicle", desc="fleet", disable=None if cluster.is_writer() else True) \
            as bar:
        result = run_batch(out, config, args.samples, args.seed, chunk_size=args.chunk_size, recording=recording,
                           on_chunk=lambda done, total: bar.update(done - bar.n))
    summary = result["summary"]
    number = lambda key, digits: "-" if summary[key] is None else f"{summary[key]:.{digits}f}"  # noqa: E731
    print(f"{summary['n']} vehicles, stable fraction {summary['stable_fraction']:.4f} "
          f"({summary['n_unstable']} unstable, left out of the statistics), "
          f"ISE mean {number('ise_mean', 1)} (p95 {number('ise_p95', 1)}, max {number('ise_max', 1)}), "
          f"robust margins of eq. (8)'s set (Fig. 6) pitch {summary['robust']['pitch_max_T_Delta']:.3f} depth "
          f"{summary['robust']['depth_max_T_Delta']:.3f}, {summary['vehicle_steps_per_s']:.3g} vehicle-steps/s "
          f"on the {summary['engine']} engine")
    margins = summary["margins"]
    print(f"worst classical margins at the fin: {margins_text(margins)}")
    for name, model in summary.get("models", {}).items():
        print(f"model {name} ({model['n']} vehicles, {model['unstable']} unstable): worst {margins_text(model['margins'])}")
    band, rate = summary["depth_band_m"], summary["fin_rate_rms_deg_s"]
    if band is not None:
        print(f"depth band over the last {SETTLE_WINDOW:g} s (peak-to-peak, noise included): p50 {band['p50']:.3f} m, "
              f"p95 {band['p95']:.3f} m, max {band['max']:.3f} m; RMS applied fin rate p50 {rate['p50']:.2f} deg/s, "
              f"p95 {rate['p95']:.2f} deg/s; {summary['losing_depth']['count']} vehicles settle noise-free but lose "
              f"their depth under the noise (a band over {summary['losing_depth']['band_over_m']:g} m)")
    print(f"wrote {out / 'summary.json'}, {out / 'histogram.png'} and {out / 'envelope.png'}")


def margins_text(worst: dict) -> str:
    """The worst margins of a fleet, or where some loop grows (a negative slowest decay) that they do not apply."""
    from experiments.report import disk_text

    decay = worst.get("decay_rate_per_s")
    text = (f"Ms {worst['ms']:.2f}, PM {worst['phase_margin_deg']:.1f} deg, DM {worst['delay_margin_s']:.2f} s, disk "
            f"margin {disk_text(worst['disk_margin'])}")
    if decay is None:
        return text
    if decay < 0:
        return (f"none: some loop grows (slowest decay {decay:.3g} 1/s < 0), and the margins of an unstable loop "
                f"do not apply")
    return f"{text}, slowest decay {decay:.3g} 1/s"


COMMAND = Command("batch", add, run, default_precision=32, cluster=True)
