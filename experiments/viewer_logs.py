"""What each command logs into a rerun recording (`experiments.viewer.Recording`), and the views it opens on.

Entity paths, read top-down:

    run/config                                 the run's settings and results (Markdown)
    <group>/<name>/depth/z, depth/z_d          depth and its reference [m]
    <group>/<name>/pitch/theta, pitch/theta_d  pitch and the depth loop's pitch command [deg]
    <group>/<name>/fin/command, fin/applied    stern plane before and after the limits [deg]
    <group>/<name>/fin/limit                   the fin limit, +-13.6 deg by default
    <group>/<name>/disturbance/d, d1           output disturbances (d in deg, d1 in m)
    fleet/<name>/<signal>/band                 p5, p50, p95 over the fleet (one entity, three series)
    fleet/<name>/<signal>/worst                the vehicle with the largest ISE
    fleet/<name>/<signal>/vehicles             up to 64 vehicles, one multi-series entity
    tuning/loss, lam, lam_bar, grad_norm       per iteration
    tuning/nominal/depth                       the nominal depth response at each iteration
                                               (a line: x in minutes, y the depth in m, down)

<group> is "nominal" (reproduce), "vehicle" (simulate) or "worst" (batch). Timelines:
`sim_time` (a duration, s) for every signal, `iteration` (a sequence) for tuning.
Everything is converted to numpy before it is logged.
"""

from __future__ import annotations

import json
from typing import Mapping, Sequence

import numpy as np
import rerun.blueprint as rrb

from experiments import outputs
from experiments.viewer import Recording
from remus_jax.scenario import REMUS_FIN_LIMIT

FLEET_SUBSAMPLE = 64
"""Fleets log at most this many individual vehicles."""
BAND_COLORS = [(31, 119, 180), (0, 0, 0), (31, 119, 180)]
"""p5, p50, p95 of a fleet in the viewer: bold blue bounds around a bold black median."""
WORST_COLOR = (214, 39, 40)
VEHICLE_COLOR = (170, 170, 170)
FLEET_SIGNALS = {"z": ("depth", 1.0), "theta": ("pitch", np.degrees(1.0)), "delta_s_cmd": ("fin", np.degrees(1.0))}
"""Envelope field -> (entity name, scale to the logged unit)."""


def log_trajectory(recording: Recording, prefix: str, trajectory, fin_limit: float | None = None) -> None:
    """One vehicle's run under `prefix` (see the module docstring for the layout)."""
    if recording.stream is None:
        return
    run = {name: np.asarray(value) for name, value in trajectory._asdict().items()}
    t = run["t"]
    degrees = np.degrees
    limit = degrees(fin_limit if fin_limit is not None else REMUS_FIN_LIMIT)
    signals = {
        "depth/z": (run["z"], "z"), "depth/z_d": (run["z_d"], "z_d"),
        "pitch/theta": (degrees(run["theta"]), "theta"), "pitch/theta_d": (degrees(run["theta_d"]), "theta_d"),
        "fin/command": (degrees(run["delta_s_cmd"]), "command"), "fin/applied": (degrees(run["delta_s"]), "applied"),
        "disturbance/d": (degrees(run["d"]), "d [deg]"), "disturbance/d1": (run["d1"], "d1 [m]"),
    }
    for entity, (values, name) in signals.items():
        recording.series(f"{prefix}/{entity}", t, values, name)
    # The limit is a constant: its two ends are enough for the viewer to draw it.
    ends = np.array([t[0], t[-1]])
    recording.series(f"{prefix}/fin/limit", ends, np.array([[limit, -limit], [limit, -limit]]), ["+limit", "-limit"])


def log_fleet(recording: Recording, name: str, envelope: Mapping, worst=None) -> None:
    """A fleet's p5/p50/p95 bands, its worst vehicle and a subsample of its vehicles, per signal."""
    if recording.stream is None:
        return
    t = np.asarray(envelope["t"])
    # The worst vehicle's full run, thinned to about the envelope's sampling.
    stride = None if worst is None else max(1, len(np.asarray(worst.t)) // len(t))
    for field, (signal, scale) in FLEET_SIGNALS.items():
        prefix = f"fleet/{name}/{signal}"
        # The vehicles first, thin and grey, so that the band is drawn over them.
        runs = np.asarray(envelope["runs"][field])[:FLEET_SUBSAMPLE]
        recording.series(f"{prefix}/vehicles", t, runs.T * scale, [f"vehicle {i}" for i in range(runs.shape[0])],
                         colors=[VEHICLE_COLOR] * runs.shape[0], widths=[0.5] * runs.shape[0])
        recording.series(f"{prefix}/band", t, np.asarray(envelope[field]).T * scale, ["p5", "p50", "p95"],
                         colors=BAND_COLORS, widths=[2.5, 2.5, 2.5])
        if worst is not None:
            values = np.asarray(getattr(worst, field))
            recording.series(f"{prefix}/worst", np.asarray(worst.t)[::stride], values[::stride] * scale, "worst",
                             colors=[WORST_COLOR], widths=[2.0])


def depth_curve(trajectory) -> np.ndarray:
    """(n, 2) points of the depth response: minutes, metres (the 2-D view's y axis points down, like depth)."""
    t, z = np.asarray(trajectory.t), np.asarray(trajectory.z)
    stride = max(1, len(t) // 2000)
    return np.stack([t[::stride] / 60.0, z[::stride]], axis=1)


def _whole_run(timeline: str) -> rrb.VisibleTimeRange:
    """A view's visible range: the whole timeline (the viewer's default is a window near the cursor)."""
    return rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                                end=rrb.TimeRangeBoundary.infinite())


def _series_view(origin: str, timeline: str, name: str | None = None) -> rrb.TimeSeriesView:
    """A time-series view of the whole run; a view with its own `name` (which says how its series
    are drawn) hides its legend."""
    legend = None if name is None else rrb.PlotLegend(visible=False)
    # Both the data shown (time_ranges) and the x axis's initial view (axis_x) span the whole run: with
    # the data range alone, a fleet's views were seen to open on a window at the run's end.
    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    return rrb.TimeSeriesView(origin=origin, name=name or origin, time_ranges=[_whole_run(timeline)],
                              axis_x=rrb.TimeAxis(view_range=whole), plot_legend=legend)


def blueprint(sections: Mapping[str, Sequence[str]], *, iteration_views: Sequence[str] = (),
              curve_views: Sequence[str] = (), names: Mapping[str, str] | None = None) -> rrb.Blueprint:
    """Tabs of time-series views: {tab title: [entity origins]}, plus the run/config text.

    Every time-series view shows its whole run, against `sim_time` (seconds). With
    `iteration_views` (plotted against the `iteration` timeline) or `curve_views` (2-D
    views: the tuning replay), their "tuning" tab comes first and the viewer opens on it,
    on the `iteration` timeline. `names` gives views titles other than their origin.
    """
    names = names or {}
    tabs = [rrb.Vertical(*(_series_view(origin, "sim_time", names.get(origin)) for origin in origins), name=title)
            for title, origins in sections.items()]
    panels = []
    if iteration_views or curve_views:
        views = [_series_view(origin, "iteration") for origin in iteration_views]
        views += [rrb.Spatial2DView(origin=origin, name=f"{origin} (x: min, y: m down)") for origin in curve_views]
        tabs.insert(0, rrb.Grid(*views, name="tuning"))
        panels.append(rrb.TimePanel(state="collapsed", timeline="iteration"))
    tabs.append(rrb.TextDocumentView(origin="run/config", name="config and results"))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), *panels, collapse_panels=True)


def trajectory_views(prefix: str) -> list[str]:
    """The origins of one vehicle's time-series views."""
    return [f"{prefix}/{signal}" for signal in ("depth", "pitch", "fin", "disturbance")]


def fleet_views(name: str) -> list[str]:
    return [f"fleet/{name}/{signal}" for signal, _ in FLEET_SIGNALS.values()]


def fleet_view_names(name: str) -> dict[str, str]:
    """Titles of a fleet's views, which say how each series is drawn (their legends are hidden:
    64 vehicle names would fill them)."""
    return {origin: f"{origin}: p5/p95 blue, p50 black, worst red, {FLEET_SUBSAMPLE} vehicles grey"
            for origin in fleet_views(name)}


def config_document(title: str, settings: Mapping, results: Sequence[str]) -> str:
    """Markdown for run/config: the settings as JSON and the printed results tables."""
    text = json.dumps(outputs.jsonable(settings), indent=2, default=str)
    blocks = "\n\n".join(f"```\n{table}\n```" for table in results)
    return f"# {title}\n\n## Settings\n\n```json\n{text}\n```\n\n## Results\n\n{blocks}\n"
