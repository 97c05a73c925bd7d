"""A start the search can use: a coarse stabilising sweep over the box on linear models.

A gradient search on a fleet that does not settle only learns how far each point is
from settling. Before tuning on the 6-DOF fleet, `stabilising_start` evaluates a
grid over the box (`POINTS_PER_KNOB` per knob, log or linear as the box searches each) on the margin plants (the full
linearisations of the margin vehicles at trim, `remus_jax.plants.flight_model.flight_fleet`): at each point
the closed loop's spectral radius (`remus_jax.analysis.closed_loop`) of every plant, and it
ranks the points by their worst radius; a grid with no stable point is refined once
(`REFINED_POINTS`). That is cheap (no simulation) and exact for
the linearised loop; a stable radius does not make a loop that settles under the
fin limit, noise and the 6-DOF nonlinearity, so the caller then simulates the best
few on the fleet (`experiments.tune.search.resolve_start`).
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from remus_jax.analysis.closed_loop import spectral_radii
from remus_jax.plants.linear import LinearPlant
from remus_jax.delay import delay_steps
from remus_jax.validation import RemusValueError

POINTS_PER_KNOB = 5
REFINED_POINTS = 9
"""Where the coarse grid holds no point stable on every plant, the sweep is refined to this many
per knob (Prestero's PD on the 6-DOF plant: none of 125 points, 17 of 729)."""


class Start(NamedTuple):
    """The grid points by their worst spectral radius over the plants, smallest first (`ranked`:
    (params, radius) pairs), how many grid points were stable on every plant, and the `extra`
    points asked for beside the grid, as (params, radius) pairs in their order."""

    ranked: list[tuple[tuple[float, ...], float]]
    stable_points: int
    points: int
    extra: tuple[tuple[tuple[float, ...], float], ...] = ()

    @property
    def params(self) -> tuple[float, ...]:
        return self.ranked[0][0]

    @property
    def worst_radius(self) -> float:
        return self.ranked[0][1]


def worst_radius(problem, plants: LinearPlant, steps: int, dt: float, theta) -> float:
    """The largest closed-loop spectral radius over `plants` at one point (theta, the problem's coordinates)."""
    return float(np.max(spectral_radii(plants, problem.cascade(jnp.asarray(theta), dt), dt, steps)))


def stabilising_start(problem, plants: LinearPlant, taus, dt: float, box, points: int = POINTS_PER_KNOB,
                      extra: tuple[tuple[float, ...], ...] = (), held: tuple[float, ...] | None = None) -> Start:
    """The grid points of `box` ranked by their worst closed-loop spectral radius over `plants`
    (and the radius of each `extra` point, e.g. the default start). The grid spans the knobs of the family's
    `Search.sweep`; the others stay at `held` (default: the family's start), e.g. a dynamic controller's filter at
    zero, so that its sweep is the rate-PD's.

    Raises:
        RemusValueError: the plants' delays differ, or are not whole steps of dt.
    """
    steps = {delay_steps(float(tau), dt, exact=True) for tau in np.unique(np.asarray(taus))}
    if len(steps) != 1:
        raise RemusValueError(f"the stabilising sweep needs one delay of whole steps; the fleet has {sorted(steps)}")
    (n,) = steps
    for count in (points, REFINED_POINTS) if points < REFINED_POINTS else (points,):
        ranked, total = _sweep(problem, plants, n, dt, box, count, held)
        if any(radius < 1.0 for _, radius in ranked):
            break
    others = tuple((tuple(point), worst_radius(problem, plants, n, dt, problem.encode(point))) for point in extra)
    return Start(ranked, sum(radius < 1.0 for _, radius in ranked), total, others)


def _sweep(problem, plants: LinearPlant, steps: int, dt: float, box, points: int, held=None):
    """(params, worst radius) of the designable points of a grid with `points` per knob (log or linear, as
    the box searches each knob), smallest radius first, and the number of grid points.

    The design is one compiled program for the whole grid. Inside it a design cannot refuse a point (e.g.
    an SAS gain that leaves the pitch model unstable), so every point that could be used is designed again
    eagerly, where it can: each stable one, and where none is stable, the best until one is designable.
    A point whose loop is not finite is left out."""
    swept = problem.search.sweep
    held = problem.search.start if held is None else held
    axes = [(np.geomspace if log else np.linspace)(low, high, points + 2)[1:-1]
            if swept is None or index in swept else np.asarray([held[index]])
            for index, (low, high, log) in enumerate(zip(box.lower, box.upper, box.scales))]
    design = jax.jit(lambda theta: problem.cascade(theta, dt))
    ranked, total = [], 0
    for point in itertools.product(*axes):
        total += 1
        radius = float(np.max(spectral_radii(plants, design(problem.encode(point)), dt, steps)))
        if np.isfinite(radius):
            ranked.append((tuple(float(v) for v in point), radius))
    ranked.sort(key=lambda entry: entry[1])
    checked, found_one = [], False
    for entry in ranked:
        if entry[1] >= 1.0 and found_one:
            checked.append(entry)
            continue
        if _designable(problem, entry[0], dt):
            checked.append(entry)
            found_one = True
    if not checked:
        raise RemusValueError("no point of the stabilising sweep gives a controller that can be designed")
    return checked, total


def _designable(problem, point: tuple[float, ...], dt: float) -> bool:
    try:
        problem.cascade(problem.encode(point), dt)
    except RemusValueError:
        return False
    return True


PHASE_ONE_ITERATIONS = 3000
"""Adam steps of `toward_the_goals` at most."""
PHASE_ONE_STEP = 0.02
"""Their step in the search's coordinates (log for a log-scaled knob: 2 %; a linear knob's own unit)."""
PHASE_ONE_CHECK = 50
"""Every this many steps the point is checked on every goal (`toward_the_goals`)."""


def toward_the_goals(violations, box, start: tuple[float, ...], slack: float = 0.01,
                     max_iterations: int = PHASE_ONE_ITERATIONS, cheap=None) -> tuple[tuple[float, ...], float]:
    """A phase-one step before the search: from `start`, drive every margin plant inside the goals, with no
    simulation. `violations(theta)` gives each plant's normalised goal values g, (goals, plants)
    (`tuning.problem.vehicle_goal_function`); Adam, in the search's coordinates within the box, minimises
    sum(max(g + slack, 0)^2) + max(g) / 2 over every plant and goal: the sum moves every plant that violates a goal
    (the worst case alone is a max, whose gradient is one plant's and turns at every change of the worst), the max
    keeps the worst in view.

    `cheap`, where given, is the same for fewer goals at a fraction of the cost (the classical margins without the
    decay rate's eigenvalues): the steps take it while every `PHASE_ONE_CHECK` steps the point is checked on every
    goal, and they take `violations` from the first check where a goal only it measures binds. The search stops at
    the first check where every goal is met with `slack`. Returns the checked point with the smallest largest
    violation (0 where every goal is met) and that violation."""
    low, high = box.encode(box.lower), box.encode(box.upper)

    def loss(g):
        return jnp.sum(jnp.maximum(g + slack, 0.0) ** 2) + 0.5 * jnp.max(g)

    steps = {which: jax.jit(jax.grad(lambda theta, which=which: loss(which(theta))))
             for which in {violations, cheap or violations}}
    worst_of = jax.jit(lambda theta: (jnp.max(violations(theta)), jnp.max((cheap or violations)(theta))))
    optimiser = optax.adam(PHASE_ONE_STEP)
    theta = box.encode(start)
    state = optimiser.init(theta)
    best_theta, best, stepping = theta, math.inf, cheap or violations
    for iteration in range(max_iterations + 1):
        if iteration % PHASE_ONE_CHECK == 0 or iteration == max_iterations:
            worst, cheap_worst = (float(value) for value in worst_of(theta))
            if worst < best:
                best_theta, best = theta, worst
            if best <= -slack or iteration == max_iterations:
                break
            if worst > cheap_worst:
                stepping = violations
        updates, state = optimiser.update(steps[stepping](theta), state)
        theta = jnp.clip(optax.apply_updates(theta, updates), low, high)
    point = tuple(float(v) for v in box.decode(best_theta))
    return point, max(best, 0.0)
