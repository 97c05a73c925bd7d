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
import functools
import hashlib
import json
from pathlib import Path
from typing import Any, Mapping

from experiments import outputs
from experiments.config import RunConfig, SEED_LIMIT, build_config, read_toml
from experiments.tables import check_keys, number, whole
from experiments.tune.reporting import Reporting
from remus_jax.controllers.families import FIXED_KNOBS, searched
from remus_jax.scenario import DEPLOYMENT, REMUS_FIN_LIMIT, Scenario
from remus_jax.validation import RemusValueError
from tuning.goals import GOAL_NAMES, MEASURES, Goals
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
class TuneConfig:
    """Everything a tuning run depends on (its fingerprint guards `--resume`). `controller_named`: the user named the
    family (--controller, [tuning] controller), so a family that cannot fly the plant is searched all the same
    rather than refused (`experiments.tune.search.refuse_unflyable`); it does not move the search."""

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
        for name in () if "decay" in self.run.plant.measures else self.goals.measured_by("decay"):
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

    @functools.cached_property
    def problem(self) -> Problem:
        """The knobs (`remus_jax.controllers.families`): (lam, lam_bar) for H2, (k_theta, k_q, k_z) for PD, (lam, lam_bar,
        k_q) for h2_heave. Built once per config: each access built a new `Problem` and what its search prepares."""
        return tuning_problem(self.controller, self.run.design, self.run.plant.design_model, dict(self.fixed))

    @property
    def goals_in_use(self) -> Goals:
        """The goals as enforced: those of the measures the plant's loops are judged by (`RunPlant.measures`,
        `remus_jax.plants.judging`). On the depth-plane plant every goal given (the decay-rate floor is
        refused there: each vehicle's own loop is checked for growth, `experiments.batch.linear_divergence`,
        and a fleet whose delays spread over fractions of a step has no one-step map). On the 6-DOF plant the
        classical margins (Ms, phase and delay margin) and the decay-rate floor are those of the
        vehicles' full linearisations at trim (`remus_jax.plants.flight_model`), in the form for a stable
        loop around an open-loop unstable plant (`remus_jax.analysis.margins.plant_margins`), the floor
        holding the loop stable; the paper's robust tests, of the depth-plane model, are off."""
        goals = self.goals
        for measure in MEASURES:
            goals = goals if measure in self.run.plant.measures else goals.without(measure)
        return goals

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


def with_plant_defaults(config: TuneConfig, given: set[str]) -> TuneConfig:
    """`config` with its plant's own defaults (`RunPlant.tune_defaults`, `remus_jax.plants.tune_defaults`) for what
    the user did not give (names in `given`: [tuning], [scenario] and [goals] keys and the flags' own)."""
    defaults = config.run.plant.tune_defaults
    changes = {name: getattr(defaults, name) for name in ("training_samples", "max_outer", "controller")
               if getattr(defaults, name) is not None and name not in given}
    config = dataclasses.replace(config, **changes)
    if defaults.max_iterations is not None and "max_iterations" not in given:
        config = dataclasses.replace(config, settings=dataclasses.replace(config.settings,
                                                                          max_iterations=defaults.max_iterations))
    goals = {name: bound for name, bound in defaults.goals if name not in given}
    if goals:
        config = dataclasses.replace(config, goals=config.goals.replace(**goals))
    scenario = config.run.scenario
    if defaults.reference_rate is not None and "reference_rate" not in given:
        scenario = scenario.replace(reference_rate=defaults.reference_rate)
    if (defaults.guidance_reserve is not None and "guidance_reserve_deg" not in given
            and scenario.reference_rate is not None and scenario.fin_limit is not None):
        scenario = scenario.replace(guidance_reserve=defaults.guidance_reserve)
    return dataclasses.replace(config, run=dataclasses.replace(config.run, scenario=scenario))


def load_tune_config(path: str | Path, base: TuneConfig = TuneConfig()) -> TuneConfig:
    """Read a TOML file with optional [scenario], [vehicle], [design], [tuning] and [goals] tables."""
    return tune_config_from_tables(read_toml(path), base, Path(path).parent)
