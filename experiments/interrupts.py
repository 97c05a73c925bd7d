"""Ctrl-C (SIGINT) and SIGTERM on a command: a watcher thread that ends the process promptly even inside a
compiled call, and the one line it prints. SIGTERM (what `kill`, `timeout` and schedulers send) is handled as
Ctrl-C is, and exits 143 where Ctrl-C exits 130."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import sys
import threading
import time
from typing import Callable

INTERRUPT_GRACE_S = 3.0
"""After Ctrl-C, a run still inside a compiled computation gets this long to stop on its own
before the process exits anyway (every file it has finished is already in place)."""


_WAKEUP: list = []
"""The watcher's socket pair, once per process (the wakeup fd is process-wide)."""
STOP_SIGNALS = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated (SIGTERM)"}
"""The signals that stop a command, and how its one line names each; its exit status is 128 + the signal."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Python raises KeyboardInterrupt for SIGINT (the command line catches both)."""

    signum = signal.SIGTERM


def _terminate(signum, frame) -> None:
    raise Terminated()


def stop_signal(error: KeyboardInterrupt) -> int:
    """The signal behind an interrupt: SIGTERM for `Terminated`, else SIGINT."""
    return getattr(error, "signum", signal.SIGINT)


_INTERRUPT: list = []
"""The message of the command now running (a function: it is written when the interrupt comes), and
whether it has been printed."""


def interrupt_message(args: argparse.Namespace, signum: int = signal.SIGINT) -> str:
    """What Ctrl-C (or SIGTERM, `signum`) prints, as things stand now: a tune with a checkpoint can be resumed;
    one without cannot."""
    how = STOP_SIGNALS[signum]
    if args.command == "tune" and not args.front:
        if (args.out / "checkpoint.json").exists():
            return (f"remus-jax: {how}; resume with: remus-jax tune --resume --out {args.out} "
                    "(and the same settings)")
        return (f"remus-jax: {how} before the tune's first checkpoint; there is nothing to resume, "
                "so run it again")
    return f"remus-jax: {how}; the run did not finish (its rerun recording, if any, is left as run.rrd.partial)"


def exit_promptly_on_interrupt(message: Callable[[int], str], reported: threading.Event,
                               release: Callable[[], None] = lambda: None) -> None:
    """Exit with status 130 (143 for SIGTERM) within `INTERRUPT_GRACE_S` of Ctrl-C even while XLA runs;
    `message(signal)` is the line printed, and `release()` cleans up what the run's own exit would have (its folder's
    lock file) before the process ends there.

    Python raises KeyboardInterrupt (here `Terminated` for SIGTERM) only between bytecodes, which a long
    compiled call delays; the signal's wakeup byte reaches this watcher thread at once.
    """
    _INTERRUPT[:] = [message, reported, release]
    if _WAKEUP or threading.current_thread() is not threading.main_thread():
        return
    receiver, sender = socket.socketpair()
    sender.setblocking(False)
    try:
        signal.set_wakeup_fd(sender.fileno(), warn_on_full_buffer=False)
    except ValueError:
        return
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate)

    def watch() -> None:
        while True:
            data = receiver.recv(16)
            signum = next((number for number in STOP_SIGNALS if number in data), None)
            if signum is not None:
                time.sleep(INTERRUPT_GRACE_S)
                latest, done, clean_up = _INTERRUPT
                if not done.is_set():
                    print(latest(signum), file=sys.stderr, flush=True)
                clean_up()
                os._exit(128 + signum)

    _WAKEUP[:] = [receiver, sender]  # the sockets live as long as the process
    threading.Thread(target=watch, name="remus-jax-interrupt", daemon=True).start()
