"""The experiment a cascade is run through: steps, disturbances, actuator limits.

A `Scenario` has a shape and values. Its shape (dt, horizon, event times, the noise seed,
which limits exist, whether there is noise) decides the program; its values (the step and
disturbance amplitudes, the ramp rate, the limit values, the noise scales) may be traced.
It is a pytree whose leaves are those values, so one compiled rollout serves every step size
and disturbance of one shape. It is also hashable, and the fleet programs take it as a static
argument (their native kernels take the values as constants).
"""

from __future__ import annotations

import dataclasses
import math

import jax

from remus_jax.validation import RemusValueError, require_finite, require_positive

REMUS_FIN_LIMIT = math.radians(13.6)
"""Prestero's maximum stern-plane angle, 13.6 deg, in rad (his Table 2.2)."""
PITCH_COMMAND_LIMIT = math.radians(30.0)
"""|theta_d| bound of the deployment scenario, 30 deg, in rad: Fossen's REMUS 100 depth
autopilot saturates its pitch command at 30 deg (MSS / PythonVehicleSimulator), and
the nonlinear plant's docstring notes the REMUS's own software stops the vehicle there."""

SETTLE_WINDOW = 60.0
"""The loop must have settled over the last this many seconds of a run [s] (`Scenario.settle_from`)."""

GUIDANCE_RATE = 0.05
"""The rate [m/s] at which `remus-jax steps` and the 6-DOF tunes ramp a depth change: inside the
slowest steady descent that the 13.6 deg fin lets any vehicle of the paper's uncertainty set hold
on the 6-DOF plant (`remus_jax.plants.authority.glide_envelope`; the fleet's distribution is recorded in
benchmarks/results/sixdof_fleet.json). A step asks every vehicle for more."""

GUIDANCE_RESERVE = math.radians(2.0)
"""The fin reserve [rad] below which the 6-DOF guidance slows a depth change (`Scenario.guidance_reserve`):
2 deg, about four times the fin noise the deployment's rate-gyro noise puts through the default 6-DOF
PD's rate gain. A vehicle trimmed at the paper's median fin (9.4 deg) keeps its full rate; one trimmed
within 2 deg of the 13.6 deg limit descends slower, as far as its fin allows."""

GUIDANCE_FILTER = 10.0
"""Time constant [s] of the low-pass through which the guidance reads the delivered fin: long beside the
fin's noise and the loop's own swings, short beside a depth change of minutes."""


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
        reference_rate: None for a step; otherwise the depth command passes a rate
            limiter and ramps to reference_depth at this rate [m/s], as an AUV's
            guidance issues a depth change. A positively buoyant REMUS has a largest
            steady descent rate inside its fin limit (`remus_jax.plants.authority`), and a step
            that asks for more can trap it in a dive it cannot pull out of.
        guidance_reserve: None for a ramp at a fixed rate; otherwise the fin reserve [rad] below
            which the ramp slows: each step it moves reference_rate dt times
            min(1, (fin_limit - |fin|) / guidance_reserve), |fin| the delivered fin low-passed over
            `GUIDANCE_FILTER` (`remus_jax.loop.guided_reference`). The guidance then asks no vehicle
            for a faster descent than its fin holds with a reserve. Needs a fin_limit; a step
            (reference_rate None) has no rate to pace and is flown as it is (`paced`).
        pitch_disturbance: step in d [rad]; pitch_disturbance_time: when [s].
        depth_disturbance: step in d1 [m]; depth_disturbance_time: when [s].
        fin_limit: |delta_s| bound [rad] (`REMUS_FIN_LIMIT` for the REMUS), or None.
        fin_rate_limit: |d delta_s / dt| bound [rad/s], or None.
        pitch_command_limit: |theta_d| bound [rad] on the depth loop's output, or None.
        noise_depth, noise_pitch, noise_rate: standard deviations of white measurement
            noise on z [m], theta [rad] and q [rad/s], each held for one step. The
            controllers see it; the tracking error e_z and the costs do not.
        noise_seed: seed of the noise. Every vehicle of a fleet sees the same sequence
            (common random numbers), so the cost stays a smooth function of the knobs.
        depth_from_pitch_output: the depth kinematics integrate theta + d (Fig. 2,
            True) or the true theta (False); see `remus_jax.plants.depth_plane.state_space`.
        exact_delay: require tau to be a whole number of steps.
    """

    dt: float = 0.01
    horizon: float = 1300.0
    reference_depth: float = 1.0
    reference_time: float = 0.0
    reference_rate: float | None = None
    guidance_reserve: float | None = None
    pitch_disturbance: float = 1.0
    pitch_disturbance_time: float = 500.0
    depth_disturbance: float = 1.0
    depth_disturbance_time: float = 900.0
    fin_limit: float | None = None
    fin_rate_limit: float | None = None
    pitch_command_limit: float | None = None
    noise_depth: float = 0.0
    noise_pitch: float = 0.0
    noise_rate: float = 0.0
    noise_seed: int = 0
    depth_from_pitch_output: bool = True
    exact_delay: bool = False
    noisy: bool = dataclasses.field(init=False, default=False)
    """True when any measurement carries noise: set from the noise levels when the scenario is made, and part of
    the pytree's shape, so that it stays known when they are traced."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "noisy", bool(self.noise_depth or self.noise_pitch or self.noise_rate))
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
        if self.reference_rate is not None:
            require_positive("reference_rate", self.reference_rate)
            if self.ramp_end > self.settle_from:
                raise RemusValueError(
                    f"reference_rate = {self.reference_rate:g} m/s ramps the {abs(self.reference_depth):g} m depth "
                    f"change until {self.ramp_end:.4g} s, after the settling window begins ({self.settle_from:g} s of "
                    f"a {self.horizon:g} s run), so the run could not judge it settled; raise the rate to at least "
                    f"{self.slowest_arriving_rate:.3g} m/s, lengthen the horizon to at least "
                    f"{self.ramp_end + SETTLE_WINDOW:.4g} s, or make the change smaller")
        if self.fin_limit is not None:
            require_positive("fin_limit", self.fin_limit)
        if self.guidance_reserve is not None:
            require_positive("guidance_reserve", self.guidance_reserve)
            if self.fin_limit is None:
                raise RemusValueError(f"guidance_reserve = {self.guidance_reserve:g} rad paces a ramp by the fin's "
                                      f"reserve below its limit, so it needs a fin_limit; set one, or "
                                      f"guidance_reserve = None")
            if self.guidance_reserve >= self.fin_limit:
                raise RemusValueError(
                    f"guidance_reserve = {math.degrees(self.guidance_reserve):g} deg is not below the fin limit of "
                    f"{math.degrees(self.fin_limit):g} deg, so the ramp would be slowed even with the fin at rest "
                    f"(and all but stopped by a reserve far past the limit); choose a reserve below the fin limit "
                    f"(the 6-DOF default is {math.degrees(GUIDANCE_RESERVE):g} deg)")
        if self.fin_rate_limit is not None:
            require_positive("fin_rate_limit", self.fin_rate_limit)
        if self.pitch_command_limit is not None:
            require_positive("pitch_command_limit", self.pitch_command_limit)
        for name in ("noise_depth", "noise_pitch", "noise_rate"):
            require_positive(name, getattr(self, name), allow_zero=True)
        if not isinstance(self.noise_seed, int) or isinstance(self.noise_seed, bool) or not 0 <= self.noise_seed < 2**32:
            raise RemusValueError(f"noise_seed = {self.noise_seed!r} is not allowed; it must be a whole number "
                                  f"from 0 to {2**32 - 1}")

    @property
    def paced(self) -> bool:
        """True when the depth command is a ramp paced by the fin's reserve (part of the shape)."""
        return self.guidance_reserve is not None and self.reference_rate is not None

    @property
    def settle_from(self) -> float:
        """Start of the settling window [s]: the run's last `SETTLE_WINDOW` s (its second half, if shorter)."""
        return self.horizon - min(SETTLE_WINDOW, 0.5 * self.horizon)

    @property
    def ramp_end(self) -> float:
        """When the depth command reaches reference_depth at the full `reference_rate` [s] (a paced ramp, slowed
        by the fin's reserve, arrives no earlier); the step's own time for a step."""
        if self.reference_rate is None:
            return self.reference_time
        return self.reference_time + abs(self.reference_depth) / self.reference_rate

    @property
    def slowest_arriving_rate(self) -> float:
        """The slowest ramp [m/s] that reaches reference_depth by the settling window (`settle_from`)."""
        return abs(self.reference_depth) / max(self.settle_from - self.reference_time, self.dt)

    @property
    def num_steps(self) -> int:
        """Steps in the run."""
        return int(round(self.horizon / self.dt))

    @property
    def reference_step(self) -> float:
        """How far the depth command moves per step [m]: the ramp's rate times dt, or 0 for a step."""
        return 0.0 if self.reference_rate is None else self.reference_rate * self.dt

    def step_index(self, time: float) -> int:
        """The step at which an event at `time` [s] takes effect."""
        return int(round(time / self.dt))

    def replace(self, **changes) -> "Scenario":
        """A validated copy with some settings changed."""
        return dataclasses.replace(self, **changes)

    def noise_free(self) -> "Scenario":
        """The same scenario without its measurement noise (where a loop is judged on its own motion)."""
        return self.replace(noise_depth=0.0, noise_pitch=0.0, noise_rate=0.0)


SCENARIO_VALUES = ("reference_depth", "reference_rate", "guidance_reserve", "pitch_disturbance", "depth_disturbance", "fin_limit",
                   "fin_rate_limit", "pitch_command_limit", "noise_depth", "noise_pitch", "noise_rate")
"""The settings a rollout may trace (the pytree's leaves; a limit that is None stays None, part of the shape)."""
_SCENARIO_SHAPE = tuple(field.name for field in dataclasses.fields(Scenario) if field.name not in SCENARIO_VALUES)


def _flatten(scenario: Scenario):
    return tuple(getattr(scenario, name) for name in SCENARIO_VALUES), tuple(getattr(scenario, name) for name in _SCENARIO_SHAPE)


def _unflatten(shape, values) -> Scenario:
    # Without __post_init__: the values may be tracers, and they were checked when the scenario was made.
    scenario = object.__new__(Scenario)
    for name, value in zip(_SCENARIO_SHAPE + SCENARIO_VALUES, shape + tuple(values)):
        object.__setattr__(scenario, name, value)
    return scenario


jax.tree_util.register_pytree_node(Scenario, _flatten, _unflatten)


DEPLOYMENT = Scenario(
    dt=0.05,
    horizon=600.0,
    reference_depth=5.0,
    reference_time=0.0,
    pitch_disturbance=math.radians(5.0),
    pitch_disturbance_time=200.0,
    depth_disturbance=0.5,
    depth_disturbance_time=400.0,
    fin_limit=REMUS_FIN_LIMIT,
    fin_rate_limit=math.radians(30.0),
    pitch_command_limit=PITCH_COMMAND_LIMIT,
    noise_depth=0.02,
    noise_pitch=math.radians(0.3),
    noise_rate=math.radians(0.5),
)
"""The deployment scenario the tuner uses by default: what a real dive resembles.

- a 5 m depth step at 0 s (a change of survey depth);
- a 5 deg pitch-loop output disturbance at 200 s (a trim or sensor offset; holding
  depth against it needs a steady fin of M_theta/M_ds x 5 deg, at most 1.3 deg over
  the paper's uncertainty set, far inside the fin's authority on the depth plane; on the
  6-DOF plant the slowest vehicles trim within 1.3 deg of the fin limit, and the offset's
  transient can dive them, docs/sixdof.md);
- a 0.5 m depth-loop output disturbance at 400 s (a pressure-sensor offset);
- 600 s in all, at dt = 0.05 s;
- the REMUS fin limit of 13.6 deg and an assumed servo rate limit of 30 deg/s
  (Prestero assumes an instantaneous fin; no source gives a rate), and a 30 deg pitch
  command limit (`PITCH_COMMAND_LIMIT`);
- white measurement noise: 2 cm on depth (a pressure sensor), 0.3 deg on pitch and
  0.5 deg/s on pitch rate (a MEMS attitude unit), so the cost sees the noise the
  controllers amplify into the fin.

Every value can be overridden in a TOML [scenario] table.
"""

SCENARIO_FIELDS = tuple(field.name for field in dataclasses.fields(Scenario) if field.init)
"""Setting names, for configuration files and error messages (`noisy` follows from them)."""


def require_scenario(name: str, value) -> None:
    """Raise `RemusValueError` unless `value` is a `Scenario`."""
    if not isinstance(value, Scenario):
        raise RemusValueError(f"{name} = {repr(value)[:40]} ({type(value).__name__}) is not a Scenario; it takes "
                              f"a Scenario, e.g. Scenario(dt=0.05) or DEPLOYMENT")
