"""A user's linear model as a run's plant (`ModelPlant`, the `remus_jax.plants.run_plant.RunPlant` interface): each
sampled vehicle flies the model (`remus_jax.plants.user_model.UserModel`) with its fin column scaled by the vehicle's
M_ds and behind the vehicle's delay (`ModelVehicle`); `FlownLinear` is what it shares with a set of models
(`remus_jax.plants.model_set`)."""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar, Mapping

import jax
import jax.numpy as jnp

from remus_jax.delay import require_whole
from remus_jax.plants.depth_plane import REMUS_NOMINAL, Vehicle
from remus_jax.plants.judging import TrimJudged
from remus_jax.plants.linear import LinearPlant
from remus_jax.plants.tune_defaults import MODEL_TUNE, TuneDefaults
from remus_jax.plants.user_model import UserModel
from remus_jax.scenario import Scenario
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread
from remus_jax.validation import RemusValueError, require_finite, require_positive

VARIED = ("M_ds", "tau")
"""What a fleet of a user's model varies: its fin gain (through M_ds) and its delay."""
DEFAULT_GAIN_SPREAD = 0.2
"""A model's fin-gain spread unless its file gives one: the paper's +-20 % on M_ds (section 4.2)."""


@functools.partial(jax.tree_util.register_dataclass, data_fields=["model", "tau"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class ModelVehicle:
    """A user's model as one vehicle of a fleet flies it: the `LinearPlant` (its fin column scaled by the vehicle's
    M_ds) and the vehicle's delay tau [s]. A batch (leading axes) vmaps."""

    model: LinearPlant
    tau: jax.Array

    def validate(self) -> "ModelVehicle":
        """Raise `RemusValueError` for a delay the simulator cannot use; the model was checked when it was made."""
        require_positive("tau", self.tau, allow_zero=True)
        require_finite("B", self.model.B)
        return self

    def loop_plant(self, scenario: Scenario, delay):
        """`remus_jax.loop.LoopPlant`: the model sampled by zero-order hold, behind a whole-step delay."""
        return self.model.loop_plant(scenario, delay)


class FlownLinear(TrimJudged):
    """What the plants that fly linear models (`ModelVehicle`s) share: their margins are taken on the models they fly,
    and which vehicles a fin could hold is not assessed (every depth is an equilibrium of a linear model, at its
    trim fin)."""

    margin_samples: ClassVar[int] = 2000

    def holdable(self, simulated, scenario: Scenario) -> None:
        return None

    def authority(self, simulated, scenario: Scenario) -> dict:
        return {"why": None}

    def margin_plants(self, simulated: ModelVehicle) -> LinearPlant:
        return simulated.model

    def design_model(self, design: Vehicle) -> LinearPlant:
        from remus_jax.plants.flying import SixDofPlant, design_heave_model

        return design_heave_model(design, SixDofPlant())


@dataclasses.dataclass(frozen=True)
class ModelPlant(FlownLinear):
    """A user's linear model as a run's plant (`remus_jax.plants.run_plant.RunPlant`).

    Its margins and loop growth are judged on the model itself at whole steps of the delay (`remus_jax.plants.judging.TrimJudged`), with
    a decay-rate floor, and without the paper's robust tests, which are of eq. (8)'s coefficients.

    Attributes:
        model: the validated model (`from_state_space`, `from_transfer_functions`, a model file).
        gain_spread: the fleet's fin-gain spread unless the run gives one (+-, uniform, as M_ds).
        tau_spread: the fleet's relative delay spread, or None for none.
    """

    model: UserModel
    gain_spread: float = DEFAULT_GAIN_SPREAD
    tau_spread: float | None = None

    name: ClassVar[str] = "model"
    title: ClassVar[str] = "a user's linear model"
    tune_defaults: ClassVar[TuneDefaults] = MODEL_TUNE

    def __post_init__(self) -> None:
        for label, value in (("gain_spread", self.gain_spread), ("tau_spread", self.tau_spread)):
            if value is not None and not (isinstance(value, float | int) and 0 < value < 1):
                raise RemusValueError(f"{label} = {value!r} is not allowed; it must be a fraction between 0 and 1")

    @property
    def delay(self) -> float | None:
        """The input delay the model carries [s], which replaces the vehicle's; None: the vehicle's."""
        return self.model.tau

    def fleet_uncertainty(self, uncertainty: Mapping[str, Spread]) -> dict[str, Spread]:
        """The set a fleet of this model is drawn from: the model's own spreads where the run asks for the
        paper's default set, else the run's, which may vary only `VARIED`."""
        uncertainty = dict(uncertainty)
        if uncertainty == dict(PAPER_UNCERTAINTY):
            own = {"M_ds": Spread(float(self.gain_spread))}
            return own | ({} if self.tau_spread is None else {"tau": Spread(float(self.tau_spread))})
        others = [name for name in uncertainty if name not in VARIED]
        if others:
            raise RemusValueError(f"a spread on {', '.join(others)} means nothing to the linear model "
                                  f"{self.model.name!r}; a fleet of it varies {' and '.join(VARIED)} only (its fin "
                                  f"gain, as M_ds / {REMUS_NOMINAL.M_ds:g}, and its delay)")
        return uncertainty

    corner_copies = 1

    def groups(self, count: int) -> dict:
        """One model: no groups."""
        return {}

    def fly(self, vehicles, *, fin_limit: float | None = None) -> ModelVehicle:
        """The model for each vehicle: B scaled by M_ds / Table 1's M_ds, the vehicle's tau."""
        dtype = jnp.result_type(vehicles.M_ds)
        gain = jnp.asarray(vehicles.M_ds, dtype) / REMUS_NOMINAL.M_ds
        base = self.model.plant
        A = jnp.broadcast_to(jnp.asarray(base.A, dtype), gain.shape + base.A.shape)
        B = jnp.asarray(base.B, dtype) * gain[..., None]
        U = jnp.broadcast_to(jnp.asarray(base.U, dtype), gain.shape)
        return ModelVehicle(LinearPlant(A, B, 0, 1, 2, U), jnp.asarray(vehicles.tau, dtype))

    def describe(self) -> dict:
        return {"model": self.model.describe(), "gain_spread": self.gain_spread, "tau_spread": self.tau_spread}

    def check_delay(self, tau: float, dt: float) -> None:
        """The model is sampled behind a whole number of steps of delay."""
        require_whole(tau, dt, f"the linear model {self.model.name!r}")
