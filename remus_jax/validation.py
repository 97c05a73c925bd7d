"""Input checks that turn bad values into one-line errors before any tracing.

Every public constructor in the package calls these on *concrete* values. Inside
`jit`, `vmap` or `grad` the values are tracers and the checks are skipped: the
caller validated the concrete inputs at the edge, and a check on a tracer would
either fail to trace or cost time in the hot path.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np


class RemusValueError(ValueError):
    """A user-supplied value is outside what the model or the tool allows."""


def is_concrete(value: Any) -> bool:
    """True when `value` holds numbers now (not a JAX tracer)."""
    return not isinstance(value, jax.core.Tracer)


def _offender(name: str, value: Any, bad) -> str | None:
    """'name = v' for the first entry of `value` where `bad` holds (None if none)."""
    if not is_concrete(value):
        return None
    array = np.asarray(value, dtype=float)
    mask = np.asarray(bad(array))
    if not mask.any():
        return None
    index = int(np.flatnonzero(mask.ravel())[0])
    where = f" (entry {index} of {array.size})" if array.size > 1 else ""
    return f"{name} = {array.ravel()[index]:g}{where}"


def require_finite(name: str, value: Any) -> None:
    """Raise when a concrete `value` (scalar or array) holds NaN or inf."""
    offender = _offender(name, value, lambda a: ~np.isfinite(a))
    if offender:
        raise RemusValueError(f"{offender} is not finite; a finite number is required")


def require_positive(name: str, value: Any, *, allow_zero: bool = False) -> None:
    """Raise when a concrete `value` (scalar or array) is not finite and > 0 (or >= 0)."""
    require_finite(name, value)
    offender = _offender(name, value, (lambda a: a < 0) if allow_zero else (lambda a: a <= 0))
    if offender:
        raise RemusValueError(f"{offender} is not allowed; it must be {'>= 0' if allow_zero else '> 0'}")


def require_negative(name: str, value: Any, reason: str) -> None:
    """Raise when a concrete `value` (scalar or array) is not finite and < 0."""
    require_finite(name, value)
    offender = _offender(name, value, lambda a: a >= 0)
    if offender:
        raise RemusValueError(f"{offender} is not allowed; it must be < 0 ({reason})")


WHOLE_TOLERANCE = 1e-6
"""A ratio within this (relative) of an integer counts as whole: float32 resolves about 1e-7."""


def require_whole_multiple(name: str, value: float, step_name: str, step: float) -> int:
    """Return round(value / step), raising when `value` is not a whole multiple of `step`."""
    ratio = value / step
    count = round(ratio)
    if not math.isclose(ratio, count, rel_tol=WHOLE_TOLERANCE, abs_tol=WHOLE_TOLERANCE):
        raise RemusValueError(
            f"{name} = {value:g} s is not a whole multiple of {step_name} = {step:g} s "
            f"({ratio:.6g} steps); choose {name} = n*{step_name} or turn exactness off"
        )
    return int(count)


def _shown(value: Any) -> str:
    """A short repr of a bad argument, for an error message."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def require_vehicle(name: str, value: Any, *, batched: bool) -> None:
    """Raise unless `value` is one vehicle (`batched` False: its tau a scalar) or a batch of them (`batched`:
    tau of shape (n,)); a vehicle is anything with tau, validate and loop_plant (`remus_jax.loop`)."""
    wanted = ("a batch of vehicles, as sample_vehicles gives (a Vehicle of (n,) arrays)" if batched else
              "one vehicle, e.g. REMUS_NOMINAL, a Vehicle, or a FlyingVehicle from fly")
    if not all(hasattr(value, attribute) for attribute in ("tau", "validate", "loop_plant")):
        raise RemusValueError(f"{name} = {_shown(value)} ({type(value).__name__}) is not a vehicle; it takes {wanted}")
    ndim = np.ndim(value.tau)
    if batched and ndim != 1:
        raise RemusValueError(f"{name} is one vehicle (its tau has shape {np.shape(value.tau)}); it takes {wanted}: "
                              f"sample_vehicles(...), or simulate for a single vehicle")
    if not batched and ndim != 0:
        raise RemusValueError(f"{name} is a batch of {np.shape(value.tau)[0] if ndim else 0} vehicles; it takes "
                              f"{wanted}: remus_jax.uncertainty.take(vehicles, i) picks vehicle i, and evaluate_fleet flies a "
                              f"whole batch")


def require_step(name: str, value: Any) -> None:
    """Raise unless `value` is a real number > 0 (a step or time in seconds), not a string or an array."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise RemusValueError(f"{name} = {_shown(value)} ({type(value).__name__}) is not allowed; it takes a number "
                              f"of seconds > 0, e.g. {name} = 0.05")
    require_positive(name, value)


def require_key(name: str, value: Any) -> None:
    """Raise unless `value` is one JAX PRNG key (`jax.random.key(seed)`, or a legacy uint32 key of shape (2,))."""
    typed = isinstance(value, jax.Array) and jax.dtypes.issubdtype(value.dtype, jax.dtypes.prng_key)
    legacy = isinstance(value, jax.Array | np.ndarray) and value.dtype == np.uint32 and np.shape(value) == (2,)
    if not (typed and np.ndim(value) == 0) and not legacy:
        raise RemusValueError(f"{name} = {_shown(value)} ({type(value).__name__}) is not a JAX PRNG key; it takes "
                              f"one key, e.g. jax.random.key(0)")
