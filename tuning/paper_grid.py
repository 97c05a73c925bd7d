"""The paper's manual tuning procedure, as a baseline for the gradient tuner.

Section 3.3 of the paper recommends the procedure of Zhang et al. (2006): start
with small performance degrees and increase lambda and lambda-bar monotonically,
normally in steps of 0.01 tau, until the required pitch and depth loop responses
are obtained. Here the requirement is the paper's own acceptance test, checked on
every training vehicle: the pitch loop passes when its robust margin
max |T Delta_m| is below the bound, the depth loop when its margin
max |T1 Delta_1m| is below the bound and every simulated vehicle is stable. Each
step raises the knob of every loop that fails, and simulates the whole training
fleet again (that is what a person looking at the responses does).
"""

from __future__ import annotations

from typing import Callable, NamedTuple


class GridCheck(NamedTuple):
    """What one candidate (lambda, lambda-bar) gives on the training fleet."""

    objective: float
    pitch_ok: bool
    depth_ok: bool


class GridStep(NamedTuple):
    """One visited candidate, for histories and progress bars."""

    iteration: int
    params: tuple[float, float]
    objective: float
    pitch_ok: bool
    depth_ok: bool


def paper_grid(
    check: Callable[[float, float], GridCheck],
    start: tuple[float, float],
    step: float,
    upper: tuple[float, float],
    *,
    history: list[GridStep] | None = None,
    on_step: Callable[[GridStep], None] | None = None,
) -> tuple[tuple[float, float], list[GridStep], bool]:
    """Raise (lambda, lambda-bar) from `start` by `step` until both loops pass `check`.

    Args:
        check: (lam, lam_bar) -> GridCheck on the training fleet.
        start: the first candidate.
        step: the increment of a failing loop's knob (the paper: 0.01 tau).
        upper: the knobs never pass these; reaching both without passing ends the search.
        history: the steps of an interrupted search, to continue it.
        on_step: called after every visited candidate (checkpoints, progress).

    Returns:
        (the last candidate, every step, whether it met the requirement).
    """
    history = list(history or [])
    if history:
        last = history[-1]
        if last.pitch_ok and last.depth_ok:
            return last.params, history, True
        point = _advance(last, start, step, upper)
        if point is None:
            return last.params, history, False
    else:
        point = (float(start[0]), float(start[1]))
    while True:
        result = check(*point)
        record = GridStep(len(history) + 1, point, float(result.objective), bool(result.pitch_ok),
                          bool(result.depth_ok))
        history.append(record)
        if on_step is not None:
            on_step(record)
        if record.pitch_ok and record.depth_ok:
            return point, history, True
        following = _advance(record, start, step, upper)
        if following is None:
            return point, history, False
        point = following


def _advance(record: GridStep, start: tuple[float, float], step: float,
             upper: tuple[float, float]) -> tuple[float, float] | None:
    """The next candidate after a failing `record`, or None when no failing knob can rise."""
    passed = (record.pitch_ok, record.depth_ok)
    point = []
    for value, first, high, ok in zip(record.params, start, upper, passed):
        if not ok and value < high:
            # The start plus a whole number of steps, not a running sum, so the grid does not drift.
            value = min(first + (round((value - first) / step) + 1) * step, high)
        point.append(value)
    return None if tuple(point) == tuple(record.params) else (point[0], point[1])
