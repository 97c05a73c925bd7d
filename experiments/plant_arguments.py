"""The command line's plant flags: `--plant`, `--model` and each plant's own settings (`RunPlant.settings`), and the
plant they choose (`chosen_plant`)."""

from __future__ import annotations

import argparse
import dataclasses

from experiments import viewer
from experiments.config import RunConfig
from remus_jax.plants.run_plant import DEPTH_PLANE, PLANTS
from remus_jax.validation import RemusValueError


def plant_arguments(group, *, only=None) -> None:
    """`--plant`, `--model` and every registered plant's settings; with `only` (a plant class the command always
    flies), that plant's settings alone."""
    if only is None:
        group.add_argument("--plant", choices=tuple(PLANTS),
                           help="linear: the paper's depth-plane model (default, or a configuration file's "
                                "[[models]]); nonlinear: Prestero's 6-DOF REMUS")
        group.add_argument("--model", action="append", metavar="FILE|paper|prestero[:WEIGHT]",
                           help="fly a linear model of your own instead: a TOML or JSON file with a state space "
                                "(z, theta, q) or theta/delta_s and z/theta (docs/models.md); its fleet varies the "
                                "fin gain (the file's [spread], default +-20 %%) and the delay. Repeat it for a set "
                                "of models, built-in ones by name (paper: eq. 8 over the paper's set; prestero: the "
                                "6-DOF vehicle linearised at trim), each with a whole-number weight")
    for kind in PLANTS.values() if only is None else (only,):
        for setting in kind.settings:
            group.add_argument(setting.flag, type=setting.kind, choices=setting.choices, help=setting.help)


def chosen_plant(args: argparse.Namespace, *, only=None, default=None, nominal=None):
    """The plant the flags ask for (`remus_jax.plants.run_plant.PLANTS`; always the plant class `only`, where given),
    built from its own settings' flags (`RunPlant.settings`, e.g. the 6-DOF's --coefficients and --heading-gain), a
    user's model or a set of models (--model, `experiments.model_files`; their draws about `nominal`), or `default`
    (the configuration's plant, e.g. its file's [[models]]) where no flag names one."""
    given = only.name if only is not None else getattr(args, "plant", None)
    name = given or DEPTH_PLANE.name
    models = getattr(args, "model", None)
    if models and name != DEPTH_PLANE.name:
        raise RemusValueError(f"--model flies your own linear model; it cannot be given with --plant {name}")
    chosen = PLANTS[name]
    for other in PLANTS.values():
        for setting in () if other is chosen and not models else other.settings:
            if getattr(args, setting.name, None) is not None:
                raise RemusValueError(f"{setting.flag} is a setting of --plant {other.name}; "
                                      + ("--model flies a linear model" if models else
                                         f"it needs --plant {other.name}"))
    if models:
        from experiments.model_files import model_set, parse_model_flag

        return model_set([parse_model_flag(text) for text in models], warn=viewer.warn, nominal=nominal)
    settings = {setting.name: getattr(args, setting.name, None) for setting in chosen.settings}
    if given is None and default is not None and not any(value is not None for value in settings.values()):
        return default
    return chosen.from_settings(**settings)


def with_plant_delay(run: RunConfig) -> RunConfig:
    """`run` with the vehicle's and the design's delay set to the one its plant carries (a model file's tau)."""
    tau = run.plant.delay
    if tau is None:
        return run
    return dataclasses.replace(run, vehicle=run.vehicle.replace(tau=tau), design=run.design.replace(tau=tau))
