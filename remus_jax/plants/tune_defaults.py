"""What a tune on a plant takes unless the user gives it (`TuneDefaults`), one record per plant: the 6-DOF vehicle's
(`SIXDOF_TUNE`), a user's linear model's (`MODEL_TUNE`) and a set of models' (`SET_TUNE`); the depth-plane plant
takes the tune's own (`DEPTH_PLANE_TUNE`). A run plant carries its record (`RunPlant.tune_defaults`).
"""

from __future__ import annotations

import dataclasses

from remus_jax.scenario import GUIDANCE_RATE, GUIDANCE_RESERVE


@dataclasses.dataclass(frozen=True)
class TuneDefaults:
    """A plant's own tune defaults; None: the tune's own.

    Attributes:
        training_samples: the training fleet's size.
        max_outer, max_iterations: outer (multiplier) iterations, and inner iterations of each.
        controller: the family searched where none is named.
        goals: (goal name, bound) pairs (`tuning.goals.Goals`) set where [goals] does not give them.
        reference_rate: the depth change ramped at this rate [m/s], as a vehicle's guidance issues it.
        guidance_reserve: that ramp paced by the fin's reserve [rad] (`remus_jax.scenario.Scenario.guidance_reserve`).
        landscape_points: landscape.png's grid points per knob.
        baseline_vehicles: the held-out vehicles the published cascades are summarised on (None: all of them).
    """

    training_samples: int | None = None
    max_outer: int | None = None
    max_iterations: int | None = None
    controller: str | None = None
    goals: tuple[tuple[str, float], ...] = ()
    reference_rate: float | None = None
    guidance_reserve: float | None = None
    landscape_points: int = 15
    baseline_vehicles: int | None = None


DEPTH_PLANE_TUNE = TuneDefaults()
"""The depth-plane plant: the tune's own defaults, 15 landscape points per knob and every held-out vehicle."""

SIXDOF_TRAINING_SAMPLES = 256
"""The training fleet of a 6-DOF tune unless one is given (--samples, [tuning] training_samples): a 6-DOF
vehicle-step costs about 7 times a depth-plane one on the kernel, and its tangents, by differences in
float64, about 14 primal runs; 256 vehicles keep a default 6-DOF search to a few minutes on two cores.
The goals are checked on as many margin vehicles either way (`experiments.tune.config.MARGIN_SAMPLES` plus the
corners), and the held-out fleet stays 10,000."""
SIXDOF_MAX_OUTER = 2
"""Outer (multiplier) iterations of a 6-DOF tune unless [tuning] gives a number: where the goals cannot
all be met, each further one only raises the penalty on the same least-violating point (measured: six
took the default 6-DOF tune to 61 iterations and 9 minutes, against a 5-minute target), so two keep it
to a few minutes and still return that point."""
SIXDOF_DECAY_RATE = 0.015
"""The decay-rate floor [1/s] of a 6-DOF tune unless [goals] gives one: every mode of the linearised loop
decays with a time constant under 67 s, so a loop tuned for its margins still settles a depth change in
minutes. It stays below the vehicle's own surge mode, which decays at about 0.024 1/s whatever the fin
does (the nominal vehicle's full linearisation, `remus_jax.plants.flight_model`)."""
SIXDOF_FAMILY = "dynamic4"
"""The family a 6-DOF tune searches unless one is named: the fourth-order dynamic controller
(`remus_jax.controllers.dynamic`), which came closer to every goal than the second-order one (held-out Ms 2.35
against 2.56, PM 25.6 against 24.8 deg, 11 vehicles losing their depth under the noise against 17; docs/sixdof.md).
The paper's H2 cascade holds none of the 6-DOF margin vehicles stable at any point of its box, and the rate-PD's
static gains cannot reach the margins below."""
SIXDOF_GOALS = {"ms": 2.2, "phase_margin_deg": 27.0, "delay_margin_s": 0.2, "noise_fin_rate_deg_s": 17.0,
                "pitch_offset_depth_m": 0.5}
"""The classical goals of a 6-DOF tune unless [goals] gives them: Ms, PM and DM at what one fixed controller holds over
the paper's set on the 6-DOF vehicle's linearisations (docs/sixdof.md), not the depth plane's Ms <= 2 and PM >= 30, and
the deployment's sensor noise held near the rate-PD's RMS fin rate (15.0 deg/s at its default 6-DOF point; 15 left the
search no way to the margins but to open the depth loop): a loop tuned for its margins alone commands the fin at
40 deg/s RMS on noise, past the 30 deg/s rate limit, and moves it by 1.5 deg RMS, which the slowest vehicles, trimmed
within about 1.3 deg of the fin limit, do not have to spare (`benchmarks/results/sixdof_noise_holds.json`); and the steady
depth error the deployment's 5 deg pitch offset leaves within 0.5 m (`pitch_offset_depth_m`, half the 1 m beyond which a
run has not settled, `remus_jax.costs.SETTLE_OFFSET`). The margins at the fin improve as the depth loop opens, which the
box's floor g_z >= 0.02 rad/m does not stop on its own, since g_theta may grow: the error is (g_theta / g_z) d for the
dynamic controller, 0.14 m at the recorded default point (g_theta / g_z = 1.6 m/rad), where the goal does not bind."""
SIXDOF_MAX_ITERATIONS = 5
"""Inner iterations of each outer one in a 6-DOF tune unless [tuning] gives a number: the search starts where the goals
are already nearly met (`tuning.start.toward_the_goals`), and each 6-DOF iteration of the dynamic controller flies its
fleet with 15 tangents (5 to 50 s an iteration here, line searches included)."""
SIXDOF_BASELINE_VEHICLES = 1000
"""Held-out vehicles a 6-DOF tune summarises the published cascades on: each is a 6-DOF flight, and the published
cascades are known to tumble (docs/sixdof.md). The tuned cascade is always summarised on every one."""
SIXDOF_LANDSCAPE_POINTS = 9
"""landscape.png's grid points per knob on the 6-DOF plant, whose rollout costs about 15 times a depth-plane one."""

SIXDOF_TUNE = TuneDefaults(
    training_samples=SIXDOF_TRAINING_SAMPLES, max_outer=SIXDOF_MAX_OUTER, max_iterations=SIXDOF_MAX_ITERATIONS,
    controller=SIXDOF_FAMILY, goals=(("decay_rate_per_s", SIXDOF_DECAY_RATE), *SIXDOF_GOALS.items()),
    reference_rate=GUIDANCE_RATE, guidance_reserve=GUIDANCE_RESERVE, landscape_points=SIXDOF_LANDSCAPE_POINTS,
    baseline_vehicles=SIXDOF_BASELINE_VEHICLES)
"""The 6-DOF plant: the smaller training fleet and outer and inner iterations above, the dynamic family, its goals with
the decay-rate floor, and the depth change ramped at `GUIDANCE_RATE`, as a vehicle's guidance issues it (a bare 5 m
step asks some vehicles of the fleet for a descent past their glide envelope, `remus_jax.plants.authority`, which traps
them in a dive whatever the controller), the ramp paced by the fin's reserve (`GUIDANCE_RESERVE`): a vehicle trimmed
near its fin limit descends as fast as its fin holds with that reserve, not faster."""
MODEL_TUNE = TuneDefaults(goals=(("decay_rate_per_s", SIXDOF_DECAY_RATE),))
"""A user's linear model (`remus_jax.plants.user_model`): the decay-rate floor, which holds its loop stable where its
margins are judged (the same form as the 6-DOF's); its scenario is the depth plane's."""
SET_TUNE = TuneDefaults(training_samples=SIXDOF_TRAINING_SAMPLES, max_outer=SIXDOF_MAX_OUTER,
                        goals=(("decay_rate_per_s", SIXDOF_DECAY_RATE),))
"""A set of models (`remus_jax.plants.model_set`): the decay-rate floor, and the 6-DOF's smaller training fleet and
outer iterations: its fleet runs on the `lax.scan` path at the largest model's state size (10 with the 6-DOF
linearisation), where a 1000-vehicle search took 10 s an iteration here."""
