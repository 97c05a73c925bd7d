"""The plants a run flies, behind one interface (`RunPlant`): the paper's depth-plane model
(`DepthPlanePlant`), Prestero's 6-DOF vehicle (`remus_jax.plants.flying.SixDofPlant`) and a user's
linear model (`remus_jax.plants.model_plant.ModelPlant`).

A run's plant turns the sampled depth-plane vehicles into what the simulator flies (`fly`), says which
delays it takes, which vehicles it can hold, how its loops are judged (`remus_jax.plants.judging`: on the
depth-plane model itself, beside the paper's robust tests, or on each vehicle's linear model at trim) and what a
tune on it takes by default (`tune_defaults`). Everything above the core asks the plant; `PLANTS` names them for
the command line. A third plant is one class with these members and one entry.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Mapping, Protocol

import jax
import numpy as np

from remus_jax.analysis.margins import Margins

from remus_jax.analysis.loop_gain import ControllerResponses
from remus_jax.controllers.cascade import Cascade
from remus_jax.plants.authority import holdable, steady_fin
from remus_jax.plants.judging import DepthPlaneJudged, MarginPlants
from remus_jax.plants.settings import PlantSetting
from remus_jax.plants.tune_defaults import DEPTH_PLANE_TUNE, TuneDefaults
from remus_jax.plants.linear import LinearPlant, depth_plane_model
from remus_jax.plants.flying import SixDofPlant, design_heave_model
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.scenario import Scenario
from remus_jax.uncertainty import Spread


class RunPlant(Protocol):
    """What a run asks of its plant.

    Attributes:
        name: its name on the command line (`--plant`).
        settings: its own settings, one flag each (`remus_jax.plants.settings`); a registered plant class also has
            `from_settings(**given)`, the plant of the settings given.
        title: what a report calls it where it judges a point on it ("the paper's depth-plane model (eq. 8)").
        measures: the goal measures its loops are judged by (`tuning.goals.MEASURES`): "robust" where the paper's
            robust tests of the depth-plane model apply, "decay" where the loop is judged on linear models at trim
            and held stable by a decay-rate floor.
        sweeps_start: a tune sweeps the family's box for a start that holds every margin model stable.
        shards_with_goals: a search with classical goals may lay its fleet over several devices.
        margin_samples: how many vehicles of a fleet its classical margins are taken over.
        tune_defaults: what a tune on it takes unless the user gives it (`remus_jax.plants.tune_defaults`).
    """

    name: ClassVar[str]
    title: ClassVar[str]
    settings: ClassVar[tuple[PlantSetting, ...]]
    measures: ClassVar[tuple[str, ...]]
    sweeps_start: ClassVar[bool]
    shards_with_goals: ClassVar[bool]
    margin_samples: ClassVar[int]
    tune_defaults: ClassVar[TuneDefaults]

    def fly(self, vehicles: Vehicle, *, fin_limit: float | None = None) -> Any:
        """What the simulator flies for these depth-plane vehicles (`remus_jax.simulate.rollout`)."""

    def describe(self) -> str | dict:
        """The plant as a result file records it."""

    @property
    def delay(self) -> float | None:
        """The input delay the plant carries [s], which replaces the vehicle's; None: the vehicle's."""

    def fleet_uncertainty(self, uncertainty: Mapping[str, Spread]) -> dict[str, Spread]:
        """The set this plant's fleets are drawn from, given the run's (`RunConfig.uncertainty`); raise
        `RemusValueError` for a spread that means nothing to it."""

    corner_copies: int
    """How many times a tune adds the box's corners to its margin vehicles (a set's models each meet each)."""

    def groups(self, count: int) -> dict[str, np.ndarray]:
        """{model name: indices among a fleet's first `count` vehicles} where the plant is a set of models
        (`remus_jax.plants.model_set`), each reported on its own; {} for one model. A plant with groups also has
        `member(name, vehicle)`: that model's own plant and the vehicle as one of that model's."""

    def check_delay(self, tau: float, dt: float) -> None:
        """Raise `RemusValueError` for a delay this plant cannot take at this step."""

    def holdable(self, simulated, scenario: Scenario) -> np.ndarray | None:
        """Which of the vehicles `fly` gave (`simulated`) any controller could hold at depth
        (`remus_jax.plants.authority`), or None where the plant does not assess it."""

    def authority(self, simulated, scenario: Scenario) -> dict:
        """What `holdable` measured, for a report: "why", the phrase that says why a vehicle is not holdable,
        and the measure's values."""

    def margin_plants(self, simulated) -> LinearPlant:
        """The linear models of `simulated` (a batch or one) at trim."""

    def margins(self, simulated, cascade: Cascade, dt: float, chunk_size: int | None = None) -> Margins:
        """Per-vehicle classical margins of the flown vehicles (`remus_jax.plants.judging`)."""

    def loop_radii(self, simulated, cascade: Cascade, dt: float, steps: int, chunk_size: int = 10_000) -> np.ndarray:
        """Per vehicle, the spectral radius of the unlimited linear loop at a delay of `steps` steps."""

    def vehicle_margins(self, vehicle: Vehicle, flown, responses: ControllerResponses) -> Margins:
        """One vehicle's classical margins (`flown`: it as `fly` gives it) with the controller's responses given."""

    def goal_models(self, vehicles: Vehicle, simulated, dt: float) -> Vehicle | MarginPlants:
        """What the tune's goals are checked on for these margin vehicles (`simulated`: as `fly` gives them)."""

    def design_model(self, design: Vehicle) -> LinearPlant:
        """The 4-state (w, q, z, theta) model a heave-aware design takes (h2_heave's, `remus_jax.controllers.heave`):
        `design` flown as a 6-DOF vehicle, on this plant's 6-DOF settings where it has them and the defaults
        otherwise (`remus_jax.plants.flying.design_heave_model`)."""


@dataclasses.dataclass(frozen=True)
class DepthPlanePlant(DepthPlaneJudged):
    """The paper's linear depth-plane model, eq. (8): the vehicles fly as they are."""

    settings: ClassVar[tuple] = ()

    @classmethod
    def from_settings(cls) -> "DepthPlanePlant":
        return cls()

    name: ClassVar[str] = "linear"
    title: ClassVar[str] = "the paper's depth-plane model (eq. 8)"
    margin_samples: ClassVar[int] = 10_000
    tune_defaults: ClassVar[TuneDefaults] = DEPTH_PLANE_TUNE

    def fly(self, vehicles: Vehicle, *, fin_limit: float | None = None) -> Vehicle:
        return vehicles

    def describe(self) -> str:
        return "linear"

    delay = None

    def fleet_uncertainty(self, uncertainty: Mapping[str, Spread]) -> dict[str, Spread]:
        return dict(uncertainty)

    corner_copies = 1

    def groups(self, count: int) -> dict:
        """One model: no groups."""
        return {}

    def check_delay(self, tau: float, dt: float) -> None:
        """Any delay: a fraction of a step is sampled exactly (`remus_jax.plants.depth_plane.discretize`)."""

    def holdable(self, simulated: Vehicle, scenario: Scenario) -> np.ndarray:
        return holdable(simulated, scenario)

    def authority(self, simulated: Vehicle, scenario: Scenario) -> dict:
        top = float(np.degrees(np.max(np.abs(np.atleast_1d(steady_fin(simulated, scenario))))))
        limit = "no" if scenario.fin_limit is None else f"the {np.degrees(scenario.fin_limit):g} deg"
        return {"steady_fin_max_deg": top, "why": f"steady fin up to {top:.1f} deg against {limit} limit"}

    def margin_plants(self, simulated: Vehicle) -> LinearPlant:
        """Eq. (8) itself (`remus_jax.plants.linear.depth_plane_model`); its margins are taken on the vehicles
        directly (`remus_jax.plants.judging.DepthPlaneJudged`), beside the paper's robust tests."""
        return jax.vmap(depth_plane_model)(simulated) if np.ndim(simulated.tau) else depth_plane_model(simulated)

    def design_model(self, design: Vehicle) -> LinearPlant:
        return design_heave_model(design, SixDofPlant())


DEPTH_PLANE = DepthPlanePlant()
PLANTS = {plant.name: plant for plant in (DepthPlanePlant, SixDofPlant)}
"""The plant classes, by `--plant` name. A user's linear model (`ModelPlant`) comes from its file (`--model`)."""
