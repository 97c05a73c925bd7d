"""Experiment configuration: TOML files and command-line overrides, validated on load.

A configuration file has up to five tables and a [[models]] array; every key is optional:

    [scenario]      # Scenario settings in SI units, angles in degrees
    dt = 0.01
    horizon = 1300.0
    fin_limit_deg = 13.6            # false: no limit
    fin_rate_limit_deg_s = 30.0
    pitch_command_limit_deg = 30.0
    reference_rate = 0.05           # m/s: the depth command ramps (false: a step)
    guidance_reserve_deg = 2.0      # the ramp slows within this of the fin limit (false: a fixed rate)
    noise_depth = 0.02              # m; noise_pitch_deg, noise_rate_deg_s; noise_seed

    [vehicle]       # coefficients of the simulated vehicle (Table 1 by default)
    M_q = -6.0

    [design]        # coefficients of the model the controllers are designed on
    M_ds = -30.0

    [controller]
    name = "h2"     # a family of remus_jax.controllers.families: h2 | h2_printed | h2_heave | pd | pd_rate | pd_filtered
    lam = 10.2
    lam_bar = 15.8
    anti_windup = true

    [uncertainty]   # the fleets' uncertainty set (batch, tune): it replaces the paper's section 4.2
    M_q = 0.25                      # +-25% about the vehicle's value, uniform
    U = { spread = 0.05, distribution = "truncated_normal", truncation = 2.0 }
    tau = 0.15                      # the delay too

    [[models]]      # fly a user's model or a set of models instead (experiments/model_files.py, docs/models.md)
    builtin = "paper"               # or "prestero"; or file = "trials.toml" (relative to this file)

An unknown table or key is an error that lists the valid ones.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

from remus_jax.controllers.cascade import Cascade
from remus_jax.fleet import check_engine
from remus_jax.plants.depth_plane import REMUS_NOMINAL, VEHICLE_PARAMETERS, Vehicle, with_overrides
from remus_jax.plants.run_plant import DEPTH_PLANE, RunPlant
from remus_jax.scenario import SCENARIO_FIELDS, Scenario
from remus_jax.signals import Trajectory
from remus_jax.simulate import simulate, vehicle_delay_line
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread, validate_uncertainty
from remus_jax.validation import RemusValueError
from experiments.controller_spec import CONTROLLER_KEYS, ControllerSpec
from experiments.tables import check_keys, number, read_text, uncertainty_entry, uncertainty_set, whole


_DEGREE_KEYS = {"fin_limit_deg": "fin_limit", "fin_rate_limit_deg_s": "fin_rate_limit",
                "pitch_command_limit_deg": "pitch_command_limit", "noise_pitch_deg": "noise_pitch",
                "noise_rate_deg_s": "noise_rate", "guidance_reserve_deg": "guidance_reserve"}


_OPTIONAL_KEYS = ("fin_limit_deg", "fin_rate_limit_deg_s", "pitch_command_limit_deg", "guidance_reserve_deg")
"""Degree keys that `false` switches off."""


SCENARIO_KEYS = tuple(name for name in SCENARIO_FIELDS if name not in _DEGREE_KEYS.values()) + tuple(_DEGREE_KEYS)


SECTIONS = {
    "scenario": SCENARIO_KEYS,
    "vehicle": VEHICLE_PARAMETERS,
    "design": VEHICLE_PARAMETERS,
    "controller": CONTROLLER_KEYS,
    "uncertainty": VEHICLE_PARAMETERS,
}


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything one simulation needs: the run, the vehicle, the design model, the cascade."""

    scenario: Scenario = Scenario()
    vehicle: Vehicle = REMUS_NOMINAL
    design: Vehicle = REMUS_NOMINAL
    controller: ControllerSpec = ControllerSpec()
    plant: RunPlant = DEPTH_PLANE
    """The plant flown (`remus_jax.plants.run_plant`): the paper's depth-plane model, or Prestero's 6-DOF vehicle
    (a `SixDofPlant`)."""
    uncertainty: tuple[tuple[str, Spread], ...] = tuple(PAPER_UNCERTAINTY.items())
    """The fleets' uncertainty set, as (parameter, spread) pairs: which parameters vary about `vehicle`, how
    far and how (the paper's section 4.2 by default; [uncertainty] in a TOML file, `--uncertain`)."""
    engine: str = "auto"
    """How fleets are simulated (`remus_jax.fleet.ENGINES`); the command line reads it from `REMUS_JAX_ENGINE`."""

    @property
    def uncertainty_set(self) -> dict[str, Spread]:
        """The set the fleets are drawn from, as the mapping `remus_jax.uncertainty.sample_vehicles` takes: `uncertainty`,
        as the plant takes it (`RunPlant.fleet_uncertainty`: a user's linear model has its own default)."""
        return self.plant.fleet_uncertainty(self.uncertainty)

    def check(self) -> "RunConfig":
        """Raise `RemusValueError` for anything the run would refuse later: the vehicles, the uncertainty
        set, the step, a delay the 6-DOF plant cannot take, the delay line, and the cascade's design
        (in that order, the cheap ones first). No simulation. Returns self."""
        check_engine(self.engine)
        self.vehicle.validate()
        validate_uncertainty(self.uncertainty_set, self.vehicle)
        tau, dt = float(self.vehicle.tau), self.scenario.dt
        bound = max(tau, DT_FLOOR)
        if dt > bound:
            reason = (f"longer than the vehicle's delay tau = {tau:g} s: the loop would be sampled more slowly than "
                      "its delay acts" if tau >= DT_FLOOR else f"longer than {DT_FLOOR:g} s, the longest step for a "
                      f"vehicle with less delay than that (tau = {tau:g} s)")
            raise RemusValueError(f"dt = {dt:g} s is {reason}, so its stability, margins and settling could not be "
                                  f"judged; choose dt <= {bound:g} s (the paper's runs use 0.05 s)")
        self.plant.check_delay(tau, dt)
        vehicle_delay_line(self.vehicle, self.scenario)
        # Last: designing the cascade is the one check that computes (the 6-DOF ones trim a vehicle).
        self.cascade()
        return self

    def cascade(self) -> Cascade:
        """The configured controllers, designed on `design`."""
        return self.controller.build(self.design, self.scenario.dt, self.plant.design_model)

    def simulated(self, vehicles: Vehicle):
        """What the fleet simulator runs: `vehicles` themselves, or them trimmed as 6-DOF vehicles."""
        return self.plant.fly(vehicles, fin_limit=self.scenario.fin_limit)

    def simulate(self, vehicle: Vehicle | None = None, cascade: Cascade | None = None) -> Trajectory:
        """One run of `vehicle` (default: the configured one) on the configured plant."""
        vehicle = self.vehicle if vehicle is None else vehicle
        cascade = self.cascade() if cascade is None else cascade
        vehicle.validate()
        return simulate(self.simulated(vehicle), cascade, self.scenario)


DT_FLOOR = 0.1
"""The longest step of a run is the vehicle's delay tau (at least one step of delay in the loop), or this
[s] for a vehicle with less delay than that. A run sampled more coarsely is refused: its sampled loop is not
the one the designs describe (e.g. `batch --dt 10` with tau = 0.4 s called 62 unsettled vehicles of 100
robustly stable)."""


SEED_LIMIT = 2**32
"""Seeds are whole numbers from 0 to SEED_LIMIT - 1."""


def _scenario_settings(table: Mapping[str, Any]) -> dict[str, Any]:
    settings: dict[str, Any] = {}
    for key, value in table.items():
        if key in ("depth_from_pitch_output", "exact_delay"):
            if not isinstance(value, bool):
                raise RemusValueError(f"scenario.{key} = {value!r} must be true or false")
            settings[key] = value
        elif key == "noise_seed":
            settings[key] = whole("scenario", key, value, 0, SEED_LIMIT)
        elif key == "reference_rate" and value is False:
            settings[key] = None
        elif key in _OPTIONAL_KEYS and value is False:
            settings[_DEGREE_KEYS[key]] = None
        elif key in _DEGREE_KEYS:
            degrees = number("scenario", key, value)
            if degrees < 0 or (degrees == 0 and key in _OPTIONAL_KEYS):
                allowed = "> 0, or false for none" if key in _OPTIONAL_KEYS else ">= 0"
                raise RemusValueError(f"scenario.{key} = {degrees:g} is not allowed; it must be {allowed}")
            settings[_DEGREE_KEYS[key]] = math.radians(degrees)
        else:
            settings[key] = number("scenario", key, value)
    return settings


def build_config(tables: Mapping[str, Mapping[str, Any]], base: RunConfig = RunConfig(),
                 folder: Path = Path(".")) -> RunConfig:
    """Apply validated tables (as from a TOML file) on top of `base`; [[models]]' files are relative to `folder`."""
    check_keys("the configuration", tables, tuple(SECTIONS) + ("models",))
    for section, valid in SECTIONS.items():
        table = tables.get(section, {})
        if not isinstance(table, Mapping):
            raise RemusValueError(f"[{section}] must be a table of keys; got {table!r}")
        check_keys(f"[{section}]", table, valid)
    vehicle_table = {k: number("vehicle", k, v) for k, v in tables.get("vehicle", {}).items()}
    design_table = {k: number("design", k, v) for k, v in tables.get("design", {}).items()}
    controller_table = dict(tables.get("controller", {}))
    name, anti_windup = controller_table.pop("name", None), controller_table.pop("anti_windup", None)
    if name is not None and not isinstance(name, str):
        raise RemusValueError(f"controller.name = {name!r} must be a string")
    if anti_windup is not None and not isinstance(anti_windup, bool):
        raise RemusValueError(f"controller.anti_windup = {anti_windup!r} must be true or false")
    knobs = {key: number("controller", key, value) for key, value in controller_table.items()}
    controller = base.controller.changed(name, anti_windup, **knobs)
    vehicle = with_overrides(base.vehicle, vehicle_table)
    plant = base.plant
    if "models" in tables:
        from experiments.model_files import model_set
        from experiments.viewer import warn

        plant = model_set(tables["models"], folder, warn, nominal=vehicle)
    return RunConfig(
        scenario=base.scenario.replace(**_scenario_settings(tables.get("scenario", {}))),
        vehicle=vehicle,
        design=with_overrides(base.design, design_table),
        controller=controller,
        plant=plant,
        uncertainty=uncertainty_set(tables["uncertainty"]) if "uncertainty" in tables else base.uncertainty,
        engine=base.engine,
    )


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML configuration file (`read_text`); a malformed file is a `RemusValueError`."""
    text = read_text(path)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise RemusValueError(f"configuration file {str(path)!r} is not valid TOML: {error}") from None


def load_config(path: str | Path, base: RunConfig = RunConfig()) -> RunConfig:
    """Read and validate a TOML configuration file."""
    return build_config(read_toml(path), base, Path(path).parent)


def parse_uncertain(text: str) -> tuple[str, Spread]:
    """One `--uncertain NAME=SPREAD[:DISTRIBUTION]` (e.g. M_q=0.25, U=0.05:truncated_normal)."""
    name, sep, value = text.partition("=")
    spread, _, distribution = value.partition(":")
    if not sep or not name or not spread:
        raise RemusValueError(f"--uncertain {text!r} is not NAME=SPREAD[:DISTRIBUTION], e.g. M_q=0.25")
    try:
        number = float(spread)
    except ValueError:
        raise RemusValueError(f"--uncertain {text!r}: {spread!r} is not a number") from None
    entry = {"spread": number} | ({"distribution": distribution} if distribution else {})
    return uncertainty_entry(name.strip(), entry, where="--uncertain")


def parse_assignment(text: str) -> tuple[str, float]:
    """Split 'NAME=VALUE' into a name and a finite float."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise RemusValueError(f"{text!r} is not NAME=VALUE")
    try:
        number = float(value)
    except ValueError:
        raise RemusValueError(f"{text!r}: {value!r} is not a number") from None
    if not math.isfinite(number):
        raise RemusValueError(f"{text!r}: {value!r} is not finite; a finite number is required")
    return name.strip(), number
