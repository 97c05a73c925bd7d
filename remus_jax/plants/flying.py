"""The depth cascade flying Prestero's nonlinear 6-DOF REMUS (`remus_jax.plants.sixdof`).

`FlyingVehicle` is a plant of the one loop (`remus_jax.loop.LoopPlant`, through `SixDofLoop`):
`remus_jax.simulate.rollout` flies it with the same controllers, delay line, scenario, samples
and folds as the depth-plane vehicle. Each control step holds the fin for dt and integrates the
12 states with RK4 (`remus_jax.integrate`).

What the controllers see and do, against the trim (straight, level flight):

    z       = z_n (depth below the starting depth), theta = theta - theta_trim
    z_meas  = z + d1, and the pitch output theta + d: the output disturbances act on
              the measurements (the nonlinear depth integrates the true motion)
    delta_s = delta_s_trim + the delayed command, limited as `Scenario` says; the
              samples report the total fin angle, trim included
    delta_r = held at its trim, or a heading hold (`SixDofPlant.heading_gain`)

A vehicle whose pitch passes `TUMBLE_PITCH` (69 deg; the Euler angles' singularity
is at 90 deg) is frozen there and reported with |theta| = `TUMBLE_MARK` (`remus_jax.plants.sixdof_loop`), so it is flagged
unstable (`remus_jax.costs.is_stable`) with finite numbers.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.chunks import in_chunks
from remus_jax.plants.authority import follows_guidance
from remus_jax.plants.linear import LinearPlant
from remus_jax.delay import DelayLine, require_whole
from remus_jax.plants.flight_model import flight_fleet, flight_model
from remus_jax.plants.heave import heave_model
from remus_jax.plants.depth_plane import REMUS_NOMINAL, Vehicle
from remus_jax.scenario import Scenario
from remus_jax.plants.sixdof import SixDofParams, invert, mass_matrix, prestero
from remus_jax.plants.judging import TrimJudged
from remus_jax.plants.sixdof_loop import SixDofLoop
from remus_jax.plants.settings import PlantSetting
from remus_jax.plants.trim import trim_fleet
from remus_jax.plants.tune_defaults import SIXDOF_TUNE, TuneDefaults
from remus_jax.validation import RemusValueError, require_positive

@dataclasses.dataclass(frozen=True)
class SixDofPlant(TrimJudged):
    """Static settings of the 6-DOF plant.

    Attributes:
        coefficients: "adjusted" (Prestero's Appendix B, default) or "unadjusted".
        substeps: RK4 steps per control step.
        roll_torque: keep Prestero's propeller torque K_prop (-0.543 N m); False sets it to 0.
        heading_gain: k > 0 runs the heading hold delta_r = delta_r_trim + k (psi -
            psi_trim) + k r (default k = 1, in rad per rad and s); None holds the rudder
            at its trim. The vehicle is directionally unstable (a yaw pole near
            +0.9 rad/s at trim), so with the rudder held it turns away.
    """

    coefficients: str = "adjusted"
    substeps: int = 1
    roll_torque: bool = True
    heading_gain: float | None = 1.0

    def __post_init__(self) -> None:
        prestero(self.coefficients)
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise RemusValueError(f"substeps = {self.substeps!r} is not allowed; it must be an integer >= 1")
        if self.heading_gain is not None and not self.heading_gain > 0:
            raise RemusValueError(f"heading_gain = {self.heading_gain!r} is not allowed; it must be > 0 or None")

    settings: ClassVar[tuple[PlantSetting, ...]] = (
        PlantSetting("coefficients", str, "Prestero's coefficient set of the 6-DOF plant (default adjusted, Appendix B)",
                     ("adjusted", "unadjusted")),
        PlantSetting("heading_gain", float, "rudder heading hold k of the 6-DOF plant (default 1; 0 holds the rudder "
                                            "at trim)"),
    )
    """The plant's own flags (`remus_jax.plants.settings`); `from_settings` builds it from those given."""

    @classmethod
    def from_settings(cls, coefficients: str | None = None, heading_gain: float | None = None) -> "SixDofPlant":
        """The plant of the given settings: a heading gain of 0 holds the rudder at its trim (None)."""
        gain = 1.0 if heading_gain is None else heading_gain
        if not (math.isfinite(gain) and gain >= 0):
            raise RemusValueError(f"--heading-gain = {gain:g} is not allowed; it must be >= 0 (0 holds the rudder "
                                  f"at trim)")
        return cls(coefficients=coefficients or "adjusted", heading_gain=gain or None)

    name: ClassVar[str] = "nonlinear"
    title: ClassVar[str] = "Prestero's 6-DOF vehicle linearised at its trim"
    tune_defaults: ClassVar[TuneDefaults] = SIXDOF_TUNE
    margin_samples: ClassVar[int] = 2000
    """The classical margins of 6-DOF vehicles use at most this many of a fleet: each takes a linear solve of
    its 10-state linearisation at every frequency of the grid (about 2.7 s per 1000 vehicles here,
    `remus_jax.analysis.loop_gain.plant_response`). Every vehicle's loop is still checked for growth."""

    def base(self) -> SixDofParams:
        """Prestero's vehicle with this plant's coefficient set and roll torque."""
        return prestero(self.coefficients, **({} if self.roll_torque else {"K_prop": 0.0}))

    # The run-plant interface (`remus_jax.plants.run_plant.RunPlant`).
    def fly(self, vehicles: Vehicle, *, fin_limit: float | None = None) -> "FlyingVehicle":
        """The vehicles trimmed on this plant (`fly`)."""
        return fly(vehicles, self, fin_limit=fin_limit)

    def describe(self) -> dict:
        return dataclasses.asdict(self)

    delay = None

    def fleet_uncertainty(self, uncertainty):
        """The run's set: each sampled depth-plane vehicle is flown as a 6-DOF one (`fly`)."""
        return dict(uncertainty)

    corner_copies = 1

    def groups(self, count: int) -> dict:
        """One model: no groups."""
        return {}

    def check_delay(self, tau: float, dt: float) -> None:
        """The rollout holds the fin for whole steps: tau must be a whole number of them."""
        require_whole(tau, dt, "the 6-DOF plant")

    def holdable(self, simulated: "FlyingVehicle", scenario: Scenario) -> np.ndarray | None:
        """The trimmed vehicles that can fly the scenario's guided depth change as a steady glide within its fin
        limit (`remus_jax.plants.authority.follows_guidance`); None (not assessed) for a bare step or no fin limit.
        The depth-plane balance of `remus_jax.plants.authority.holdable` does not describe the 6-DOF vehicle,
        whose glide envelope does."""
        return follows_guidance(simulated, scenario)

    def authority(self, simulated: "FlyingVehicle", scenario: Scenario) -> dict:
        rate, limit = scenario.reference_rate, scenario.fin_limit
        if rate is None or limit is None:
            return {"why": None}
        way = "descent" if scenario.reference_depth > 0 else "climb"
        if scenario.paced:
            return {"guided_rate_m_s": rate, "guidance_reserve_deg": math.degrees(scenario.guidance_reserve),
                    "why": f"no steady {way} at the pace the fin's reserve sets (up to {rate:g} m/s, slowed within "
                           f"{math.degrees(scenario.guidance_reserve):g} deg of the {math.degrees(limit):g} deg fin)"}
        return {"guided_rate_m_s": rate,
                "why": f"no steady {way} at the guided {rate:g} m/s within the {math.degrees(limit):g} deg fin"}

    def margin_plants(self, simulated: "FlyingVehicle") -> LinearPlant:
        """Each vehicle's full linearisation at trim (`remus_jax.plants.flight_model`), of a batch or of one."""
        return in_chunks(flight_fleet, simulated) if np.ndim(simulated.tau) else flight_model(simulated)

    def design_model(self, design: Vehicle) -> LinearPlant:
        return design_heave_model(design, self)


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["params", "inverse_mass", "x0", "inputs0", "tau"], meta_fields=["plant", "shared"])
@dataclasses.dataclass(frozen=True)
class FlyingVehicle:
    """A 6-DOF vehicle at its trim: the nonlinear plant's counterpart of `Vehicle`.

    Attributes:
        params: its 6-DOF data; inverse_mass: inv(mass_matrix(params)).
        x0, inputs0: the trim state (12) and fins (2).
        tau: input delay [s].
        plant: the static plant settings it flies with.
        shared: (name, value) of the 6-DOF data every vehicle of its batch has alike ("X_uu" for a
            coefficient, "m" for a rigid-body value), which the rollout takes as compile-time
            constants (`share_constants`); () for none.
    """

    params: SixDofParams
    inverse_mass: jax.Array
    x0: jax.Array
    inputs0: jax.Array
    tau: jax.Array
    plant: SixDofPlant = SixDofPlant()
    shared: tuple = ()

    def loop_plant(self, scenario: Scenario, delay: DelayLine) -> "SixDofLoop":
        """This vehicle as the cascade's loop drives it (`remus_jax.loop.LoopPlant`); `delay` must have
        whole steps only and no spread (one tau)."""
        if delay.fractional or delay.spread:
            raise RemusValueError("the nonlinear plant needs tau to be one whole number of steps of dt "
                                  f"(got a delay line with fractional={delay.fractional}, spread={delay.spread})")
        return SixDofLoop(self, self.constants(), scenario.dt)

    def validate(self) -> "FlyingVehicle":
        """Raise `RemusValueError` for a tau the simulator cannot use; the rest was checked by `fly`."""
        require_positive("tau", self.tau, allow_zero=True)
        return self

    def constants(self) -> SixDofParams:
        """params with every `shared` value a Python float: in a vmapped rollout, constants XLA
        folds rather than one more array per coefficient to stream through every step (measured:
        7% more vehicle-steps/s on a 10,000-vehicle fleet). Sharing the inverse mass's entries
        too, and its zeros, was measured slower."""
        shared = dict(self.shared)
        coefficients = {name: shared.get(name, value) for name, value in self.params.coefficients.items()}
        rigid = {field.name: shared.get(field.name, getattr(self.params, field.name))
                 for field in dataclasses.fields(SixDofParams) if field.name != "coefficients"}
        return SixDofParams(coefficients=coefficients, **rigid)


def share_constants(vehicles: FlyingVehicle) -> FlyingVehicle:
    """`vehicles` with the 6-DOF data every one of them has alike marked `shared` (exact equality).

    The uncertain vehicles of a fleet differ in a handful of values (M_q, M_theta, M_ds and U enter
    M_uq, M_q|q|, M_uu-delta_s, z_g and the thrust) and share the other fifty-odd.
    """
    host = jax.tree_util.tree_map(np.asarray, vehicles)
    shared = []
    named = [*host.params.coefficients.items(), *((field.name, getattr(host.params, field.name)) for field in
                                                  dataclasses.fields(SixDofParams) if field.name != "coefficients")]
    for name, value in named:
        flat = np.ravel(value)
        if flat.size and np.all(flat == flat[0]):
            shared.append((name, float(flat[0])))
    return dataclasses.replace(vehicles, shared=tuple(shared))


def six_dof_params(vehicle: Vehicle, base: SixDofParams, nominal: Vehicle = REMUS_NOMINAL) -> SixDofParams:
    """Carry a depth-plane `Vehicle`'s deviation from `nominal` onto the 6-DOF data.

    I_yy and M_qdot are taken as they are; M_q scales M_uq and M_q|q|, M_theta scales
    z_g (M_theta = -z_g W), M_ds scales M_uu-delta_s, and U scales the thrust by U^2
    (the trim speed goes as its square root). The nominal vehicle gives `base`.
    """
    c = dict(base.coefficients)
    damping = vehicle.M_q / nominal.M_q
    c["M_uq"] = c["M_uq"] * damping
    c["M_qq"] = c["M_qq"] * damping
    c["M_uuds"] = c["M_uuds"] * vehicle.M_ds / nominal.M_ds
    c["M_qdot"] = vehicle.M_qdot
    return dataclasses.replace(
        base, coefficients=c, I_yy=vehicle.I_yy, z_g=base.z_g * vehicle.M_theta / nominal.M_theta,
        X_prop=base.X_prop * (vehicle.U / nominal.U) ** 2)


@jax.jit
def _inverse_masses(params: SixDofParams) -> jax.Array:
    """inv(mass_matrix) of every vehicle of a batch, as one program."""
    return jax.vmap(lambda p: invert(mass_matrix(p)))(params)


def fly(vehicles: Vehicle, plant: SixDofPlant = SixDofPlant(), *, fin_limit: float | None = None) -> FlyingVehicle:
    """Trim every vehicle of a batch (or one); the result is what the nonlinear rollout takes.

    Raises:
        RemusValueError: a vehicle cannot trim (see `remus_jax.plants.trim`).
    """
    single = np.ndim(vehicles.tau) == 0
    batch = jax.tree_util.tree_map(lambda leaf: jnp.atleast_1d(jnp.asarray(leaf, dtype=float)), vehicles)
    count = np.shape(batch.tau)[0]
    params = six_dof_params(batch, plant.base())
    params = jax.tree_util.tree_map(lambda leaf: jnp.broadcast_to(jnp.asarray(leaf, dtype=float), (count,)), params)
    trims = trim_fleet(params, fin_limit=fin_limit)
    result = FlyingVehicle(
        params=params,
        inverse_mass=in_chunks(_inverse_masses, params),
        x0=trims.x,
        inputs0=trims.inputs,
        tau=batch.tau,
        plant=plant,
    )
    return jax.tree_util.tree_map(lambda leaf: leaf[0], result) if single else share_constants(result)


def design_heave_model(design: Vehicle, plant) -> LinearPlant:
    """`heave_model` of the depth-plane `design` flown as a 6-DOF vehicle on `plant`
    (a `remus_jax.plants.flying.SixDofPlant`); computed once per design and plant."""
    fields = tuple(float(getattr(design, field.name)) for field in dataclasses.fields(design))
    return _design_heave_model(fields, plant)


@functools.lru_cache(maxsize=32)
def _design_heave_model(fields: tuple[float, ...], plant) -> LinearPlant:
    return jax.tree_util.tree_map(np.asarray, heave_model(fly(Vehicle(*fields), plant)))
