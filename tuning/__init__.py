"""Choosing controller knobs on fleets of uncertain vehicles: differentiable objectives, goals and the
optax searches.

    from tuning import H2Problem, Objective, Settings, fleet_cost_function, minimize

- problems (the knobs, their scales, and the cascade they build): `H2Problem` (lambda, lambda-bar, log),
  `PDProblem` (the rate-PD's loop gains k_theta, linear, and k_q, k_z, log), `H2HeaveProblem`;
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
from tuning.problem import H2HeaveProblem, H2Problem, PDProblem, fleet_cost_function, fleet_evaluation

__all__ = [
    "Box", "Goals", "H2HeaveProblem", "H2Problem", "Objective", "PDProblem", "Settings", "fleet_cost_function",
    "fleet_evaluation", "fleet_objective", "minimize", "minimize_augmented", "paper_grid", "value_and_forward_grad",
]
