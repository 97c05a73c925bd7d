"""The experiment a cascade is run through: steps, disturbances, actuator limits.

A `Scenario` is static configuration: it is hashable, passed to `jit` as a static
argument, and changing it recompiles. Vehicle and controller values are traced.
"""

from __future__ import annotations

import dataclasses
import math

from remus_jax.validation import RemusValueError, require_finite, require_positive

REMUS_FIN_LIMIT = math.radians(13.6)
"""Prestero's maximum stern-plane angle, 13.6 deg, in rad (his Table 2.2)."""


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Reference, output disturbances and actuator limits of one simulation run.

    The defaults are the paper's section 4: a unit depth step at t = 0, a unit
    pitch-loop output disturbance d at 500 s, a unit depth-loop output disturbance
    d1 at 900 s, 1300 s in all, no saturation. Event times are rounded to the
    nearest step.

    Attributes:
        dt: step [s], > 0.
        horizon: simulated time [s]; the run holds round(horizon / dt) steps.
        reference_depth: step in z_d [m]; reference_time: when [s].
        pitch_disturbance: step in d [rad]; pitch_disturbance_time: when [s].
        depth_disturbance: step in d1 [m]; depth_disturbance_time: when [s].
        fin_limit: |delta_s| bound [rad] (`REMUS_FIN_LIMIT` for the REMUS), or None.
        fin_rate_limit: |d delta_s / dt| bound [rad/s], or None.
        depth_from_pitch_output: the depth kinematics integrate theta + d (Fig. 2,
            True) or the true theta (False); see `remus_jax.plant.state_space`.
        exact_delay: require tau to be a whole number of steps.
    """

    dt: float = 0.01
    horizon: float = 1300.0
    reference_depth: float = 1.0
    reference_time: float = 0.0
    pitch_disturbance: float = 1.0
    pitch_disturbance_time: float = 500.0
    depth_disturbance: float = 1.0
    depth_disturbance_time: float = 900.0
    fin_limit: float | None = None
    fin_rate_limit: float | None = None
    depth_from_pitch_output: bool = True
    exact_delay: bool = False

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if isinstance(value, float | int) and not isinstance(value, bool):
                require_finite(field.name, value)
        require_positive("dt", self.dt)
        require_positive("horizon", self.horizon)
        if self.num_steps < 1:
            raise RemusValueError(f"horizon = {self.horizon:g} s is shorter than one step (dt = {self.dt:g} s)")
        for name in ("reference_time", "pitch_disturbance_time", "depth_disturbance_time"):
            require_positive(name, getattr(self, name), allow_zero=True)
        for amplitude, time in (
            ("pitch_disturbance", "pitch_disturbance_time"),
            ("depth_disturbance", "depth_disturbance_time"),
        ):
            if getattr(self, amplitude) != 0 and getattr(self, time) >= self.horizon:
                raise RemusValueError(
                    f"{time} = {getattr(self, time):g} s is not inside the horizon of {self.horizon:g} s; "
                    f"lengthen the horizon, move the disturbance earlier or set {amplitude} = 0"
                )
        if self.fin_limit is not None:
            require_positive("fin_limit", self.fin_limit)
        if self.fin_rate_limit is not None:
            require_positive("fin_rate_limit", self.fin_rate_limit)

    @property
    def num_steps(self) -> int:
        """Steps in the run."""
        return int(round(self.horizon / self.dt))

    def step_index(self, time: float) -> int:
        """The step at which an event at `time` [s] takes effect."""
        return int(round(time / self.dt))

    def replace(self, **changes) -> "Scenario":
        """A validated copy with some settings changed."""
        return dataclasses.replace(self, **changes)


SCENARIO_FIELDS = tuple(field.name for field in dataclasses.fields(Scenario))
"""Setting names, for configuration files and error messages."""
