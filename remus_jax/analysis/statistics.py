"""Fleet statistics on the host: CVaR and the summary of a fleet's running costs, over its stable
vehicles."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.costs import LOST_BAND
from remus_jax.plants.depth_plane import Vehicle


CVAR_ALPHA = 0.10
"""CVaR level of the summaries: the mean over the worst 10% of stable vehicles."""


def cvar(values, mask=None, alpha: float = CVAR_ALPHA):
    """Mean of the largest ceil(alpha n) masked-in values (masked-out ones count as the smallest; no mask: all in).

    n is the batch size, so the count is static (the tuner's objective differentiates it, `tuning.objective`);
    with vehicles masked out the tail holds ceil(alpha n) of the others. A float for numpy input, else an array.
    """
    if isinstance(values, np.ndarray | list | tuple) and mask is None:
        # On the host, in numpy: the traced path below, run eagerly, would compile a program per fleet size.
        values = np.asarray(values, dtype=float)
        k = max(1, int(math.ceil(alpha * values.shape[0])))
        return float(np.mean(np.partition(values, values.shape[0] - k)[values.shape[0] - k:]))
    values = jnp.asarray(values)
    mask = jnp.ones(values.shape, bool) if mask is None else mask
    k = max(1, int(math.ceil(alpha * values.shape[0])))
    # With no value masked in, every value is the floor 0 (the caller has zeroed them).
    floor = jnp.where(jnp.any(mask), jnp.min(jnp.where(mask, values, jnp.inf)), 0.0)
    top, _ = jax.lax.top_k(jnp.where(mask, values, floor), k)
    return jnp.mean(top)


def fleet_summary(costs: dict[str, np.ndarray], vehicles: Vehicle, fin_limit: float,
                  horizon: float | None = None) -> dict:
    """Statistics of a fleet's ISE and fin use over its stable vehicles.

    Unstable vehicles are counted and listed separately; they never enter the
    statistics, which stay finite even if every vehicle diverged (then they are None).
    `depth_band_m` is the band each stable vehicle holds its depth in at the end of the run: the peak-to-peak
    depth error over the last `remus_jax.scenario.SETTLE_WINDOW` seconds, measurement noise included where the
    run had it (p50, p95, max). `losing_depth` counts the stable vehicles whose band exceeds
    `remus_jax.costs.LOST_BAND` (their loop settles noise-free, but under the noise they lose their depth).
    With the run's `horizon`, `fin_rate_rms_deg_s` is each vehicle's RMS applied fin rate over the run
    (p50, p95, max).
    """
    stable = np.asarray(costs["stable"], dtype=bool)
    n = int(stable.size)
    ise = np.asarray(costs["ise"], dtype=float)
    peak_fin = np.asarray(costs["peak_fin"], dtype=float)
    band = np.asarray(costs["tail_high"], float) - np.asarray(costs["tail_low"], float)
    params = lambda i: {name: float(np.asarray(getattr(vehicles, name))[i]) for name in Vehicle.__dataclass_fields__}  # noqa: E731
    unstable_index = np.flatnonzero(~stable)
    summary: dict = {"n": n, "stable_fraction": float(stable.mean()), "n_unstable": int(unstable_index.size)}
    if stable.any():
        good = ise[stable]
        worst = int(np.flatnonzero(stable)[np.argmax(good)])
        summary |= {
            "ise_mean": float(good.mean()),
            "ise_median": float(np.median(good)),
            "ise_p95": float(np.percentile(good, 95)),
            "ise_p99": float(np.percentile(good, 99)),
            "ise_max": float(good.max()),
            "ise_cvar10": cvar(good),
            "peak_fin_max_rad": float(peak_fin[stable].max()),
            "fin_limit_exceed_fraction": float(np.mean(peak_fin[stable] > fin_limit)),
            "peak_applied_fin_max_rad": float(np.asarray(costs["peak_applied_fin"])[stable].max()),
            "saturated_time_mean_s": float(np.asarray(costs["saturated_time"])[stable].mean()),
            "saturated_time_max_s": float(np.asarray(costs["saturated_time"])[stable].max()),
            "fin_activity_mean": float(np.asarray(costs["fin_activity"])[stable].mean()),
            "depth_band_m": _percentiles(band, stable),
            "fin_rate_rms_deg_s": None if horizon is None else _percentiles(
                np.degrees(np.sqrt(np.asarray(costs["fin_activity"], float) / horizon)), stable),
            "worst_vehicle": {"index": worst, "ise": float(ise[worst]), **params(worst)},
        }
    else:
        summary |= {key: None for key in ("ise_mean", "ise_median", "ise_p95", "ise_p99", "ise_max", "ise_cvar10",
                                          "peak_fin_max_rad", "fin_limit_exceed_fraction", "peak_applied_fin_max_rad",
                                          "saturated_time_mean_s", "saturated_time_max_s", "fin_activity_mean",
                                          "depth_band_m", "fin_rate_rms_deg_s", "worst_vehicle")}
    lost = np.flatnonzero(stable & (band > LOST_BAND))
    summary["losing_depth"] = {"band_over_m": LOST_BAND, "count": int(lost.size),
                               "first_indices": [int(i) for i in lost[:20]]}
    summary["unstable"] = {
        "count": int(unstable_index.size),
        "first_indices": [int(i) for i in unstable_index[:20]],
        "vehicles": [params(int(i)) for i in unstable_index[:5]],
    }
    return summary


def _percentiles(values: np.ndarray, stable: np.ndarray) -> dict[str, float]:
    """p50, p95 and max of `values` over the stable vehicles."""
    chosen = values[stable]
    return {"p50": float(np.median(chosen)), "p95": float(np.percentile(chosen, 95)), "max": float(chosen.max())}
