"""The input delay tau on delta_s: how many whole steps, and a scan that applies it.

A ring buffer carried through `lax.scan` costs a copy of the buffer every step on
XLA:CPU, so a longer delay means a slower simulation. Here the delay line is the
scan itself: the time axis is cut into blocks of n = `delay_steps` steps, the inner
scan over a block consumes the commands the previous block produced (its `xs`) and
emits the commands the next block will apply (its `ys`). The cost per step is then
independent of the delay.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax import lax

from remus_jax.validation import WHOLE_TOLERANCE, RemusValueError, require_positive, require_whole_multiple

Step = Callable[[Any, Any], tuple[Any, jax.Array, Any]]


@dataclasses.dataclass(frozen=True)
class DelayLine:
    """Static shape of the delay: `steps` whole steps, plus up to `spread` more.

    A single vehicle has spread = 0: its tau = (steps + f) dt with 0 <= f < 1. A
    fleet whose tau is uncertain shares one `steps` (from the smallest tau) and
    each vehicle may need up to `spread` extra whole steps; the plant's sampled
    input then has `spread + 2` taps (see `remus_jax.plants.depth_plane.discretize`).
    """

    steps: int
    spread: int = 0
    fractional: bool = True

    def __post_init__(self) -> None:
        if self.steps < 0 or self.spread < 0:
            raise RemusValueError(f"delay line of {self.steps} steps and spread {self.spread}; both must be >= 0")

    @property
    def taps(self) -> int:
        """Delayed command samples the plant sees in one step (one fewer when every
        tau is a whole number of steps, `fractional` = False)."""
        return self.spread + (2 if self.fractional else 1)


def delay_steps(tau: float, dt: float, *, exact: bool = False) -> int:
    """Whole steps in the delay, n = floor(tau / dt).

    Args:
        tau: input delay [s], >= 0.
        dt: step [s], > 0.
        exact: demand tau = n dt. The remainder f = tau/dt - n is otherwise handled
            by the fractional-delay sampling in `remus_jax.plants.depth_plane.discretize`.

    Raises:
        RemusValueError: a bad tau or dt, or `exact` with tau not a multiple of dt.
    """
    require_positive("dt", dt)
    require_positive("tau", tau, allow_zero=True)
    if exact:
        return require_whole_multiple("tau", float(tau), "dt", float(dt))
    ratio = float(tau) / float(dt)
    nearest = round(ratio)
    # A tau that is a whole multiple up to rounding (0.4 / 0.01 = 40.000000000000004,
    # or float32's 0.4 / 0.05 = 8.0000001) is treated as one, so the fractional path
    # is not entered for representation noise.
    if math.isclose(ratio, nearest, rel_tol=WHOLE_TOLERANCE, abs_tol=WHOLE_TOLERANCE):
        return int(nearest)
    return int(math.floor(ratio))


def is_whole(tau: float, dt: float) -> bool:
    """True when tau is a whole number of steps (up to rounding)."""
    ratio = float(tau) / float(dt)
    return math.isclose(ratio, round(ratio), rel_tol=WHOLE_TOLERANCE, abs_tol=WHOLE_TOLERANCE)


def require_whole(tau: float, dt: float, plant: str) -> None:
    """Raise `RemusValueError` unless tau is a whole number of steps of dt, naming `plant` (which needs it) and the
    nearest delays that are."""
    if not is_whole(tau, dt):
        below, above = math.floor(tau / dt) * dt, math.ceil(tau / dt) * dt
        raise RemusValueError(f"{plant} needs the delay to be a whole number of steps: tau = {tau:g} s is "
                              f"{tau / dt:.4g} steps of dt = {dt:g} s; choose tau = {below:g} or {above:g} s, or a "
                              f"dt that divides tau")


def delay_line(tau_min: float, tau_max: float, dt: float, *, exact: bool = False, whole: bool | None = None) -> DelayLine:
    """The `DelayLine` that covers every tau in [tau_min, tau_max].

    `whole` says every tau the line will carry is a whole number of steps (default:
    tau_min and tau_max are, and they are equal); the fractional tap is then left out.
    """
    steps = delay_steps(tau_min, dt, exact=exact)
    if whole is None:
        whole = tau_min == tau_max and is_whole(tau_min, dt)
    return DelayLine(steps=steps, spread=delay_steps(tau_max, dt, exact=exact) - steps, fractional=not whole)


def delayed_scan(step: Step, carry: Any, num_steps: int, n: int, dtype: Any) -> tuple[Any, Any]:
    """Run `step` for `num_steps` steps with its command fed back `n` steps later.

    Args:
        step: `step(carry, delayed) -> (carry, command, sample)`. `delayed` is the
            command issued `n` steps earlier (zero before t = 0); with n = 0 it is
            None and the step applies its own command at once.
        carry: the initial carry.
        num_steps: number of steps (static).
        n: whole delay steps (static).
        dtype: dtype of the command.

    Returns:
        The final carry and the samples stacked along a leading time axis.
    """
    if n == 0:
        def undelayed(state, _):
            state, _command, sample = step(state, None)
            return state, sample

        return lax.scan(undelayed, carry, None, length=num_steps)

    def inner(state, delayed):
        state, command, sample = step(state, delayed)
        return state, (command, sample)

    def block(state, _):
        state, pending = state
        state, (commands, samples) = lax.scan(inner, state, pending)
        return (state, commands), samples

    full_blocks, remainder = divmod(num_steps, n)
    pending = jnp.zeros((n,), dtype)
    (carry, pending), samples = lax.scan(block, (carry, pending), None, length=full_blocks)
    samples = jax.tree_util.tree_map(lambda a: a.reshape((full_blocks * n,) + a.shape[2:]), samples)
    if remainder:
        carry, (_, tail) = lax.scan(inner, carry, pending[:remainder])
        samples = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), samples, tail)
    return carry, samples

