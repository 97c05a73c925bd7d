"""How much memory a run will hold, checked before it runs (`check_memory`): every command refuses a fleet or a
horizon that would not fit, saying what would."""

from __future__ import annotations

import os
from pathlib import Path

import jax

from remus_jax.scenario import Scenario
from remus_jax.validation import RemusValueError

BASE_MEMORY_BYTES = 1.6e9
"""What a fleet run holds besides its vehicles: JAX, XLA's compiled programs, the margins
(measured: 1.36 GB resident for 200,000 vehicles, 1.66 GB for 2,000,000, float32)."""
BYTES_PER_VEHICLE = 200.0
"""Resident bytes per sampled vehicle in float32 (measured 169: the vehicles on host and
device, their costs, the summary's copies), with a margin; float64 doubles it."""
BYTES_PER_CHUNK_VEHICLE = 1000.0
"""Working set per vehicle of one compiled chunk (measured about 600)."""


BYTES_PER_STEP = 24.0
"""Bytes per simulated step of a run in float32, whatever the fleet: the measurement-noise sequence a kernel
call reads (3 values) and its copy."""
BYTES_PER_STORED_STEP = 170.0
"""Bytes per step of each stored trajectory in float32: its 14 signals, with XLA's working copies (3x)."""


def memory_estimate(samples: int, chunk_size: int, steps: int = 0, stored: int = 0) -> float:
    """Bytes a run is expected to hold: `samples` vehicles in chunks of `chunk_size`, `steps` steps per run,
    `stored` trajectories of that length kept whole (the envelope's, a single run's, the viewer's)."""
    scale = 2.0 if jax.config.jax_enable_x64 else 1.0
    return BASE_MEMORY_BYTES + scale * (BYTES_PER_VEHICLE * samples + BYTES_PER_CHUNK_VEHICLE * chunk_size +
                                        steps * (BYTES_PER_STEP + stored * BYTES_PER_STORED_STEP))


def available_memory() -> float | None:
    """Bytes of memory available to a new allocation now (MemAvailable), or None where unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(samples: int, chunk_size: int, flag: str = "--samples", *, scenario: Scenario | None = None,
                 stored: int = 0) -> None:
    """Refuse, before anything runs or any output is opened, a run that would not fit in the memory
    available: a fleet too large, or (with its `scenario`) a horizon too long for its steps and the
    `stored` trajectories."""
    steps = 0 if scenario is None else scenario.num_steps
    need, have = memory_estimate(samples, chunk_size, steps, stored), available_memory()
    if have is None or need <= have:
        return
    fleet_only = memory_estimate(samples, chunk_size)
    if fleet_only <= have:
        per_step = memory_estimate(0, 0, 1, stored) - memory_estimate(0, 0)
        fits = (have - fleet_only) / per_step * scenario.dt
        raise RemusValueError(f"horizon = {scenario.horizon:g} s ({steps:.3g} steps of dt = {scenario.dt:g} s) needs "
                              f"about {need / 1e9:.1f} GB of memory, and {have / 1e9:.1f} GB is available: at most "
                              f"about {fits:.3g} s fit at this dt")
    per_vehicle = memory_estimate(1, 0) - memory_estimate(0, 0)
    fits = int(max(0.0, have - memory_estimate(0, chunk_size)) / per_vehicle)
    raise RemusValueError(f"{flag} {samples} needs about {need / 1e9:.1f} GB of memory ({per_vehicle:.0f} "
                          f"bytes per vehicle), and {have / 1e9:.1f} GB is available: at most about {fits:.3g} "
                          f"vehicles fit; run the fleet in several runs with different --seed")
