"""Figures of runs (matplotlib, Agg backend; angles drawn in degrees)."""

from __future__ import annotations

from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from remus_jax.signals import Trajectory  # noqa: E402

_STYLE = {
    "h2": dict(color="tab:blue", lw=1.4, label="H2, eq. (37)"),
    "h2_printed": dict(color="tab:green", lw=0.9, ls="--", label="H2, gain as printed in eq. (53)"),
    "pd": dict(color="tab:red", lw=1.2, label="Prestero PD"),
}


def nominal_figure(runs: Mapping[str, Trajectory], title: str = "Nominal vehicle (Fig. 4)", fin_limit: float | None = None):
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
            _finish(axis, field, label, fin_limit)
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


REMUS_FIN_LIMIT_DEG = 13.6
"""Drawn on fin plots whose run had no limit, as the REMUS's physical limit."""


def fin_limit_lines(axis, limit_rad: float | None) -> None:
    """The fin limit as dashed red lines at +-limit (the REMUS's 13.6 deg when the run had none)."""
    limit = REMUS_FIN_LIMIT_DEG if limit_rad is None else np.degrees(limit_rad)
    label = f"fin limit +-{limit:.1f} deg" + ("" if limit_rad is not None else " (not in this run's loop)")
    for sign in (1, -1):
        axis.axhline(sign * limit, color="tab:red", lw=0.8, ls="--", label=label if sign > 0 else None)


def _finish(axis, field: str, label: str, fin_limit: float | None) -> None:
    """The fin limit on the fin's axis, then the label, grid and legend of every time-series axis."""
    if field == "delta_s_cmd":
        fin_limit_lines(axis, fin_limit)
    axis.set_ylabel(label)
    axis.grid(alpha=0.3)
    axis.legend(loc="best", fontsize=8)


def report_figure(runs: Mapping[tuple, Trajectory], fin_limit: float | None, pitch_limit: float | None, title: str):
    """Depth, pitch and applied fin of each (vehicle, step) run, one column per step, limits drawn."""
    steps = sorted({step for _, step in runs})
    figure, axes = plt.subplots(3, len(steps), figsize=(6 * len(steps), 8), sharex=True, squeeze=False)
    for column, step in enumerate(steps):
        for (name, run_step), trajectory in runs.items():
            if run_step != step:
                continue
            t = np.asarray(trajectory.t)
            axes[0, column].plot(t, np.asarray(trajectory.z), label=name)
            axes[1, column].plot(t, np.degrees(np.asarray(trajectory.theta)), label=name)
            axes[2, column].plot(t, np.degrees(np.asarray(trajectory.delta_s)), label=f"{name}, applied")
        axes[0, column].axhline(step, color="k", lw=0.6, ls=":", label="z_d")
        axes[0, column].invert_yaxis()
        axes[0, column].set_title(f"{step:g} m step")
        if pitch_limit is not None:
            for sign in (1, -1):
                axes[1, column].axhline(sign * np.degrees(pitch_limit), color="tab:orange", lw=0.8, ls="--",
                                        label="pitch command limit" if sign > 0 else None)
        fin_limit_lines(axes[2, column], fin_limit)
        for axis, label in zip(axes[:, column], ("depth z [m]", "pitch theta [deg]", "fin delta_s [deg]")):
            axis.set_ylabel(label)
            axis.grid(alpha=0.3)
            axis.legend(fontsize=8)
        axes[-1, column].set_xlabel("t [s]")
    figure.suptitle(title)
    figure.tight_layout()
    return figure



def cost_histogram(costs_by_controller: Mapping[str, dict]):
    """ISE histogram of each fleet's stable vehicles (log-spaced bins); the legend counts the
    unstable vehicles it leaves out."""
    figure, axis = plt.subplots(figsize=(7, 4))
    for name, costs in costs_by_controller.items():
        stable = np.asarray(costs["stable"], dtype=bool)
        ise = np.asarray(costs["ise"])[stable]
        left_out = int(stable.size - ise.size)
        label = f"{name} (n = {ise.size} stable; {left_out} unstable not shown)"
        if ise.size:
            bins = np.geomspace(max(ise.min(), 1e-9), ise.max() * 1.0001, 50)
            axis.hist(ise, bins=bins, alpha=0.6, color=_STYLE.get(name, {}).get("color"), label=label)
        else:
            axis.plot([], [], label=f"{name}: all {left_out} vehicles unstable, none shown")
    axis.set_xscale("log")
    axis.set_xlabel("ISE of depth error [m^2 s]")
    axis.set_ylabel("vehicles")
    axis.legend()
    axis.grid(alpha=0.3)
    figure.tight_layout()
    return figure


def envelope_figure(results: Mapping[str, dict], title: str = "Uncertain vehicles (Fig. 5)", fin_limit: float | None = None):
    """Depth, pitch and fin: nominal, p5-p95 band and the worst vehicle, one column per controller."""
    figure, axes = plt.subplots(3, len(results), figsize=(6 * len(results), 9), sharex=True, squeeze=False)
    rows = (("z", "depth z [m]", 1.0), ("theta", "pitch theta [deg]", 180 / np.pi), ("delta_s_cmd", "fin delta_s [deg]", 180 / np.pi))
    for column, (name, result) in enumerate(results.items()):
        envelope, color = result["envelope"], _STYLE.get(name, {}).get("color", "tab:blue")
        for row, (field, label, scale) in enumerate(rows):
            axis = axes[row, column]
            low, mid, high = envelope[field] * scale
            counted = envelope.get("vehicles", {})
            band = "p5-p95" if not counted else (
                f"p5-p95 of {counted['n']} {'stable ' if counted['stable_only'] else ''}vehicles"
                + (f" ({counted['unstable_left_out']} unstable left out)" if counted["unstable_left_out"] else ""))
            axis.fill_between(envelope["t"], low, high, color=color, alpha=0.25, lw=0, label=band)
            axis.plot(np.asarray(result["nominal"].t), np.asarray(getattr(result["nominal"], field)) * scale, color=color, lw=1.2, label="nominal")
            axis.plot(np.asarray(result["worst"].t), np.asarray(getattr(result["worst"], field)) * scale, color="k", lw=0.8, ls="--", label="worst ISE")
            if field == "z":
                axis.invert_yaxis()
            _finish(axis, field, label, fin_limit)
        axes[0, column].set_title(_STYLE.get(name, {}).get("label", name))
    for axis in axes[-1]:
        axis.set_xlabel("t [s]")
    figure.suptitle(title)
    figure.tight_layout()
    return figure


def robustness_figure(responses, title: str = "Robust stability (Fig. 6)"):
    """|T| against 1/|Delta_m| (pitch) and |T1| against 1/|Delta_1m| (depth)."""
    figure, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    omega = np.asarray(responses.omega)
    for axis, T, Delta, loop in (
        (axes[0], responses.T, responses.Delta_m, "pitch"),
        (axes[1], responses.T1, responses.Delta_1m, "depth"),
    ):
        axis.loglog(omega, np.abs(np.asarray(T)), label=f"|T| ({loop})")
        axis.loglog(omega, 1.0 / np.maximum(np.asarray(Delta), 1e-12), ls="--", label="1/|Delta|")
        axis.set_xlabel("omega [rad/s]")
        axis.grid(alpha=0.3, which="both")
        axis.legend()
        axis.set_title(f"{loop} loop: max |T Delta| = {np.max(np.abs(np.asarray(T)) * np.asarray(Delta)):.3f}")
    figure.suptitle(title)
    figure.tight_layout()
    return figure


def comparison_figure(runs: Mapping[str, Trajectory], title: str, fin_limit: float | None = None):
    """Depth, pitch and fin of several runs overlaid (the fin limit drawn)."""
    figure, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for name, trajectory in runs.items():
        t = np.asarray(trajectory.t)
        axes[0].plot(t, np.asarray(trajectory.z), label=name)
        axes[1].plot(t, np.degrees(np.asarray(trajectory.theta)), label=name)
        axes[2].plot(t, np.degrees(np.asarray(trajectory.delta_s)), label=f"{name}, applied")
    axes[0].invert_yaxis()
    fin_limit_lines(axes[2], fin_limit)
    for axis, label in zip(axes, ("depth z [m]", "pitch theta [deg]", "fin delta_s [deg]")):
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    figure.suptitle(title)
    figure.tight_layout()
    return figure


def steps_figure(runs: Mapping[tuple, Trajectory], steps_m, names, plants: tuple[str, str]):
    """Depth (top of each cell) of each controller (column) for each step (row) on two plants (`runs`' keys are
    (step, controller, plant name)): the first solid, the second (the paper's model) dashed."""
    figure, axes = plt.subplots(len(steps_m), len(names), figsize=(4 * len(names), 2.8 * len(steps_m)),
                                sharex=True, squeeze=False)
    for row, step_m in enumerate(steps_m):
        for column, name in enumerate(names):
            axis = axes[row][column]
            for plant, style in zip(plants, (dict(color="tab:blue", lw=1.3, label=f"{plants[0]} (flown)"),
                                             dict(color="tab:gray", lw=1.0, ls="--", label=f"{plants[1]} (paper)"))):
                trajectory = runs[(step_m, name, plant)]
                axis.plot(np.asarray(trajectory.t), np.asarray(trajectory.z), **style)
            axis.axhline(step_m, color="k", lw=0.6, ls=":")
            axis.set_ylim(3 * step_m, -1.5 * step_m)
            axis.grid(alpha=0.3)
            if row == 0:
                axis.set_title(name)
            if column == 0:
                axis.set_ylabel(f"{step_m:g} m step: z [m]")
    axes[0][0].legend(fontsize=8)
    for axis in axes[-1]:
        axis.set_xlabel("t [s]")
    figure.suptitle("Depth steps with the fin limited to 13.6 deg")
    figure.tight_layout()
    return figure
