"""Classical margins at the fin input against python-control's `stability_margins`, disk margins against closed
forms and the classical margins they bound, and their gradients."""

from functools import partial

import control as ct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from remus_jax.controllers.dynamic import dynamic_cascade
from remus_jax.controllers.h2 import h2_cascade
from remus_jax.controllers.pd import gains_cascade, pd_cascade
from remus_jax.export import sampled_tf
from remus_jax.analysis.disk import disk_margin, disk_margin_for_gain, disk_ranges
from remus_jax.analysis.frequency import margin_omega
from remus_jax.analysis.margins import fleet_margins, vehicle_margins, worst_margins
from remus_jax.analysis.loop_gain import controller_responses
from remus_jax.plants.depth_plane import REMUS_NOMINAL
from remus_jax.uncertainty import PAPER_UNCERTAINTY, sample_vehicles

DT = 0.05
SIXDOF_DYNAMIC = (0.074282, 0.86833, 0.046384, 22.57, 0.47453, -0.023623, 0.36736, 1.5041, 0.51605, 8.7143, 0.27943, -0.045168, 0.42771, -1.2398, 0.67209)
"""The default 6-DOF tune's dynamic controller, to 4 digits (benchmarks/results/tuning/sixdof-dynamic/result.json)."""


def reference_margins(vehicle, cascade, dt):
    """L built from python-control's own evaluation of the sampled controllers, margins by python-control."""
    omega = np.logspace(-3, np.log10(0.9 * np.pi / dt), 20_000)
    z = np.exp(1j * omega * dt)
    inertia = vehicle.I_yy - vehicle.M_qdot
    pitch = ct.tf([vehicle.M_ds / inertia], [1.0, -vehicle.M_q / inertia, -vehicle.M_theta / inertia])
    G = pitch(1j * omega) * np.exp(-1j * omega * vehicle.tau)
    error = sampled_tf(cascade.pitch, dt)(z)
    rate = sampled_tf(cascade.pitch, dt, rate_input=True)(z)
    depth = sampled_tf(cascade.depth, dt)(z)
    hold = (1 - np.exp(-1j * omega * dt)) / (1j * omega * dt)
    L = hold * G * (error * (1 - depth * vehicle.U / (1j * omega)) - 1j * omega * rate)
    gm, pm, sm, *_ = ct.stability_margins(ct.frd(L, omega), returnall=True)
    wc = ct.stability_margins(ct.frd(L, omega), returnall=True)[4]
    return {
        "gain_margin": np.min(gm[gm > 1]),
        # The PD loop holds no integrator: no crossing with |L| > 1, reported as 0.
        "gain_reduction_margin": np.max(gm[gm < 1], initial=0.0),
        "phase_margin_deg": np.min(pm),
        "delay_margin_s": np.min(np.radians(pm) / wc),
        "ms": 1.0 / np.min(sm),
        # Seiler, Packard and Gahinet (2020), eq. for the symmetric disk (sigma = 0): 1 / max |S - 1/2|.
        "disk_margin": 1.0 / np.max(np.abs(1.0 / (1.0 + L) - 0.5)),
    }


@pytest.mark.parametrize("cascade", [
    partial(h2_cascade, REMUS_NOMINAL, 10.2, 15.8, DT),
    pytest.param(partial(h2_cascade, REMUS_NOMINAL, 1.32, 2.28, DT), marks=pytest.mark.slow),
    partial(pd_cascade, DT, derivative="rate"),
    pytest.param(partial(pd_cascade, DT, 0.2, 1.0, -0.5, derivative="error"), marks=pytest.mark.slow),
], ids=["h2-paper", "h2-aggressive", "pd-rate", "pd-error"])
def test_margins_agree_with_python_control(cascade):
    cascade = cascade()  # built here, not at collection
    vehicle = REMUS_NOMINAL.replace(M_q=-5.5, M_ds=-30.0)
    ours = vehicle_margins(vehicle, controller_responses(cascade, DT, margin_omega(DT)))
    reference = reference_margins(vehicle, cascade, DT)
    # 1500 log points against python-control's 20,000 and its root finder: 0.5% (0.3 deg on the phase).
    # A sharp peak (Ms above about 5) needs a finer grid than the default to be resolved this well.
    for name, value in reference.items():
        np.testing.assert_allclose(float(getattr(ours, name)), value, rtol=5e-3, atol=0.3 if "deg" in name else 0,
                                   err_msg=name)


def test_ms_is_the_inverse_distance_to_minus_one_and_noise_gains_are_peaks():
    cascade = h2_cascade(REMUS_NOMINAL, 3.0, 5.0, DT)
    omega = margin_omega(DT)
    responses = controller_responses(cascade, DT, omega)
    margins = vehicle_margins(REMUS_NOMINAL, responses)
    # An Ms <= 2 loop keeps L outside the circle of radius 1/2 about -1, so GM >= 2 and PM >= 29 deg.
    assert float(margins.ms) < 2.0
    assert float(margins.gain_margin) >= 2.0 and float(margins.phase_margin_deg) >= 29.0
    # The pitch-noise gain is bounded below by its high-frequency value |C_e| / |1 + L| at the grid's end.
    assert float(margins.noise_to_fin_pitch) >= float(np.abs(responses.pitch_error[-1])) / 1.5


@pytest.mark.slow
def test_worst_margins_are_over_the_fleet_and_differentiable():
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(0), 64)

    names = ("ms", "phase_margin_deg", "delay_margin_s")

    @jax.jit
    def worst(log_params):
        cascade = h2_cascade(REMUS_NOMINAL, jnp.exp(log_params[0]), jnp.exp(log_params[1]), DT)
        values = worst_margins(fleet_margins(vehicles, cascade, DT))
        return jnp.stack([values[name] for name in names])

    point = jnp.log(jnp.array([2.0, 4.0]))
    values = dict(zip(names, np.asarray(worst(point))))
    per_vehicle = fleet_margins(vehicles, h2_cascade(REMUS_NOMINAL, 2.0, 4.0, DT), DT)
    assert float(values["ms"]) == pytest.approx(float(np.max(per_vehicle.ms)))
    assert float(values["phase_margin_deg"]) == pytest.approx(float(np.min(per_vehicle.phase_margin_deg)))
    gradients = np.asarray(jax.jit(jax.jacfwd(worst))(point))
    step = 1e-5
    numeric = np.stack([(np.asarray(worst(point + step * e)) - np.asarray(worst(point - step * e))) / (2 * step)
                        for e in np.eye(2)], axis=1)
    # Central differences against the interpolated crossings: 1e-3 relative.
    for row, name in enumerate(names):
        np.testing.assert_allclose(gradients[row], numeric[row], rtol=1e-3, atol=1e-6, err_msg=name)


@pytest.mark.slow
def test_the_resolvent_by_the_adjugate_matches_a_solve_and_python_control():
    # The 6-DOF vehicles' 4-state models (open-loop unstable: the Munk moment) over the margins' grid.
    from remus_jax.plants.heave import heave_fleet
    from remus_jax.analysis.loop_gain import resolvent_rows
    from remus_jax.plants.flying import fly

    plants = heave_fleet(fly(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 4)))
    s = 1j * margin_omega(0.05)
    for i in range(4):
        A, B = plants.A[i], plants.B[i]
        theta, z = resolvent_rows(A, B, (plants.theta, plants.z), s)
        solved = jnp.linalg.solve(s[:, None, None] * jnp.eye(A.shape[0]) - A,
                                  jnp.broadcast_to(B.astype(s.dtype), (s.shape[0], A.shape[0]))[..., None])[..., 0]
        np.testing.assert_allclose(theta, solved[:, plants.theta], rtol=1e-9)
        np.testing.assert_allclose(z, solved[:, plants.z], rtol=1e-9)
        system = ct.ss(np.asarray(A), np.asarray(B)[:, None], np.eye(A.shape[0])[[plants.theta]], 0.0)
        reference = np.asarray(system(np.asarray(s))).ravel()
        np.testing.assert_allclose(theta, reference, rtol=1e-9)


@pytest.mark.parametrize("cascade, weight, ms_range", [
    # A rate-PD that flies the 6-DOF vehicle (Kp, tau_d, gamma) = (0.08718, 11.81, -1.020): on the
    # heave-pitch-surge loop Ms is about 2.3, where the 4-state model says 3.8.
    (partial(pd_cascade, DT, 0.08718, 11.81, -1.020, derivative="rate"), 1.0, (2.0, 2.6)),
    # The loop-gain form with no pitch feedback (k_theta = 0), which no (Kp, tau_d, gamma) reaches.
    pytest.param(partial(gains_cascade, 0.0, 0.97, 0.053), 0.0, (1.8, 2.2), marks=pytest.mark.slow),
    # The default 6-DOF PD's point with its measured rate through a 0.05 s low-pass (one controller state).
    pytest.param(partial(gains_cascade, 0.0842, 1.067, 0.0572, rate_filter=0.05, dt=DT), 0.0842, (2.4, 2.8),
                 marks=pytest.mark.slow),
    # The default 6-DOF tune's dynamic controller (benchmarks/results/tuning/sixdof-dynamic): Ms 1.83 on the nominal.
    pytest.param(partial(dynamic_cascade, SIXDOF_DYNAMIC, 4, DT), SIXDOF_DYNAMIC[0], (1.7, 2.0), marks=pytest.mark.slow),
], ids=["pd-rate", "gains-k_theta-0", "gains-rate-filter", "dynamic"])
def test_margins_on_the_6dof_linearisation_agree_with_python_control(cascade, weight, ms_range):
    """The full model at trim (`remus_jax.plants.flight_model`) against an independent one: central differences
    of the 6-DOF equations in all 12 states, the heading hold closed by hand, the horizontal position kept,
    and the loop's margins by python-control from the state-space responses of theta, z and q, with the
    pitch feedback weighted by hand (`weight`)."""
    cascade = cascade()  # built here, not at collection
    from remus_jax.analysis.closed_loop import closed_loop_matrix, decay_rate, loop_spectral_radius, spectral_radius
    from remus_jax.plants.flight_model import flight_model
    from remus_jax.analysis.margins import plant_margins
    from remus_jax.plants.flying import fly
    from remus_jax.plants.sixdof import derivative

    vehicle = fly(REMUS_NOMINAL)
    x0, inputs0 = np.asarray(vehicle.x0, float), np.asarray(vehicle.inputs0, float)
    params = vehicle.constants()

    def rates(x, fin):
        rudder = inputs0[1] + vehicle.plant.heading_gain * ((x[11] - x0[11]) + x[5])
        return np.asarray(derivative(params, jnp.asarray(x), jnp.asarray([fin, rudder])))

    step = 1e-6
    A = np.stack([(rates(x0 + step * e, inputs0[0]) - rates(x0 - step * e, inputs0[0])) / (2 * step)
                  for e in np.eye(12)], axis=1)
    B = (rates(x0, inputs0[0] + step) - rates(x0, inputs0[0] - step)) / (2 * step)
    omega = np.logspace(-3, np.log10(0.9 * np.pi / DT), 20_000)
    s = 1j * omega
    outputs = ct.ss(A, B[:, None], np.eye(12)[[10, 8, 4]], np.zeros((3, 1)))
    P_theta, P_z, P_q = np.asarray(outputs(s))[:, 0, :]
    z = np.exp(s * DT)
    error, rate = sampled_tf(cascade.pitch, DT)(z), sampled_tf(cascade.pitch, DT, rate_input=True)(z)
    depth = sampled_tf(cascade.depth, DT)(z)
    hold = (1 - np.exp(-s * DT)) / (s * DT)
    L = hold * np.exp(-s * float(vehicle.tau)) * (error * (weight * P_theta + depth * P_z) - rate * P_q)
    gm, pm, sm, _, wc, _ = ct.stability_margins(ct.frd(L, omega), returnall=True)
    model = flight_model(vehicle)
    ours = plant_margins(model, vehicle.tau, controller_responses(cascade, DT, margin_omega(DT)))
    # The margins are of a stable loop (its spectral radius), and the decay rate is its logarithm.
    radius = spectral_radius(closed_loop_matrix(model, cascade, DT, 8))
    assert radius < 1
    # Assembled on the host, the same matrix to the bit: the same radius.
    assert loop_spectral_radius(model, cascade, DT, 8) == radius
    assert float(decay_rate(model, cascade, DT, 8)) == pytest.approx(-np.log(radius) / DT, rel=1e-6)
    assert ms_range[0] < float(ours.ms) < ms_range[1]
    np.testing.assert_allclose(float(ours.ms), 1.0 / np.min(sm), rtol=5e-3)
    # The plant is open-loop unstable: the stable loop's margins are the phase either way to -1 and the
    # smallest extra delay that brings L there, from python-control's crossings.
    np.testing.assert_allclose(float(ours.phase_margin_deg), np.min(np.abs(pm)), atol=0.3)
    np.testing.assert_allclose(float(ours.delay_margin_s), np.min(np.radians(np.mod(pm, 360.0)) / wc), rtol=5e-3)
    np.testing.assert_allclose(float(ours.gain_margin), np.min(gm[gm > 1]), rtol=5e-3)


def test_the_decay_rate_goal_is_differentiable_in_the_knobs():
    """Its forward-mode derivative (the eigenvalues' jvp, as the tuner takes it) against central differences."""
    from remus_jax.analysis.closed_loop import decay_rate
    from remus_jax.plants.flight_model import flight_model
    from remus_jax.plants.flying import fly

    model = flight_model(fly(REMUS_NOMINAL))
    rate = lambda k_q: decay_rate(model, pd_cascade(DT, 0.2, k_q / 0.2, -0.4, derivative="rate"), DT, 8)  # noqa: E731
    _, slope = jax.jvp(rate, (2.0,), (1.0,))
    step = 1e-4
    assert float(slope) == pytest.approx(float((rate(2.0 + step) - rate(2.0 - step)) / (2 * step)), rel=1e-4)


@pytest.mark.slow
def test_margins_from_responses_computed_once_are_the_margins():
    """A tuning run takes the margin plants' frequency responses once and reuses them at every point."""
    from remus_jax.plants.flight_model import flight_fleet
    from remus_jax.analysis.margins import fleet_plant_margins, fleet_response_margins
    from remus_jax.analysis.loop_gain import fleet_plant_responses
    from remus_jax.plants.flying import fly

    flying = fly(sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(5), 3))
    plants = flight_fleet(flying)
    cascade = pd_cascade(DT, 0.3, 3.0, -0.3, derivative="rate")
    direct = fleet_plant_margins(plants, flying.tau, cascade, DT)
    reused = fleet_response_margins(fleet_plant_responses(plants, flying.tau, margin_omega(DT)), cascade, DT,
                                    margin_omega(DT))
    for name in direct._fields:
        np.testing.assert_allclose(getattr(reused, name), getattr(direct, name), rtol=1e-12, err_msg=name)


def test_a_fleets_phase_at_its_crossovers_is_the_whole_grids():
    """A fleet's margins take the phase at each loop's first gain crossovers only; where a loop has more, the batch
    takes the whole grid. Either way every margin is each loop's own on the whole grid (float64 here: to 1e-12)."""
    from remus_jax.analysis import margins
    from remus_jax.analysis.loop_gain import PlantResponse, fleet_plant_responses
    from remus_jax.plants.linear import depth_plane_model

    omega = margin_omega(DT)
    cascade = h2_cascade(REMUS_NOMINAL, 3.0, 5.0, DT)
    responses = controller_responses(cascade, DT, omega)
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(11), 6)
    plants = fleet_plant_responses(jax.vmap(depth_plane_model)(vehicles), vehicles.tau, omega)
    # A ripple in |L| around its crossover gives these loops many gain crossovers.
    ripple = 1.0 + 0.5 * jnp.sin(40.0 * jnp.log(omega))
    rippled = PlantResponse(plants.theta * ripple, plants.z * ripple, plants.q * ripple, plants.delay, plants.U)
    crossings = jax.vmap(lambda plant: jnp.sum(jnp.diff(jnp.sign(jnp.abs(margins.response_loop_gain(
        plant, responses)) - 1.0)) != 0))(rippled)
    assert int(jnp.max(crossings)) > margins.GAIN_CROSSINGS

    def one_by_one(margins_of, batch):
        return [margins_of(jax.tree_util.tree_map(lambda leaf: leaf[i], batch)) for i in range(6)]

    for fleet, each in ((fleet_margins(vehicles, cascade, DT),
                         one_by_one(lambda v: vehicle_margins(v, responses), vehicles)),
                        (margins.fleet_response_margins(plants, cascade, DT, omega),
                         one_by_one(lambda r: margins.response_margins(r, responses), plants)),
                        (margins.fleet_response_margins(rippled, cascade, DT, omega),
                         one_by_one(lambda r: margins.response_margins(r, responses), rippled))):
        for name in fleet._fields:
            alone = np.array([float(getattr(m, name)) for m in each])
            np.testing.assert_allclose(np.asarray(getattr(fleet, name)), alone, rtol=1e-12, err_msg=name)


def test_the_loop_gain_form_has_the_rate_pds_margins():
    # The same fin law, so the same loop at the fin input, noise gains included (the pitch noise enters
    # through k_theta, not through the unit pitch loop).
    vehicle = REMUS_NOMINAL.replace(M_q=-5.5, M_ds=-30.0)
    omega = margin_omega(DT)
    pd = vehicle_margins(vehicle, controller_responses(pd_cascade(DT, 0.25, 0.72, -0.34, derivative="rate"), DT, omega))
    gains = vehicle_margins(vehicle, controller_responses(gains_cascade(0.25, 0.25 * 0.72, 0.25 * 0.34), DT, omega))
    for name, a, b in zip(pd._fields, pd, gains):
        np.testing.assert_allclose(float(b), float(a), rtol=1e-9, err_msg=name)


@pytest.mark.parametrize("k", [0.3, 0.5, 0.8])
def test_the_disk_margin_of_a_gain_behind_a_delay_is_its_closed_form(k):
    # L = k e^{-jw tau} sweeps every phase: |1 + L| / |1 - L| is least where L = -k, so alpha = 2 (1 - k)/(1 + k),
    # and that disk's gain range reaches 1/k exactly: a gain k times 1/k puts L on -1.
    omega = np.linspace(0.0, 2 * np.pi / 0.4, 200_001)
    alpha = float(disk_margin(jnp.asarray(k * np.exp(-1j * omega * 0.4))))
    assert alpha == pytest.approx(2 * (1 - k) / (1 + k), rel=1e-9)
    assert disk_ranges(alpha)["gain_high"] == pytest.approx(1 / k, rel=1e-9)
    assert disk_margin_for_gain(1 / k) == pytest.approx(alpha, rel=1e-12)


def test_the_disk_margin_of_a_static_gain_and_its_ranges():
    # L = k, no phase: alpha = 2 |1 + k| / |1 - k|; alpha = 1 is the fin 3 times weaker or stronger with 53.1 deg.
    assert float(disk_margin(jnp.asarray([0.5 + 0j]))) == pytest.approx(6.0)
    ranges = disk_ranges(1.0)
    assert ranges["gain_low"] == pytest.approx(1 / 3) and ranges["gain_high"] == pytest.approx(3.0)
    assert ranges["phase_deg"] == pytest.approx(np.degrees(2 * np.arctan(0.5)))
    assert disk_ranges(2.5)["gain_high"] == float("inf") and disk_ranges(2.5)["gain_low"] == 0.0


@pytest.mark.parametrize("cascade", [partial(h2_cascade, REMUS_NOMINAL, 3.0, 5.0, DT),
                                     partial(h2_cascade, REMUS_NOMINAL, 10.2, 15.8, DT),
                                     partial(pd_cascade, DT, derivative="rate")], ids=["h2", "h2-paper", "pd-rate"])
def test_the_disk_margin_bounds_every_classical_margin_on_a_fleet(cascade):
    cascade = cascade()  # built here, not at collection
    # Loops that hold every vehicle (a disk margin, like Ms, presumes the nominal closed loop stable).
    vehicles = sample_vehicles(PAPER_UNCERTAINTY, REMUS_NOMINAL, jax.random.key(3), 64)
    margins = fleet_margins(vehicles, cascade, DT)
    alpha = np.asarray(margins.disk_margin)
    assert np.all(alpha > 0) and np.all(np.asarray(margins.phase_margin_deg) > 0)
    # GM >= (2 + alpha)/(2 - alpha), the gain-reduction margin <= (2 - alpha)/(2 + alpha), PM >= 2 atan(alpha/2);
    # the crossings are interpolated on the grid, hence the 0.5 % (0.3 deg).
    high = np.where(alpha < 2, (2 + alpha) / np.maximum(2 - alpha, 1e-12), np.inf)
    assert np.all(np.asarray(margins.gain_margin) >= np.minimum(high, 1e3) * (1 - 5e-3))
    assert np.all(np.asarray(margins.gain_reduction_margin) <= (2 - alpha) / (2 + alpha) * (1 + 5e-3))
    assert np.all(np.asarray(margins.phase_margin_deg) >= np.degrees(2 * np.arctan(alpha / 2)) - 0.3)
    assert float(worst_margins(margins)["disk_margin"]) == pytest.approx(float(alpha.min()))


@pytest.mark.parametrize("cascade", [partial(gains_cascade, 0.21, 0.42, 0.273),
                                     pytest.param(partial(h2_cascade, REMUS_NOMINAL, 3.0, 8.0, DT), marks=pytest.mark.slow)],
                         ids=["rate-pd", "h2"])
def test_the_noise_fin_rate_and_deflection_are_the_simulated_rms_ones(cascade):
    """The linearised loop's RMS fin rate and fin deflection under the deployment's sensor noise (`noise_fin_rate`,
    `noise_fin`) against a long noisy run of the nominal vehicle with no limit and no command: the run's RMS applied
    fin rate and fin (about its mean) over 20,000 s (a sampling error of about 1 %) agree within 5 % (the integral
    stops at 0.9 of the Nyquist frequency, the run's first seconds settle from rest)."""
    cascade = cascade()  # built here, not at collection
    from remus_jax.scenario import DEPLOYMENT, Scenario
    from remus_jax.simulate import simulate

    scenario = Scenario(dt=DT, horizon=20_000.0, reference_depth=0.0, pitch_disturbance=0.0, depth_disturbance=0.0,
                        noise_depth=DEPLOYMENT.noise_depth, noise_pitch=DEPLOYMENT.noise_pitch,
                        noise_rate=DEPLOYMENT.noise_rate)
    run = simulate(REMUS_NOMINAL, cascade, scenario)
    simulated = np.degrees(np.sqrt(np.mean(np.asarray(run.fin_rate)[200:] ** 2)))
    margins = vehicle_margins(REMUS_NOMINAL, controller_responses(cascade, DT, margin_omega(DT)))
    assert float(margins.noise_fin_rate_deg_s) == pytest.approx(simulated, rel=0.05)
    fin = np.asarray(run.delta_s)[200:]
    assert float(margins.noise_fin_deg) == pytest.approx(np.degrees(np.std(fin)), rel=0.05)


@pytest.mark.parametrize("cascade, offset", [
    (partial(gains_cascade, 0.21, 0.42, 0.273), None),
    (partial(dynamic_cascade, (0.21, 0.42, 0.1, 1.5, 0.6, 0.2, -0.3, 0.1, 0.2), 2, DT), None),
    (partial(h2_cascade, REMUS_NOMINAL, 3.0, 8.0, DT), 0.0),
], ids=["rate-pd", "dynamic", "h2"])
def test_the_pitch_offsets_depth_error_is_the_simulated_steady_one(cascade, offset):
    """`pitch_offset_depth_m` against the nominal vehicle with its pitch-loop offset on the measurement only
    (`depth_from_pitch_output=False`), as on the 6-DOF vehicle and its linear models, flown with the deployment's
    5 deg offset alone (no command, no noise, no limit): its depth error after 600 s, to 1e-3 relative.
    The H2 depth loop's integrator leaves none (1e-12 m), and the margin, taken at the grid's lowest frequency
    (1e-3 rad/s), stays within 5 cm of it."""
    cascade = cascade()  # built here, not at collection
    from remus_jax.scenario import DEPLOYMENT, Scenario
    from remus_jax.simulate import simulate

    scenario = Scenario(dt=DT, horizon=600.0, reference_depth=0.0, pitch_disturbance=DEPLOYMENT.pitch_disturbance,
                        pitch_disturbance_time=0.0, depth_disturbance=0.0, depth_from_pitch_output=False)
    run = simulate(REMUS_NOMINAL, cascade, scenario)
    error = float(np.abs(np.asarray(run.z)[-1]))
    margins = vehicle_margins(REMUS_NOMINAL, controller_responses(cascade, DT, margin_omega(DT)))
    if offset is None:
        assert error > 0.05  # a proportional depth loop: the offset is real
        assert float(margins.pitch_offset_depth_m) == pytest.approx(error, rel=1e-3)
    else:
        assert error < 1e-12 and float(margins.pitch_offset_depth_m) < 0.05
