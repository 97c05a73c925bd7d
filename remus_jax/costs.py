"""Per-vehicle running costs, accumulated inside the scan (no trajectory is stored).

This is what fleets and the tuner evaluate: a vehicle's whole run reduces to a
`RunningCosts` of scalars, so memory does not grow with the horizon or the fleet.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.scenario import REMUS_FIN_LIMIT
from remus_jax.signals import DIVERGED_PITCH, Sample, Trajectory

SETTLE_TOLERANCE = 0.05
"""Settled: the depth error's peak-to-peak over `SETTLE_WINDOW` is at most this [m]."""
SETTLE_OFFSET = 1.0
"""Settled also means |e_z| stays within this over `SETTLE_WINDOW` [m]: a run stuck at the
state clamp (`remus_jax.signals.STATE_BOUND`) has no spread but has not settled."""
LOST_BAND = 1.0
"""Lost its depth: a vehicle whose loop settles noise-free but whose depth's peak-to-peak over
`SETTLE_WINDOW` exceeds this under the scenario's measurement noise [m] (twenty times the settling band,
far beyond what the noise itself moves the depth: about 0.1 m in the deployment scenario)."""
SATURATION_BAND = 0.01
"""Width of the smooth saturation indicator, as a fraction of the fin limit."""


class RunningCosts(NamedTuple):
    """Integrals and peaks of one run (each a scalar).

    Attributes:
        ise: integral of e_z^2 [m^2 s].
        iae: integral of |e_z| [m s].
        itae: integral of t |e_z| [m s^2].
        fin_energy: integral of the applied delta_s^2 [rad^2 s].
        fin_excess: integral of max(|delta_s_cmd| - limit, 0)^2 [rad^2 s] (the demand
            beyond the limit; with the limit in the loop it needs anti-windup to mean much).
        fin_activity: integral of the applied fin rate squared [rad^2/s], what measurement
            noise amplified into the fin costs the actuator.
        saturated_time: time the applied fin spends at its limit [s], counted by a smooth
            indicator sigmoid((|delta_s| - (1 - band) limit) / (band limit / 4)), so it has
            a gradient; band = `SATURATION_BAND`.
        pitch_ise: integral of e_theta^2 [rad^2 s].
        peak_fin: max |delta_s_cmd| [rad].
        peak_applied_fin: max |delta_s| [rad], the fin actually applied.
        peak_pitch: max of |theta| and |q|, for divergence detection.
        tail_high, tail_low: max and min of e_z over the settling window (`CostFold.settle_from` on) [m].
    """

    ise: jax.Array
    iae: jax.Array
    itae: jax.Array
    fin_energy: jax.Array
    fin_excess: jax.Array
    fin_activity: jax.Array
    saturated_time: jax.Array
    pitch_ise: jax.Array
    peak_fin: jax.Array
    peak_applied_fin: jax.Array
    peak_pitch: jax.Array
    tail_high: jax.Array
    tail_low: jax.Array

    @property
    def tail_spread(self) -> jax.Array:
        """Peak-to-peak depth error over the settling window [m]."""
        return self.tail_high - self.tail_low


@dataclasses.dataclass(frozen=True)
class CostFold:
    """The `remus_jax.simulate.Fold` that accumulates `RunningCosts`.

    Attributes:
        dt: step [s], the integrals' weight.
        fin_limit: the excess and saturation terms' threshold [rad] (13.6 deg by default).
        settle_from: start of the settling window [s] (the run's last `SETTLE_WINDOW` s:
            see `cost_fold`); None checks no settling (tail_high = tail_low = 0).
        paced_target: for a ramp paced by the fin's reserve (`Scenario.paced`), the depth it was sent to [m]:
            the settling window then judges the error to it, e_z + (target - z_d), so a change the guidance
            slowed and never finished does not settle; None (any other run) judges e_z itself.
    """

    dt: float
    fin_limit: float = REMUS_FIN_LIMIT
    settle_from: float | None = None
    paced_target: float | None = None

    def init(self, dtype) -> RunningCosts:
        zeros = {name: jnp.zeros((), dtype) for name in RunningCosts._fields}
        if self.settle_from is None:
            return RunningCosts(**zeros)
        return RunningCosts(**zeros | {"tail_high": jnp.full((), -jnp.inf, dtype),
                                       "tail_low": jnp.full((), jnp.inf, dtype)})

    def update(self, costs: RunningCosts, sample: Sample, t: jax.Array) -> RunningCosts:
        dt = self.dt
        error = jnp.abs(sample.e_z)
        fin = jnp.abs(sample.delta_s_cmd)
        applied = jnp.abs(sample.delta_s)
        excess = jnp.maximum(fin - self.fin_limit, 0.0)
        band = SATURATION_BAND * self.fin_limit
        at_limit = jax.nn.sigmoid((applied - (self.fin_limit - band)) / (0.25 * band))
        return RunningCosts(
            ise=costs.ise + sample.e_z**2 * dt,
            iae=costs.iae + error * dt,
            itae=costs.itae + t * error * dt,
            fin_energy=costs.fin_energy + sample.delta_s**2 * dt,
            fin_excess=costs.fin_excess + excess**2 * dt,
            fin_activity=costs.fin_activity + sample.fin_rate**2 * dt,
            saturated_time=costs.saturated_time + at_limit * dt,
            pitch_ise=costs.pitch_ise + sample.e_theta**2 * dt,
            peak_fin=jnp.maximum(costs.peak_fin, fin),
            peak_applied_fin=jnp.maximum(costs.peak_applied_fin, applied),
            peak_pitch=jnp.maximum(costs.peak_pitch, jnp.maximum(jnp.abs(sample.theta), jnp.abs(sample.q))),
            **self._tail(costs, sample.e_z if self.paced_target is None else
                         sample.e_z + (self.paced_target - sample.z_d), t),
        )

    def _tail(self, costs: RunningCosts, error: jax.Array, t: jax.Array) -> dict:
        """The settling window's max and min of e_z (untouched, statically, without a window)."""
        if self.settle_from is None:
            return {"tail_high": costs.tail_high, "tail_low": costs.tail_low}
        in_tail = t >= self.settle_from - 0.5 * self.dt
        return {"tail_high": jnp.where(in_tail, jnp.maximum(costs.tail_high, error), costs.tail_high),
                "tail_low": jnp.where(in_tail, jnp.minimum(costs.tail_low, error), costs.tail_low)}


def cost_fold(scenario) -> CostFold:
    """The fold of a `Scenario`: integrals at its dt, its fin limit (13.6 deg without one),
    and the settling window over its last `SETTLE_WINDOW` s (or its second half, if shorter), judged
    against the depth a paced ramp was sent to."""
    return CostFold(scenario.dt, scenario.fin_limit or REMUS_FIN_LIMIT, scenario.settle_from,
                    scenario.reference_depth if scenario.paced else None)


def is_stable(costs: RunningCosts) -> jax.Array:
    """The loop settles: finite costs, pitch below `DIVERGED_PITCH`, and a depth error whose
    peak-to-peak over the settling window is within `SETTLE_TOLERANCE` and whose size there is
    within `SETTLE_OFFSET` (so a depth that runs away, drifts, rides a limit cycle or sticks at
    the state clamp counts as unstable, whatever the pitch did)."""
    finite = jnp.isfinite(costs.ise) & jnp.isfinite(costs.fin_energy) & jnp.isfinite(costs.peak_pitch)
    offset = jnp.maximum(jnp.abs(costs.tail_high), jnp.abs(costs.tail_low))
    settled = jnp.isfinite(costs.tail_spread) & (costs.tail_spread <= SETTLE_TOLERANCE) & (offset <= SETTLE_OFFSET)
    return finite & (costs.peak_pitch < DIVERGED_PITCH) & settled


@jax.jit(static_argnames="scenario")
def trajectory_costs(trajectory: Trajectory, scenario) -> RunningCosts:
    """The `RunningCosts` of a stored run, folded exactly as fleets fold theirs (`cost_fold`),
    so one simulated vehicle gets the same stability verdict (`is_stable`) as a fleet's."""
    fold = cost_fold(scenario)
    samples = Sample(**{name: getattr(trajectory, name) for name in Sample._fields})

    def step(costs, inputs):
        sample, t = inputs
        return fold.update(costs, sample, t), None

    costs, _ = jax.lax.scan(step, fold.init(trajectory.t.dtype), (samples, trajectory.t))
    return costs
