"""Fleets: sampling, batch costs against single runs, instability handling, sharding, robustness."""

import json
import os
import subprocess
import sys
import textwrap

import control as ct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from reference import TABLE1, eq37, pitch_tf
from remus_jax.controllers.h2 import h2_cascade
from remus_jax.controllers.pd import pd_cascade
from remus_jax.costs import cost_fold, is_stable
from remus_jax.analysis.statistics import fleet_summary
from remus_jax.fleet import evaluate_fleet, fleet_costs, fleet_delay_line, grid_costs
from remus_jax.plants.depth_plane import REMUS_NOMINAL, Vehicle
from remus_jax.analysis.robust import controller_response, loop_responses, robust_margins, uncertainty_responses
from remus_jax.scenario import Scenario
from remus_jax.simulate import simulate
from remus_jax.uncertainty import PAPER_UNCERTAINTY, Spread, corner_vehicles, sample_vehicles, take
from remus_jax.validation import RemusValueError

# Long enough after the last disturbance for the paper's lambda-bar to settle (remus_jax.costs.is_stable).
SHORT = Scenario(dt=0.05, horizon=400.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0)


def single_ise(vehicle, cascade, scenario):
    trajectory = simulate(vehicle, cascade, scenario)
    return float(np.sum(np.asarray(trajectory.e_z) ** 2) * scenario.dt)


def test_sampling_is_seeded_and_bounded():
    a = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(7), 500)
    b = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(7), 500)
    c = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(8), 500)
    np.testing.assert_array_equal(a.M_ds, b.M_ds)
    assert not np.allclose(a.M_ds, c.M_ds)
    ratio = np.asarray(a.M_q) / -6.87
    assert 0.75 <= ratio.min() < 0.8 and 1.2 < ratio.max() <= 1.25
    np.testing.assert_array_equal(a.I_yy, 3.45)
    normal = sample_vehicles({"U": Spread(0.05, "truncated_normal", 2.0)}, REMUS_NOMINAL, jax.random.key(0), 2000)
    assert np.all(np.abs(np.asarray(normal.U) - 1.0) <= 0.1 + 1e-12)
    assert np.std(np.asarray(normal.U)) == pytest.approx(0.05 * 0.88, rel=0.1)  # truncation at 2 sigma


def test_corners():
    corners = corner_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL)
    assert np.shape(corners.U) == (16,)
    assert set(np.round(np.asarray(corners.M_ds), 6)) == {round(-34.6 * 0.8, 6), round(-34.6 * 1.2, 6)}


@pytest.mark.parametrize(
    "uncertainty, fragment",
    [
        ({"U": Spread(1.1)}, "U \\+-110% \\(uniform\\) reaches -0.1"),
        ({"M_w": Spread(0.1)}, "unknown uncertain parameter 'M_w'"),
        ({"U": Spread(0.1, "truncated_normal", 11.0)}, "U \\+-110% \\(truncated_normal\\) reaches -0.1"),
    ],
)
def test_bad_uncertainty(uncertainty, fragment):
    with pytest.raises(RemusValueError, match=fragment):
        sample_vehicles(uncertainty, REMUS_NOMINAL, jax.random.key(0), 10)
    with pytest.raises(RemusValueError, match=fragment):
        corner_vehicles(uncertainty, REMUS_NOMINAL)


def test_the_plain_normal_is_not_offered_and_the_error_names_the_truncated_one():
    with pytest.raises(RemusValueError, match="distribution 'normal' is not offered.*use truncated_normal"):
        Spread(0.1, "normal")


@pytest.mark.parametrize("n", [0, -5])
def test_nonpositive_sample_count(n):
    with pytest.raises(RemusValueError, match=f"samples = {n} is not allowed; it must be a whole number > 0"):
        sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), n)


@pytest.mark.slow
def test_batch_costs_equal_single_runs_and_chunking_does_not_matter():
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(1), 9)
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, SHORT.dt)
    whole = evaluate_fleet(vehicles, cascade, SHORT, chunk_size=100)
    chunked = evaluate_fleet(vehicles, cascade, SHORT, chunk_size=4)
    np.testing.assert_allclose(whole["ise"], chunked["ise"], rtol=1e-12)
    for i in (0, 4, 8):
        assert whole["ise"][i] == pytest.approx(single_ise(take(vehicles, i), cascade, SHORT), rel=1e-10)


@pytest.mark.slow
def test_uncertain_delay_uses_each_vehicles_own_delay():
    uncertainty = dict(PAPER_UNCERTAINTY) | {"tau": Spread(0.1)}
    vehicles = sample_vehicles(uncertainty, REMUS_NOMINAL, jax.random.key(2), 6)
    line = fleet_delay_line(vehicles, SHORT)
    assert line.spread >= 1
    cascade = pd_cascade(SHORT.dt, derivative="rate")
    costs = evaluate_fleet(vehicles, cascade, SHORT)
    for i in range(6):
        assert costs["ise"][i] == pytest.approx(single_ise(take(vehicles, i), cascade, SHORT), rel=1e-9)


def test_a_vehicle_that_settles_noise_free_but_wanders_under_the_noise_is_counted_as_losing_its_depth():
    """`losing_depth`: among the vehicles that settle, those whose depth band exceeds 1 m; a diverged vehicle is
    counted as unstable, not here, whatever its band."""
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 4)
    costs = {"stable": np.array([True, True, False, True]), "ise": np.ones(4), "peak_fin": np.zeros(4),
             "peak_applied_fin": np.zeros(4), "saturated_time": np.zeros(4), "fin_activity": np.ones(4),
             "tail_low": np.zeros(4), "tail_high": np.array([0.1, 2.5, 40.0, 1.0])}
    summary = fleet_summary(costs, vehicles, np.radians(13.6), 100.0)
    assert summary["losing_depth"] == {"band_over_m": 1.0, "count": 1, "first_indices": [1]}
    assert summary["depth_band_m"]["max"] == 2.5


@pytest.mark.slow
def test_unstable_vehicles_are_flagged_and_excluded():
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 8)
    # A reversed stern plane makes the loop's feedback positive: that vehicle diverges.
    M_ds = np.asarray(vehicles.M_ds).copy()
    M_ds[5] = +34.6
    vehicles = Vehicle(**{**{f: getattr(vehicles, f) for f in Vehicle.__dataclass_fields__}, "M_ds": jnp.asarray(M_ds)})
    cascade = h2_cascade(REMUS_NOMINAL, 10.2, 15.8, SHORT.dt)
    costs = evaluate_fleet(vehicles, cascade, SHORT)
    assert costs["stable"].tolist() == [True] * 5 + [False] + [True] * 2
    summary = fleet_summary(costs, vehicles, np.radians(13.6), SHORT.horizon)
    assert summary["n_unstable"] == 1 and summary["unstable"]["first_indices"] == [5]
    # The depth band held and the RMS fin rate are over the stable vehicles only, from their own costs.
    band = np.delete(costs["tail_high"] - costs["tail_low"], 5)
    assert summary["depth_band_m"]["max"] == pytest.approx(band.max()) and summary["depth_band_m"]["max"] < 0.05
    rate = np.degrees(np.sqrt(np.delete(costs["fin_activity"], 5) / SHORT.horizon))
    assert summary["fin_rate_rms_deg_s"]["p50"] == pytest.approx(np.median(rate))
    assert summary["stable_fraction"] == pytest.approx(7 / 8)
    assert summary["losing_depth"] == {"band_over_m": 1.0, "count": 0, "first_indices": []}
    for key in ("ise_mean", "ise_p99", "ise_max", "ise_cvar10", "peak_fin_max_rad"):
        assert np.isfinite(summary[key])
    assert summary["ise_max"] == pytest.approx(np.max(np.delete(costs["ise"], 5)))

    def masked_mean(lam):
        c = h2_cascade(REMUS_NOMINAL, lam, 15.8, SHORT.dt)
        result = fleet_costs(vehicles, c, SHORT, fleet_delay_line(vehicles, SHORT), cost_fold(SHORT), "scan")
        stable = jax.lax.stop_gradient(is_stable(result))
        return jnp.sum(jnp.where(stable, result.ise, 0.0)) / jnp.sum(stable)

    assert np.isfinite(float(jax.jit(jax.grad(masked_mean))(10.2)))


@pytest.mark.slow
def test_grid_over_controller_settings():
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(4), 3)
    lams = jnp.array([6.0, 10.2])
    cascades = jax.vmap(lambda lam: h2_cascade(REMUS_NOMINAL, lam, 15.8, SHORT.dt))(lams)
    grid = grid_costs(vehicles, cascades, SHORT, fleet_delay_line(vehicles, SHORT), cost_fold(SHORT))
    assert grid.ise.shape == (2, 3)
    for i, lam in enumerate((6.0, 10.2)):
        expected = evaluate_fleet(vehicles, h2_cascade(REMUS_NOMINAL, lam, 15.8, SHORT.dt), SHORT)["ise"]
        np.testing.assert_allclose(grid.ise[i], expected, rtol=1e-10)


@pytest.mark.slow
def test_sharded_run_matches_unsharded(tmp_path):
    script = textwrap.dedent(
        f"""
        import jax, numpy as np
        jax.config.update("jax_enable_x64", True)
        from remus_jax.controllers.h2 import h2_cascade
        from remus_jax.fleet import evaluate_fleet
        from remus_jax.plants.depth_plane import REMUS_NOMINAL
        from remus_jax.scenario import Scenario
        from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles
        assert jax.device_count() == 4
        scenario = Scenario(dt=0.05, horizon=400.0, pitch_disturbance_time=100.0, depth_disturbance_time=200.0)
        vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(5), 10)
        costs = evaluate_fleet(vehicles, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.05), scenario, chunk_size=6)
        np.save({str(tmp_path / "sharded.npy")!r}, costs["ise"])
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    subprocess.run([sys.executable, "-c", script], check=True, env=env, cwd=os.getcwd())
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(5), 10)
    unsharded = evaluate_fleet(vehicles, h2_cascade(REMUS_NOMINAL, 10.2, 15.8, 0.05), SHORT, chunk_size=6)["ise"]
    np.testing.assert_allclose(np.load(tmp_path / "sharded.npy"), unsharded, rtol=1e-12)


@pytest.mark.slow
def test_frequency_responses_match_python_control():
    dt, lam, lb = 0.01, 10.2, 15.8
    omega = np.logspace(-3, 1.5, 60)
    cascade = h2_cascade(REMUS_NOMINAL, lam, lb, dt)
    C_ref = ct.frequency_response(ct.sample_system(eq37(lam, 0.4, **TABLE1), dt, "tustin"), omega).complex.ravel()
    np.testing.assert_allclose(controller_response(cascade.pitch, jnp.asarray(omega), dt), C_ref, rtol=1e-6)
    G_ref = ct.frequency_response(pitch_tf(**TABLE1), omega).complex.ravel() * np.exp(-1j * omega * 0.4)
    T_ref = G_ref * C_ref / (1 + G_ref * C_ref)
    T, _ = loop_responses(REMUS_NOMINAL, cascade, dt, jnp.asarray(omega))
    np.testing.assert_allclose(T, T_ref, rtol=1e-6)


def test_robust_margins_at_paper_values():
    dt = 0.01
    omega = jnp.logspace(-4, 1.5, 400)

    @jax.jit
    def margins_at(lam):
        responses = uncertainty_responses(REMUS_NOMINAL, corner_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL),
                                          h2_cascade(REMUS_NOMINAL, lam, 15.8, dt), dt, omega)
        return robust_margins(responses)

    margins = {k: float(v) for k, v in margins_at(10.2).items()}
    # At w -> 0, |T| = 1 and Delta_m = max |K~/K - 1| = 1.2 / 0.75 - 1 over the corners.
    assert margins["pitch_max_T_Delta"] == pytest.approx(0.6, abs=1e-3)
    assert margins["depth_max_T_Delta"] < 1.0

    def margin(lam):
        return margins_at(lam)["depth_max_T_Delta"]

    h = 1e-5
    fd = (margin(10.2 + h) - margin(10.2 - h)) / (2 * h)
    assert float(jax.jit(jax.grad(margin))(10.2)) == pytest.approx(float(fd), rel=1e-5)


@pytest.mark.slow
def test_batch_cli(tmp_path, capsys):
    from experiments.cli import main

    status = main(["batch", "--samples", "40", "--dt", "0.05", "--precision", "64", "--out", str(tmp_path)])
    assert status == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("n", "stable_fraction", "ise_mean", "ise_median", "ise_p95", "ise_p99", "ise_max", "ise_cvar10",
                "peak_fin_max_rad", "fin_limit_exceed_fraction", "worst_vehicle", "robust", "wall_time_s",
                "vehicle_steps_per_s"):
        assert key in summary
    assert summary["n"] == 40 and summary["stable_fraction"] == 1.0
    from remus_jax import native
    assert summary["engine"] == "native" if native.LOADED else summary["engine"].startswith("scan (")
    assert set(summary["robust"]) == {"pitch_max_T_Delta", "depth_max_T_Delta"}
    assert (tmp_path / "histogram.png").exists() and (tmp_path / "envelope.png").exists()
    with pytest.raises(SystemExit) as exit_:
        main(["batch", "--samples", "0", "--out", str(tmp_path / "refused")])
    assert exit_.value.code == 2 and "--samples: '0' is not allowed" in capsys.readouterr().err
