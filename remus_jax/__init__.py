"""remus-jax: a differentiable JAX simulator of the REMUS 100 depth autopilot (the delayed cascade of
"Robust H2 optimal depth control of an AUV with output disturbances and time delay").

The names a user needs, from the modules that hold them:

    from remus_jax import REMUS_NOMINAL, Scenario, h2_cascade, simulate
    trajectory = simulate(REMUS_NOMINAL, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.01), Scenario())

- vehicles: `Vehicle`, `REMUS_NOMINAL` (the depth-plane model, Table 1), `fly` and `SixDofPlant`
  (Prestero's 6-DOF vehicle, trimmed: `FlyingVehicle`), `LinearPlant` (any continuous linear plant);
  `PLANTS`, the plants a run flies, by name;
- the run: `Scenario`, `DEPLOYMENT`, `REMUS_FIN_LIMIT`;
- controllers: `h2_cascade` (eqs. 37 and 49), `pd_cascade` (Prestero's baseline), `h2_heave_cascade`,
  `Cascade`; `FAMILIES`, every family with its knobs and how a tune searches it;
- simulation: `simulate` (one vehicle, checked), `rollout` (pure, jit-able), `fleet_costs` (a batch,
  jitted and differentiable), `evaluate_fleet` (any number, in chunks);
- uncertainty: `sample_vehicles`, `corner_vehicles`, `PAPER_UNCERTAINTY`, `Spread`;
- analysis: `fleet_margins`, `vehicle_margins`, `controller_responses`, `margin_omega`,
  `robust_margins`, `uncertainty_responses`;
- errors: `RemusValueError`, the one exception bad input raises.
"""

from remus_jax.controllers.cascade import Cascade
from remus_jax.controllers.dynamic import dynamic_cascade
from remus_jax.controllers.families import FAMILIES
from remus_jax.controllers.fin_law import FinLaw, fin_law
from remus_jax.controllers.h2 import h2_cascade
from remus_jax.controllers.pd import pd_cascade
from remus_jax.fleet import evaluate_fleet, fleet_costs
from remus_jax.controllers.heave import h2_heave_cascade
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.margins import fleet_margins, vehicle_margins
from remus_jax.analysis.loop_gain import controller_responses
from remus_jax.plants.flying import FlyingVehicle, SixDofPlant, fly
from remus_jax.plants.linear import LinearPlant
from remus_jax.plants.run_plant import PLANTS
from remus_jax.plants.depth_plane import REMUS_NOMINAL, Vehicle
from remus_jax.analysis.robust import robust_margins, uncertainty_responses
from remus_jax.scenario import DEPLOYMENT, REMUS_FIN_LIMIT, Scenario
from remus_jax.simulate import rollout, simulate
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread, corner_vehicles, sample_vehicles
from remus_jax.validation import RemusValueError

__all__ = [
    "Cascade", "DEPLOYMENT", "FAMILIES", "FinLaw", "FlyingVehicle", "LinearPlant", "SixDofPlant", "PAPER_UNCERTAINTY",
    "PLANTS", "REMUS_FIN_LIMIT", "REMUS_NOMINAL", "RemusValueError", "Scenario", "Spread", "Vehicle",
    "controller_responses", "corner_vehicles", "dynamic_cascade", "evaluate_fleet", "fin_law", "fleet_costs", "fleet_margins", "fly",
    "h2_cascade", "h2_heave_cascade", "margin_omega", "pd_cascade", "robust_margins", "rollout", "sample_vehicles",
    "simulate", "uncertainty_responses", "vehicle_margins",
]
