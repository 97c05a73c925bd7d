"""The tuned controller as an engineer signs it off: its fin law's Bode plot beside the published design's
(controller.png) and the lines report.md gives it (`remus_jax.controllers.fin_law`)."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np

from experiments import outputs, plots
from experiments.tune import plots as tune_plots
from remus_jax.controllers.fin_law import INPUTS, OUTPUT, FinLaw

BODE_POINTS = 400
"""Frequencies of controller.png, log-spaced from 1e-3 rad/s to the Nyquist frequency."""


def controller_section(out: Path, laws: Mapping[str, FinLaw]) -> str:
    """Write controller.png, the Bode plot of each fin law from each input to the fin, and return report.md's
    section on them (the first law is the tuned one; its matrices are result.json's `controller_state_space`)."""
    dt = next(iter(laws.values())).dt
    omega = np.logspace(-3, np.log10(np.pi / dt), BODE_POINTS)
    figure = tune_plots.bode_figure(omega, {name: law.response(omega) for name, law in laws.items()},
                               [f"{name} -> {OUTPUT}" for name in INPUTS])
    outputs.write_figure(out / "controller.png", figure)
    plots.close(figure)
    (tuned, law), *others = laws.items()
    lines = ["", "## The controller", "",
             f"{tuned}: a discrete fin law of {law.A.shape[0]} states at dt = {law.dt:g} s from "
             f"({', '.join(INPUTS)}) to {OUTPUT}, away from the limits; its A, B, C and D are result.json's "
             "`controller_state_space` (`remus_jax.export.fin_law_to_control` gives it as a python-control "
             "StateSpace).", ""]
    lines += [f"| input | {' | '.join(f'{name} gain at 0.1 / 1 rad/s' for name in laws)} |",
              f"|---|{'---|' * len(laws)}"]
    marks = np.array([0.1, 1.0])
    gains = {name: np.abs(value.response(marks)) for name, value in laws.items()}
    for row, signal in enumerate(INPUTS):
        cells = " | ".join(f"{gains[name][row, 0]:.3g} / {gains[name][row, 1]:.3g}" for name in laws)
        lines.append(f"| {signal} | {cells} |")
    lines += ["", "![controller](controller.png)", ""]
    return "\n".join(lines)
