"""The augmented-Lagrangian outer loop around `tuning.optimize.minimize` (see `tuning.goals`).

Each outer iteration minimises f / f0 + L_A(g; mu, rho) with L-BFGS inside the box
(f0 is f at the start, so the penalty's scale does not depend on the cost's units),
then updates the multipliers and, while the worst violation has not fallen to a
quarter of its last value, multiplies rho by 10. It stops when the goals hold and the
cost has stopped changing, or after `max_outer` iterations.

The point returned is the best end-of-outer-iteration point that meets the goals
without slack, if there is one; otherwise the least-violating one, flagged
infeasible. Outer state is a plain dict so a checkpoint can hold it.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tuning.goals import augmented_term, update_multipliers
from tuning.objective import Box
from tuning.optimize import Iteration, Settings, minimize

INITIAL_PENALTY = 10.0
PENALTY_GROWTH = 10.0
MAX_PENALTY = 1e6
COST_TOLERANCE = 1e-3
"""Outer iterations stop once the cost changes by less than this fraction and the goals hold."""
SLACK_TOLERANCE = 1e-3
"""A normalised constraint this far past its slack (but inside its bound) counts as met."""


class Outcome(NamedTuple):
    """What the constrained search returns."""

    params: tuple[float, ...]
    cost: float
    violation: float
    """Largest normalised constraint value at `params` without slack (<= 0: every goal met)."""
    feasible: bool
    converged: bool
    constraints: list[float]
    """The normalised constraint values (no slack) at `params`, in the order of the active goals."""
    outer: list[dict]
    """One record per outer iteration: params, cost, violation, constraints, multipliers, penalty, inner iterations."""


def fresh_state(constraints: int) -> dict:
    """The outer loop's state before it starts."""
    return {"outer": 0, "multipliers": [0.0] * constraints, "penalty": INITIAL_PENALTY, "scale": None,
            "records": [], "inner_start": 0}


def minimize_augmented(
    evaluate: Callable[..., tuple[jax.Array, jax.Array, jax.Array]],
    box: Box,
    start: tuple[float, ...],
    settings: Settings,
    *,
    data=None,
    max_outer: int = 6,
    state: dict | None = None,
    history: list[Iteration] | None = None,
    resume_inner: tuple | None = None,
    on_iteration: Callable[[Iteration, jax.Array, object, dict], None] | None = None,
    on_outer: Callable[[dict], None] | None = None,
) -> Outcome:
    """Minimise f subject to g <= 0 over the box.

    Args:
        evaluate: log params -> (f, g with slack, g without slack); pure and jit-able. With `data`,
            (log params, data) -> the same.
        data: a pytree handed to `evaluate` as a traced argument, e.g. a fleet laid over several
            processes (`remus_jax.sharding.spread_fleet`), which a jitted function may not close over.
        box, start, settings: as for `minimize`; `settings.max_iterations` caps each outer iteration.
        max_outer: outer iterations at most.
        state, history, resume_inner: a checkpointed outer state, the iterations run so far and,
            mid outer iteration, the inner (u, optimiser state) to continue from.
        on_iteration: called as on_iteration(record, u, optimiser state, outer state) after every
            inner iteration (to checkpoint).
        on_outer: called with the outer state after each outer iteration.
    """
    if data is None:
        evaluate, data = _with_data(evaluate), ()
    if state is None:
        constraints = jax.eval_shape(evaluate, box.encode(start), data)[1].shape[0]
        state = fresh_state(constraints)
    history = [] if history is None else history
    point = tuple(state["records"][-1]["params"]) if state["records"] else tuple(start)
    converged = bool(state["records"]) and state["records"][-1].get("done", False)
    evaluate_jit = jax.jit(evaluate)
    if state["scale"] is None:
        state["scale"] = max(abs(float(evaluate_jit(box.encode(point), data)[0])), 1e-12)

    def inner_cost(log_params, args):
        # The multipliers, penalty and scale are traced arguments: new values reuse the compiled search.
        multipliers, penalty, scale, data = args
        f, g, _ = evaluate(log_params, data)
        return f / scale + augmented_term(g, multipliers, penalty)

    while not converged and state["outer"] < max_outer:
        multipliers = jnp.asarray(state["multipliers"])
        penalty, scale = float(state["penalty"]), float(state["scale"])

        def record(iteration: Iteration, u, opt_state) -> None:
            history.append(iteration._replace(iteration=len(history) + 1))
            if on_iteration is not None:
                on_iteration(history[-1], u, opt_state, state)

        inner_history = [h._replace(iteration=i + 1) for i, h in enumerate(history[state["inner_start"]:])]
        resume = None if resume_inner is None else (*resume_inner, inner_history)
        resume_inner = None
        args = (multipliers, jnp.asarray(penalty, multipliers.dtype), jnp.asarray(scale, multipliers.dtype), data)
        point, _, inner_iterations, inner_converged, _ = minimize(
            inner_cost, box, point, settings, args=args, on_iteration=record, resume=resume, final_value=False)
        f, g, g_true = (np.asarray(v) for v in evaluate_jit(box.encode(point), data))
        violation = float(np.max(g_true, initial=-np.inf))
        previous = state["records"][-1] if state["records"] else None
        state["multipliers"] = [float(v) for v in update_multipliers(g, multipliers, penalty)]
        worst = float(np.max(g, initial=-np.inf))
        # Float32 noise leaves an active constraint a hair past its slack: only a violation of the goal
        # itself (without slack) or a clear one of the slack makes the penalty grow.
        if previous is not None and worst > SLACK_TOLERANCE and worst > 0.25 * max(previous["slack_violation"], 0.0):
            state["penalty"] = min(penalty * PENALTY_GROWTH, MAX_PENALTY)
        small_change = previous is not None and abs(float(f) - previous["cost"]) <= COST_TOLERANCE * abs(float(f))
        done = violation <= 0 and (small_change or (not any(state["multipliers"]) and inner_converged))
        state["outer"] += 1
        state["inner_start"] = len(history)
        state["records"].append({"params": list(point), "cost": float(f), "violation": violation,
                                 "constraints": [float(v) for v in g_true],
                                 "slack_violation": worst, "multipliers": state["multipliers"],
                                 "penalty": penalty, "inner_iterations": inner_iterations,
                                 "inner_converged": bool(inner_converged), "done": bool(done)})
        converged = done
        if on_outer is not None:
            on_outer(state)
    records = state["records"]
    feasible = [r for r in records if r["violation"] <= 0]
    chosen = min(feasible, key=lambda r: r["cost"]) if feasible else min(records, key=lambda r: r["violation"])
    return Outcome(tuple(chosen["params"]), chosen["cost"], chosen["violation"], bool(feasible), converged,
                   chosen["constraints"], records)


def _with_data(evaluate: Callable) -> Callable:
    """`evaluate(log_params)` as a function of (log_params, data) that ignores data."""
    return lambda log_params, data: evaluate(log_params)
