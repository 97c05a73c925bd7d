"""What a tune writes after its search (`Reporting`): the landscape, the decision report's steps, the published
cascades' fleet. None of it moves the tuned point."""

from __future__ import annotations

import dataclasses
import math

from remus_jax.plants.tune_defaults import TuneDefaults
from remus_jax.validation import RemusValueError


@dataclasses.dataclass(frozen=True)
class Reporting:
    """What a tuning run writes after its search. None of it moves the tuned point, so it is not
    part of the fingerprint that guards `--resume`.

    landscape_points: grid points per knob of landscape.png; None: the plant's own
        (`remus_jax.plants.tune_defaults.TuneDefaults.landscape_points`); 0: no landscape.
    landscape_vehicles: the training vehicles (the first ones) the landscape averages over.
    report_steps: the decision report's depth steps [m].
    report_horizon: the length of each of its step runs [s].
    baseline_vehicles: the held-out vehicles (the first ones) the published cascades it is compared with are
        summarised on; None: the plant's own (`TuneDefaults.baseline_vehicles`: every held-out vehicle on the
        linear plant, 1000 on the 6-DOF one). The tuned cascade is always summarised on every one.
    """

    landscape_points: int | None = None
    landscape_vehicles: int = 50
    report_steps: tuple[float, ...] = (1.0, 5.0)
    report_horizon: float = 300.0
    baseline_vehicles: int | None = None

    def __post_init__(self) -> None:
        points = self.landscape_points
        if points is not None and (isinstance(points, bool) or not isinstance(points, int) or points < 0
                                   or points == 1):
            raise RemusValueError(f"landscape_points = {points!r} is not allowed; it must be 0 (no landscape) or a "
                                  "whole number >= 2")
        if isinstance(self.landscape_vehicles, bool) or not isinstance(self.landscape_vehicles, int) \
                or self.landscape_vehicles <= 0:
            raise RemusValueError(f"landscape_vehicles = {self.landscape_vehicles!r} is not allowed; it must be a "
                                  "whole number > 0")
        if not self.report_steps or not all(math.isfinite(step) and step != 0 for step in self.report_steps):
            raise RemusValueError(f"report_steps = {list(self.report_steps)!r} is not allowed; give one or more "
                                  "finite, nonzero depth steps [m]")
        if not (math.isfinite(self.report_horizon) and self.report_horizon > 0):
            raise RemusValueError(f"report_horizon = {self.report_horizon!r} is not allowed; it must be > 0 s")
        count = self.baseline_vehicles
        if count is not None and (isinstance(count, bool) or not isinstance(count, int) or count <= 0):
            raise RemusValueError(f"baseline_vehicles = {count!r} is not allowed; it must be a whole number > 0")

    def landscape_size(self, plant: TuneDefaults) -> int:
        """Grid points per knob of landscape.png (0: none), the plant's own unless given."""
        return plant.landscape_points if self.landscape_points is None else self.landscape_points

    def baseline_size(self, plant: TuneDefaults, held_out: int) -> int:
        """Held-out vehicles the published cascades are summarised on, the plant's own unless given."""
        count = plant.baseline_vehicles if self.baseline_vehicles is None else self.baseline_vehicles
        return held_out if count is None else min(count, held_out)
