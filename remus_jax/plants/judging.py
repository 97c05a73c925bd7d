"""How a run's plant judges a cascade's loops: its classical margins, its loop growth and the models its goals
are checked on. Two ways, each one class a run plant inherits (`remus_jax.plants.run_plant.RunPlant`):

- `DepthPlaneJudged`: on the paper's depth-plane vehicles themselves (eq. 8, exactly sampled at any delay),
  beside the paper's robust tests of the same model;
- `TrimJudged`: on each flown vehicle's linear model at trim (`margin_plants`: the 6-DOF vehicles' full
  linearisations, a user's model), in the form for a stable loop around an open-loop unstable plant, with a
  decay-rate floor holding that loop stable, and without the robust tests, which are of eq. (8)'s coefficients.

What a tune or a report asks of either is the same call (`margins`, `loop_radii`, `vehicle_margins`,
`goal_models`), so nothing above the core asks which plant it has. The goal models of either (`DepthPlaneModels`,
`MarginPlants`) analyse a cascade by one call too (`analyse`, a `remus_jax.analysis.fleet_analysis.FleetAnalysis`).
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.analysis.closed_loop import decay_rate, fleet_spectral_radii, spectral_radii
from remus_jax.analysis.fleet_analysis import FleetAnalysis
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.loop_gain import ControllerResponses, PlantResponse, fleet_plant_responses
from remus_jax.analysis.margins import (
    Margins, fleet_margins, fleet_plant_margins, fleet_response_margins, plant_margins, vehicle_margins)
from remus_jax.analysis.robust import robust_margins, uncertainty_responses
from remus_jax.chunks import in_chunks
from remus_jax.controllers.cascade import Cascade
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.plants.linear import LinearPlant
from remus_jax.uncertainty import batch_size, take
from remus_jax.validation import RemusValueError


class DepthPlaneModels(NamedTuple):
    """The depth-plane vehicles the goals are checked on (`DepthPlaneJudged.goal_models`): their own margins
    (eq. 8, exactly sampled at any delay) and the paper's robust tests of the same model."""

    vehicles: Vehicle

    def analyse(self, design: Vehicle, cascade: Cascade, dt: float, omega, parts) -> FleetAnalysis:
        """The `parts` (`tuning.goals.MEASURES`) of the analysis these models have: the robust tests against
        `design` on `omega` (where given) and the classical margins; no decay rate (each vehicle's own loop is
        checked for growth instead)."""
        robust = (robust_margins(uncertainty_responses(design, self.vehicles, cascade, dt, omega))
                  if "robust" in parts and omega is not None else None)
        margins = fleet_margins(self.vehicles, cascade, dt) if "classical" in parts else None
        return FleetAnalysis(margins, None, robust)


class MarginPlants(NamedTuple):
    """Linear plants the goals are checked on, with their delays: the flown vehicles' linear models at trim
    (`TrimJudged.goal_models`), where the depth-plane model does not describe them. `responses`: their
    `remus_jax.analysis.loop_gain.fleet_plant_responses` on `margin_omega(dt)`, computed once (`margin_plants`),
    or None to compute them at every point."""

    plants: LinearPlant
    taus: jax.Array
    responses: PlantResponse | None = None

    def analyse(self, design: Vehicle, cascade: Cascade, dt: float, omega, parts) -> FleetAnalysis:
        """The `parts` (`tuning.goals.MEASURES`) of the analysis these plants have: the classical margins and each
        loop's decay rate at the plants' one delay in whole steps; no robust tests (they are of eq. (8)'s
        coefficients). The decay rate costs an eigenvalue problem per plant, about six times the margins."""
        margins = self.margins(cascade, dt) if "classical" in parts else None
        decay = None
        if "decay" in parts:
            steps = whole_steps(self.taus, dt)
            decay = jax.vmap(lambda plant: decay_rate(plant, cascade, dt, steps))(self.plants)
        return FleetAnalysis(margins, decay, None)

    def margins(self, cascade: Cascade, dt: float) -> Margins:
        """Every plant's classical margins under `cascade` (`remus_jax.analysis.margins.Margins`, (n,) each)."""
        return (fleet_plant_margins(self.plants, self.taus, cascade, dt) if self.responses is None else
                fleet_response_margins(self.responses, cascade, dt, margin_omega(dt)))


def whole_steps(taus, dt: float) -> int:
    """The one delay of margin plants in whole steps of dt (the 6-DOF rollout's own delay line)."""
    values = np.unique(np.round(np.asarray(taus, dtype=float) / dt))
    if values.size != 1:
        raise RemusValueError(f"the margin plants have delays of {values.tolist()} steps; they need one")
    return int(values[0])


def margin_plants(plants: LinearPlant, taus, dt: float) -> MarginPlants:
    """`MarginPlants` with their frequency responses on the margins' grid computed once."""
    return MarginPlants(plants, taus, fleet_plant_responses(plants, taus, margin_omega(dt)))


def _host(batch):
    return jax.tree_util.tree_map(np.asarray, batch)


class DepthPlaneJudged:
    """Loops judged on the depth-plane vehicles themselves (`remus_jax.analysis.margins.fleet_margins`),
    beside the paper's robust tests; each vehicle's own loop is checked for growth, not held by a decay floor."""

    measures: ClassVar[tuple[str, ...]] = ("classical", "robust")
    """The goal measures (`tuning.goals.MEASURES`) this plant's loops are judged by."""
    sweeps_start: ClassVar[bool] = False
    """Whether a tune sweeps the family's box for a start that holds every margin model stable (`tuning.start`):
    the default starts are designed on the depth-plane model, and hold it."""
    shards_with_goals: ClassVar[bool] = True
    """Whether a search with classical goals may lay its fleet over several devices: the goals' margins and the
    sharded rollouts then share one program."""

    def margins(self, simulated: Vehicle, cascade: Cascade, dt: float, chunk_size: int | None = None) -> Margins:
        """Per-vehicle classical margins at the fin input, in pieces of `chunk_size` (default: all at once)."""
        count = batch_size(simulated)
        size = count if chunk_size is None else min(chunk_size, count)
        if size < count:
            each = [fleet_margins(take(simulated, np.arange(start, min(start + size, count))), cascade, dt)
                    for start in range(0, count, size)]
            return jax.tree_util.tree_map(lambda *leaves: np.concatenate(leaves), *each)
        return fleet_margins(simulated, cascade, dt)

    def loop_radii(self, simulated: Vehicle, cascade: Cascade, dt: float, steps: int,
                   chunk_size: int = 10_000) -> np.ndarray:
        """Per vehicle, the spectral radius of its unlimited linear loop at a delay of `steps` steps."""
        return fleet_spectral_radii(simulated, cascade, dt, steps, chunk_size)

    def vehicle_margins(self, vehicle: Vehicle, flown: Vehicle, responses: ControllerResponses) -> Margins:
        """One vehicle's margins with the controller's responses given."""
        return vehicle_margins(vehicle, responses)

    def goal_models(self, vehicles: Vehicle, simulated: Vehicle, dt: float) -> DepthPlaneModels:
        """What the tune's goals are checked on: the depth-plane vehicles, whose robust tests are the paper's."""
        return DepthPlaneModels(vehicles)


class TrimJudged:
    """Loops judged on each flown vehicle's linear model at trim (`margin_plants(simulated)`, which the plant
    defines), in pieces of `remus_jax.chunks.CHUNK` on the host so that fleets of every size share one compiled
    program per cascade structure (a fleet sharded over the CPU devices would need cross-device reductions)."""

    measures: ClassVar[tuple[str, ...]] = ("classical", "decay")
    sweeps_start: ClassVar[bool] = True
    shards_with_goals: ClassVar[bool] = False
    """That program (the sharded rollouts and the margins of the linear models at trim in one jit) deadlocks in
    XLA:CPU's all-reduce across host devices (jaxlib 0.10.2, every thread asleep at 0% CPU; reproduced with 4
    vehicles, on the scan and on the kernel laid over the devices alike)."""

    def margins(self, simulated, cascade: Cascade, dt: float, chunk_size: int | None = None) -> Margins:
        return in_chunks(lambda piece: fleet_plant_margins(self.margin_plants(piece), piece.tau, cascade, dt),
                         _host(simulated))

    def loop_radii(self, simulated, cascade: Cascade, dt: float, steps: int, chunk_size: int = 10_000) -> np.ndarray:
        return np.asarray(in_chunks(lambda piece: spectral_radii(self.margin_plants(piece), cascade, dt, steps),
                                    _host(simulated)))

    def vehicle_margins(self, vehicle: Vehicle, flown, responses: ControllerResponses) -> Margins:
        return plant_margins(self.margin_plants(flown), vehicle.tau, responses)

    def goal_models(self, vehicles: Vehicle, simulated, dt: float) -> MarginPlants:
        """The flown vehicles' linear models at trim with their responses on the margins' grid, computed once."""
        return margin_plants(self.margin_plants(simulated), jnp.asarray(vehicles.tau), dt)
