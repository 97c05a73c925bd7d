"""Controller families: every cascade the tool builds, its knobs, and how a tune searches it, in one registry.

A `Family` names its knobs (with their defaults, checks, command-line flags and help), builds its
discrete cascade from them, and, where it can be tuned, says how (`Search`: the knobs a tune moves,
their box, scales and start, and the cascade of a point). The command line's `--controller` choices,
the knob flags, the TOML `[controller]` keys, the tuner's problems (`tuning.problem.tuning_problem`)
and the default boxes are all read from `FAMILIES`. A new family is one entry here.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

from remus_jax.controllers.cascade import Cascade
from remus_jax.controllers.h2 import PAPER_LAM, PAPER_LAM_BAR, PRINTED_PITCH_GAIN, h2_cascade
from remus_jax.controllers.pd import (
    PRESTERO_GAMMA,
    PRESTERO_KP,
    PRESTERO_TAU_D,
    gains_cascade,
    gains_of_pd,
    pd_cascade,
    pd_of_gains,
)
from remus_jax.controllers.dynamic import dynamic_cascade, knob_names as dynamic_knob_names, rate_pd_start
from remus_jax.controllers.heave import HEAVE_K_Q, h2_heave_cascade
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.plants.linear import LinearPlant
from remus_jax.validation import RemusValueError, require_finite, require_positive


@dataclasses.dataclass(frozen=True)
class Knob:
    """One knob of a family.

    Attributes:
        name: its name (the TOML key and the result's field).
        default: its value when none is given.
        flag: its command-line flag.
        help: what it is, with its unit.
        sign: "any" (finite), "positive" (> 0) or "nonnegative" (>= 0).
    """

    name: str
    default: float
    flag: str
    help: str
    sign: str = "any"

    def check(self, value: Any) -> None:
        """Raise `RemusValueError` for a value this knob does not allow."""
        if self.sign == "any":
            require_finite(self.name, value)
        else:
            require_positive(self.name, value, allow_zero=self.sign == "nonnegative")


DesignModel = Callable[[Vehicle], LinearPlant]
"""A design vehicle -> the 4-state (w, q, z, theta) model a heave-aware design takes: a run plant's
`remus_jax.plants.run_plant.RunPlant.design_model`."""


@dataclasses.dataclass(frozen=True)
class Search:
    """How a tune searches a family.

    Attributes:
        names: the knobs a tune moves (they may differ from the family's own, as the PD's loop gains do).
        log_scaled: per knob, searched on a log scale (True) or a linear one.
        lower, upper, start: the default box and start.
        build: (values, design, prepared, dt, fixed) -> the cascade at a point, `prepared` being what `prepare`
            made and `fixed` the values of the `fixed` knobs.
        prepare: (design, design_model) -> what every point's cascade shares, or None; `design_model` is the run
            plant's (`remus_jax.plants.run_plant.RunPlant.design_model`), design vehicle -> its 4-state model.
        plants: the plants (`remus_jax.plants.run_plant.PLANTS` names) it is tuned on, or None for any.
        compared_with: the family of the published design a tuned point is compared with, at its defaults.
        paper_values: that design's values, as a tune's result reports them.
        baseline: the other published family the result compares with (its "baseline_<name>").
        other_forms: natural values -> extra result fields that write the point in another form, or None.
        fixed: knobs a tune holds where the user sets them (the search does not move them), e.g. the PD's
            rate filter.
        sweep: the knobs (by index) a stabilising sweep spans (`tuning.start`), the others held at the start;
            None: every knob.
    """

    names: tuple[str, ...]
    log_scaled: tuple[bool, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    start: tuple[float, ...]
    build: Callable[[tuple, Vehicle, Any, float], Cascade]
    prepare: Callable[[Vehicle, DesignModel | None], Any] | None = None
    plants: tuple[str, ...] | None = None
    compared_with: str = "h2"
    paper_values: Mapping[str, Any] = dataclasses.field(
        default_factory=lambda: {"lam": PAPER_LAM, "lam_bar": PAPER_LAM_BAR})
    baseline: str = "pd"
    other_forms: Callable[[tuple], dict] | None = None
    fixed: tuple["Knob", ...] = ()
    sweep: tuple[int, ...] | None = None

    def fixed_values(self, given: Mapping[str, float]) -> dict[str, float]:
        """Every fixed knob's value: the given ones (checked), and the defaults; a key that is not a fixed
        knob of this search is a `RemusValueError` naming those there are."""
        names = tuple(knob.name for knob in self.fixed)
        for key in given:
            if key not in names:
                raise RemusValueError(f"tuning.{key} is not a setting of this tune; it holds "
                                      f"{', '.join(names) if names else 'none'}")
        values = {knob.name: knob.default for knob in self.fixed} | dict(given)
        for knob in self.fixed:
            knob.check(values[knob.name])
        return values


@dataclasses.dataclass(frozen=True)
class Family:
    """A controller family: its knobs, its cascade, and how a tune searches it (None: it is not tuned).

    `build(values, design, dt, design_model, anti_windup)` is the cascade of every knob's value, designed on
    `design`; a family designed on a heave model takes it from `design_model` (`DesignModel`), the others ignore
    it."""

    name: str
    doc: str
    knobs: tuple[Knob, ...]
    build: Callable[[Mapping[str, float], Vehicle, float, DesignModel, bool], Cascade]
    search: Search | None = None

    @property
    def knob_names(self) -> tuple[str, ...]:
        return tuple(knob.name for knob in self.knobs)

    def defaults(self) -> dict[str, float]:
        return {knob.name: knob.default for knob in self.knobs}


LAM = Knob("lam", PAPER_LAM, "--lam", "H2 pitch performance degree lambda [s] (default 10.2)", "positive")
LAM_BAR = Knob("lam_bar", PAPER_LAM_BAR, "--lam-bar", "H2 depth performance degree lambda-bar [s] (default 15.8)",
               "positive")
K_Q = Knob("k_q", HEAVE_K_Q, "--kq", "h2_heave pitch-rate SAS gain k_q [rad per rad/s] (default 1.5)")
KP = Knob("Kp", PRESTERO_KP, "--kp", "PD proportional gain Kp (default 0.21)")
TAU_D = Knob("tau_d", PRESTERO_TAU_D, "--tau-d", "PD derivative time [s] (default 2)", "nonnegative")
GAMMA = Knob("gamma", PRESTERO_GAMMA, "--gamma", "depth-loop gain gamma [rad/m] (default -1.3)")
FILTER_N = Knob("N", 20.0, "--filter-n", "PD derivative filter N for pd_filtered (default 20)", "positive")
RATE_FILTER = Knob("rate_filter", 0.0, "--rate-filter", "time constant T_f [s] of a first-order low-pass on the "
                   "measured pitch rate q of the rate-fed PD (pd_rate, and the pd tune's loop gains); default 0: none",
                   "nonnegative")


def _h2(gain):
    def build(values, design, dt, design_model, anti_windup):
        return h2_cascade(design, values["lam"], values["lam_bar"], dt, pitch_gain=gain, anti_windup=anti_windup)
    return build


def heave_design(design: Vehicle, design_model: DesignModel | None) -> LinearPlant:
    """The 4-state model h2_heave designs on: `design_model`'s of `design`."""
    if design_model is None:
        raise RemusValueError("h2_heave designs on the 4-state heave model of its design vehicle, and none was "
                              "given: pass a run plant's design_model (`remus_jax.plants.run_plant.RunPlant`)")
    return design_model(design)


def _h2_heave(values, design, dt, design_model, anti_windup):
    return h2_heave_cascade(heave_design(design, design_model), design, values["lam"],
                            values["lam_bar"], values["k_q"], dt, anti_windup=anti_windup)


def _pd(derivative):
    def build(values, design, dt, design_model, anti_windup):
        return pd_cascade(dt, values["Kp"], values["tau_d"], values["gamma"], derivative=derivative,
                          N=values.get("N", FILTER_N.default), rate_filter=values.get("rate_filter", 0.0))
    return build


def _as_pd(values) -> dict:
    """The loop gains as Prestero's (Kp, tau_d, gamma), where there is such a PD (k_theta > 0)."""
    as_pd = pd_of_gains(*values)
    return {"as_pd": None if as_pd is None else dict(zip(("Kp", "tau_d", "gamma"), as_pd))}


H2_SEARCH = Search(("lam", "lam_bar"), (True, True), (0.1, 0.1), (100.0, 100.0), (PAPER_LAM, PAPER_LAM_BAR),
                   lambda values, design, prepared, dt, fixed: h2_cascade(design, *values, dt))
PD_SEARCH = Search(("k_theta", "k_q", "k_z"), (False, True, True), (0.01, 0.01, 0.001), (1.0, 30.0, 10.0),
                   gains_of_pd(PRESTERO_KP, PRESTERO_TAU_D, PRESTERO_GAMMA),
                   lambda values, design, prepared, dt, fixed: gains_cascade(
                       *values, rate_filter=fixed["rate_filter"], dt=dt), compared_with="pd_rate",
                   paper_values={"Kp": PRESTERO_KP, "tau_d": PRESTERO_TAU_D, "gamma": PRESTERO_GAMMA,
                                 "derivative": "rate", **dict(zip(("k_theta", "k_q", "k_z"), gains_of_pd(
                                     PRESTERO_KP, PRESTERO_TAU_D, PRESTERO_GAMMA)))},
                   baseline="h2", other_forms=_as_pd, fixed=(RATE_FILTER,))
"""The rate-PD tuned by its loop gains (k_theta, k_q, k_z), from Prestero's (Kp, tau_d, gamma) = (0.21, 2, -1.3).
k_theta is searched on a linear scale, where the (Kp, tau_d, gamma) form grows gamma as 1/Kp; the box stops
at 0.01, not 0, because the pitch command limit bounds the depth loop's demand at k_theta times the limit
(`remus_jax.controllers.pd.gains_cascade`): with no pitch feedback the limit would leave no depth authority.
Without a pitch command limit a box through 0 is allowed ([tuning] lower)."""
H2_HEAVE_SEARCH = Search(
    ("lam", "lam_bar", "k_q"), (True, True, True), (0.1, 0.1, 0.7), (100.0, 100.0, 5.0), (1.0, 10.0, HEAVE_K_Q),
    lambda values, design, heave, dt, fixed: h2_heave_cascade(heave, design, *values, dt),
    prepare=heave_design, plants=("nonlinear",))
"""k_q starts at 0.7, above the 0.6 below which the nominal vehicle's reduced pitch model is not damped
(`remus_jax.controllers.heave`)."""


def _dynamic_knob(name: str) -> Knob:
    """A knob of the dynamic controller (`remus_jax.controllers.dynamic`), with its rate-PD default."""
    flag = "--" + name.replace("_", "-")
    if name in ("g_theta", "g_q", "g_z"):
        default = dict(zip(("g_theta", "g_q", "g_z"), gains_of_pd(PRESTERO_KP, PRESTERO_TAU_D, PRESTERO_GAMMA)))[name]
        signal = {"g_theta": "theta + d [rad/rad]", "g_q": "q [rad per rad/s]", "g_z": "e_z [rad/m]"}[name]
        return Knob(name, default, flag, f"dynamic controller's loop gain on {signal} (default {default:g})")
    kind, index = name.rsplit("_", 1)
    if kind == "omega":
        return Knob(name, 1.0, flag, f"dynamic controller's section {index} natural frequency [rad/s] (default 1)",
                    "positive")
    if kind == "zeta":
        return Knob(name, 0.7, flag, f"dynamic controller's section {index} damping (default 0.7)", "positive")
    signal = "the loop error e" if kind.startswith("e") else "the rate q"
    at = "s = 0" if kind.endswith("dc") else "s = j omega"
    return Knob(name, 0.0, flag, f"dynamic controller's section {index} gain on {signal} at {at} (default 0)")


DYNAMIC_BOX = {"g_theta": (0.01, 1.0, False), "g_q": (0.01, 30.0, True), "g_z": (0.02, 10.0, True),
               "omega": (0.05, 30.0, True), "zeta": (0.1, 5.0, True), "gain": (-10.0, 10.0, False)}
"""The dynamic controller's default box, by knob kind (lower, upper, log scale): the loop gains as the PD tune's, but
the depth gain g_z from 0.02 rad/m (the margins at the fin input and the noise improve as the depth loop opens, so a
search on them alone drifts there, to a vehicle that no longer holds its depth: 0.003 rad/m was found), the sections'
poles from 0.05 to 30 rad/s (a roll-off above the lead, short of the 63 rad/s Nyquist frequency at dt = 0.05 s), and
their numerators' gains within +-10 (a lead and a roll-off in one fin law need gains past 6 in the sections that
cancel each other's high-frequency part)."""


def dynamic_family(order: int) -> Family:
    """The dynamic controller of an order (`remus_jax.controllers.dynamic`) as a family, tuned from the rate-PD."""
    names = dynamic_knob_names(order)
    bounds = [DYNAMIC_BOX.get(name, DYNAMIC_BOX.get(name.rsplit("_", 1)[0], DYNAMIC_BOX["gain"])) for name in names]

    def build(values, design, dt, design_model, anti_windup):
        # No integrator, a stable filter: nothing winds up, and the filter is not held (`dynamic`'s notes).
        return dynamic_cascade([values[name] for name in names], order, dt)

    search = Search(names, tuple(log for _, _, log in bounds), tuple(low for low, _, _ in bounds),
                    tuple(high for _, high, _ in bounds),
                    rate_pd_start(*gains_of_pd(PRESTERO_KP, PRESTERO_TAU_D, PRESTERO_GAMMA), order),
                    lambda values, design, prepared, dt, fixed: dynamic_cascade(values, order, dt),
                    compared_with="pd_rate", paper_values=PD_SEARCH.paper_values, baseline="h2", sweep=(0, 1, 2))
    name = "dynamic" if order == 2 else f"dynamic{order}"
    return Family(name, f"a fixed-order dynamic controller of order {order} from (theta + d, q, e_z) to the fin, its "
                  "filter's poles stable by construction (`remus_jax.controllers.dynamic`)",
                  tuple(_dynamic_knob(knob) for knob in names), build, search)


FAMILIES: dict[str, Family] = {family.name: family for family in (
    Family("h2", "eqs. (37) and (49)", (LAM, LAM_BAR), _h2(None), H2_SEARCH),
    Family("h2_printed", "eq. (53)'s printed pitch gain -1/0.602", (LAM, LAM_BAR), _h2(PRINTED_PITCH_GAIN)),
    Family("h2_heave", "a pitch-rate SAS k_q and eqs. (37)/(49) designed on the augmented heave-and-pitch "
           "model (`remus_jax.controllers.heave`)", (LAM, LAM_BAR, K_Q), _h2_heave, H2_HEAVE_SEARCH),
    Family("pd", "Prestero's cascade, the derivative on the error", (KP, TAU_D, GAMMA), _pd("error"), PD_SEARCH),
    Family("pd_rate", "Prestero's cascade, the derivative on the measured rate q", (KP, TAU_D, GAMMA, RATE_FILTER),
           _pd("rate")),
    Family("pd_filtered", "Prestero's cascade, the derivative filtered", (KP, TAU_D, GAMMA, FILTER_N),
           _pd("filtered")),
    *(dynamic_family(order) for order in (2, 1, 3, 4)),
)}
"""Every controller family, by name."""
TUNABLE = tuple(name for name, family in FAMILIES.items() if family.search is not None)
"""The families a tune can search."""
KNOBS: dict[str, Knob] = {knob.name: knob for family in FAMILIES.values() for knob in family.knobs}
"""Every family's knobs, by name (a knob shared by two families is one entry)."""
FIXED_KNOBS: dict[str, Knob] = {knob.name: knob for family in FAMILIES.values() if family.search is not None
                                for knob in family.search.fixed}
"""The knobs a tune holds where the user sets them (`Search.fixed`), by name."""


def family(name: str) -> Family:
    """The family called `name`; an unknown name is a `RemusValueError` that lists them."""
    if name not in FAMILIES:
        raise RemusValueError(f"controller {name!r} is unknown; choose one of {', '.join(FAMILIES)}")
    return FAMILIES[name]


def searched(name: str) -> Family:
    """The tunable family called `name`; one that cannot be tuned is a `RemusValueError` that lists those."""
    found = FAMILIES.get(name)
    if found is None or found.search is None:
        raise RemusValueError(f"controller {name!r} cannot be tuned; choose one of {', '.join(TUNABLE)}")
    return found
