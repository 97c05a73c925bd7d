"""The tables of a settings file (a TOML configuration, a TOML or JSON model file): reading one safely
(`read_text`), and checking its keys, numbers and uncertainty entries, each mistake a one-line `RemusValueError`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

from remus_jax.plants.depth_plane import VEHICLE_PARAMETERS
from remus_jax.uncertainty import DISTRIBUTIONS, Spread
from remus_jax.validation import RemusValueError


CONFIG_SIZE_LIMIT = 1 << 20
"""The largest configuration file read [bytes]: a TOML file of settings is a few kB."""


SPREAD_KEYS = ("spread", "distribution", "truncation")
"""The keys of one parameter's entry in [uncertainty] when it is a table (`remus_jax.uncertainty.Spread`)."""


def check_keys(where: str, given: Mapping[str, Any], valid: tuple[str, ...]) -> None:
    """Raise for the first key of `given` not in `valid`, listing the valid keys."""
    for key in given:
        if key not in valid:
            raise RemusValueError(f"unknown key {key!r} in {where}; valid keys are {', '.join(valid)}")


def whole(where: str, key: str, value: Any, low: int = 1, high: int | None = None) -> int:
    """`value` as an int in [low, high), or a `RemusValueError` naming it and what is allowed."""
    allowed = f"a whole number >= {low}" if high is None else f"a whole number from {low} to {high - 1}"
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value >= high):
        raise RemusValueError(f"{where}.{key} = {value!r} is not allowed; it must be {allowed}")
    return value


def number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RemusValueError(f"{where}.{key} = {value!r} must be a number")
    if not math.isfinite(value):
        raise RemusValueError(f"{where}.{key} = {value!r} is not finite; a finite number is required")
    return float(value)


def uncertainty_entry(name: str, value: Any, where: str = "uncertainty") -> tuple[str, Spread]:
    """One [uncertainty] entry: a spread (a fraction of the nominal value, uniform: 0.25 for +-25%) or a table
    of `SPREAD_KEYS`; a `RemusValueError` naming the bad value and what is allowed."""
    if name not in VEHICLE_PARAMETERS:
        raise RemusValueError(f"unknown uncertain parameter {name!r}; valid names are {', '.join(VEHICLE_PARAMETERS)}")
    options: dict[str, Any] = {}
    if isinstance(value, Mapping):
        check_keys(f"[{where}.{name}]", value, SPREAD_KEYS)
        if "spread" not in value:
            raise RemusValueError(f"{where}.{name} needs a spread (a fraction of the nominal value, 0.25 for +-25%)")
        distribution = value.get("distribution", "uniform")
        if distribution not in DISTRIBUTIONS:
            raise RemusValueError(f"{where}.{name}.distribution = {distribution!r} is unknown; choose one of "
                                  f"{', '.join(DISTRIBUTIONS)}")
        options["distribution"] = distribution
        if "truncation" in value:
            options["truncation"] = number(where, f"{name}.truncation", value["truncation"])
            if options["truncation"] <= 0:
                raise RemusValueError(f"{where}.{name}.truncation = {options['truncation']:g} is not allowed; it "
                                      "must be > 0 (standard deviations)")
        spread = number(where, f"{name}.spread", value["spread"])
    else:
        spread = number(where, name, value)
    if spread <= 0:
        raise RemusValueError(f"{where}.{name} spread = {spread:g} is not allowed; it must be > 0, a fraction of the "
                              f"nominal value (0.25 for +-25%); leave {name} out to hold it at its nominal value")
    return name, Spread(spread, **options)


def uncertainty_set(table: Mapping[str, Any]) -> tuple[tuple[str, Spread], ...]:
    """An [uncertainty] table (parameter = spread, or a table of `SPREAD_KEYS`) as (parameter, Spread) pairs."""
    if not table:
        raise RemusValueError("[uncertainty] is empty, which would make every vehicle the nominal one; name at "
                              "least one parameter with its spread, e.g. M_q = 0.25")
    return tuple(uncertainty_entry(name, value) for name, value in table.items())


def read_text(path: str | Path, what: str = "configuration file", takes: str = "--config takes a TOML file") -> str:
    """The UTF-8 text of a small regular file (at most `CONFIG_SIZE_LIMIT`, a byte-order mark skipped); a missing,
    unreadable or odd file is a `RemusValueError` naming `what` it is and what the flag `takes`."""
    path = Path(path)
    where = f"{what} {str(path)!r}"
    if path.is_dir():
        raise RemusValueError(f"{where} is a folder; {takes}")
    try:
        if path.exists() and not path.is_file():
            raise RemusValueError(f"{where} is not a regular file (a device, a pipe or a socket); {takes}")
        if path.exists() and path.stat().st_size > CONFIG_SIZE_LIMIT:
            raise RemusValueError(f"{where} is {path.stat().st_size / 2**20:.1f} MiB; a {what} is at "
                                  f"most {CONFIG_SIZE_LIMIT // 2**20} MiB")
        # A byte-order mark, which some editors write, is not TOML (nor JSON): read past it.
        return path.read_bytes().decode("utf-8").removeprefix("\ufeff")
    except FileNotFoundError:
        raise RemusValueError(f"{where} does not exist") from None
    except OSError as error:
        raise RemusValueError(f"{where} cannot be read: {error.strerror or error}") from None
    except UnicodeDecodeError as error:
        raise RemusValueError(f"{where} is not UTF-8 text (byte {error.start}); it must be UTF-8") from None
