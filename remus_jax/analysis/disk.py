"""Disk margins at the fin input: how far gain and phase may vary together before the loop goes unstable.

The symmetric disk margin (Seiler, Packard and Gahinet, "An introduction to disk margins", IEEE Control
Systems Magazine 2020, skew sigma = 0; MATLAB `diskmargin`) of a loop gain L is

    alpha = 1 / max_w |S - 1/2| = min_w 2 |1 + L| / |1 - L|,   S = 1/(1 + L).

The loop stays stable for every fin gain f, a complex factor in the disk
{(1 + alpha/2 d) / (1 - alpha/2 d) : |d| <= 1}: gain and phase varying together, in particular a fin gain
anywhere in [(2 - alpha)/(2 + alpha), (2 + alpha)/(2 - alpha)] with up to +-2 atan(alpha/2) of phase at once
(`disk_ranges`). So alpha bounds the classical margins: GM >= (2 + alpha)/(2 - alpha), the gain-reduction
margin <= (2 - alpha)/(2 + alpha) and PM >= 2 atan(alpha/2); alpha >= 2 allows any gain increase. Like Ms it
presumes the nominal closed loop stable. `remus_jax.analysis.margins` computes it per vehicle on the sampled
loop with its delay, beside the classical margins.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def disk_margin(L: jax.Array, distance: jax.Array | None = None) -> jax.Array:
    """The symmetric disk margin alpha of a loop gain L on a frequency grid: min 2 |1 + L| / |1 - L|
    (the module notes); `distance`, where given, is |1 + L| already computed."""
    distance = jnp.abs(1.0 + L) if distance is None else distance
    away = jnp.abs(1.0 - L)
    return jnp.min(2.0 * distance / jnp.maximum(away, jnp.finfo(away.dtype).tiny))


def disk_ranges(alpha: float) -> dict[str, float]:
    """The fin-gain range and the phase that a symmetric disk margin `alpha` guarantees together:
    {"gain_low", "gain_high" (inf for alpha >= 2), "phase_deg"}."""
    alpha = float(alpha)
    return {"gain_low": max(2.0 - alpha, 0.0) / (2.0 + alpha),
            "gain_high": (2.0 + alpha) / (2.0 - alpha) if alpha < 2.0 else float("inf"),
            "phase_deg": float(np.degrees(2.0 * np.arctan(alpha / 2.0)))}


def disk_margin_for_gain(factor: float) -> float:
    """The disk margin alpha whose range reaches fin gains `factor` and 1/`factor` (factor > 1): a loop with it
    stays stable with its fin `factor` times weaker or stronger, 2 (factor - 1)/(factor + 1)."""
    return 2.0 * (factor - 1.0) / (factor + 1.0)
