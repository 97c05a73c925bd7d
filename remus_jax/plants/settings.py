"""A run plant's own settings (`PlantSetting`), declared beside the plant as a family declares its knobs: the command
line makes one flag of each (`--name-with-dashes`), and the plant is built from those given (`from_settings`)."""

from __future__ import annotations

from typing import NamedTuple


class PlantSetting(NamedTuple):
    """One setting of a plant: its name (the plant's field and, with dashes, its flag), its type (float or str), what
    it means and its default, and the values it takes where they are a few words (None: any of its type)."""

    name: str
    kind: type
    help: str
    choices: tuple[str, ...] | None = None

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")
