"""Which cascade a run builds: a controller family (`remus_jax.controllers.families`) and the knobs given for it."""

from __future__ import annotations

import dataclasses
from typing import Any

from remus_jax.controllers.cascade import Cascade
from remus_jax.controllers.families import KNOBS, DesignModel, family
from remus_jax.plants.depth_plane import Vehicle
from remus_jax.validation import RemusValueError



@dataclasses.dataclass(frozen=True)
class ControllerSpec:
    """Which cascade to build (a family of `remus_jax.controllers.families.FAMILIES`) and the knobs given for it, as
    (name, value) pairs; the family's defaults stand for the others (`ControllerSpec.of` takes keywords)."""

    name: str = "h2"
    knobs: tuple[tuple[str, float], ...] = ()
    anti_windup: bool = True

    def __post_init__(self) -> None:
        found = family(self.name)
        for key, _ in self.knobs:
            if key not in found.knob_names:
                raise RemusValueError(f"controller.{key} is not a knob of controller {self.name!r}, whose knobs are "
                                      f"{', '.join(found.knob_names)}")
        # The knobs' own bounds, before any design is computed (an h2_heave design trims a 6-DOF vehicle).
        values = self.values
        for knob in found.knobs:
            knob.check(values[knob.name])

    @classmethod
    def of(cls, name: str, anti_windup: bool = True, **knobs: float) -> "ControllerSpec":
        return cls(name, tuple(knobs.items()), anti_windup)

    @property
    def values(self) -> dict[str, float]:
        """Every knob of the family: the given ones, and the defaults."""
        return family(self.name).defaults() | dict(self.knobs)

    def changed(self, name: str | None = None, anti_windup: bool | None = None, **knobs: float) -> "ControllerSpec":
        """A copy with another family or more knobs; the knobs given before that the new family also has stay."""
        name = self.name if name is None else name
        kept = {key: value for key, value in self.knobs if key in family(name).knob_names}
        return ControllerSpec(name, tuple((kept | knobs).items()),
                              self.anti_windup if anti_windup is None else anti_windup)

    def describe(self) -> dict[str, Any]:
        """The family, every knob's value and the anti-windup, as a result file records them."""
        return {"name": self.name, **self.values, "anti_windup": self.anti_windup}

    def build(self, design: Vehicle, dt: float, design_model: DesignModel | None = None) -> Cascade:
        """The discrete cascade, designed on `design` and sampled at `dt`. h2_heave designs on the 4-state model
        `design_model` gives of `design` (a run plant's, `remus_jax.plants.run_plant.RunPlant.design_model`)."""
        return family(self.name).build(self.values, design, dt, design_model, self.anti_windup)


CONTROLLER_KEYS = ("name", "anti_windup") + tuple(KNOBS)
