"""What a tuning run depends on: `TuneConfig`, the scenarios it tunes in, and its TOML tables.

A TOML file for `remus-jax tune` holds the tables of `experiments.config` ([scenario],
[vehicle], [design]) and two of its own:

    [tuning]        # the fleets, the objective, the optimiser, the box
    training_samples = 1000
    weights = { ise = 1.0, fin_activity = 10.0, saturated_time = 10.0 }
    max_iterations = 15
    max_outer = 6

    [goals]         # hard goals on the worst training vehicle (false switches one off)
    ms = 2.0
    phase_margin_deg = 30.0
    delay_margin_s = 0.2
    decay_rate_per_s = 0.015  # the slowest mode's decay rate [1/s], on the 6-DOF plant

An unknown key is an error that lists the valid ones.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any, Mapping

from experiments import outputs
from experiments.config import RunConfig, SEED_LIMIT, build_config, read_toml
from experiments.tables import check_keys, number, whole
from remus_jax.controllers.families import FIXED_KNOBS, searched
from remus_jax.scenario import DEPLOYMENT, GUIDANCE_RATE, GUIDANCE_RESERVE, REMUS_FIN_LIMIT, Scenario
from remus_jax.validation import RemusValueError
from tuning.goals import GOAL_NAMES, Goals
from tuning.objective import Box, Objective
from tuning.optimize import Settings
from tuning.problem import Problem, tuning_problem

SEARCHES = ("gradient", "paper-grid")
"""How the knobs are chosen: an optax optimiser on the gradient, or the paper's manual stepping."""
METHODS = ("lbfgs", "adam", "paper-grid")
"""`--method` values: the gradient search's two optimisers, and the paper-grid baseline."""

SCENARIOS = {
    "deployment": (DEPLOYMENT, Objective(weights={"ise": 1.0, "fin_activity": 10.0, "saturated_time": 10.0})),
    "paper": (Scenario(dt=0.05, fin_limit=REMUS_FIN_LIMIT), Objective()),
}
"""`--scenario`: the scenario the tuner flies and its default objective. "paper" is the
paper's section 4 (unit steps, 1 rad pitch disturbance, 1300 s) with the fin limit in
the loop; its default objective is ISE + 1000 x the fin demand beyond 13.6 deg. The
deployment objective is ISE + 10 x fin activity (the applied fin rate squared, which
measurement noise drives) + 10 x the time the fin spends at its limit."""
MARGIN_SAMPLES = 256
"""The goals are checked on this many training vehicles plus the corners of the uncertainty box (16 for the
paper's four parameters, at most 2^7 = 128 with all seven of `remus_jax.plants.depth_plane.VEHICLE_PARAMETERS`)."""

@dataclasses.dataclass(frozen=True)
class Reporting:
    """What a tuning run writes after its search. None of it moves the tuned point, so it is not
    part of the fingerprint that guards `--resume`.

    landscape_points: grid points per knob of landscape.png; None: 15 on the linear plant, 9 on the
        6-DOF one (whose rollout costs about 15 times more); 0: no landscape.
    landscape_vehicles: the training vehicles (the first ones) the landscape averages over.
    report_steps: the decision report's depth steps [m].
    report_horizon: the length of each of its step runs [s].
    baseline_vehicles: the held-out vehicles (the first ones) the published cascades it is compared with are
        summarised on; None: every held-out vehicle on the linear plant, 1000 on the 6-DOF one (where each
        is a 6-DOF flight, and the published cascades are known to tumble: docs/sixdof.md). The tuned
        cascade is always summarised on every one.
    """

    landscape_points: int | None = None
    landscape_vehicles: int = 50
    report_steps: tuple[float, ...] = (1.0, 5.0)
    report_horizon: float = 300.0
    baseline_vehicles: int | None = None

    def __post_init__(self) -> None:
        points = self.landscape_points
        if points is not None and (isinstance(points, bool) or not isinstance(points, int) or points < 0
                                   or points == 1):
            raise RemusValueError(f"landscape_points = {points!r} is not allowed; it must be 0 (no landscape) or a "
                                  "whole number >= 2")
        if isinstance(self.landscape_vehicles, bool) or not isinstance(self.landscape_vehicles, int) \
                or self.landscape_vehicles <= 0:
            raise RemusValueError(f"landscape_vehicles = {self.landscape_vehicles!r} is not allowed; it must be a "
                                  "whole number > 0")
        if not self.report_steps or not all(math.isfinite(step) and step != 0 for step in self.report_steps):
            raise RemusValueError(f"report_steps = {list(self.report_steps)!r} is not allowed; give one or more "
                                  "finite, nonzero depth steps [m]")
        if not (math.isfinite(self.report_horizon) and self.report_horizon > 0):
            raise RemusValueError(f"report_horizon = {self.report_horizon!r} is not allowed; it must be > 0 s")
        count = self.baseline_vehicles
        if count is not None and (isinstance(count, bool) or not isinstance(count, int) or count <= 0):
            raise RemusValueError(f"baseline_vehicles = {count!r} is not allowed; it must be a whole number > 0")

    def landscape_size(self, six_dof: bool) -> int:
        """Grid points per knob of landscape.png (0: none)."""
        if self.landscape_points is not None:
            return self.landscape_points
        return LANDSCAPE_POINTS_6DOF if six_dof else LANDSCAPE_POINTS

    def baseline_size(self, six_dof: bool, held_out: int) -> int:
        """Held-out vehicles the published cascades are summarised on."""
        if self.baseline_vehicles is not None:
            return min(self.baseline_vehicles, held_out)
        return min(BASELINE_VEHICLES_6DOF, held_out) if six_dof else held_out


BASELINE_VEHICLES_6DOF = 1000
"""Held-out vehicles a 6-DOF tune summarises the published cascades on by default."""
LANDSCAPE_POINTS = 15
"""landscape.png's grid points per knob by default on the linear plant."""
LANDSCAPE_POINTS_6DOF = 9
"""The same on the 6-DOF plant."""


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning run depends on (its fingerprint guards `--resume`). `controller_named`: the user named the
    family (--controller, [tuning] controller), so a family that cannot fly the plant is searched all the same
    rather than refused (`experiments.tune_search.refuse_unflyable`); it does not move the search."""

    run: RunConfig = RunConfig(scenario=DEPLOYMENT)
    scenario_name: str = "deployment"
    training_samples: int = 1000
    held_out_samples: int = 10_000
    seed: int = 0
    held_out_seed: int = 1
    objective: Objective = SCENARIOS["deployment"][1]
    goals: Goals = Goals()
    settings: Settings = Settings(max_iterations=15)
    max_outer: int = 6
    margin_samples: int = MARGIN_SAMPLES
    controller: str = "h2"
    search: str = "gradient"
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    start: tuple[float, ...] | None = None
    fixed: tuple[tuple[str, float], ...] = ()
    reporting: Reporting = Reporting()
    controller_named: bool = False

    def __post_init__(self) -> None:
        plants = searched(self.controller).search.plants
        if plants is not None and self.run.plant.name not in plants:
            raise RemusValueError(f"{self.controller} is designed on the 6-DOF vehicle's 4-state model and tuned on "
                                  f"the 6-DOF fleet; use --plant {' or '.join(plants)}")
        if self.scenario_name not in SCENARIOS:
            raise RemusValueError(f"unknown scenario {self.scenario_name!r}; choose one of {', '.join(SCENARIOS)}")
        for name in () if self.run.plant.linearised else self.goals.measured_by("decay"):
            raise RemusValueError(f"goal {name} = {getattr(self.goals, name):g} needs a plant judged on linear "
                                  "models (--plant nonlinear, or --model); on the depth-plane plant every vehicle's "
                                  "loop is checked for growth instead; set it to false")
        for name in ("training_samples", "held_out_samples", "max_outer", "margin_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise RemusValueError(f"{name} = {value!r} is not allowed; it must be a whole number > 0")
        if not len(self.box.lower) == len(self.initial) == len(self.problem.names):
            raise RemusValueError(f"{self.controller} tunes {', '.join(self.problem.names)}; lower, upper and start "
                                  f"need {len(self.problem.names)} entries each")
        self.box.check(self.initial, self.problem.names)
        if self.search not in SEARCHES:
            raise RemusValueError(f"unknown search {self.search!r}; valid searches are {', '.join(SEARCHES)}")
        if self.search == "paper-grid" and self.controller != "h2":
            raise RemusValueError(f"--method paper-grid is the paper's procedure for lambda and lambda-bar; "
                                  f"it cannot tune controller {self.controller!r} (use h2)")

    @property
    def method(self) -> str:
        """"paper-grid", or the optimiser of the gradient search."""
        return "paper-grid" if self.search == "paper-grid" else self.settings.method

    @property
    def problem(self) -> Problem:
        """The knobs (`remus_jax.controllers.families`): (lam, lam_bar) for H2, (k_theta, k_q, k_z) for PD, (lam, lam_bar,
        k_q) for h2_heave."""
        return tuning_problem(self.controller, self.run.design, self.run.plant.flight_plant, dict(self.fixed))

    @property
    def goals_in_use(self) -> Goals:
        """The goals as enforced. On the depth-plane plant every goal given (the decay-rate floor is
        refused there: each vehicle's own loop is checked for growth, `experiments.batch.linear_divergence`,
        and a fleet whose delays spread over fractions of a step has no one-step map). On the 6-DOF plant the
        classical margins (Ms, phase and delay margin) and the decay-rate floor are those of the
        vehicles' full linearisations at trim (`remus_jax.plants.flight_model`), in the form for a stable
        loop around an open-loop unstable plant (`remus_jax.analysis.margins.plant_margins`), the floor
        holding the loop stable; the paper's robust tests, of the depth-plane model, are off."""
        return self.goals.without("robust") if self.run.plant.linearised else self.goals

    @property
    def box(self) -> Box:
        search = searched(self.controller).search
        return Box(tuple(self.lower or search.lower), tuple(self.upper or search.upper), search.log_scaled)

    @property
    def initial(self) -> tuple[float, ...]:
        """The given start, or the default one."""
        return tuple(self.start or searched(self.controller).search.start)

    def fingerprint(self) -> str:
        """A hash of every setting that decides the search, as JSON (`reporting` does not)."""
        settings = {key: value for key, value in dataclasses.asdict(self).items()
                    if key not in ("reporting", "controller_named")}
        text = json.dumps(outputs.jsonable(settings), sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


TUNING_KEYS = ("training_samples", "held_out_samples", "seed", "held_out_seed", "method", "max_iterations",
               "tolerance", "learning_rate", "weights", "aggregate", "alpha", "beta", "temperature",
               "instability_weight", "robust_bound", "robust_weight", "lower", "upper", "start", "controller",
               "max_outer", "margin_samples") + tuple(field.name for field in dataclasses.fields(Reporting)) \
    + tuple(FIXED_KNOBS)
GOAL_KEYS = GOAL_NAMES + ("slack",)
_WHOLE_KEYS = ("training_samples", "held_out_samples", "max_iterations", "max_outer", "margin_samples",
               "landscape_vehicles", "baseline_vehicles")
_TEXT_KEYS = ("method", "aggregate", "controller")
_LIST_KEYS = ("lower", "upper", "start", "report_steps")


def _tuning_value(key: str, value: Any) -> Any:
    """One [tuning] value, type-checked (ranges are checked by the objects it goes into)."""
    if key in _WHOLE_KEYS:
        return whole("tuning", key, value)
    if key == "landscape_points":
        return 0 if value is False else whole("tuning", key, value, 0)
    if key in ("seed", "held_out_seed"):
        return whole("tuning", key, value, 0, SEED_LIMIT)
    if key in _TEXT_KEYS:
        if not isinstance(value, str):
            raise RemusValueError(f"tuning.{key} = {value!r} must be a string")
        return value
    if key == "weights":
        if not isinstance(value, Mapping):
            raise RemusValueError(f"tuning.weights = {value!r} must be a table of term = weight, "
                                  f"e.g. weights = {{ ise = 1.0, fin_activity = 10.0 }}")
        return {name: number("tuning.weights", name, weight) for name, weight in value.items()}
    if key in _LIST_KEYS:
        if not isinstance(value, list):
            raise RemusValueError(f"tuning.{key} = {value!r} must be a list with one number per knob, "
                                  f"e.g. {key} = [1.0, 2.0]")
        return tuple(number(f"tuning.{key}", str(index), item) for index, item in enumerate(value))
    return number("tuning", key, value)


def scenario_base(name: str) -> TuneConfig:
    """The default `TuneConfig` of a `--scenario` (see `SCENARIOS`)."""
    if name not in SCENARIOS:
        raise RemusValueError(f"unknown scenario {name!r}; choose one of {', '.join(SCENARIOS)}")
    scenario, objective = SCENARIOS[name]
    return TuneConfig(run=RunConfig(scenario=scenario), scenario_name=name, objective=objective)


def _goals(table: Mapping[str, Any], base: Goals) -> Goals:
    """[goals]: a bound per goal (false switches it off) and the slack."""
    check_keys("[goals]", table, GOAL_KEYS)
    changes = {}
    for key, value in table.items():
        if value is False and key != "slack":
            changes[key] = None
        elif isinstance(value, bool) or not isinstance(value, int | float):
            raise RemusValueError(f"goals.{key} = {value!r} must be a number{'' if key == 'slack' else ' or false'}")
        else:
            changes[key] = float(value)
    return base.replace(**changes)


def tune_config_from_tables(tables: Mapping[str, Any], base: TuneConfig = TuneConfig(),
                            folder: Path = Path(".")) -> TuneConfig:
    """Apply TOML tables: [tuning] and [goals] here, the rest as for `simulate`."""
    tables = dict(tables)
    if "controller" in tables:
        raise RemusValueError("a [controller] table does not apply to tune: the tuner chooses the knobs. Choose "
                              "the cascade with [tuning] controller = \"h2\" or \"pd\" and its start with "
                              "[tuning] start = [...]")
    for name in ("tuning", "goals"):
        if not isinstance(tables.get(name, {}), Mapping):
            raise RemusValueError(f"[{name}] must be a table of keys; got {tables[name]!r}")
    table = dict(tables.pop("tuning", {}))
    goals = _goals(dict(tables.pop("goals", {})), base.goals)
    check_keys("[tuning]", table, TUNING_KEYS)
    table = {key: _tuning_value(key, value) for key, value in table.items()}
    run = build_config(tables, base.run, folder)
    if "method" in table:
        table.update(method_changes(table.pop("method")))
    settings = dataclasses.replace(base.settings, **{k: table.pop(k) for k in list(table)
                                                     if k in ("method", "max_iterations", "tolerance", "learning_rate")})
    objective = dataclasses.replace(base.objective, **{k: table.pop(k) for k in list(table) if k in (
        "weights", "aggregate", "alpha", "beta", "temperature", "instability_weight", "robust_bound", "robust_weight")})
    reporting = dataclasses.replace(base.reporting, **{field.name: table.pop(field.name)
                                                       for field in dataclasses.fields(Reporting) if field.name in table})
    fixed = dict(base.fixed) | {name: table.pop(name) for name in list(table) if name in FIXED_KNOBS}
    return dataclasses.replace(base, run=run, settings=settings, objective=objective, goals=goals,
                               reporting=reporting, fixed=tuple(fixed.items()), **table)


def method_changes(method: str) -> dict[str, Any]:
    """`TuneConfig` changes for a `--method` value (see `METHODS`)."""
    if method not in METHODS:
        raise RemusValueError(f"unknown method {method!r}; valid methods are {', '.join(METHODS)}")
    return {"search": "paper-grid"} if method == "paper-grid" else {"search": "gradient", "method": method}


SIXDOF_TRAINING_SAMPLES = 256
"""The training fleet of a 6-DOF tune unless one is given (--samples, [tuning] training_samples): a 6-DOF
vehicle-step costs about 7 times a depth-plane one on the kernel, and its tangents, by differences in
float64, about 14 primal runs; 256 vehicles keep a default 6-DOF search to a few minutes on two cores.
The goals are checked on as many margin vehicles either way (`MARGIN_SAMPLES` plus the corners), and the
held-out fleet stays 10,000."""


SIXDOF_MAX_OUTER = 2
"""Outer (multiplier) iterations of a 6-DOF tune unless [tuning] gives a number: where the goals cannot
all be met, each further one only raises the penalty on the same least-violating point (measured: six
took the default 6-DOF tune to 61 iterations and 9 minutes, against a 5-minute target), so two keep it
to a few minutes and still return that point."""
SIXDOF_DECAY_RATE = 0.015
"""The decay-rate floor [1/s] of a 6-DOF tune unless [goals] gives one: every mode of the linearised loop
decays with a time constant under 67 s, so a loop tuned for its margins still settles a depth change in
minutes. It stays below the vehicle's own surge mode, which decays at about 0.024 1/s whatever the fin
does (the nominal vehicle's full linearisation, `remus_jax.plants.flight_model`)."""


SIXDOF_FAMILY = "dynamic4"
"""The family a 6-DOF tune searches unless one is named: the fourth-order dynamic controller
(`remus_jax.controllers.dynamic`), which came closer to every goal than the second-order one (held-out Ms 2.35
against 2.56, PM 25.6 against 24.8 deg, 11 vehicles losing their depth under the noise against 17; docs/sixdof.md).
The paper's H2 cascade holds none of the 6-DOF margin vehicles stable at any point of its box, and the rate-PD's
static gains cannot reach the margins below."""
SIXDOF_GOALS = {"ms": 2.2, "phase_margin_deg": 27.0, "delay_margin_s": 0.2, "noise_fin_rate_deg_s": 17.0}
"""The classical goals of a 6-DOF tune unless [goals] gives them: Ms, PM and DM at what one fixed controller holds over
the paper's set on the 6-DOF vehicle's linearisations (docs/sixdof.md), not the depth plane's Ms <= 2 and PM >= 30, and
the deployment's sensor noise held near the rate-PD's RMS fin rate (15.0 deg/s at its default 6-DOF point; 15 left the
search no way to the margins but to open the depth loop): a loop tuned for its margins alone commands the fin at
40 deg/s RMS on noise, past the 30 deg/s rate limit, and moves it by 1.5 deg RMS, which the slowest vehicles, trimmed
within about 1.3 deg of the fin limit, do not have to spare (`benchmarks/results/sixdof_noise_holds.json`)."""
SIXDOF_MAX_ITERATIONS = 5
"""Inner iterations of each outer one in a 6-DOF tune unless [tuning] gives a number: the search starts where the goals
are already nearly met (`tuning.start.toward_the_goals`), and each 6-DOF iteration of the dynamic controller flies its
fleet with 15 tangents (5 to 50 s an iteration here, line searches included)."""


PLANT_DEFAULTS: dict[str, dict[str, Any]] = {
    "nonlinear": {"training_samples": SIXDOF_TRAINING_SAMPLES, "max_outer": SIXDOF_MAX_OUTER,
                  "decay_rate_per_s": SIXDOF_DECAY_RATE, "reference_rate": GUIDANCE_RATE,
                  "guidance_reserve_deg": GUIDANCE_RESERVE, "controller": SIXDOF_FAMILY, **SIXDOF_GOALS,
                  "max_iterations": SIXDOF_MAX_ITERATIONS},
    "model": {"decay_rate_per_s": SIXDOF_DECAY_RATE},
    "set": {"training_samples": SIXDOF_TRAINING_SAMPLES, "max_outer": SIXDOF_MAX_OUTER,
            "decay_rate_per_s": SIXDOF_DECAY_RATE},
}
"""A plant's own tune defaults, by its name (`RunPlant.name`), for what the user did not give. The 6-DOF plant:
`SIXDOF_TRAINING_SAMPLES` training vehicles, `SIXDOF_MAX_OUTER` outer iterations, the decay-rate floor
`SIXDOF_DECAY_RATE` among the goals, and the depth change ramped at `GUIDANCE_RATE`, as a vehicle's guidance
issues it (a bare 5 m step asks some vehicles of the fleet for a descent past their glide envelope,
`remus_jax.plants.authority`, which traps them in a dive whatever the controller), the ramp paced by the fin's
reserve (`GUIDANCE_RESERVE`): a vehicle trimmed near its fin limit descends as fast as its fin holds with that
reserve, not faster. A user's linear model (`remus_jax.plants.user_model`) and a set of models
(`remus_jax.plants.model_set`): the decay-rate floor, which holds their loops stable where their margins are judged
(the same form as the 6-DOF's); their scenario is the depth plane's. A set also takes the 6-DOF's smaller
training fleet and outer iterations: its fleet runs on the `lax.scan` path at the largest model's state size
(10 with the 6-DOF linearisation), where a 1000-vehicle search took 10 s an iteration here."""


def with_plant_defaults(config: TuneConfig, given: set[str]) -> TuneConfig:
    """`config` with its plant's own defaults (`PLANT_DEFAULTS`) for what the user did not give (names in
    `given`)."""
    defaults = {key: value for key, value in PLANT_DEFAULTS.get(config.run.plant.name, {}).items()
                if key not in given}
    for name in ("training_samples", "max_outer", "controller"):
        if name in defaults:
            config = dataclasses.replace(config, **{name: defaults[name]})
    if "max_iterations" in defaults:
        config = dataclasses.replace(config, settings=dataclasses.replace(config.settings,
                                                                          max_iterations=defaults["max_iterations"]))
    goals = {name: defaults[name] for name in GOAL_NAMES if name in defaults}
    if goals:
        config = dataclasses.replace(config, goals=config.goals.replace(**goals))
    scenario = config.run.scenario
    if "reference_rate" in defaults:
        scenario = scenario.replace(reference_rate=defaults["reference_rate"])
    if ("guidance_reserve_deg" in defaults and scenario.reference_rate is not None
            and scenario.fin_limit is not None):
        scenario = scenario.replace(guidance_reserve=defaults["guidance_reserve_deg"])
    return dataclasses.replace(config, run=dataclasses.replace(config.run, scenario=scenario))


def plant_default(plant, key: str, otherwise: Any) -> Any:
    """One of a plant's own tune defaults (`PLANT_DEFAULTS`), or `otherwise` where it has none."""
    return PLANT_DEFAULTS.get(plant.name, {}).get(key, otherwise)


def load_tune_config(path: str | Path, base: TuneConfig = TuneConfig()) -> TuneConfig:
    """Read a TOML file with optional [scenario], [vehicle], [design], [tuning] and [goals] tables."""
    return tune_config_from_tables(read_toml(path), base, Path(path).parent)
