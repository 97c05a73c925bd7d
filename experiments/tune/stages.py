"""Where a run's wall time goes: seconds per named stage, and the XLA programs compiled meanwhile.

A `Stages` is started at the top of a run; `lap(name)` closes the stage that ran since the
last lap. While it is open it listens to JAX's monitoring events, so the table also says how
many XLA programs were compiled, how many were loaded from the persistent compilation cache
instead, and the seconds spent on both (inside the stages, not beside them), and, per stage, which programs
(by the name of the function jitted) and how long each took.
"""

from __future__ import annotations

import time

from jax import monitoring

BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
"""One XLA program obtained, compiled or loaded from the cache (its seconds)."""
CACHE_HIT = "/jax/compilation_cache/cache_hits"
"""One of them was loaded from the persistent compilation cache."""


class Stages:
    """Wall seconds per stage and the compilations meanwhile; a context manager (listening while open)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.programs = 0
        self.cache_hits = 0
        self.compile_s = 0.0
        self.by_stage: dict[str, dict[str, dict]] = {}
        self._open: list[tuple[str, float, bool]] = []
        self._hits_seen = 0
        self._mark = time.perf_counter()

    def _duration(self, event: str, seconds: float, fun_name: str = "?", **_) -> None:
        if event == BACKEND_COMPILE:
            self.programs += 1
            self.compile_s += seconds
            # The cache-hit event of a program comes while it is obtained, before its duration.
            self._open.append((fun_name, seconds, self.cache_hits > self._hits_seen))
            self._hits_seen = self.cache_hits

    def _event(self, event: str, **_) -> None:
        if event == CACHE_HIT:
            self.cache_hits += 1

    def __enter__(self) -> "Stages":
        monitoring.register_event_duration_secs_listener(self._duration)
        monitoring.register_event_listener(self._event)
        return self

    def __exit__(self, *exc) -> None:
        monitoring.unregister_event_duration_listener(self._duration)
        monitoring.unregister_event_listener(self._event)

    def lap(self, name: str) -> None:
        """Close the stage `name` (added to its earlier laps, if any)."""
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + now - self._mark
        self._mark = now
        programs = self.by_stage.setdefault(name, {})
        for program, seconds, cached in self._open:
            entry = programs.setdefault(program, {"count": 0, "seconds": 0.0, "from_cache": 0})
            entry["count"] += 1
            entry["seconds"] += seconds
            entry["from_cache"] += int(cached)
        self._open = []

    def table(self) -> dict:
        """result.json's `stages`: seconds per stage, the XLA programs compiled and loaded, and per stage each program's
        name with how many times it was obtained, the seconds that took and how many of them came from the cache."""
        return {"seconds": {name: round(value, 3) for name, value in self.seconds.items()},
                "xla_programs": self.programs, "compiled": self.programs - self.cache_hits,
                "loaded_from_cache": self.cache_hits, "compile_and_load_s": round(self.compile_s, 3),
                "programs": {stage: {program: entry | {"seconds": round(entry["seconds"], 3)} for program, entry in
                                     sorted(programs.items(), key=lambda item: -item[1]["seconds"])}
                             for stage, programs in self.by_stage.items() if programs}}
