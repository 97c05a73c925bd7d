"""Choosing controller knobs on fleets of uncertain vehicles: differentiable objectives, goals and the
optax searches.

    from tuning import Objective, Settings, fleet_cost_function, minimize, tuning_problem

- problems (the knobs, their scales, and the cascade they build): `tuning_problem(name, design)` of a
  tunable family of `remus_jax.controllers.families` ("h2": lambda, lambda-bar, log; "pd": the rate-PD's loop gains
  k_theta, linear, and k_q, k_z, log; "h2_heave"), a `Problem`;
- what is minimised: `Objective` (weights of the running costs, the fleet aggregate), `fleet_objective`,
  `fleet_cost_function`, `fleet_evaluation`;
- hard goals on the worst vehicle: `Goals`;
- searches: `minimize` (L-BFGS or Adam in a box, `Box`, `Settings`), `minimize_augmented` (with the goals),
  `paper_grid` (the paper's manual stepping), `value_and_forward_grad`.
"""

from tuning.augmented import minimize_augmented
from tuning.goals import Goals
from tuning.objective import Box, Objective, fleet_objective, value_and_forward_grad
from tuning.optimize import Settings, minimize
from tuning.paper_grid import paper_grid
from tuning.problem import Problem, fleet_cost_function, fleet_evaluation, tuning_problem

__all__ = [
    "Box", "Goals", "Objective", "Problem", "Settings", "fleet_cost_function", "fleet_evaluation", "fleet_objective",
    "minimize", "minimize_augmented", "paper_grid", "tuning_problem", "value_and_forward_grad",
]
