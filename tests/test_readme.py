"""README's 6-DOF tables against the result files they quote, so that they cannot drift."""

import json
import math
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
STEPS = json.loads((ROOT / "benchmarks/results/steps/steps.json").read_text())
FLEET = json.loads((ROOT / "benchmarks/results/sixdof_fleet.json").read_text())
TUNED = json.loads((ROOT / "benchmarks/results/tuning/sixdof-h2_heave/result.json").read_text())
NAMES = {"H2 paper": "H2 paper", "H2 tuned (3-state)": "H2 tuned", "H2 tuned": "H2 tuned", "PD (Prestero)": "PD",
         "PD": "PD", "H2 heave, tuned on the 6-DOF fleet": "H2 heave", "H2 heave": "H2 heave"}


def rows(header: str) -> list[list[str]]:
    """The cells of the README table whose header row starts with `header`."""
    lines = README.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    table = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        table.append([cell.strip() for cell in line.strip("|").split("|")])
    return table


def number(cell: str) -> float:
    match = re.search(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", cell.replace("**", ""))
    return float(match.group()) if match else math.nan


def test_the_6dof_steps_table_is_steps_json():
    table = rows("| step | controller | stable | overshoot %")
    assert len(table) == 8
    for step, name, stable, overshoot, settling, p2p, pitch, saturated in table:
        entry = STEPS["results"][step][NAMES[name]]["nonlinear"]
        assert (stable.strip("*") == "yes") == entry["stable"]
        assert number(overshoot) == pytest.approx(entry["overshoot_pct"], abs=0.051)
        assert number(saturated) == pytest.approx(entry["saturated_s"], abs=0.051)
        assert number(p2p) == pytest.approx(entry["tail_peak_to_peak_m"], rel=5e-3, abs=5e-4)
        if settling != "never":
            assert number(settling) == pytest.approx(entry["settling_s"], abs=0.051)
    assert STEPS["heave"] == pytest.approx([TUNED["lam"], TUNED["lam_bar"], TUNED["k_q"]], rel=1e-3)


def test_the_linearised_table_is_steps_json():
    for name, rho4, _, rho3, _ in rows("| controller | 4-state radius"):
        entry = STEPS["linearised"][NAMES[name]]
        assert number(rho4) == pytest.approx(entry["four_state_spectral_radius"], abs=5e-6)
        assert number(rho3) == pytest.approx(entry["three_state_spectral_radius"], abs=5e-6)


def test_the_fleet_table_is_sixdof_fleet_json():
    for step, heave, heave_tumbled, pd, pd_tumbled in rows("| step | H2 heave tuned: stable"):
        assert number(heave) == pytest.approx(FLEET["H2 heave"]["steps"][step]["stable_fraction"], abs=5e-4)
        assert number(pd) == pytest.approx(FLEET["PD (rate)"]["steps"][step]["stable_fraction"], abs=5e-4)
        assert int(heave_tumbled) == FLEET["H2 heave"]["steps"][step]["tumbled"]
        assert int(pd_tumbled) == FLEET["PD (rate)"]["steps"][step]["tumbled"]
    assert FLEET["H2 heave"]["controller"]["k_q"] == pytest.approx(TUNED["k_q"], rel=1e-3)
