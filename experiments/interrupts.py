"""Ctrl-C on a command: a watcher thread that ends the process promptly even inside a compiled call,
and the one line it prints."""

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
_INTERRUPT: list = []
"""The message of the command now running (a function: it is written when the interrupt comes), and
whether it has been printed."""


def interrupt_message(args: argparse.Namespace) -> str:
    """What Ctrl-C prints, as things stand now: a tune with a checkpoint can be resumed; one without cannot."""
    if args.command == "tune" and not args.front:
        if (args.out / "checkpoint.json").exists():
            return (f"remus-jax: interrupted; resume with: remus-jax tune --resume --out {args.out} "
                    "(and the same settings)")
        return ("remus-jax: interrupted before the tune's first checkpoint; there is nothing to resume, "
                "so run it again")
    return "remus-jax: interrupted; the run did not finish (its rerun recording, if any, is left as run.rrd.partial)"


def exit_promptly_on_interrupt(message: Callable[[], str], reported: threading.Event) -> None:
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
