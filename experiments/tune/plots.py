"""The tune's figures (matplotlib, Agg backend): the search's convergence, the landscape with the goals' boundaries,
the goals' front and the controllers' Bode plot."""

from __future__ import annotations

from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def convergence_figure(history, names=("lambda", "lambda-bar")):
    """Loss and knobs against the iteration of a tuning run."""
    figure, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    iterations = [record.iteration for record in history]
    left.semilogy(iterations, [record.loss for record in history], marker="o")
    left.set_xlabel("iteration")
    left.set_ylabel("training objective")
    left.grid(alpha=0.3, which="both")
    for index, name in enumerate(names):
        right.plot(iterations, [record.params[index] for record in history], marker="o", label=name)
    right.set_yscale("log")
    right.set_xlabel("iteration")
    right.set_ylabel("knob value")
    right.legend()
    right.grid(alpha=0.3, which="both")
    figure.tight_layout()
    return figure


def landscape_figure(lam_grid, lam_bar_grid, values, path, names=("lambda [s]", "lambda-bar [s]"), *,
                     boundaries: Mapping[str, np.ndarray] | None = None, vehicles: int | None = None,
                     log_scaled: tuple[bool, bool] = (True, True)):
    """Filled contours of log10 of the objective over a grid of the first two knobs, the optimiser's path,
    and each hard goal's boundary (where its normalised value g crosses 0), hatched on the side that fails it."""
    figure, axis = plt.subplots(figsize=(7.5, 5.8))
    levels = np.log10(np.maximum(values, 1e-12))
    finite = np.isfinite(levels)
    # Points with no finite objective (no stable vehicle) are drawn at the worst finite level; with none finite, flat.
    shown = np.where(finite, levels, np.max(levels[finite]) if finite.any() else 0.0)
    filled = axis.contourf(lam_grid, lam_bar_grid, shown, levels=24, cmap="viridis")
    if finite.any():
        axis.contour(lam_grid, lam_bar_grid, shown, levels=12, colors="k", linewidths=0.4, alpha=0.5)
    else:
        axis.set_title("no grid point has a finite objective")
    label = "log10 objective" + (f" ({vehicles} training vehicles)" if vehicles else "")
    figure.colorbar(filled, ax=axis, label=label)
    handles = []
    for (name, g), color in zip((boundaries or {}).items(), ("tab:red", "tab:orange", "tab:pink", "w", "tab:cyan")):
        if np.nanmin(g) < 0 < np.nanmax(g):
            axis.contour(lam_grid, lam_bar_grid, g, levels=[0.0], colors=[color], linewidths=2)
            axis.contourf(lam_grid, lam_bar_grid, g, levels=[0.0, np.inf], colors="none", hatches=["//"])
            handles.append(plt.Line2D([], [], color=color, lw=2, label=f"{name} goal boundary (hatched: fails)"))
        elif np.nanmin(g) >= 0:
            handles.append(plt.Line2D([], [], color=color, lw=0, label=f"{name}: fails everywhere shown"))
    axis.plot(path[:, 0], path[:, 1], color="w", marker="o", ms=3, lw=1)
    axis.plot(path[-1, 0], path[-1, 1], color="r", marker="*", ms=12, ls="", label="tuned")
    axis.plot(path[0, 0], path[0, 1], color="w", marker="s", ms=7, ls="", label="start")
    axis.set_xscale("log" if log_scaled[0] else "linear")
    axis.set_yscale("log" if log_scaled[1] else "linear")
    axis.set_xlabel(names[0])
    axis.set_ylabel(names[1])
    axis.legend(handles=axis.get_legend_handles_labels()[0] + handles, fontsize=8, loc="best")
    figure.tight_layout()
    return figure


def front_figure(rows, references, title: str):
    """Held-out ISE, fin activity and pitch-noise-to-fin gain against the achieved worst Ms."""
    panels = (("held_out_ise_mean", "ISE mean [m^2 s]"), ("held_out_fin_activity_mean", "fin activity [rad^2/s]"),
              ("held_out_noise_to_fin_pitch", "pitch noise to fin [rad/rad]"))
    figure, axes = plt.subplots(1, len(panels), figsize=(15, 4.5))
    markers = iter(("*", "s", "^", "D"))
    for axis, (key, label) in zip(axes, panels):
        ms = [row["held_out_ms"] for row in rows]
        axis.plot(ms, [row[key] for row in rows], "o-", color="tab:blue", label="tuned at each Ms goal")
        for row in rows:
            axis.annotate(f"{row['ms_bound']:g}", (row["held_out_ms"], row[key]), fontsize=7,
                          textcoords="offset points", xytext=(3, 3))
        scale = 2 * max(ms)
        for reference, marker in zip(references, markers):
            if reference[key] is None or reference["held_out_ms"] > scale:
                # Nothing to draw on this scale, but say why in the legend.
                why = "no vehicle settles" if reference[key] is None else "off scale"
                axis.plot([], [], marker, ms=9, ls="none",
                          label=f"{reference['label']} ({why}; Ms = {reference['held_out_ms']:.3g})")
                continue
            axis.plot(reference["held_out_ms"], reference[key], marker, ms=9, ls="none", label=reference["label"])
        markers = iter(("*", "s", "^", "D"))
        axis.set_xlabel("worst held-out Ms")
        axis.set_ylabel(label)
        axis.set_yscale("log")
        axis.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=8, loc="upper right")
    figure.suptitle(title + " (labels: the Ms goal)")
    figure.tight_layout()
    return figure


def bode_figure(omega, responses: Mapping[str, np.ndarray], inputs):
    """Magnitude (dB) and phase (deg) of each controller's response (inputs, frequencies) from each input."""
    figure, axes = plt.subplots(2, len(inputs), figsize=(4.2 * len(inputs), 6), sharex=True, squeeze=False)
    for name, response in responses.items():
        for column in range(len(inputs)):
            value = response[column]
            axes[0, column].semilogx(omega, 20 * np.log10(np.maximum(np.abs(value), 1e-12)), label=name)
            axes[1, column].semilogx(omega, np.degrees(np.unwrap(np.angle(value))), label=name)
    for column, label in enumerate(inputs):
        axes[0, column].set_title(label, fontsize=9)
        axes[0, column].set_ylabel("magnitude [dB]")
        axes[1, column].set_ylabel("phase [deg]")
        axes[1, column].set_xlabel("omega [rad/s]")
        for row in range(2):
            axes[row, column].grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    figure.suptitle("Fin law: each measured input to the fin command")
    figure.tight_layout()
    return figure
