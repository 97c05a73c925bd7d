"""Figures of runs (matplotlib, Agg backend; angles drawn in degrees)."""

from __future__ import annotations

from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from remus_jax.simulate import Trajectory  # noqa: E402

_STYLE = {
    "h2": dict(color="tab:blue", lw=1.4, label="H2, eq. (37)"),
    "h2_printed": dict(color="tab:green", lw=0.9, ls="--", label="H2, gain as printed in eq. (53)"),
    "pd": dict(color="tab:red", lw=1.2, label="Prestero PD"),
}


def nominal_figure(runs: Mapping[str, Trajectory], title: str = "Nominal vehicle (Fig. 4)"):
    """The paper's Fig. 4: pitch, depth and fin, H2 in the left column and PD in the right."""
    figure, axes = plt.subplots(3, 2, figsize=(12, 9), sharex=True)
    columns = {0: [name for name in runs if name.startswith("h2")], 1: [name for name in runs if name.startswith("pd")]}
    letters = iter("acebdf")
    for column, names in columns.items():
        for row, (field, label) in enumerate(
            (("theta", "pitch theta [deg]"), ("z", "depth z [m]"), ("delta_s_cmd", "fin delta_s [deg]"))
        ):
            axis = axes[row, column]
            for name in names:
                trajectory = runs[name]
                values = np.asarray(getattr(trajectory, field))
                if field != "z":
                    values = np.degrees(values)
                axis.plot(np.asarray(trajectory.t), values, **_STYLE.get(name, {"label": name}))
            if field == "z" and names:
                axis.plot(np.asarray(runs[names[0]].t), np.asarray(runs[names[0]].z_d), color="k", lw=0.7, ls=":", label="z_d")
                axis.invert_yaxis()
            axis.set_ylabel(label)
            axis.grid(alpha=0.3)
            axis.legend(loc="best", fontsize=8)
    for axis, letter in zip(axes.T.flat, letters):
        axis.set_title(f"({letter})", loc="left", fontsize=9)
    for axis in axes[-1]:
        axis.set_xlabel("t [s]")
    figure.suptitle(title)
    figure.tight_layout()
    return figure


def close(figure) -> None:
    """Release a figure's memory."""
    plt.close(figure)

