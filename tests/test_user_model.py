"""A user's linear model as a plant: eq. (8) brought as a file flies, and has the margins, of the built-in
depth-plane model; python-control round trips; the fleet varies its fin gain; bad files are one line each."""

import json

import control
import jax
import numpy as np
import pytest

from cli_runs import attempt
from experiments.arguments import build_run_config
from experiments.cli import parser
from experiments.model_files import load_model
from remus_jax import REMUS_NOMINAL, h2_cascade, sample_vehicles
from remus_jax.analysis.margins import fleet_margins
from remus_jax.export import model_from_control, model_to_control
from remus_jax.plants.depth_plane import state_space
from remus_jax.plants.user_model import far_from_built_ins, from_state_space
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread
from remus_jax.validation import RemusValueError


PITCH_INERTIA = REMUS_NOMINAL.I_yy - REMUS_NOMINAL.M_qdot
THETA_DS = ([REMUS_NOMINAL.M_ds], [PITCH_INERTIA, -REMUS_NOMINAL.M_q, -REMUS_NOMINAL.M_theta])
"""Eq. (8)'s theta/delta_s at Table 1."""


def paper_in_other_coordinates(seed: int = 0):
    """Eq. (8) at Table 1 in a random state basis x = T^-1 (q, z, theta): A, B and the C that reads (z, theta, q)."""
    model = state_space(REMUS_NOMINAL)
    A, B = np.asarray(model.A), np.asarray(model.B)
    T = np.random.default_rng(seed).normal(size=(3, 3)) + 3 * np.eye(3)
    C = np.eye(3)[[1, 2, 0]] @ T
    return np.linalg.solve(T, A @ T), np.linalg.solve(T, B), C


def write(path, tables: dict) -> str:
    path.write_text(json.dumps(tables))
    return str(path)


def paper_file(tmp_path, **extra) -> str:
    A, B, C = paper_in_other_coordinates()
    return write(tmp_path / "paper.json", {"U": 1.0, "state_space": {"A": A.tolist(), "B": B.tolist(),
                                                                      "C": C.tolist()}} | extra)


@pytest.mark.parametrize("form", ["state_space", "transfer_functions"])
def test_eq8_brought_as_a_model_flies_as_the_built_in_vehicle_with_true_pitch_kinematics(tmp_path, form):
    if form == "state_space":
        path = paper_file(tmp_path)
    else:
        path = write(tmp_path / "tf.json", {"U": 1.0, "transfer_functions": {
            "theta_ds": {"num": THETA_DS[0], "den": THETA_DS[1]}, "z_theta": {"num": [-1.0], "den": [1.0, 0.0]}}})
    argv = ["simulate", "--scenario", "deployment", "--dt", "0.05", "--horizon", "500", "--true-pitch-kinematics"]
    ours = build_run_config(parser().parse_args([*argv, "--model", path]))
    theirs = build_run_config(parser().parse_args(argv))
    flown, reference = ours.simulate(), theirs.simulate()
    for name in ("z", "theta", "q", "delta_s"):
        np.testing.assert_allclose(getattr(flown, name), getattr(reference, name), atol=1e-9, rtol=1e-9)


@pytest.mark.slow
def test_a_models_margins_are_the_depth_plane_models_on_the_same_loop(tmp_path):
    config = build_run_config(parser().parse_args(["batch", "--dt", "0.05", "--model", paper_file(tmp_path)]))
    vehicles = sample_vehicles({"M_ds": Spread(0.2)}, REMUS_NOMINAL, jax.random.key(1), 8)
    cascade = h2_cascade(REMUS_NOMINAL, 1.8, 6.5, 0.05)
    ours = config.plant.margins(config.simulated(vehicles), cascade, 0.05)
    theirs = fleet_margins(vehicles, cascade, 0.05)
    for name in ("ms", "phase_margin_deg", "delay_margin_s"):
        np.testing.assert_allclose(getattr(ours, name), getattr(theirs, name), rtol=1e-6, err_msg=name)


def test_python_control_round_trips_and_the_transfer_functions_are_realised_exactly():
    A, B, C = paper_in_other_coordinates(3)
    system = control.ss(A, B[:, None], C, np.zeros((3, 1)))
    model = model_from_control(system, U=1.0)
    back = model_to_control(model)
    omega = np.array([0.01, 0.1, 0.5, 2.0, 10.0])
    np.testing.assert_allclose(back.frequency_response(omega).complex, system.frequency_response(omega).complex,
                               rtol=1e-9)
    pitch = control.tf(*THETA_DS)
    pair = model_from_control((pitch, control.tf([-1.0], [1.0, 0.0])), U=1.0)
    response = model_to_control(pair).frequency_response(omega).complex
    np.testing.assert_allclose(response[1, 0], pitch(1j * omega), rtol=1e-9)
    np.testing.assert_allclose(response[2, 0], (control.tf([1.0, 0.0], [1.0]) * pitch)(1j * omega), rtol=1e-9)
    assert far_from_built_ins(pair) is None


def test_a_fleet_of_a_model_varies_its_fin_gain_and_its_delay_only(tmp_path):
    config = build_run_config(parser().parse_args(["batch", "--dt", "0.05", "--model",
                                                   paper_file(tmp_path, spread={"gain": 0.3, "tau": 0.25})]))
    assert config.uncertainty_set == {"M_ds": Spread(0.3), "tau": Spread(0.25)}
    vehicles = sample_vehicles({"M_ds": Spread(0.3)}, REMUS_NOMINAL, jax.random.key(0), 5)
    flown = config.simulated(vehicles)
    gain = np.asarray(vehicles.M_ds) / REMUS_NOMINAL.M_ds
    np.testing.assert_allclose(np.asarray(flown.model.B), np.asarray(config.plant.model.B)[None] * gain[:, None])
    np.testing.assert_allclose(np.asarray(flown.model.A), np.broadcast_to(config.plant.model.A, (5, 3, 3)))
    with pytest.raises(RemusValueError, match="a spread on M_q means nothing to the linear model"):
        build_run_config(parser().parse_args(["batch", "--dt", "0.05", "--model", paper_file(tmp_path),
                                              "--uncertain", "M_q=0.2"]))
    assert build_run_config(parser().parse_args(["batch", "--dt", "0.05"])).uncertainty_set == PAPER_UNCERTAINTY


def test_a_models_own_delay_is_the_vehicles_and_the_designs(tmp_path):
    config = build_run_config(parser().parse_args(["simulate", "--dt", "0.05", "--model", paper_file(tmp_path,
                                                                                                      tau=0.5)]))
    assert float(config.vehicle.tau) == float(config.design.tau) == 0.5
    with pytest.raises(RemusValueError, match="whole number of steps"):
        build_run_config(parser().parse_args(["simulate", "--dt", "0.05", "--model", paper_file(tmp_path,
                                                                                                  tau=0.42)]))


GOOD = {"U": 1.0, "state_space": {"A": [[-0.8, 0, -0.7], [0, 0, -1.0], [1, 0, 0]], "B": [-4.2, 0, 0],
                                  "C": [[0, 1, 0], [0, 0, 1], [1, 0, 0]]}}


def changed(section: str | None, **fields) -> dict:
    tables = json.loads(json.dumps(GOOD))
    target = tables if section is None else tables[section]
    for key, value in fields.items():
        if value is None:
            target.pop(key)
        else:
            target[key] = value
    return tables


BAD_MODELS = [
    (changed("state_space", A=[[1, 0], [0, 1], [0, 0]]), "A has shape 3 x 2; it must be square"),
    (changed("state_space", A=[[-1, 0], [0, -1]]), "A has 2 states"),
    (changed("state_space", B=[1, 0]), "B has shape 2; it must be 3"),
    (changed("state_space", C=[[0, 1, 0], [0, 0, 1]]), "C has shape 2 x 3; it must be 3 x 3"),
    (changed("state_space", C=[[0, 1, 0], [0, 2, 0], [1, 0, 0]]), r"C's rows \(z, theta, q\) are not independent"),
    (changed("state_space", A=[[-0.8, 0, "x"], [0, 0, -1.0], [1, 0, 0]]), "A = .* is not a matrix of numbers"),
    (changed("state_space", D=[0, 1, 0]), "D = .* must be zero"),
    (changed("state_space", B=[0, 0, 0]), "B is zero"),
    (changed("state_space", C=None), r"\[state_space\]: C is missing"),
    (changed(None, U=None), "U is missing"),
    (changed(None, U=-1.0), "U = -1.0 is not allowed"),
    (changed(None, tau=0.0), "tau = 0.0 is not allowed"),
    (changed(None, colour="red"), "unknown key 'colour'"),
    (changed(None, spread={"gain": 1.5}), "gain_spread = 1.5 is not allowed"),
    (changed(None, transfer_functions={"theta_ds": {"num": [1], "den": [1, 1]}}), "give exactly one of"),
    (changed(None, state_space=None), "give exactly one of"),
    ({"U": 1.0, "transfer_functions": {"theta_ds": {"num": [-4.0, 1.0], "den": [1.0, 1.0, 0.7]},
                                       "z_theta": {"num": [-1.0], "den": [1.0, 0.0]}}}, "relative degree 1"),
    ({"U": 1.0, "transfer_functions": {"theta_ds": {"num": [-4.0], "den": [1.0, 1.0, 0.7]}}}, "z_theta is missing"),
    # A mode at +0.5 1/s that the fin does not reach: no controller can hold it.
    ({"U": 1.0, "state_space": {"A": [[-0.8, 0, -0.7, 0], [0, 0, -1.0, 0], [1, 0, 0, 0], [0, 0, 0, 0.5]],
                                "B": [-4.2, 0, 0, 0], "C": [[0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 1]]}},
     "s = 0.5.* unstable and the fin cannot move it"),
    # The same mode driven by the fin but seen by no output.
    ({"U": 1.0, "state_space": {"A": [[-0.8, 0, -0.7, 0], [0, 0, -1.0, 0], [1, 0, 0, 0], [0, 0, 0, 0.5]],
                                "B": [-4.2, 0, 0, 1], "C": [[0, 1, 0, 0], [0, 0, 1, 0], [1, 0, 0, 0]]}},
     "s = 0.5.* no output sees it"),
]


@pytest.mark.parametrize("tables, fragment", BAD_MODELS)
def test_each_mistake_in_a_model_file_is_one_line_naming_it(tmp_path, tables, fragment):
    with pytest.raises(RemusValueError, match=fragment) as raised:
        load_model(write(tmp_path / "bad.json", tables))
    assert "\n" not in str(raised.value)


def test_nan_invalid_text_and_the_command_line_are_one_line(tmp_path, capsys):
    nan = tmp_path / "nan.toml"
    nan.write_text('U = 1.0\n[state_space]\nA = [[-0.8, 0, nan], [0, 0, -1.0], [1, 0, 0]]\nB = [-4.2, 0, 0]\n'
                   'C = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]\n')
    with pytest.raises(RemusValueError, match=r"A\[0, 2\] = nan is not a finite number"):
        load_model(nan)
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    with pytest.raises(RemusValueError, match="is not valid JSON"):
        load_model(broken)
    status, err = attempt(["simulate", "--model", nan, "--out", tmp_path / "run", "--rerun", "off"], capsys)
    assert status == 2 and err.count("\n") == 1 and "A[0, 2] = nan" in err
    status, err = attempt(["simulate", "--plant", "nonlinear", "--model", nan, "--out", tmp_path / "run2",
                           "--rerun", "off"], capsys)
    assert status == 2 and "cannot be given with --plant nonlinear" in err


def test_a_model_far_from_every_built_in_one_is_a_warning():
    weak = from_state_space([[-0.8, 0, -0.7], [0, 0, -1.0], [1, 0, 0]], [-0.3, 0, 0],
                            [[0, 1, 0], [0, 0, 1], [1, 0, 0]], U=1.0, name="weak fin")
    assert "model 'weak fin' is far from every built-in model" in far_from_built_ins(weak)
    flipped = from_state_space([[-0.8, 0, -0.7], [0, 0, -1.0], [1, 0, 0]], [4.2, 0, 0],
                               [[0, 1, 0], [0, 0, 1], [1, 0, 0]], U=1.0)
    assert "of the opposite sign" in far_from_built_ins(flipped)


def test_a_fin_gain_inside_the_disk_margins_range_keeps_the_sampled_delayed_loop_stable():
    # An independent check of the disk margin on the simulator's own loop: the one-step map of the delayed, sampled
    # loop (remus_jax.analysis.closed_loop) with the fin's gain scaled to either end of the range alpha guarantees
    # stays inside the unit circle, and the gain margin's own gain is where it leaves.
    from remus_jax.analysis.closed_loop import spectral_radii
    from remus_jax.analysis.disk import disk_ranges
    from remus_jax.plants.linear import LinearPlant

    cascade = h2_cascade(REMUS_NOMINAL, 1.8, 6.5, 0.05)
    margins = fleet_margins(sample_vehicles({"M_ds": Spread(1e-9)}, REMUS_NOMINAL, jax.random.key(0), 1), cascade,
                            0.05)
    ranges = disk_ranges(float(margins.disk_margin[0]))
    model = from_state_space(*paper_in_other_coordinates()[:2], paper_in_other_coordinates()[2], U=1.0).plant
    gains = np.array([ranges["gain_low"] * 1.001, ranges["gain_high"] * 0.999, 1.0,
                      float(margins.gain_margin[0]) * 0.99, float(margins.gain_margin[0]) * 1.01])
    batch = LinearPlant(np.broadcast_to(np.asarray(model.A), (5, 3, 3)), np.asarray(model.B)[None] * gains[:, None],
                        0, 1, 2, np.ones(5))
    radii = spectral_radii(batch, cascade, 0.05, 8)
    assert np.all(radii[:4] < 1.0) and radii[4] > 1.0, radii
