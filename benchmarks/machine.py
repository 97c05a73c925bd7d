"""The machine a benchmark ran on, for its result file: a speed holds for that CPU alone."""

from __future__ import annotations

import os
import platform
from pathlib import Path

SIMD_LEVELS = ("avx512f", "avx2", "avx", "sse2")
"""x86-64 vector extensions, widest first."""


def cpu() -> dict:
    """The CPU's model, core count and widest SIMD (from /proc/cpuinfo, as lscpu shows them)."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    widest = next((name for name in SIMD_LEVELS if name in flags), "unknown")
    return {"model": model, "machine": platform.machine(), "cores": os.cpu_count(), "widest_simd": widest}


def describe() -> str:
    """One line: model, cores, widest SIMD."""
    info = cpu()
    return f"{info['model']} ({info['machine']}), {info['cores']} cores, widest SIMD {info['widest_simd']}"
