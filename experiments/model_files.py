"""Model files: a user's linear model of the vehicle (`remus_jax.plants.user_model`) in TOML or JSON.

A state space (SI units: rad, m, s; the stern plane delta_s [rad] is the input; C's rows are z [m, down],
theta [rad, nose up] and q [rad/s], in that order):

    name = "sea trials 2026"          # optional; labels the model in reports (default: the file's stem)
    U = 1.5                           # m/s: the speed the model holds at (the depth loop's -U theta)
    tau = 0.4                         # s, optional: the input delay (default: the vehicle's, 0.4)

    [state_space]
    A = [[-1.1, 0.0, -1.3], [0.0, 0.0, -1.5], [1.0, 0.0, 0.0]]
    B = [-4.3, 0.0, 0.0]
    C = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]
    # D = [0, 0, 0]                   # optional; must be zero

    [spread]                          # optional: the fleet's spread about this model
    gain = 0.2                        # +-20 % on the fin's gain (default: the paper's +-20 % on M_ds)
    tau = 0.1                         # +-10 % on the delay (default: none)

or the depth plane's two transfer functions, coefficients highest power first:

    [transfer_functions]
    theta_ds = { num = [-4.3], den = [1.0, 1.1, 1.3] }      # theta / delta_s [rad/rad]
    z_theta = { num = [-1.5], den = [1.0, 0.0] }            # z / theta [m/rad]

JSON files (a `.json` suffix) hold the same fields as one object. Several models, built-in ones among
them, form a set (`model_set`, `remus_jax.plants.model_set`): `--model` repeated, or in a configuration file

    [[models]]
    builtin = "paper"                 # or "prestero"; a built-in model varies over the paper's set
    [[models]]
    file = "trials.toml"              # relative to the configuration file
    weight = 2                        # a whole number: twice the vehicles, twice the weight in the cost
    spread = { M_ds = 0.3 }           # optional, as [uncertainty]: a built-in model's set, a file's fin gain (M_ds)
 Every mistake is a one-line
`RemusValueError` naming the file and the field; a model far from every built-in one is a warning
(`remus_jax.plants.user_model.far_from_built_ins`).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any, Callable, Mapping

from remus_jax.plants.model_set import Member, ModelSet
from remus_jax.plants.model_plant import ModelPlant
from remus_jax.plants.user_model import far_from_built_ins, from_state_space, from_transfer_functions
from remus_jax.uncertainty import PAPER_UNCERTAINTY
from remus_jax.validation import RemusValueError
from experiments.tables import read_text, uncertainty_set

TOP_KEYS = ("name", "U", "tau", "state_space", "transfer_functions", "spread")
FORM_KEYS = {"state_space": ("A", "B", "C", "D"), "transfer_functions": ("theta_ds", "z_theta")}
SPREAD_KEYS = ("gain", "tau")
TAKES = "--model takes a TOML or JSON model file (docs/models.md)"


def _unknown(where: str, table: Mapping, allowed: tuple[str, ...]) -> None:
    for key in table:
        if key not in allowed:
            raise RemusValueError(f"{where}: unknown key {key!r}; valid keys are {', '.join(allowed)}")


def _table(where: str, tables: Mapping, key: str) -> Mapping:
    value = tables.get(key, {})
    if not isinstance(value, Mapping):
        raise RemusValueError(f"{where}: {key} must be a table of named fields, not {type(value).__name__}")
    return value


def model_from_tables(tables: Mapping[str, Any], source: str = "python", name: str = "model") -> ModelPlant:
    """The `ModelPlant` of a model file's fields (module docstring), each checked."""
    where = f"model file {source!r}" if source != "python" else "model"
    if not isinstance(tables, Mapping):
        raise RemusValueError(f"{where}: a model is a table of named fields, not {type(tables).__name__}")
    _unknown(where, tables, TOP_KEYS)
    forms = [form for form in FORM_KEYS if form in tables]
    if len(forms) != 1:
        raise RemusValueError(f"{where}: give exactly one of [state_space] and [transfer_functions] "
                              f"({'both are' if forms else 'neither is'} there)")
    form = forms[0]
    body = _table(where, tables, form)
    _unknown(f"{where} [{form}]", body, FORM_KEYS[form])
    required = ("A", "B", "C") if form == "state_space" else FORM_KEYS[form]
    for key in (*required, "U"):
        if key not in (tables if key == "U" else body):
            section = "" if key == "U" else f" [{form}]"
            raise RemusValueError(f"{where}{section}: {key} is missing" + (
                " (the speed in m/s the model holds at)" if key == "U" else ""))
    label = str(tables.get("name", name))
    common = {"U": tables["U"], "tau": tables.get("tau"), "name": label, "source": source}
    try:
        if form == "state_space":
            model = from_state_space(body["A"], body["B"], body["C"], D=body.get("D"), **common)
        else:
            pairs = {}
            for key in FORM_KEYS[form]:
                entry = body[key]
                if not isinstance(entry, Mapping) or set(entry) != {"num", "den"}:
                    raise RemusValueError(f"[transfer_functions] {key} must be {{ num = [...], den = [...] }}")
                pairs[key] = (entry["num"], entry["den"])
            model = from_transfer_functions(pairs["theta_ds"], pairs["z_theta"], **common)
        spread = _table(where, tables, "spread")
        _unknown(f"{where} [spread]", spread, SPREAD_KEYS)
        return ModelPlant(model, **{f"{key}_spread": value for key, value in spread.items()})
    except RemusValueError as error:
        raise RemusValueError(f"{where}: {error}") from None


def load_model(path: str | Path, warn: Callable[[str], None] | None = None) -> ModelPlant:
    """The `ModelPlant` of a TOML or JSON model file (`.json` read as JSON); `warn` is told where the model is
    far from every built-in one."""
    path = Path(path)
    text = read_text(path, "model file", TAKES)
    try:
        tables = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as error:
        kind = "JSON" if path.suffix.lower() == ".json" else "TOML"
        raise RemusValueError(f"model file {str(path)!r} is not valid {kind}: {error}") from None
    plant = model_from_tables(tables, str(path), path.stem)
    far = far_from_built_ins(plant.model)
    if far is not None and warn is not None:
        warn(far)
    return plant


BUILT_IN = ("paper", "prestero")
"""The built-in models a set can hold by name: the paper's eq. (8) with its uncertainty set (section 4.2), and
Prestero's 6-DOF vehicle linearised at its trim over the same set (`remus_jax.plants.flight_model`)."""
ENTRY_KEYS = ("file", "builtin", "name", "weight", "spread")


def member(entry: Mapping[str, Any], folder: Path = Path("."), warn: Callable[[str], None] | None = None) -> Member:
    """One model of a set from its entry: {"builtin": "paper" | "prestero"} or {"file": path (relative to `folder`)},
    with an optional "name" and "weight"."""
    from remus_jax.plants.flying import SixDofPlant
    from remus_jax.plants.run_plant import DEPTH_PLANE

    _unknown("[[models]]", entry, ENTRY_KEYS)
    if ("file" in entry) == ("builtin" in entry):
        raise RemusValueError(f"[[models]] entry {dict(entry)} needs exactly one of file and builtin "
                              f"({' or '.join(BUILT_IN)})")
    weight = entry.get("weight", 1)
    spread = entry.get("spread")
    if spread is not None and not isinstance(spread, Mapping):
        raise RemusValueError("[[models]] spread must be a table of parameter spreads, e.g. { M_q = 0.3 }")
    if "builtin" in entry:
        kind = entry["builtin"]
        if kind not in BUILT_IN:
            raise RemusValueError(f"builtin = {kind!r} is unknown; the built-in models are {', '.join(BUILT_IN)}")
        plant = DEPTH_PLANE if kind == "paper" else SixDofPlant()
        # A built-in model's own set, as [uncertainty] is written; the paper's section 4.2 by default.
        spreads = tuple(PAPER_UNCERTAINTY.items()) if spread is None else uncertainty_set(spread)
        return Member(str(entry.get("name", kind)), plant, spreads, weight)
    plant = load_model(folder / str(entry["file"]), warn=warn)
    # A file's fleet spreads its fin gain (M_ds): the file's [spread] gain, or this entry's M_ds.
    own = dict(plant.fleet_uncertainty(PAPER_UNCERTAINTY))
    spreads = tuple((own | ({} if spread is None else dict(uncertainty_set(spread)))).items())
    return Member(str(entry.get("name", plant.model.name)), plant, spreads, weight)


def parse_model_flag(text: str) -> dict[str, Any]:
    """A `--model` value, NAME_OR_FILE[:WEIGHT], as a [[models]] entry."""
    head, sep, tail = str(text).rpartition(":")
    entry: dict[str, Any] = {}
    if sep and tail.isdigit():
        text, entry["weight"] = head, int(tail)
    return entry | ({"builtin": text} if text in BUILT_IN else {"file": text})


def model_set(entries, folder: Path = Path("."), warn: Callable[[str], None] | None = None, nominal=None):
    """The plant of a list of [[models]] entries: one user's model alone flies as itself (`ModelPlant`), several
    models or a built-in one as a `ModelSet`."""
    if not isinstance(entries, list) or not entries or not all(isinstance(entry, Mapping) for entry in entries):
        raise RemusValueError("[[models]] must be an array of tables, each with file = \"...\" or builtin = "
                              f"\"{BUILT_IN[0]}\"")
    if len(entries) == 1 and "file" in entries[0] and "weight" not in entries[0] and "name" not in entries[0]:
        _unknown("[[models]]", entries[0], ENTRY_KEYS)
        return load_model(folder / str(entries[0]["file"]), warn=warn)
    return ModelSet(tuple(member(entry, folder, warn) for entry in entries), nominal)
