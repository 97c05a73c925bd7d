"""The `remus-jax` command line: the commands (`experiments.commands`) and the process around them (the
XLA cache, Ctrl-C, several processes); nothing numerical."""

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
import contextlib
import shutil
import signal
import sys
import threading
from pathlib import Path
from typing import Sequence

import jax

from experiments import cluster, outputs, run_folder
from experiments.arguments import ENGINE_VARIABLE
from experiments.commands import Command, batch, reproduce, simulate, steps, tune
from experiments.interrupts import exit_promptly_on_interrupt, interrupt_message, stop_signal
from remus_jax.fleet import check_engine
from remus_jax.validation import RemusValueError

COMMANDS: dict[str, Command] = {module.COMMAND.name: module.COMMAND for module in (reproduce, simulate, batch, steps,
                                                                                    tune)}
"""Each command's record (`experiments.commands.Command`), by name."""


def parser() -> argparse.ArgumentParser:
    """The argument parser of `remus-jax`."""
    top = argparse.ArgumentParser(prog="remus-jax", description="Differentiable REMUS depth-autopilot simulator.")
    commands = top.add_subparsers(dest="command", required=True)
    for command in COMMANDS.values():
        command.add(commands)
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


def _remove_if_empty(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        pass


def _disk_full_message(out: Path, error: OSError, removed: list[Path]) -> str:
    """One line for a run that ran out of space: where, how much is left, and what was cleaned up."""
    try:
        free = f"{shutil.disk_usage(out).free / 2**20:.1f} MiB free"
    except OSError:
        free = "free space unknown"
    where = f" writing {error.filename}" if error.filename else ""
    kept = [name for name in run_folder.RESUMABLE if (out / name).exists()]
    cleaned = (f"the {len(removed)} result file{'s' if len(removed) != 1 else ''} this run had written "
               f"{'are' if len(removed) != 1 else 'is'} removed" if removed else "it had written no result files")
    recording = out / "run.rrd.partial"
    if recording.exists():
        recording.unlink()
        cleaned += " and its partial rerun recording is removed"
    if kept:
        cleaned += f"; its checkpoint is kept ({', '.join(kept)})"
    return (f"no space left on the device of --out {str(out)!r} ({free}){where}; the run did not finish, "
            f"{cleaned}; free some space or choose another --out")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; bad input ends with a one-line error and exit status 2, Ctrl-C with status 130 (SIGTERM 143).

    Everything is checked before any output is opened: a folder that holds a finished run's results is
    refused unless --overwrite is given, and a folder another run is writing is refused at once
    (`experiments.run_folder`). An output folder this run created and left empty is removed; a run that
    runs out of disk space removes the result files it had written."""
    args = parser().parse_args(argv)
    command = COMMANDS[args.command]
    # The one place the environment picks the engine; everything below takes it as an argument.
    args.engine = os.environ.get(ENGINE_VARIABLE, "auto")
    try:
        check_engine(args.engine)
        processes = cluster.requested(args) if command.cluster else None
    except RemusValueError as error:
        print(f"remus-jax: error: {error}", file=sys.stderr)
        return 2
    if processes is not None and command.stamped_out is not None and args.out is None:
        # Each process would stamp its own time: they must agree on the folder.
        print(f"remus-jax: error: {command.name} with several processes needs --out (the same folder for every "
              "process)", file=sys.stderr)
        return 2
    args.out = command.out(args)
    if args.out.exists() and not args.out.is_dir():
        print(f"remus-jax: error: --out {str(args.out)!r} is a file; it must be a folder", file=sys.stderr)
        return 2
    try:
        if not getattr(args, "resume", False):
            run_folder.refuse_finished(args.out, args.overwrite)
    except RemusValueError as error:
        print(f"remus-jax: error: {error}", file=sys.stderr)
        return 2
    jax.config.update("jax_enable_x64", command.precision(args) == 64)
    _compilation_cache()
    if processes is not None:
        cluster.join(processes)
        if not cluster.is_writer():
            # Process 0 reports; the others only compute (errors still reach their stderr).
            sys.stdout = open(os.devnull, "w")
    created = not args.out.exists()
    reported = threading.Event()
    exit_promptly_on_interrupt(lambda signum: interrupt_message(args, signum), reported, run_folder.release_held)
    status, failure = 1, "an unexpected error (see its output)"
    with contextlib.ExitStack() as held:
        try:
            if cluster.is_writer():
                held.enter_context(run_folder.held(args.out, args.command))
            files = held.enter_context(outputs.written())
            status = command.run(args) or 0
            failure = None
            return status
        except RemusValueError as error:
            print(f"remus-jax: error: {error}", file=sys.stderr)
            status, failure = 2, str(error)
            return status
        except OSError as error:
            if error.errno not in outputs.DISK_FULL:
                raise
            message = _disk_full_message(args.out, error, outputs.discard(files, keep=run_folder.RESUMABLE))
            print(f"remus-jax: error: {message}", file=sys.stderr)
            status, failure = 1, message
            return status
        except KeyboardInterrupt as error:
            signum = stop_signal(error)
            reported.set()
            print(interrupt_message(args, signum), file=sys.stderr, flush=True)
            status = 128 + signum
            if processes is not None:
                cluster.finish("interrupted (Ctrl-C)" if signum == signal.SIGINT else "terminated (SIGTERM)")
            held.close()
            if created:
                _remove_if_empty(args.out)
            # End here: an interpreter shutdown right after an interrupted XLA call can crash.
            sys.stdout.flush()
            os._exit(status)
        finally:
            if processes is not None:
                cluster.finish(failure)
            held.close()
            if status != 0 and created:
                _remove_if_empty(args.out)


if __name__ == "__main__":
    sys.exit(main())
