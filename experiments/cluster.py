"""More than one process: joining JAX's multi-process runtime, and a watchdog on the others.

`remus-jax batch` and `remus-jax tune` run as one process per host, all started with
the same flags. They find each other through `jax.distributed.initialize` (a
coordinator at HOST:PORT, the number of processes, this process's index), from the
flags `--coordinator --num-processes --process-id`, from JAX's environment variables
(JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID), or from a SLURM job
(SLURM_NTASKS > 1; JAX's own cluster detection picks the coordinator). CPU collectives
go through gloo. The fleet is then split by `remus_jax.fleet` (every process simulates
its block; the results are gathered), and only process 0 writes files
(`experiments.outputs`), the rerun recording and progress.

A process that never joins, stops, or dies ends every other process within
`--process-timeout` seconds, with one line naming it, instead of a hang.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from typing import NamedTuple

import jax

from remus_jax.validation import RemusValueError

PROCESS_TIMEOUT_S = 60
"""How long a process waits for the others to join, and for a silent one, by default."""
HEARTBEAT_S = 1.0
"""How often each process says it is alive."""
_KEY = "remus-jax/"
_DONE = threading.Event()
"""Set when this process has finished (or failed): its watchdog stops."""


class Processes(NamedTuple):
    """Where this process stands among the others."""

    coordinator: str
    count: int
    index: int
    timeout_s: int
    bind: str | None = None
    """HOST:PORT the coordinator (process 0) listens on: the --coordinator address itself unless
    --coordinator-bind names a wider one (None in a SLURM job: JAX's own default)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags that make a command one of several processes."""
    group = parser.add_argument_group("more than one process (jax.distributed; see README)")
    group.add_argument("--coordinator", metavar="HOST:PORT",
                       help="address of process 0, which every process joins (or JAX_COORDINATOR_ADDRESS; "
                            "found by JAX itself in a SLURM job)")
    group.add_argument("--num-processes", type=int, metavar="N", help="processes in all (or JAX_NUM_PROCESSES, "
                                                                     "SLURM_NTASKS)")
    group.add_argument("--process-id", type=int, metavar="I", help="this process, 0 to N-1 (or JAX_PROCESS_ID, "
                                                                   "SLURM_PROCID)")
    group.add_argument("--coordinator-bind", metavar="HOST",
                       help="the address process 0's coordinator listens on (default: the --coordinator host "
                            "only; e.g. 0.0.0.0 for every interface). The coordinator is unauthenticated: bind "
                            "it no wider than the network the processes share (docs/viewer-and-clusters.md)")
    group.add_argument("--process-timeout", type=int, default=PROCESS_TIMEOUT_S, metavar="S",
                       help=f"seconds to wait for the others to join, or for one that falls silent, before "
                            f"stopping with an error (default {PROCESS_TIMEOUT_S})")


def _environment(name: str) -> int | None:
    text = os.environ.get(name)
    if text is None or not text.strip():
        return None
    try:
        return int(text)
    except ValueError:
        raise RemusValueError(f"environment variable {name}={text!r} is not a whole number") from None


def requested(args: argparse.Namespace) -> Processes | None:
    """The processes the flags and the environment ask for, or None for a single process.

    Raises for an incomplete or inconsistent request, naming what is missing or wrong.
    """
    coordinator = args.coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
    count = args.num_processes if args.num_processes is not None else _environment("JAX_NUM_PROCESSES")
    index = args.process_id if args.process_id is not None else _environment("JAX_PROCESS_ID")
    slurm = _environment("SLURM_NTASKS")
    if count is None and index is None and coordinator is None:
        if slurm is None or slurm <= 1:
            return None
        # A SLURM step of several tasks: JAX reads the node list, task count and rank itself.
        count, index = slurm, _environment("SLURM_PROCID")
        coordinator = ""
    if args.process_timeout < 1:
        raise RemusValueError(f"--process-timeout {args.process_timeout} is not allowed; it must be >= 1 s")
    if count is None:
        given = "--process-id" if index is not None else "--coordinator"
        raise RemusValueError(f"{given} needs --num-processes N (the number of processes, N >= 1), with "
                              "--coordinator HOST:PORT and --process-id for each process")
    if count < 1:
        raise RemusValueError(f"--num-processes {count} is not allowed; it must be a whole number >= 1")
    if index is None:
        raise RemusValueError(f"--num-processes {count} needs --process-id I (this process's index, a whole number "
                              f"from 0 to {count - 1})")
    if not 0 <= index < count:
        raise RemusValueError(f"--process-id {index!r} is not allowed; it must be a whole number from 0 to "
                              f"{count - 1} (--num-processes {count})")
    if coordinator is None:
        raise RemusValueError("--coordinator HOST:PORT (the address of process 0) is required with "
                              "--num-processes")
    if coordinator and (":" not in coordinator or not coordinator.rsplit(":", 1)[1].isdigit()):
        raise RemusValueError(f"--coordinator {coordinator!r} is not HOST:PORT, e.g. node001:23456")
    if coordinator and not 1 <= int(coordinator.rsplit(":", 1)[1]) <= 65535:
        raise RemusValueError(f"--coordinator {coordinator!r}: port {coordinator.rsplit(':', 1)[1]} is not "
                              "allowed; a port is a whole number from 1 to 65535")
    bind_host = getattr(args, "coordinator_bind", None)
    if bind_host is not None and (not bind_host.strip() or ":" in bind_host.strip("[]").replace("::", "")):
        raise RemusValueError(f"--coordinator-bind {bind_host!r} is not allowed; it takes a host or address to "
                              f"listen on, without a port (the port is --coordinator's), e.g. 0.0.0.0")
    if bind_host is not None and not coordinator:
        raise RemusValueError("--coordinator-bind needs --coordinator HOST:PORT (in a SLURM job JAX picks the "
                              "coordinator and its address itself)")
    if count == 1:
        return None
    bind = None
    if coordinator:
        host, port = coordinator.rsplit(":", 1)
        bind = f"{bind_host or host}:{port}"
    return Processes(coordinator, count, index, args.process_timeout, bind)


def join(processes: Processes) -> None:
    """Join the other processes (CPU collectives through gloo), then watch them.

    Within `timeout_s` every process must have joined, else this process ends with a
    one-line error (XLA's own would abort with a stack trace).
    """
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    joined = threading.Event()
    where = processes.coordinator or "the SLURM job's coordinator"

    def give_up() -> None:
        if not joined.wait(processes.timeout_s):
            _stop(f"process {processes.index} of {processes.count}: not every process joined {where} within "
                  f"{processes.timeout_s} s; start all {processes.count} with the same --coordinator and "
                  f"--num-processes, and process ids 0 to {processes.count - 1}")

    threading.Thread(target=give_up, name="remus-jax-join", daemon=True).start()
    # XLA's own deadlines sit past ours, so that the one-line error comes first.
    # Bound to the named host, not to every interface (JAX's default): the coordinator is jax.distributed's
    # unauthenticated gRPC service, which any host that reaches the port could join.
    jax.distributed.initialize(processes.coordinator or None, processes.count, processes.index,
                               initialization_timeout=processes.timeout_s + 30,
                               heartbeat_timeout_seconds=processes.timeout_s + 30,
                               coordinator_bind_address=processes.bind)
    joined.set()
    threading.Thread(target=_watch, args=(processes,), name="remus-jax-watchdog", daemon=True).start()


def _watch(processes: Processes) -> None:
    """Beat this process's counter in the coordinator's key-value store; stop when another's stalls
    or it reports a failure, until this process is done."""
    from jax._src.distributed import global_state

    client = global_state.client
    last = {other: (None, time.monotonic()) for other in range(processes.count) if other != processes.index}
    beat = 0
    while not _DONE.is_set():
        beat += 1
        try:
            client.key_value_set(f"{_KEY}alive/{processes.index}", str(beat), allow_overwrite=True)
            now = time.monotonic()
            for other in list(last):
                failed, finished, value = (_read(client, f"{_KEY}{kind}/{other}") for kind in ("failed", "done",
                                                                                               "alive"))
                if failed is not None:
                    _stop(f"process {other} of {processes.count} stopped with: {failed}")
                seen, since = last[other]
                if finished is not None:
                    del last[other]
                elif value != seen:
                    last[other] = (value, now)
                elif now - since > processes.timeout_s:
                    _stop(f"process {other} of {processes.count} stopped responding (silent for "
                          f"{processes.timeout_s} s); the run is abandoned, and files written so far are complete")
        except Exception as error:  # the coordinator (process 0) is gone
            if processes.index != 0 and not _DONE.is_set():
                _stop(f"lost the coordinator, process 0 ({type(error).__name__}); the run is abandoned")
        _DONE.wait(HEARTBEAT_S)


def _read(client, key: str) -> str | None:
    try:
        return client.key_value_try_get(key)
    except Exception:  # not written
        return None


def finish(error: str | None = None) -> None:
    """Tell the others this process is done (or failed with `error`), and stop watching them."""
    from jax._src.distributed import global_state

    if global_state.client is None or _DONE.is_set():
        return
    _DONE.set()
    try:
        global_state.client.key_value_set(f"{_KEY}{'failed' if error else 'done'}/{jax.process_index()}",
                                          error or "done", allow_overwrite=True)
    except Exception:  # the coordinator is already gone: nothing to tell
        pass


def _stop(message: str) -> None:
    print(f"remus-jax: error: {message}", file=sys.stderr, flush=True)
    os._exit(4)


def is_writer() -> bool:
    """Whether this process writes files, the recording and progress: process 0 (or the only one)."""
    return jax.process_index() == 0
