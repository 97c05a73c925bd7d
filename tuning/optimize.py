"""Minimise a fleet cost over a few controller knobs with optax.

The knobs live in a box; the optimiser works on unconstrained u with
theta = theta(lower) + (theta(upper) - theta(lower)) sigmoid(u), theta = log(knob) for a log-scaled
knob and the knob itself for a linear one (`tuning.objective.Box`), so every iterate is
inside the box and L-BFGS sees a smooth problem. Gradients come from forward mode
(`forward_mode`), and `optax.apply_if_finite` drops any update whose gradient is
not finite, so a NaN never reaches the parameters.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from remus_jax.validation import RemusValueError
from tuning.objective import Box, value_and_forward_grad

METHODS = ("lbfgs", "adam")


def forward_mode(function: Callable[..., jax.Array], *, own_program: bool = False) -> Callable[..., jax.Array]:
    """`function(point, args)` with a custom VJP that computes its gradient in `point` by forward mode.

    optax's L-BFGS line search asks for reverse-mode gradients; through a long scan
    those would store the whole trajectory of every vehicle. With a handful of
    parameters, one jvp per parameter costs about as much as a primal run each and
    needs no trajectory memory. `args` (any pytree, e.g. the multipliers of
    `tuning.augmented`) is traced but not differentiated.

    With `own_program`, the value and gradient are one XLA program of their own, which the caller's program
    calls back (`jax.pure_callback`) wherever it asks for either: an L-BFGS iteration traces the objective once
    for its first evaluation and again inside its line search, and inlined, each copy would be compiled (the
    fleet's simulation, tangents and margins twice over in one program); called back, they are compiled once.
    Its arguments then pass through the host, so they must live on one device.
    """
    def value_and_gradient(point, args):
        return value_and_forward_grad(lambda p: function(p, args), point)

    if own_program:
        value_and_gradient = _called_back(jax.jit(value_and_gradient))

    @jax.custom_vjp
    def wrapped(point, args):
        return value_and_gradient(point, args)[0] if own_program else function(point, args)

    def forward(point, args):
        value, gradient = value_and_gradient(point, args)
        return value, (gradient, args)

    def backward(residuals, cotangent):
        gradient, args = residuals
        return cotangent * gradient, jax.tree_util.tree_map(_zero_cotangent, args)

    wrapped.defvjp(forward, backward)
    return wrapped


def _called_back(program: Callable) -> Callable:
    """`program` (jitted) as a host callback: a program that calls it compiles none of it."""

    def call(*operands):
        return jax.pure_callback(program, jax.eval_shape(program, *operands), *operands)

    return call


def single_device(tree) -> bool:
    """Whether every array of `tree` lives on a single device (a host callback may take it)."""
    return all(len(leaf.sharding.device_set) == 1 for leaf in jax.tree_util.tree_leaves(tree)
               if isinstance(leaf, jax.Array))


def _zero_cotangent(leaf):
    """The zero cotangent of an argument that is not differentiated (float0 for integers and booleans)."""
    if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact):
        return jnp.zeros_like(leaf)
    return np.zeros(np.shape(leaf), dtype=jax.dtypes.float0)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Optimiser settings.

    Attributes:
        method: "lbfgs" (default, a fixed training sample) or "adam".
        max_iterations: iterations at most, > 0.
        tolerance: stop when the relative change of the cost over one iteration,
            or the gradient norm (in u) relative to the cost, falls below it.
        learning_rate: Adam's step size in u.
    """

    method: str = "lbfgs"
    max_iterations: int = 30
    tolerance: float = 1e-5
    learning_rate: float = 0.05

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise RemusValueError(f"unknown method {self.method!r}; valid methods are {', '.join(METHODS)}")
        if self.max_iterations < 1:
            raise RemusValueError(f"max_iterations = {self.max_iterations} is not allowed; it must be >= 1")
        if not self.tolerance > 0 or not self.learning_rate > 0:
            raise RemusValueError("tolerance and learning_rate must be > 0")


def to_unconstrained(box: Box, point) -> jax.Array:
    """u for natural parameters `point` strictly inside `box`."""
    low, high = box.encode(box.lower), box.encode(box.upper)
    fraction = (box.encode(point) - low) / (high - low)
    fraction = jnp.clip(fraction, 1e-6, 1 - 1e-6)
    return jnp.log(fraction) - jnp.log1p(-fraction)


def to_theta(box: Box, u: jax.Array) -> jax.Array:
    """theta (`Box.encode`: log for a log-scaled knob) for unconstrained `u`."""
    low, high = box.encode(box.lower), box.encode(box.upper)
    return low + (high - low) * jax.nn.sigmoid(u)


class Iteration(NamedTuple):
    """One optimiser iteration, for histories and progress bars."""

    iteration: int
    loss: float
    params: tuple[float, ...]
    grad_norm: float
    evaluations: int = 1
    """Fleet evaluations (value and gradient) this iteration took, line search included."""


def _transformation(settings: Settings) -> optax.GradientTransformation:
    if settings.method == "lbfgs":
        # A short zoom search: near the optimum, float32 noise makes long searches futile.
        inner = optax.lbfgs(linesearch=optax.scale_by_zoom_linesearch(max_linesearch_steps=8))
    else:
        inner = optax.adam(settings.learning_rate)
    # Never let a non-finite update through, however many come in a row.
    return optax.apply_if_finite(inner, max_consecutive_errors=2**30)


@functools.lru_cache(maxsize=16)
def _stepper(cost: Callable, box: Box, settings: Settings, own_program: bool):
    """The jitted iteration of `minimize`, built once per cost, box and settings (no recompiles); with
    `own_program`, the objective's value and gradient are a program of their own (`forward_mode`)."""
    objective = forward_mode(lambda u, args: cost(to_theta(box, u), args), own_program=own_program)
    transformation = _transformation(settings)
    # L-BFGS keeps the line search's last value and gradient in its state; reuse them.
    value_and_grad = (
        optax.value_and_grad_from_state(objective) if settings.method == "lbfgs" else
        (lambda u, args, state: jax.value_and_grad(objective)(u, args))
    )

    @jax.jit
    def step(u, state, args):
        evaluations = _evaluations(state, settings)
        value, gradient = value_and_grad(u, args, state=state)
        # A non-finite loss poisons the gradient too, so apply_if_finite skips the step.
        gradient = jnp.where(jnp.isfinite(value), gradient, jnp.nan)
        if settings.method == "lbfgs":
            updates, state = transformation.update(gradient, state, u, value=value, grad=gradient,
                                                   value_fn=objective, args=args)
        else:
            updates, state = transformation.update(gradient, state, u)
        if settings.method == "lbfgs":
            evaluations = evaluations + optax.tree_utils.tree_get(state, "num_linesearch_steps")
        return optax.apply_updates(u, updates), state, value, optax.tree_utils.tree_norm(gradient), evaluations

    return step


def minimize(
    cost: Callable[..., jax.Array],
    box: Box,
    start,
    settings: Settings = Settings(),
    *,
    args=None,
    on_iteration: Callable[[Iteration, jax.Array, object], None] | None = None,
    resume: tuple[jax.Array, object, list[Iteration]] | None = None,
    final_value: bool = True,
):
    """Minimise `cost(log_params)` (or `cost(log_params, args)`) over the box from natural parameters `start`.

    Args:
        cost: log parameters -> scalar (pure); with `args`, log parameters and args -> scalar.
        box: bounds on the natural parameters.
        start: natural parameters inside the box.
        settings: optimiser settings.
        args: a pytree handed to `cost` as a traced argument, so that calls with new values
            (new multipliers, say) reuse the compiled iteration.
        on_iteration: called as on_iteration(record, u, state) after every
            iteration, e.g. to checkpoint `u` and the optimiser `state`.
        resume: (u, state, history) of an interrupted run, to continue it.
        final_value: evaluate the cost once more at the final point (else the final loss is nan).

    Returns:
        (natural parameters, final loss, iterations run, converged flag, history);
        the final loss is one more evaluation, of the cost only.
    """
    if args is None:
        cost, args = _without_args(cost), ()
    step = _stepper(cost, box, settings, single_device(args))
    if resume is None:
        u = to_unconstrained(box, start)
        state, history = _transformation(settings).init(u), []
    else:
        u, state, history = resume
        history = list(history)
    converged = _converged(history, settings)
    while not converged and len(history) < settings.max_iterations:
        params = tuple(float(v) for v in box.decode(to_theta(box, u)))
        u, state, value, grad_norm, evaluations = step(u, state, args)
        # The loss and gradient norm belong to `params`, the point this iteration started from.
        record = Iteration(len(history) + 1, float(value), params, float(grad_norm), int(evaluations))
        history.append(record)
        if on_iteration is not None:
            on_iteration(record, u, state)
        converged = _converged(history, settings)
    final = box.decode(to_theta(box, u))
    value = _jitted(cost)(to_theta(box, u), args) if final_value else math.nan
    return tuple(float(v) for v in final), float(value), len(history), converged, history


@functools.lru_cache(maxsize=16)
def _jitted(cost: Callable) -> Callable:
    return jax.jit(cost)


@functools.lru_cache(maxsize=16)
def _without_args(cost: Callable[[jax.Array], jax.Array]) -> Callable:
    """`cost` as a function of (log_params, args) that ignores args (cached, so its stepper is too)."""
    return lambda log_params, args: cost(log_params)


def _evaluations(state, settings: Settings) -> jax.Array:
    """Evaluations an iteration makes before its line search: L-BFGS reuses the last one's value."""
    if settings.method != "lbfgs":
        return jnp.asarray(1)
    return jnp.isinf(optax.tree_utils.tree_get(state, "value")).astype(int)


def initial_state(settings: Settings, u: jax.Array):
    """A fresh optimiser state for `u` (the template a checkpoint's leaves fill)."""
    return _transformation(settings).init(u)


def _converged(history: list[Iteration], settings: Settings) -> bool:
    if len(history) < 2:
        return False
    previous, last = history[-2], history[-1]
    small_change = abs(previous.loss - last.loss) <= settings.tolerance * max(abs(previous.loss), 1.0)
    return small_change or last.grad_norm <= settings.tolerance * max(abs(last.loss), 1.0)
