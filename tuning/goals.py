"""Hard tuning goals, the way `systune` treats them: classical margins on the worst vehicle.

Each goal is one record (`Goal`): its name, sense, default bound and a measure, a function of one fleet's analysis
(`remus_jax.analysis.fleet_analysis.FleetAnalysis`: each model's classical margins and decay rate, the paper's
robust tests) that gives each model's value, whose worst over the fleet the bound holds. The training goals and the
held-out report read the same measure (`worst_values`). As constraints they are written g <= 0 with g
normalised by its bound, and enforced by an augmented Lagrangian
(Powell-Hestenes-Rockafellar, for inequalities; Nocedal and Wright, Numerical
Optimization, sec. 17.4):

    L_A(theta; mu, rho) = f(theta) + 1/(2 rho) sum_i [max(0, mu_i + rho g_i)^2 - mu_i^2],

minimised over theta by L-BFGS for fixed multipliers mu, then mu_i <- max(0, mu_i +
rho g_i), and rho grows while the worst violation does not shrink. The constraints
are enforced with a small `slack`, so that the point returned satisfies the goals
themselves rather than ending just past them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Mapping, NamedTuple

import jax
import jax.numpy as jnp

from remus_jax.analysis.fleet_analysis import FleetAnalysis
from remus_jax.validation import RemusValueError

MEASURES = ("classical", "robust", "decay")
"""The parts of a `FleetAnalysis` a goal's measure reads: the classical margins (`remus_jax.analysis.margins`), the
paper's robust-stability tests (`remus_jax.analysis.robust.robust_margins`), or the closed loop's slowest decay rate
(`remus_jax.analysis.closed_loop.decay_rate`). A plant says which of them its loops are judged by
(`remus_jax.plants.run_plant.RunPlant.measures`), and an analysis computes only the parts its goals read."""


def margin(field: str) -> Callable[[FleetAnalysis], jax.Array]:
    """The measure of a classical margin: each model's `Margins` field."""
    return lambda analysis: getattr(analysis.margins, field)


def robust_test(name: str) -> Callable[[FleetAnalysis], jax.Array]:
    """The measure of one of the paper's robust tests: the fleet's max |T Delta| (one value)."""
    return lambda analysis: analysis.robust[name]


def decay(analysis: FleetAnalysis) -> jax.Array:
    """The measure of the decay-rate floor: each model's slowest decay rate [1/s]."""
    return analysis.decay


def _goal(default: float | None, sense: str, kind: str, measure: Callable[[FleetAnalysis], jax.Array]):
    """A `Goals` field that is a goal: its default bound, its sense ("<=": the worst value must stay at or
    below the bound; ">=": at or above), the part of the analysis it reads (`MEASURES`) and its measure."""
    return dataclasses.field(default=default, metadata={"sense": sense, "kind": kind, "measure": measure})


@dataclasses.dataclass(frozen=True)
class Goals:
    """Bounds on the training fleet's worst case; None switches a goal off. Each goal is declared once, here,
    with its sense and measure (`GOALS` reads them).

    Attributes:
        ms: largest peak sensitivity max |1/(1 + L)| (2 keeps L outside a circle of
            radius 1/2 about -1: a gain margin of at least 2 and 29 deg of phase).
        phase_margin_deg: smallest phase margin [deg].
        delay_margin_s: smallest delay margin beyond the known delay [s].
        pitch_max_T_Delta, depth_max_T_Delta: the robust-stability tests of eqs. (50)-(51).
        disk_margin: smallest symmetric disk margin alpha at the fin input (`remus_jax.analysis.disk`): the
            loop stays stable with the fin's gain anywhere in [(2 - alpha)/(2 + alpha), (2 + alpha)/(2 - alpha)]
            and +-2 atan(alpha/2) of phase at once. For a fin k times weaker or stronger, alpha = 2 (k - 1)/(k + 1)
            (`disk_margin_for_gain`): 0.667 for k = 2, 1 for k = 3. Off by default.
        noise_fin_rate_deg_s: the largest RMS fin rate [deg/s] the deployment's sensor noise puts on the fin through
            the linearised loop (`remus_jax.analysis.margins.noise_fin_rate`), mostly the rate gyro's through the fin
            law's high-frequency gain on q. Off by default; on in a 6-DOF tune (`experiments.tune.config`), where a
            loop tuned for its margins alone drives the fin toward its 30 deg/s rate limit on noise.
        noise_fin_deg: the largest RMS fin deflection [deg] the same noise puts on the fin
            (`remus_jax.analysis.margins.noise_fin`): what it takes from the fin's reserve beside the trim. Off by
            default; on in a 6-DOF tune, whose slowest vehicles trim within about 1.3 deg of the fin limit.
        pitch_offset_depth_m: the steady depth error [m] the deployment's 5 deg pitch-loop offset leaves
            (`remus_jax.analysis.margins.pitch_offset_depth`): |w / C1| d at s = 0, the pitch path's pull against the
            depth path's. Off by default; on in a 6-DOF tune, where the margins at the fin improve as the depth loop
            opens, and a search on them alone drifts to a loop that leaves the vehicle metres off its depth.
        decay_rate_per_s: the slowest closed-loop decay rate [1/s] of the linearised loop
            (`remus_jax.analysis.closed_loop.decay_rate`), a floor beside Ms: a loop tuned for Ms alone can keep
            modes that never settle. It needs margin plants of one whole-step delay (`tuning.problem`):
            off by default, on at 0.015 in a 6-DOF tune (`experiments.tune.config`).
        slack: the constraints are enforced this fraction inside their bounds.
    """

    ms: float | None = _goal(2.0, "<=", "classical", margin("ms"))
    phase_margin_deg: float | None = _goal(30.0, ">=", "classical", margin("phase_margin_deg"))
    delay_margin_s: float | None = _goal(0.2, ">=", "classical", margin("delay_margin_s"))
    pitch_max_T_Delta: float | None = _goal(1.0, "<=", "robust", robust_test("pitch_max_T_Delta"))
    depth_max_T_Delta: float | None = _goal(1.0, "<=", "robust", robust_test("depth_max_T_Delta"))
    disk_margin: float | None = _goal(None, ">=", "classical", margin("disk_margin"))
    noise_fin_rate_deg_s: float | None = _goal(None, "<=", "classical", margin("noise_fin_rate_deg_s"))
    noise_fin_deg: float | None = _goal(None, "<=", "classical", margin("noise_fin_deg"))
    pitch_offset_depth_m: float | None = _goal(None, "<=", "classical", margin("pitch_offset_depth_m"))
    decay_rate_per_s: float | None = _goal(None, ">=", "decay", decay)
    slack: float = 0.01

    def __post_init__(self) -> None:
        for name in GOAL_NAMES:
            bound = getattr(self, name)
            if bound is not None and not (isinstance(bound, int | float) and math.isfinite(bound) and bound > 0):
                raise RemusValueError(f"goal {name} = {bound!r} is not allowed; it must be a finite number > 0, "
                                      f"or off")
        if not (isinstance(self.slack, int | float) and 0 <= self.slack < 0.5):
            raise RemusValueError(f"goal slack = {self.slack!r} is not allowed; it must be in [0, 0.5)")

    @property
    def active(self) -> tuple[str, ...]:
        """The goals that are on."""
        return tuple(name for name in GOAL_NAMES if getattr(self, name) is not None)

    def measured_by(self, measure: str) -> tuple[str, ...]:
        """The goals on that read the analysis' part `measure` (`MEASURES`)."""
        return tuple(name for name in self.active if GOAL[name].kind == measure)

    def without(self, measure: str) -> "Goals":
        """These goals with every one that reads the analysis' part `measure` off."""
        return self.replace(**{goal.name: None for goal in GOALS if goal.kind == measure})

    def replace(self, **changes) -> "Goals":
        return dataclasses.replace(self, **changes)


class Goal(NamedTuple):
    """One hard goal: its name (the `Goals` field and TOML key), sense ("<=" or ">="), default bound (None: off),
    the part of a fleet's analysis it reads (`MEASURES`) and its measure: analysis -> each model's value (or the
    fleet's one value, for the robust tests)."""

    name: str
    sense: str
    bound: float | None
    kind: str
    measure: Callable[[FleetAnalysis], jax.Array]

    @property
    def upper(self) -> bool:
        """True: the worst value must stay at or below the bound."""
        return self.sense == "<="

    def worst(self, analysis: FleetAnalysis) -> jax.Array:
        """The fleet's worst value: the largest of the measure's values for an upper bound, else the smallest."""
        values = jnp.asarray(self.measure(analysis))
        return jnp.max(values) if self.upper else jnp.min(values)

    def met(self, value: float | None, bound: float) -> bool:
        """Whether a worst value meets this goal at `bound` (no value: not met)."""
        return value is not None and (value <= bound if self.upper else value >= bound)


GOALS = tuple(Goal(field.name, field.metadata["sense"], field.default, field.metadata["kind"],
                   field.metadata["measure"]) for field in dataclasses.fields(Goals) if field.metadata)
"""The hard goals, in the order of the constraint vector."""
GOAL = {goal.name: goal for goal in GOALS}
GOAL_NAMES = tuple(GOAL)


def worst_values(analysis: FleetAnalysis, goals: Goals) -> dict[str, jax.Array]:
    """Each active goal's worst value over the analysed fleet, by its measure (training and held-out alike); a goal
    whose part the analysis did not compute has none (`goal_table` names it)."""
    return {name: GOAL[name].worst(analysis) for name in goals.active if analysis.has(GOAL[name].kind)}


def model_values(analysis: FleetAnalysis, goals: Goals) -> dict[str, jax.Array]:
    """Each active goal's measure on every model, before the worst case ((n,) each)."""
    return {name: GOAL[name].measure(analysis) for name in goals.active}


def constraint_vector(worst: Mapping[str, jax.Array], goals: Goals, *, slack: float | None = None) -> jax.Array:
    """g_i <= 0 for each active goal, normalised by its bound (a 10% violation is 0.1)."""
    slack = goals.slack if slack is None else slack
    values = []
    for name in goals.active:
        bound = getattr(goals, name)
        if GOAL[name].upper:
            values.append(worst[name] / bound - (1.0 - slack))
        else:
            values.append((1.0 + slack) - worst[name] / bound)
    return jnp.stack(values) if values else jnp.zeros((0,))


def augmented_term(g: jax.Array, multipliers: jax.Array, penalty: float) -> jax.Array:
    """1/(2 rho) sum [max(0, mu + rho g)^2 - mu^2]: zero gradient where a constraint is slack and mu = 0."""
    return jnp.sum(jnp.maximum(0.0, multipliers + penalty * g) ** 2 - multipliers**2) / (2.0 * penalty)


def update_multipliers(g, multipliers, penalty: float):
    """mu <- max(0, mu + rho g)."""
    return jnp.maximum(0.0, multipliers + penalty * g)


def goal_values(constraints, goals: Goals) -> dict[str, float]:
    """The worst values behind a constraint vector without slack (the inverse of `constraint_vector`)."""
    values = {}
    for name, g in zip(goals.active, constraints):
        bound = getattr(goals, name)
        values[name] = float((g + 1.0) * bound if GOAL[name].upper else (1.0 - g) * bound)
    return values


def goal_table(worst_train: Mapping[str, float], worst_held_out: Mapping[str, float], goals: Goals) -> list[dict]:
    """Rows of result.json's `constraints`: name, sense, bound, train value, held-out value, met (on both)."""
    rows = []
    for name in goals.active:
        bound = getattr(goals, name)
        upper = GOAL[name].upper
        missing = [side for side, worst in (("training", worst_train), ("held-out", worst_held_out)) if name not in worst]
        if missing:
            raise RemusValueError(f"goal {name} has no {' or '.join(missing)} value: the fleet's analysis did not "
                                  f"compute its part ({GOAL[name].kind}); the fleet's worst values hold "
                                  f"{', '.join(sorted(worst_held_out))}")
        train, held = float(worst_train[name]), float(worst_held_out[name])
        rows.append({"name": name, "sense": "<=" if upper else ">=", "bound": bound, "train": train,
                     "held_out": held, "met": bool(GOAL[name].met(train, bound) and GOAL[name].met(held, bound))})
    return rows
