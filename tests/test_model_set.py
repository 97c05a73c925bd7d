"""Sets of models: each model's vehicles have the margins they have on their own plant, the weights and corners
reach every model, bad sets are one line, and a tune names the goal and model that bind."""

from pathlib import Path

import jax
import numpy as np
import pytest

from cli_runs import attempt
from experiments.arguments import build_run_config
from experiments.cli import parser
from experiments.model_files import load_model, model_set
from experiments.tune.pipeline import binding_goal
from remus_jax import REMUS_NOMINAL, h2_cascade, sample_vehicles
from remus_jax.analysis.margins import fleet_margins
from remus_jax.plants.model_set import Member, ModelSet, standard_form
from remus_jax.plants.run_plant import DEPTH_PLANE
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread, corner_vehicles, take
from remus_jax.validation import RemusValueError

MODELS = Path(__file__).resolve().parents[1] / "models"
CRUISE = str(MODELS / "cruise_1p54.toml")


def test_a_padded_model_has_the_same_response_from_the_fin():
    plant = load_model(MODELS / "prestero_table_9_3.toml").model.plant
    A, B = standard_form(plant, 7)
    omega = np.array([0.05, 0.3, 1.0, 4.0])

    def response(A, B, rows):
        A, B = np.asarray(A, float), np.asarray(B, float)
        return np.array([np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B)[rows] for w in omega])

    np.testing.assert_allclose(response(A, B, [0, 1, 2]), response(plant.A, plant.B, [plant.q, plant.z, plant.theta]),
                               rtol=1e-12)
    assert np.all(np.linalg.eigvals(np.asarray(A))[np.abs(np.linalg.eigvals(np.asarray(A)) + 10.0) < 1e-9].size == 3)


@pytest.mark.slow
def test_each_models_vehicles_have_the_margins_of_their_own_plant():
    config = build_run_config(parser().parse_args(["batch", "--dt", "0.05", "--model", "paper", "--model",
                                                   f"{CRUISE}:2"]))
    plant = config.plant
    assert list(plant.pattern) == [0, 1, 1] or list(plant.pattern) == [1, 0, 1]
    vehicles = sample_vehicles(config.uncertainty_set, REMUS_NOMINAL, jax.random.key(2), 12)
    cascade = h2_cascade(REMUS_NOMINAL, 1.8, 6.5, 0.05)
    ours = plant.margins(config.simulated(vehicles), cascade, 0.05)
    groups = plant.groups(12)
    assert sorted(len(index) for index in groups.values()) == [4, 8]
    paper = take(vehicles, groups["paper"])
    np.testing.assert_allclose(np.asarray(ours.ms)[groups["paper"]], fleet_margins(paper, cascade, 0.05).ms, rtol=1e-6)
    cruise = load_model(CRUISE)
    own = take(vehicles, groups["cruise 1.54 m/s"])
    # The cruise model's own spread is the fin gain (M_ds) at +-20 %: the draws are already its own.
    theirs = cruise.margins(cruise.fly(own), cascade, 0.05)
    np.testing.assert_allclose(np.asarray(ours.ms)[groups["cruise 1.54 m/s"]], theirs.ms, rtol=1e-6)


def test_a_models_draw_is_rescaled_to_its_own_spread_and_every_model_meets_every_corner():
    narrow = Member("narrow", DEPTH_PLANE, (("M_ds", Spread(0.05)),))
    wide = Member("wide", DEPTH_PLANE, tuple(PAPER_UNCERTAINTY.items()))
    plant = ModelSet((narrow, wide))
    union = plant.fleet_uncertainty(PAPER_UNCERTAINTY)
    assert union["M_ds"] == Spread(0.2)
    vehicles = sample_vehicles(union, REMUS_NOMINAL, jax.random.key(0), 400)
    _, mine = plant.member("narrow", vehicles)
    ratio = np.asarray(mine.M_ds) / REMUS_NOMINAL.M_ds
    assert np.all(np.abs(ratio - 1) <= 0.05 + 1e-12) and np.ptp(ratio) > 0.09
    np.testing.assert_allclose(mine.M_q, REMUS_NOMINAL.M_q)
    corners = corner_vehicles(union, REMUS_NOMINAL)
    tiled = jax.tree_util.tree_map(lambda leaf: np.repeat(leaf, plant.corner_copies), corners)
    start = 37  # after any number of sampled vehicles
    owner = plant.member_of(start + 16 * plant.corner_copies)[start:]
    for model in range(2):
        met = {int(index) // plant.corner_copies for index in np.flatnonzero(owner == model)}
        assert met == set(range(16)), model
    assert np.shape(tiled.tau) == (16 * plant.corner_copies,)


@pytest.mark.parametrize("argv, fragment", [
    (["--model", "paper", "--model", "paper"], "model 'paper' is in the set 2 times"),
    (["--model", "paper:0"], "weight = 0 is not allowed"),
    (["--model", "paper", "--uncertain", "M_q=0.1"], "--uncertain and \\[uncertainty\\] do not apply to a set"),
    (["--model", "nonsense.toml"], "model file 'nonsense.toml' does not exist"),
    (["--model", "paper", "--plant", "nonlinear"], "cannot be given with --plant nonlinear"),
])
def test_a_bad_set_is_one_line(argv, fragment):
    with pytest.raises(RemusValueError, match=fragment) as raised:
        build_run_config(parser().parse_args(["batch", "--dt", "0.05", *argv]))
    assert "\n" not in str(raised.value)


def test_models_in_a_configuration_file_are_relative_to_it(tmp_path):
    (tmp_path / "cruise.toml").write_text(Path(CRUISE).read_text())
    (tmp_path / "set.toml").write_text('[[models]]\nbuiltin = "paper"\n[[models]]\nfile = "cruise.toml"\n'
                                       'weight = 2\n')
    config = build_run_config(parser().parse_args(["batch", "--dt", "0.05", "--config", str(tmp_path / "set.toml")]))
    assert [(member.name, member.weight) for member in config.plant.members] == [("paper", 1),
                                                                                ("cruise 1.54 m/s", 2)]
    with pytest.raises(RemusValueError, match="needs exactly one of file and builtin"):
        model_set([{"name": "x"}, {"builtin": "paper"}])
    with pytest.raises(RemusValueError, match="builtin = 'remus' is unknown"):
        model_set([{"builtin": "remus"}])


def test_the_binding_goal_is_the_one_furthest_from_its_bound_and_names_its_model():
    row = lambda name, sense, bound, train, held: {"name": name, "sense": sense, "bound": bound,  # noqa: E731
                                                   "train": train, "held_out": held,
                                                   "met": (train <= bound and held <= bound) if sense == "<=" else
                                                   (train >= bound and held >= bound)}
    constraints = {"goals": [row("ms", "<=", 2, 2.5, 2.6), row("phase_margin_deg", ">=", 30, 10.0, 12.0)], "models": {
        "paper": {"goals": [row("ms", "<=", 2, 1.8, 1.9)]},
        "trials": {"goals": [row("ms", "<=", 2, 2.5, 2.6), row("phase_margin_deg", ">=", 30, 10.0, 12.0)]}}}
    assert binding_goal(constraints) == "phase_margin_deg on model trials: 10 on the train fleet against >= 30"
    assert binding_goal({"goals": [row("ms", "<=", 2, 1.0, 1.0)]}) is None


@pytest.mark.slow
def test_a_set_with_a_model_no_h2_point_stabilises_exits_3_naming_it_within_seconds(tmp_path, capsys):
    status, err = attempt(["tune", "--model", "paper", "--model", "prestero", "--samples", "64", "--held-out", "64",
                           "--out", tmp_path / "run", "--rerun", "off"], capsys)
    assert status == 3
    assert "holds prestero stable on its own" in err and "the goal that binds is stability on prestero" in err


@pytest.mark.slow
def test_the_6dof_model_of_a_set_has_the_margins_of_the_6dof_plant():
    # Prestero's linearisation keeps q, z and theta at states 4, 6 and 8 of 10 (and theta' is not q at the trim
    # roll): reordered and flown in a set, its vehicles keep the 6-DOF plant's own margins.
    from remus_jax.controllers.pd import gains_cascade
    from remus_jax.plants.flying import SixDofPlant

    plant = ModelSet((Member("paper", DEPTH_PLANE, tuple(PAPER_UNCERTAINTY.items())),
                      Member("prestero", SixDofPlant(), tuple(PAPER_UNCERTAINTY.items()))))
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(5), 6)
    cascade = gains_cascade(0.0919, 1.052, 0.0514)
    ours = plant.margins(plant.fly(vehicles), cascade, 0.05)
    index = plant.groups(6)["prestero"]
    six = take(vehicles, index)
    theirs = SixDofPlant().margins(SixDofPlant().fly(six), cascade, 0.05)
    for name in ("ms", "phase_margin_deg", "delay_margin_s"):
        np.testing.assert_allclose(np.asarray(getattr(ours, name))[index], getattr(theirs, name), rtol=1e-6,
                                   err_msg=name)


def test_each_model_of_a_set_may_carry_its_own_spread():
    plant = model_set([{"builtin": "paper", "spread": {"M_q": 0.1, "U": {"spread": 0.05}}},
                       {"file": CRUISE, "spread": {"M_ds": 0.3}}])
    assert dict(plant.members[0].spreads) == {"M_q": Spread(0.1), "U": Spread(0.05)}
    assert dict(plant.members[1].spreads) == {"M_ds": Spread(0.3)}
    assert plant.fleet_uncertainty(PAPER_UNCERTAINTY) == {"M_q": Spread(0.1), "U": Spread(0.05), "M_ds": Spread(0.3)}
    with pytest.raises(RemusValueError, match="a spread on M_q means nothing to the linear model"):
        model_set([{"builtin": "paper"}, {"file": CRUISE, "spread": {"M_q": 0.1}}])
    with pytest.raises(RemusValueError, match="spreads tau; the models of a set share one delay"):
        model_set([{"builtin": "paper", "spread": {"tau": 0.1}}])
