"""A set of linear models of the vehicle as one run's plant (`ModelSet`, the `RunPlant` interface): the paper's
eq. (8) with its uncertainty set, Prestero's 6-DOF vehicle linearised at its trim, and users' models
(`remus_jax.plants.user_model`), each with its own spread and a whole-number weight.

Every vehicle of a fleet belongs to one model, in a fixed pattern that repeats every `period` vehicles: a
model of weight w holds w places of each period, so the fleet's cost (a mean over its vehicles) weighs the
models by their weights, and the goals, enforced on the worst vehicle of the fleet, hold on the worst
vehicle of every model. Each vehicle is flown as its model's linearisation (`LinearPlant`, the states
reordered to (q, z, theta, ...) and padded to the largest model with decoupled modes at -`PAD_RATE`, which
neither the fin nor the outputs reach), so the whole set is one batch: one program simulates it, and its
margins and loop growth are judged on the same models (`remus_jax.plants.judging.TrimJudged`).

A vehicle's draw is the fleet's, rescaled to its model's own spread: a draw nominal (1 + s xi) of the
fleet's set (the largest spread of any model, `fleet_uncertainty`) becomes nominal (1 + s_model xi).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from remus_jax.plants.linear import LinearPlant
from remus_jax.plants.tune_defaults import SET_TUNE, TuneDefaults
from remus_jax.plants.model_plant import FlownLinear, ModelVehicle
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread
from remus_jax.validation import RemusValueError

PAD_RATE = 10.0
"""1/s: the decay of the modes that pad a smaller model to the set's state size (e^(-PAD_RATE dt) inside the
unit circle, far from the loop's own modes, and reached by nothing)."""
MAX_PERIOD = 20
"""The largest sum of weights: each period of the fleet holds every model's places."""


@dataclasses.dataclass(frozen=True)
class Member:
    """One model of a set: its label, its plant (`RunPlant`: a depth-plane, 6-DOF or user's model), its own
    uncertainty set ((parameter, Spread) pairs) and its weight (a whole number >= 1)."""

    name: str
    plant: Any
    spreads: tuple[tuple[str, Spread], ...]
    weight: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.weight, bool) or not isinstance(self.weight, int) or self.weight < 1:
            raise RemusValueError(f"model {self.name!r}: weight = {self.weight!r} is not allowed; it must be a whole "
                                  f"number >= 1 (a model of weight 2 holds twice the vehicles of one of weight 1)")


def standard_form(plant: LinearPlant, size: int) -> tuple[jax.Array, jax.Array]:
    """(A, B) of a batch of linear plants with the states reordered to (q, z, theta, the rest) and padded to `size`
    states by decoupled modes at -`PAD_RATE`."""
    states = plant.A.shape[-1]
    order = [plant.q, plant.z, plant.theta] + [i for i in range(states) if i not in (plant.q, plant.z, plant.theta)]
    A = jnp.asarray(plant.A)[..., order, :][..., :, order]
    B = jnp.asarray(plant.B)[..., order]
    pad = size - states
    if pad:
        batch = A.shape[:-2]
        corner = jnp.broadcast_to(-PAD_RATE * jnp.eye(pad, dtype=A.dtype), batch + (pad, pad))
        A = jnp.concatenate([jnp.concatenate([A, jnp.zeros(batch + (states, pad), A.dtype)], -1),
                             jnp.concatenate([jnp.zeros(batch + (pad, states), A.dtype), corner], -1)], -2)
        B = jnp.concatenate([B, jnp.zeros(batch + (pad,), B.dtype)], -1)
    return A, B


@dataclasses.dataclass(frozen=True)
class ModelSet(FlownLinear):
    """Several linear models flown as one fleet (module docstring)."""

    members: tuple[Member, ...]
    nominal: Any = None
    """The vehicle the fleet's draws are about (default Table 1, `REMUS_NOMINAL`)."""

    name: ClassVar[str] = "set"
    title: ClassVar[str] = "a set of models"
    tune_defaults: ClassVar[TuneDefaults] = SET_TUNE

    def __post_init__(self) -> None:
        if len(self.members) < 1:
            raise RemusValueError("a model set needs at least one model")
        names = [member.name for member in self.members]
        for name in names:
            if names.count(name) > 1:
                raise RemusValueError(f"model {name!r} is in the set {names.count(name)} times; give each model once "
                                      f"(its weight counts it more)")
        if self.period > MAX_PERIOD:
            raise RemusValueError(f"the models' weights add up to {self.period}; keep them to at most {MAX_PERIOD}")
        delays = self._delays
        if len(delays) > 1:
            raise RemusValueError(f"the set's models carry delays of {', '.join(f'{tau:g}' for tau in sorted(delays))} "
                                  f"s; the models of a set share one delay (their loop margins need one)")
        for member in self.members:
            spreads = dict(member.spreads)
            if "tau" in spreads:
                raise RemusValueError(f"model {member.name!r} spreads tau; the models of a set share one delay")
            member.plant.fleet_uncertainty(spreads)  # refuses a spread that means nothing to the model
        self.fleet_uncertainty(PAPER_UNCERTAINTY)

    @property
    def period(self) -> int:
        return sum(member.weight for member in self.members)

    @property
    def pattern(self) -> np.ndarray:
        """The member of each place of a period, the weights interleaved (weights 2 and 1: 0, 1, 0)."""
        places = []
        filled = [0] * len(self.members)
        for place in range(self.period):
            due = [member.weight * (place + 1) / self.period - filled[index] for index, member in
                   enumerate(self.members)]
            chosen = int(np.argmax(due))
            filled[chosen] += 1
            places.append(chosen)
        return np.asarray(places)

    def member_of(self, count: int) -> np.ndarray:
        """The member index of each of a fleet's first `count` vehicles."""
        return self.pattern[np.arange(count) % self.period]

    def groups(self, count: int) -> dict[str, np.ndarray]:
        """{model name: the indices of its vehicles among the first `count`}."""
        owner = self.member_of(count)
        return {member.name: np.flatnonzero(owner == index) for index, member in enumerate(self.members)}

    def member(self, name: str, vehicle):
        """(the plant, the vehicle) that a vehicle of the fleet's draw is as a vehicle of model `name`: that model's
        own plant (the paper's, the 6-DOF or the user's, flown as itself) and the draw rescaled to its spread."""
        from remus_jax.plants.depth_plane import REMUS_NOMINAL

        chosen = next(member for member in self.members if member.name == name)
        return chosen.plant, self._rescaled(vehicle, chosen, REMUS_NOMINAL if self.nominal is None else self.nominal)

    @property
    def corner_copies(self) -> int:
        """How many times the box's corners are added to the margin vehicles, so that every model meets each."""
        return self.period

    @property
    def _delays(self) -> set[float]:
        return {member.plant.delay for member in self.members} - {None}

    @property
    def delay(self) -> float | None:
        """The one delay its models carry (a model file's tau), or None: the vehicle's."""
        return next(iter(self._delays), None)

    def fleet_uncertainty(self, uncertainty: Mapping[str, Spread]) -> dict[str, Spread]:
        """The fleet's draw: each parameter at the largest spread of any model (its models then rescale it). The run
        cannot give another: each model carries its own."""
        if dict(uncertainty) != dict(PAPER_UNCERTAINTY):
            raise RemusValueError("a model set's models carry their own spreads ([[models]] spread, or a model file's "
                                  "[spread]); --uncertain and [uncertainty] do not apply to a set")
        union: dict[str, Spread] = {}
        for member in self.members:
            for name, spread in member.spreads:
                known = union.get(name)
                if known is not None and (known.distribution, known.truncation) != (spread.distribution,
                                                                                     spread.truncation):
                    raise RemusValueError(f"{name} is spread {known.distribution} in one model and "
                                          f"{spread.distribution} in {member.name!r}; the models of a set draw each "
                                          f"parameter from one distribution")
                if known is None or spread.spread > known.spread:
                    union[name] = spread
        return union

    def _rescaled(self, vehicles, member: Member, nominal):
        """`vehicles` drawn from the union set, redrawn from `member`'s own spreads."""
        union = self.fleet_uncertainty(PAPER_UNCERTAINTY)
        own = dict(member.spreads)
        changes = {}
        for name, spread in union.items():
            value = jnp.asarray(getattr(vehicles, name))
            base = getattr(nominal, name)
            scale = own[name].spread / spread.spread if name in own else 0.0
            changes[name] = base * (1.0 + scale * (value / base - 1.0))
        return vehicles.replace(**changes)

    def fly(self, vehicles, *, fin_limit: float | None = None) -> ModelVehicle:
        """Each vehicle flown as its model's linearisation (module docstring)."""
        from remus_jax.plants.depth_plane import REMUS_NOMINAL

        nominal = REMUS_NOMINAL if self.nominal is None else self.nominal
        single = np.ndim(vehicles.tau) == 0
        batch = jax.tree_util.tree_map(lambda leaf: jnp.atleast_1d(jnp.asarray(leaf)), vehicles)
        count = int(np.shape(batch.tau)[0])
        owner = self.member_of(count)
        linear = {}
        for index, member in enumerate(self.members):
            chosen = np.flatnonzero(owner == index)
            if chosen.size:
                part = jax.tree_util.tree_map(lambda leaf: leaf[chosen], batch)
                part = self._rescaled(part, member, nominal)
                linear[index] = (chosen, member.plant.margin_plants(member.plant.fly(part, fin_limit=fin_limit)))
        size = max(plant.A.shape[-1] for _, plant in linear.values())
        dtype = jnp.result_type(batch.tau)
        A = jnp.zeros((count, size, size), dtype)
        B = jnp.zeros((count, size), dtype)
        U = jnp.zeros((count,), dtype)
        for chosen, plant in linear.values():
            part_A, part_B = standard_form(plant, size)
            A, B = A.at[chosen].set(part_A.astype(dtype)), B.at[chosen].set(part_B.astype(dtype))
            U = U.at[chosen].set(jnp.broadcast_to(jnp.asarray(plant.U, dtype), (chosen.size,)))
        flown = ModelVehicle(LinearPlant(A, B, 0, 1, 2, U), batch.tau)
        return jax.tree_util.tree_map(lambda leaf: leaf[0], flown) if single else flown

    def describe(self) -> dict:
        return {"models": [{"name": member.name, "plant": member.plant.describe(), "weight": member.weight,
                            "spreads": {name: dataclasses.asdict(spread) for name, spread in member.spreads}}
                           for member in self.members]}

    def check_delay(self, tau: float, dt: float) -> None:
        for member in self.members:
            member.plant.check_delay(tau, dt)

