"""The `remus-jax` commands, one module each, each declared by one record (`Command`) that `experiments.cli` reads:
its name, how it adds its flags, how it runs, where it writes and at what precision, and whether it runs on
several processes. A new command is one module with a `COMMAND` and one entry in `experiments.cli.COMMANDS`."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Callable


@dataclasses.dataclass(frozen=True)
class Command:
    """One command of `remus-jax`.

    Attributes:
        name: its name on the command line.
        add: (the subparsers) -> its parser, with its flags (--out among them).
        run: (the parsed arguments) -> its exit status (None: 0).
        default_precision: its floating-point bits unless --precision gives them (32 or 64).
        cluster: it takes the flags that make it one of several processes (`experiments.cluster`).
        stamped_out: where --out is not given, a new folder per run, this prefix and the time (e.g.
            runs/tune-20261224-081500); None: the parser's own default.
    """

    name: str
    add: Callable[[argparse._SubParsersAction], argparse.ArgumentParser]
    run: Callable[[argparse.Namespace], int | None]
    default_precision: int = 64
    cluster: bool = False
    stamped_out: str | None = None

    def out(self, args: argparse.Namespace) -> Path:
        """The run's output folder: the given one, the parser's default, or a new stamped one."""
        if args.out is None and self.stamped_out is not None:
            return Path(self.stamped_out + time.strftime("-%Y%m%d-%H%M%S"))
        return args.out

    def precision(self, args: argparse.Namespace) -> int:
        """The floating-point bits of the run: --precision, or this command's own."""
        return getattr(args, "precision", None) or self.default_precision
