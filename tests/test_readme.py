"""README's and docs/'s tables against the result files they quote, so that they cannot drift: each cell
must be the recorded value rounded to the digits it shows. README.md and docs/*.md are read as one text."""

import json
import math
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = "\n".join(path.read_text() for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))])
STEPS = json.loads((ROOT / "benchmarks/results/steps/steps.json").read_text())
FLEET = json.loads((ROOT / "benchmarks/results/sixdof_fleet.json").read_text())
TUNED = json.loads((ROOT / "benchmarks/results/tuning/sixdof-h2_heave/result.json").read_text())
TUNED_PD = json.loads((ROOT / "benchmarks/results/tuning/sixdof-pd/result.json").read_text())
RESULTS = ROOT / "benchmarks/results"


def result(path: str) -> dict:
    return json.loads((RESULTS / path).read_text())
NAMES = {"H2 paper": "H2 paper", "H2 tuned (3-state)": "H2 tuned", "H2 tuned": "H2 tuned", "PD (Prestero)": "PD",
         "PD": "PD", "H2 heave, tuned on the 6-DOF fleet": "H2 heave", "H2 heave": "H2 heave",
         "PD rate, tuned on the 6-DOF fleet": "PD rate", "PD rate": "PD rate"}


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


def knobs_of(controller: dict) -> dict:
    """A recorded controller's knobs: the (name, value) pairs a result file records (`ControllerSpec.describe`)."""
    return dict(controller["knobs"])


def number(cell: str) -> float:
    match = re.search(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", cell.replace("**", ""))
    return float(match.group()) if match else math.nan


def test_the_6dof_steps_table_is_steps_json():
    table = rows("| step | controller | stable | overshoot %")
    assert len(table) == 11
    for step, name, stable, overshoot, settling, p2p, pitch, saturated in table:
        entry = STEPS["results"][step][NAMES[name]]["nonlinear"]
        assert (stable.strip("*") == "yes") == entry["stable"]
        assert number(overshoot) == pytest.approx(entry["overshoot_pct"], abs=0.051)
        assert number(saturated) == pytest.approx(entry["saturated_s"], abs=0.051)
        assert number(p2p) == pytest.approx(entry["tail_peak_to_peak_m"], rel=5e-3, abs=5e-4)
        if settling != "never":
            assert number(settling) == pytest.approx(entry["settling_s"], abs=0.051)
    heave, pd = knobs_of(STEPS["controllers"]["H2 heave"]), knobs_of(STEPS["controllers"]["PD rate"])
    assert [heave["lam"], heave["lam_bar"], heave["k_q"]] == pytest.approx(
        [TUNED["lam"], TUNED["lam_bar"], TUNED["k_q"]], rel=1e-3)
    assert [pd["Kp"], pd["tau_d"], pd["gamma"]] == pytest.approx(
        [TUNED_PD["Kp"], TUNED_PD["tau_d"], TUNED_PD["gamma"]], rel=1e-3)
    assert STEPS["reference_rate_m_s"] == 0.05 and STEPS["horizon_s"] == 400.0


def test_the_linearised_table_is_steps_json():
    table = rows("| controller | full radius")
    assert len(table) == 5
    for name, rho_full, delay_full, ms_full, rho4, delay4, ms4, rho3, delay3 in table:
        entry = STEPS["linearised"][NAMES[name]]
        assert number(rho3) == pytest.approx(entry["three_state_spectral_radius"], abs=5e-6)
        assert shown(delay3, entry["three_state_largest_delay_s"])
        for model, rho, delay, ms in (("full", rho_full, delay_full, ms_full), ("four_state", rho4, delay4, ms4)):
            assert number(rho) == pytest.approx(entry[f"{model}_spectral_radius"], abs=5e-6)
            if entry[f"{model}_spectral_radius"] < 1:
                assert shown(delay, entry[f"{model}_largest_delay_s"]) and shown(ms, entry[f"{model}_ms"])
            else:
                assert delay.startswith("none") and ms == "-"
    rate = STEPS["linearised"]["PD rate"]
    text = " ".join(README.split())
    assert f"Ms is {rate['full_ms']:.2f} on the full model against {rate['four_state_ms']:.2f} on the 4-state one" in text


def test_the_fleet_table_is_sixdof_fleet_json():
    table = rows("| step | H2 heave: stable")
    assert len(table) == 3
    for step, heave, heave_tumbled, pd, pd_tumbled, heave_bare, pd_bare in table:
        for cell, controller, command in ((heave, "H2 heave", "guided"), (pd, "PD (rate)", "guided"),
                                          (heave_bare, "H2 heave", "step"), (pd_bare, "PD (rate)", "step")):
            assert number(cell) == pytest.approx(FLEET[controller][command][step]["stable_fraction"], abs=5e-4)
        assert int(heave_tumbled) == FLEET["H2 heave"]["guided"][step]["tumbled"]
        assert int(pd_tumbled) == FLEET["PD (rate)"]["guided"][step]["tumbled"]
    assert knobs_of(FLEET["H2 heave"]["controller"])["k_q"] == pytest.approx(TUNED["k_q"], rel=1e-3)
    # The PD flown is where the default 6-DOF tune ends, in Prestero's form.
    default = result("tune_time.json")["runs"]["nonlinear cold"]["knobs"]["as_pd"]
    pd = knobs_of(FLEET["PD (rate)"]["controller"])
    assert [pd["Kp"], pd["tau_d"], pd["gamma"]] == pytest.approx([default["Kp"], default["tau_d"], default["gamma"]],
                                                                 rel=1e-3)


def test_the_glide_envelope_and_the_6dof_tunes_are_their_files():
    envelope = FLEET["glide_envelope"]
    nominal, fleet, corners = rows("| vehicles | largest steady descent")
    assert number(nominal[1]) == envelope["nominal_descent_m_s"]
    spread = envelope["fleet_descent_m_s"]
    assert fleet[1].startswith(f"{spread['min']:.3g} to {spread['max']:.3g} m/s, median {spread['p50']:.3g}; "
                               f"{envelope['fleet_below']['0.1']} below 0.1 m/s, {envelope['fleet_below']['0.2']} "
                               f"below 0.2 m/s")
    assert corners[1].startswith(f"{min(envelope['corner_descent_m_s']):.3g} to "
                                 f"{max(envelope['corner_descent_m_s']):.3g} m/s")
    assert envelope["fleet_below"]["0.05"] == 0 and envelope["corners_below_guidance"] == 2
    for name, entry in (("H2 heave", TUNED), ("PD on the pitch rate", TUNED_PD)):
        (row,) = [r for r in rows("| controller | tuned knobs") if r[0] == name]
        assert int(row[2]) == entry["iterations"] and shown(row[3], entry["wall_time_s"])
        held, train = entry["held_out"], entry["train"]
        assert row[4] == (f"{round(held['stable_fraction'] * held['n'])} of {held['n']} "
                          f"({round(train['stable_fraction'] * train['n'])} of {train['n']} training)")


def shown(cell: str, value) -> bool:
    """Whether `cell` is `value` rounded to the digits the cell shows ("-" for None)."""
    text = cell.replace("**", "").replace(",", "").strip()
    if text == "-":
        return value is None
    match = re.search(r"[-+]?\d+(\.(\d+))?", text)
    decimals = len(match.group(2) or "")
    return value is not None and abs(float(match.group()) - value) <= 0.5 * 10.0 ** -decimals * (1 + 1e-9) + 1e-12


def check_row(cells: list[str], values: list) -> None:
    for cell, value in zip(cells, values, strict=True):
        assert shown(cell, value), (cell, value)


def knobs(text: str) -> list[str]:
    return re.findall(r"=\s*([-+]?\d+(?:\.\d+)?)", text)


def g(value: float, digits: int) -> str:
    """`value` to `digits` significant figures as the README writes it: 1.85e8, not 1.85e+08."""
    return f"{value:.{digits}g}".replace("e+0", "e").replace("e+", "e")


def summary_cells(summary: dict) -> list:
    """The columns of the held-out table from a fleet summary."""
    margins = summary["margins"]
    fin = summary["peak_applied_fin_max_rad"]
    return [summary["objective"], summary["ise_mean"], summary["ise_max"], summary["holdable_stable_fraction"],
            None if fin is None else math.degrees(fin), summary["saturated_time_mean_s"],
            summary["fin_activity_mean"], margins["ms"], margins["phase_margin_deg"], margins["delay_margin_s"],
            margins["noise_to_fin_pitch"]]


def test_the_tuning_table_is_the_h2_and_pd_result_files():
    h2, pd = result("tuning/h2/result.json"), result("tuning/pd/result.json")
    sources = {"H2 tuned": (h2["held_out"], [h2["lam"], h2["lam_bar"]]),
               "H2 at the paper's": (h2["paper_values"]["held_out"], []),
               "PD tuned": (pd["held_out"], [pd["k_theta"], pd["k_q"], pd["k_z"], pd["as_pd"]["Kp"],
                                             pd["as_pd"]["tau_d"], pd["as_pd"]["gamma"]]),
               "PD at Prestero's gains, rate": (pd["paper_values"]["held_out"], []),
               "PD at Prestero's gains, error": (h2["baseline_pd"]["held_out"], [])}
    table = rows("| held-out, 10,000 vehicles | objective")
    assert len(table) == len(sources)
    for cells in table:
        [(summary, values)] = [entry for name, entry in sources.items() if cells[0].startswith(name)]
        assert summary["n"] == 10_000
        check_row(knobs(cells[0].split(":")[-1]) if values else [], values)
        check_row(cells[1:-1], summary_cells(summary))
        pitch, depth = cells[-1].split("/")
        check_row([pitch, depth], [summary["robust"]["pitch_max_T_Delta"], summary["robust"]["depth_max_T_Delta"]])


def test_the_hard_goals_table_is_the_h2_constraints():
    goals = {row["name"]: row for row in result("tuning/h2/result.json")["constraints"]["goals"]}
    table = rows("| goal | bound | train (enforced)")
    assert [cells[0] for cells in table] == list(goals)
    for name, bound, train, held_out, met in table:
        row = goals[name]
        check_row([bound, train, held_out], [row["bound"], row["train"], row["held_out"]])
        assert (met == "yes") == row["met"]


@pytest.mark.parametrize("controller", ["h2", "pd"])
def test_the_decision_report_tables_are_the_report_files(controller):
    report = result(f"tuning/{controller}/result.json")["report"]["table"]
    recorded = [line.split() for line in report.splitlines()[2:6]]
    # The README's table for this controller follows the mention of its report.md.
    lines = README.splitlines()
    at = next(i for i, line in enumerate(lines) if f"tuning/{controller}/report.md" in line)
    header = next(i for i in range(at, len(lines)) if lines[i].startswith("| vehicle | step"))
    table = [[c.strip() for c in line.strip("|").split("|")] for line in lines[header + 2:header + 6]]
    for cells, words in zip(table, recorded, strict=True):
        assert words[-7:-5] == cells[1].split() and " ".join(words[:-7]) == cells[0]
        check_row(cells[2:], [float(w) for w in words[-5:]])


def test_the_front_tables_are_the_front_files():
    table = rows("| controller | Ms goal | feasible | knobs")
    for controller in ("H2", "PD"):
        front = result(f"tuning/front-{controller.lower()}/front.json")
        mine = [cells for cells in table if cells[0] == controller]
        levels, references = mine[:len(front["rows"])], mine[len(front["rows"]):]
        assert len(references) == len(front["references"])
        for cells, row in zip(levels, front["rows"], strict=True):
            assert shown(cells[1], row["ms_bound"]) and (cells[2] == "yes") == row["feasible"]
            check_row(knobs(cells[3]), [float(v) for v in knobs(row["knobs"])])
            check_row(cells[4:], [row[f"held_out_{key}"] for key in (
                "ms", "ise_mean", "fin_activity_mean", "noise_to_fin_pitch", "phase_margin_deg", "delay_margin_s")])
        for cells, row in zip(references, front["references"], strict=True):
            check_row(cells[4:8], [row[f"held_out_{key}"] for key in (
                "ms", "ise_mean", "fin_activity_mean", "noise_to_fin_pitch")])


def test_the_search_comparison_table_is_tuner_comparison_json():
    recorded = result("tuner_comparison.json")
    for cells, key in zip(rows("| search | lambda | lambda-bar"), ("gradient", "paper_grid"), strict=True):
        entry = recorded[key]
        check_row(cells[1:], [entry["lam"], entry["lam_bar"], entry["vehicle_simulations"], entry["objective_train"],
                              entry["objective_held_out"], entry["wall_time_s"]])


def test_the_paper_scenario_authority_numbers_are_paper_authority_json():
    authority = result("tuning/paper_authority.json")
    text = " ".join(README.split())
    assert (f"13.6 deg for {authority['unholdable']} of them ({100 * authority['fraction']:.2f}%), up to "
            f"{authority['steady_fin_max_deg']:.1f} deg") in text


def benchmark(name: str) -> list[str]:
    [cells] = [cells for cells in rows("| benchmark (2-core") if cells[0].startswith(name)]
    return cells


def test_the_benchmark_table_is_the_benchmark_files():
    single = result("single_vehicle.json")["h2"]
    assert shown(benchmark("one vehicle")[2], single["run_median_s"])
    assert shown(benchmark("compile of the same")[2], single["compile_s"])
    fleet = result("fleet_throughput.json")
    assert fleet["remus-jax"]["engine"] == "native" and fleet["remus-jax-scan"]["engine"] == "scan"
    assert g(fleet["remus-jax"]["vehicle_steps_per_s"], 3) == benchmark("fleet, N = 10,000")[2]
    scan_row = benchmark("the same on the `lax.scan` path")[2]
    assert scan_row.startswith(g(fleet["remus-jax-scan"]["vehicle_steps_per_s"], 3))
    assert f"{fleet['native_over_scan']:.1f}x faster" in scan_row
    numpy_row = benchmark("the same, numpy")[2]
    assert numpy_row.startswith(g(fleet["numpy"]["vehicle_steps_per_s"], 3))
    assert f"remus-jax {fleet['speedup_vs_numpy']:.1f}x; the scan path {fleet['scan_speedup_vs_numpy']:.1f}x" in numpy_row
    assert f"{fleet['speedup_vs_python_control']:.0f}x" in benchmark("the same, python-control")[2]
    assert shown(benchmark("peak memory")[2], fleet["remus-jax"]["peak_rss_mb"])
    big, row = result("batch_1m.json"), benchmark("fleet, N = 1,000,000")[2]
    for run in (big["after"], big["before"]):
        summary = run["summary"]
        simulated = summary["n"] * 26_000 / summary["vehicle_steps_per_s"]
        for text in (f"{summary['wall_time_s']:.1f} s", g(summary["vehicle_steps_per_s"], 3), f"({simulated:.1f} s)",
                     f"{summary['wall_time_s'] - simulated:.1f} s outside it", f"{run['max_rss_mb']:.0f} MB"):
            assert text in row, text
    gradient = result("gradient_cost.json")["horizon_1300s"]
    assert benchmark("tuning gradient")[2].startswith(f"{gradient['gradient_over_primal']:.1f}x on the native kernel")
    scan_gradient = result("gradient_cost.json")["scan_horizon_1300s"]
    assert f"in the same run {scan_gradient['gradient_over_primal']:.1f}x" in benchmark("tuning gradient")[2]
    per_tangent = (gradient["gradient_over_primal"] - 1) / 2
    text = " ".join(README.split())
    assert f"a tangent costs about {per_tangent:.1f} primal" in text
    assert f"the gradient of 2 knobs is {gradient['gradient_over_primal']:.1f}x" in text
    alone = result("gradient_cost.json")["fleet_only_horizon_1300s"]
    operations = result("gradient_cost.json")["operations_per_vehicle_step"]
    assert (f"{alone['directions_1_over_primal']:.1f}x for one knob's tangent, "
            f"{alone['directions_2_over_primal']:.1f}x for both") in benchmark("tuning gradient")[2]
    assert (f"does {operations['directions_1']:.0f} and {operations['directions_2']:.0f} operations per vehicle-step "
            f"for 1 and 2 knobs against the primal's {operations['directions_0']:.0f} "
            f"({operations['two_directions_over_primal']:.1f}x)") in benchmark("tuning gradient")[2]
    sixdof = result("nonlinear_throughput.json")
    row = benchmark("nonlinear 6-DOF fleet")[2]
    assert sixdof["engine"] == "native" and row.startswith(g(sixdof["vehicle_steps_per_s"], 3) + " on the native")
    assert (f"the `lax.scan` path gives {g(sixdof['scan']['vehicle_steps_per_s'], 3)} (the kernel is "
            f"{sixdof['default_over_scan']:.1f}x faster)") in row
    assert f"against {g(sixdof['without_shared_constants']['vehicle_steps_per_s'], 2)}" in row
    assert f"{sixdof['peak_rss_mb']:.0f} MB" in row and f"takes {sixdof['trim_s']:.1f} s" in row
    rerun = result("rerun_overhead.json")
    assert f"+{rerun['overhead_pct']:.1f}%" in benchmark("rerun recording")[2]
    times = result("tune_time.json")["runs"]
    row = benchmark("`remus-jax tune`, defaults")[2]
    cold, warm = times["linear cold"], times["linear warm"]
    assert (f"cold {cold['process_wall_s']:.1f} s ({cold['stages']['compiled']} of {cold['stages']['xla_programs']} XLA "
            f"programs compiled), warm {warm['process_wall_s']:.1f} s") in row
    assert ("**not met**" in row) == (cold["process_wall_s"] > 30 or warm["process_wall_s"] > 12)
    cold, warm = times["nonlinear cold"], times["nonlinear warm"]
    row = benchmark("`remus-jax tune --plant nonlinear --controller pd`, defaults")[2]
    assert f"cold {cold['process_wall_s']:.0f} s, warm {warm['process_wall_s']:.0f} s" in row
    assert ("**not met**" in row) == (cold["process_wall_s"] > 300)


def test_the_6dof_tune_paragraphs_are_their_result_files():
    heave, pd = result("tuning/sixdof-h2_heave/result.json"), result("tuning/sixdof-pd/result.json")
    noisy = result("tuning/sixdof-h2_heave-noisy/result.json")
    text = " ".join(README.split())
    assert f"refined sweep ({pd['start']['stable_points']} of {pd['start']['points']} points stable" in text
    (h2_row,) = [r for r in rows("| controller | tuned knobs") if r[0] == "H2 heave"]
    (pd_row,) = [r for r in rows("| controller | tuned knobs") if r[0].startswith("PD")]
    assert h2_row[1] == f"lambda = {heave['lam']:.4g}, lambda-bar = {heave['lam_bar']:.4g}, k_q = {heave['k_q']:.3f}"
    assert pd_row[1] == f"Kp = {pd['Kp']:.4g}, tau_d = {pd['tau_d']:.4g}, gamma = {pd['gamma']:.3f}"
    nominal = {name: entry["report"]["vehicles"]["nominal"]["margins"]["ms"] for name, entry in (("h2", heave), ("pd", pd))}
    assert f"tuned loops have Ms = {nominal['h2']:.2f} (H2) and {nominal['pd']:.2f} (PD)" in text
    assert (f"{heave['train']['margins']['ms']:.0f} training and {heave['held_out']['margins']['ms']:.0f} held-out "
            f"for the H2, {pd['train']['margins']['ms']:.0f} and {pd['held_out']['margins']['ms']:.0f} for the PD") in text
    held = noisy["held_out"]
    assert (f"ends at ({noisy['lam']:.4g}, {noisy['lam_bar']:.4g}, {noisy['k_q']:.4g}) with "
            f"{round(held['stable_fraction'] * held['n'])} of {held['n']} held-out vehicles settling") in text
    ms = result("tuning/sixdof-h2_heave-ms/result.json")
    (goal,) = [g for g in ms["constraints"]["goals"] if g["name"] == "ms"]
    assert not ms["feasible"] and ms["train"]["stable_fraction"] == 0
    assert (f"ends after {ms['iterations']} iterations in {ms['wall_time_s']:.1f} s with no point that meets it: the "
            f"least-violating point, ({ms['lam']:.4g}, {ms['lam_bar']:.4g}, {ms['k_q']:.4g}), has a worst training Ms of "
            f"{goal['train']:.2f}, and none of the {ms['train']['n']} training vehicles settles") in text
    guided = [FLEET[name]["guided"][step] for name in ("H2 heave", "PD (rate)") for step in ("1 m", "5 m", "10 m")]
    assert all(entry["unstable"] == entry["tumbled"] == 0 for entry in guided)
    assert "both tuned controllers settle all 3000 runs" in text and FLEET["horizon_s"] == 1200.0
    worst = FLEET["PD (rate)"]["guided"]["1 m"]["worst_vehicle"]
    nominal = result("steps/default-tunes/steps.json")["results"]["1 m"]["PD rate"]["nonlinear"]
    assert (f"overshoots by {worst['overshoot_pct']:.0f} % and settles in {worst['settling_s']:.0f} s, where the "
            f"nominal vehicle overshoots by {nominal['overshoot_pct']:.0f} %") in text
    tumbles = [FLEET["H2 heave"]["step"][step]["tumbled"] for step in ("1 m", "5 m", "10 m")]
    assert f"As bare steps, {min(tumbles)} to {max(tumbles)} of the tuned H2's vehicles tumble" in text
    pd_tumbles = {FLEET["PD (rate)"]["step"][step]["tumbled"] for step in ("5 m", "10 m")}
    assert f"and {pd_tumbles.pop()} of the PD's do on 5 and 10 m" in text and not pd_tumbles


def test_the_roofline_row_is_roofline_json():
    roofline = result("roofline.json")
    row = benchmark("fraction of the machine's limit")[2]
    linear, native, sixdof = roofline["linear_h2"], roofline["linear_h2_native"], roofline["sixdof_h2"]
    assert (f"linear fleet: {linear['flops_per_vehicle_step']:.0f} operations per vehicle-step at "
            f"{g(linear['vehicle_steps_per_s'], 3)} vehicle-steps/s, {100 * linear['fraction_of_limit']:.1f}% of "
            f"{g(roofline['achievable_flops_per_s'], 3)} flop/s on the scan path") in row
    assert (f"native kernel: the same {native['flops_per_vehicle_step']:.0f} at {g(native['vehicle_steps_per_s'], 3)}, "
            f"{100 * native['fraction_of_limit']:.1f}% of {g(roofline['native_flops_per_s'], 3)} flop/s") in row
    assert (f"6-DOF fleet: {sixdof['flops_per_vehicle_step']:.0f} at {g(sixdof['vehicle_steps_per_s'], 3)}, "
            f"{100 * sixdof['fraction_of_limit']:.1f}%") in row
    sixdof_native = roofline["sixdof_h2_native"]
    assert (f"its native kernel: the same {sixdof_native['flops_per_vehicle_step']:.0f} at "
            f"{g(sixdof_native['vehicle_steps_per_s'], 3)}, {100 * sixdof_native['fraction_of_limit']:.1f}%") in row
    assert linear["engine"] == sixdof["engine"] == "scan" and native["engine"] == sixdof_native["engine"] == "native"


def test_the_tune_times_are_tune_time_json():
    runs = result("tune_time.json")["runs"]
    text = " ".join(README.split())
    for plant, name in (("linear", "the default tune"), ("nonlinear", "the rate-PD's 6-DOF tune")):
        cold, warm = runs[f"{plant} cold"], runs[f"{plant} warm"]
        assert cold["cpu"]["model"] == warm["cpu"]["model"]
        expected = (f"{name} took {cold['process_wall_s']:.0f} s cold and {warm['process_wall_s']:.0f} s warm "
                    f"({cold['cpu']['model']}, {cold['cpu']['cores']} cores, {cold['cpu']['widest_simd']})")
        assert expected in text, expected


def test_the_6dof_shortfall_row_is_the_default_6dof_tune():
    run = result("tuning/sixdof-dynamic/result.json")
    goals = {goal["name"]: goal for goal in run["constraints"]["goals"]}
    pd = {goal["name"]: goal for goal in result("tune_time.json")["runs"]["nonlinear cold"]["goals"]}
    pd_lost = result("tune_time.json")["runs"]["nonlinear cold"]["held_out"]["losing_depth"]["count"]
    (row,) = [r for r in rows("| question | answer") if r[0] == "What does the 6-DOF tune not achieve?"]
    assert run["controller"] == "dynamic4" and not run["feasible"] and not goals["ms"]["met"]
    lost = goals["vehicles losing their depth under noise"]["held_out"]
    assert (f"its worst held-out Ms is {goals['ms']['held_out']:.2f} and PM {goals['phase_margin_deg']['held_out']:.1f} "
            f"deg, where the rate-PD's (`--controller pd`) are {pd['ms']['held_out']:.2f} and "
            f"{pd['phase_margin_deg']['held_out']:.1f} deg, and {lost} of 10,000 held-out vehicles lose their depth "
            f"under the noise, against the rate-PD's {pd_lost}") in row[1]


def test_the_structure_probe_paragraph_is_its_result_file():
    probe = result("sixdof_structure_probe.json")
    nominal, fleet = probe["nominal"], probe["fleet"]
    best, worst = nominal["best"][0], fleet["best"][0]
    text = " ".join(README.split())
    assert (f"Ms {best['ms']:.2f}, PM {best['phase_margin_deg']:.1f} deg and DM {best['delay_margin_s']:.2f} s at "
            f"k_theta = {best['k_theta']:.2f}; over {fleet['vehicles']} vehicles of the fleet the best worst-case Ms is "
            f"{worst['ms']:.2f}, at k_theta = {worst['k_theta']:.2f}") in text
    assert f"{nominal['meeting_goals']} and {fleet['meeting_goals']} grid points meet all four goals" in text


def test_the_default_tunes_steps_table_is_their_steps_json():
    steps = result("steps/default-tunes/steps.json")
    table = rows("| step | default tune | stable")
    assert len(table) == 6
    for step, name, stable, overshoot, settling, p2p, pitch, saturated in table:
        entry = steps["results"][step][name]["nonlinear"]
        assert (stable == "yes") == entry["stable"]
        assert number(overshoot) == pytest.approx(entry["overshoot_pct"], abs=0.051)
        if entry["settling_s"] is None:
            assert settling == "never"
        else:
            assert number(settling) == pytest.approx(entry["settling_s"], abs=0.051)
        assert number(p2p) == pytest.approx(entry["tail_peak_to_peak_m"], rel=5e-3)
        assert number(pitch) == pytest.approx(entry["peak_pitch_deg"], abs=0.051)
        assert number(saturated) == pytest.approx(entry["saturated_s"], abs=0.051)
    # The points flown are where the default tunes end.
    runs = result("tune_time.json")["runs"]
    pd, heave = runs["nonlinear cold"]["knobs"]["as_pd"], runs["nonlinear h2_heave cold"]["knobs"]
    assert [value for _, value in steps["controllers"]["PD rate"]["knobs"]] == pytest.approx(
        [pd["Kp"], pd["tau_d"], pd["gamma"]], rel=1e-3)
    assert [value for _, value in steps["controllers"]["H2 heave"]["knobs"]] == pytest.approx(
        [heave["lam"], heave["lam_bar"], heave["k_q"]], rel=1e-3)


def table_of_rows(name: str, header: str) -> tuple[dict, list]:
    """A result file's record and its "rows" paired with the table under `header`, one table row each."""
    record, table = result(name), rows(header)
    assert len(table) == len(record["rows"])
    return record, list(zip(table, record["rows"]))


def default_pd_gains() -> dict:
    """The loop gains where the default 6-DOF PD tune ends (tune_time.json), which the 6-DOF benchmarks fly."""
    knobs = result("tune_time.json")["runs"]["nonlinear cold"]["knobs"]
    return {name: knobs[name] for name in ("k_theta", "k_q", "k_z")}


def test_the_rate_filter_table_is_rate_filter_json():
    record, pairs = table_of_rows("rate_filter.json", "| rate filter T_f s | nominal Ms")
    for cells, row in pairs:
        margins = row["nominal_margins"]
        assert number(cells[0]) == row["rate_filter_s"]
        assert number(cells[1]) == pytest.approx(margins["ms"], abs=0.0051)
        assert number(cells[2]) == pytest.approx(margins["phase_margin_deg"], abs=0.051)
        assert cells[4] == f"{row['settle_noise_free']} of {record['vehicles']}"
        assert number(cells[7]) == pytest.approx(row["fin_rate_rms_deg_s_p50"], abs=0.051)
        assert int(cells[8]) == len(row["lose_depth_under_noise"])
    assert record["point"] == default_pd_gains()


def test_the_default_6dof_tune_paragraphs_are_tune_time_json():
    runs = result("tune_time.json")["runs"]
    text = " ".join(README.split())
    pd, heave = runs["nonlinear cold"], runs["nonlinear h2_heave cold"]
    goals = {goal["name"]: goal for goal in heave["goals"]}
    assert (f"({heave['knobs']['lam']:.3f}, {heave['knobs']['lam_bar']:.2f}, {heave['knobs']['k_q']:.4f}), has a worst "
            f"held-out Ms of {goals['ms']['held_out']:.2f}, PM {goals['phase_margin_deg']['held_out']:.1f} deg, DM "
            f"{goals['delay_margin_s']['held_out']:.2f} s and a slowest decay of {goals['decay_rate_per_s']['held_out']:.4f}"
            ) in text
    assert f"{goals['holdable vehicles that do not settle']['held_out']} of 10,000 held-out vehicles do not settle" in text
    assert f"It took {heave['process_wall_s']:.0f} s cold and exits with status {heave['exit_status']}" in text
    goals = {goal["name"]: goal for goal in pd["goals"]}
    assert (f"with worst held-out Ms {goals['ms']['held_out']:.2f}, PM {goals['phase_margin_deg']['held_out']:.1f} deg "
            f"and DM {goals['delay_margin_s']['held_out']:.2f} s") in text
    assert f"It took {pd['process_wall_s']:.0f} s cold" in text
    assert (f"0 of 10,000 held-out vehicles that do not settle (judged on the noise-free run), of which "
            f"{pd['held_out']['losing_depth']['count']} loses its depth under the deployment noise") in text
    assert f"of those that do, {heave['held_out']['losing_depth']['count']} loses its depth under the noise" in text


def test_the_guidance_rate_table_is_guidance_rate_json():
    record, pairs = table_of_rows("guidance_rate.json", "| guidance rate m/s | pace | not holdable")
    for cells, row in pairs:
        reserve = row["guidance_reserve_deg"]
        assert number(cells[0]) == row["reference_rate_m_s"]
        assert cells[1] == ("fixed" if reserve is None else f"within {reserve:g} deg of the limit")
        assert [int(cell) for cell in cells[2:5]] == [row["not_holdable"], row["holdable_not_settling_noise_free"],
                                                     row["holdable_losing_depth_under_noise"]]
        assert number(cells[5]) == pytest.approx(row["holdable_depth_band_m"]["p50"], abs=0.00051)
        assert number(cells[6]) == pytest.approx(row["holdable_depth_band_m"]["p95"], abs=0.00051)
        speed, fin = row["failing_speed_m_s"], row["failing_trim_fin_deg"]
        assert cells[7] == ("-" if speed is None else f"{speed['min']:.3f} to {speed['max']:.3f}")
        assert cells[8] == ("-" if fin is None else f"{fin['min']:.2f} to {fin['max']:.2f}")
    fixed, paced = record["rows"][0], record["rows"][-1]
    text = " ".join(README.split())
    assert (f"{fixed['holdable_not_settling_noise_free']} holdable vehicles do not settle noise-free and "
            f"{fixed['holdable_losing_depth_under_noise']} lose their depth under the noise") in text
    assert (f"paced, {paced['not_holdable']} are not holdable, {paced['holdable_not_settling_noise_free']} do not "
            f"settle noise-free and {paced['holdable_losing_depth_under_noise']} lose their depth under the noise") in text
    failing = paced["not_holdable"] + paced["holdable_not_settling_noise_free"] + paced["holdable_losing_depth_under_noise"]
    assert f"holds all but {failing} of {record['vehicles']:,} held-out vehicles under the deployment noise" in text
    assert (f"for the default rate-PD, {failing} held-out vehicle in {record['vehicles']:,}, trimmed within "
            f"{record['fin_limit_deg'] - paced['failing_trim_fin_deg']['min']:.1f} deg of the fin limit") in text
    reach = paced["reach_s"]
    assert (f"slows {reach['slowed']} of them, trimmed at {reach['slowed_trim_fin_deg']['min']:.1f} to "
            f"{reach['slowed_trim_fin_deg']['max']:.1f} deg; they reach 5 m in {reach['slowed_s']['p50']:.0f} s "
            f"(median), {reach['slowed_s']['p95']:.0f} s (p95) and at most {reach['slowed_s']['max']:.0f} s") in text
    assert record["point"] == default_pd_gains()


def test_the_stiffer_points_table_and_the_lost_vehicle_are_guidance_rate_json():
    record = result("guidance_rate.json")
    points, table = record["points_paced"], rows("| (k_theta, k_q, k_z) | worst Ms")
    assert len(table) == len(points) and points[0] == {**points[0], **default_pd_gains()}
    for cells, point in zip(table, points):
        assert cells[0] == f"({point['k_theta']:.4g}, {point['k_q']:.4g}, {point['k_z']:.4g})"
        assert number(cells[1]) == pytest.approx(point["worst_ms"], abs=0.0051)
        assert number(cells[2]) == pytest.approx(point["worst_phase_margin_deg"], abs=0.051)
        assert number(cells[3]) == pytest.approx(point["worst_delay_margin_s"], abs=0.00051)
        assert [int(cells[4]), int(cells[5])] == [point["holdable_not_settling_noise_free"],
                                                  point["holdable_losing_depth_under_noise"]]
    # The default point's margins are the default tune's held-out goals.
    goals = {goal["name"]: goal["held_out"] for goal in result("tune_time.json")["runs"]["nonlinear cold"]["goals"]}
    assert points[0]["worst_ms"] == pytest.approx(goals["ms"], rel=1e-4)
    assert all(point["holdable_losing_depth_under_noise"] == 0 for point in points[1:])
    text = " ".join(README.split())
    assert f"stiffer gains hold it, at a worst held-out Ms of {points[1]['worst_ms']:.2f}" in text
    (lost,) = record["rows"][-1]["lost_under_noise"]
    assert min(lost["band_m_no_pitch_offset"], lost["band_m_no_depth_offset"]) > 1.0
    assert f"holds a {lost['band_m_no_offsets']:.3f} m band under the noise without them" in text
    tried = [lost[key] for key in lost if key.startswith(("band_m_reserve", "band_m_rate_filter"))]
    assert len(tried) == 5 and min(tried) > 1.0
    assert f"its band under the noise is still {min(tried):.2f} to {max(tried):.2f} m" in text


def test_the_heave_velocity_table_is_its_probe_file():
    record, pairs = table_of_rows("heave_velocity_probe.json", "| c rad/m | k_w rad per m/s")
    for cells, row in pairs:
        knobs = row["knobs"]
        assert number(cells[0]) == row["ratio_rad_per_m"]
        assert number(cells[1]) == pytest.approx(row["k_w_rad_per_m_s"], abs=5e-4)
        assert cells[2] == f"({knobs['k_theta']:.4f}, {knobs['k_q']:.3f}, {knobs['k_z']:.4f})"
        for cell, name, tolerance in ((cells[3], "largest_violation", 5e-4), (cells[4], "ms", 5e-3),
                                      (cells[5], "phase_margin_deg", 0.05), (cells[6], "delay_margin_s", 5e-3),
                                      (cells[7], "decay_rate_per_s", 5e-5)):
            assert number(cell) == pytest.approx(row[name], abs=tolerance * 1.01), name
    assert record["start"] == pytest.approx(default_pd_gains())


def test_the_dynamic_controllers_6dof_goals_table_is_its_result():
    table = rows("| goal | bound | order 4, train | order 4, held-out | order 2, held-out |")
    goals = {row["name"]: row for row in result("tuning/sixdof-dynamic/result.json")["constraints"]["goals"]}
    second = {row["name"]: row for row in result("tuning/sixdof-dynamic2/result.json")["constraints"]["goals"]}
    names = {"Ms": "ms", "phase margin": "phase_margin_deg", "delay margin": "delay_margin_s",
             "noise's RMS fin rate": "noise_fin_rate_deg_s", "decay rate": "decay_rate_per_s",
             "holdable vehicles that do not settle, noise-free": "holdable vehicles that do not settle",
             "vehicles that lose their depth under the noise": "vehicles losing their depth under noise"}
    assert len(table) == len(names)
    for goal, bound, train, held, held_second, _ in table:
        row = goals[names[goal]]
        assert number(bound) == pytest.approx(row["bound"]) == second[names[goal]]["bound"]
        for cell, value in ((train, row["train"]), (held, row["held_out"]),
                            (held_second, second[names[goal]]["held_out"])):
            digits = len(cell.split(".")[1]) if "." in cell else 0
            assert number(cell) == pytest.approx(value, abs=0.51 * 10 ** -digits)


def test_the_dynamic_controllers_fleet_table_is_sixdof_fleet_json():
    table = rows("| change | guided: settle | tumbled | worst vehicle's overshoot |")
    entry = FLEET["dynamic4 (tuned)"]
    assert len(table) == 3
    for change, settle, tumbled, overshoot, band, rate, bare in table:
        guided, noisy, step = (entry[command][change] for command in ("guided", "noisy", "step"))
        assert number(settle) == round(guided["stable_fraction"] * guided["n"]) and int(tumbled) == guided["tumbled"]
        assert number(overshoot) == pytest.approx(guided["worst_vehicle"]["overshoot_pct"], abs=0.51)
        p95, top = (float(part.strip(" m")) for part in band.split("/"))
        assert (p95, top) == pytest.approx((noisy["tail_peak_to_peak_m"]["p95"], noisy["tail_peak_to_peak_m"]["max"]),
                                           abs=5e-4)
        assert number(rate) == pytest.approx(noisy["fin_rate_rms_deg_s"]["max"], abs=0.051)
        settled, tumbles = (int(part) for part in bare.split(","))
        assert settled == round(step["stable_fraction"] * step["n"]) and tumbles == step["tumbled"]


def test_the_noise_holds_figures_are_sixdof_noise_holds_json():
    points = result("sixdof_noise_holds.json")["points"]
    tuned = points["benchmarks/results/tuning/sixdof-dynamic/result.json"]["variants"]
    alone = points["benchmarks/results/sixdof-margins-only/dynamic4/point.json"]["variants"]
    slow = "U < 0.92 of nominal"
    text = " ".join(README.split())
    assert (f"and {alone['as tuned']['margin_plants']['noise_fin_deg']:.1f} deg RMS of fin, which lost "
            f"{alone['as tuned'][slow]['lost']} of {alone['as tuned'][slow]['n']} slow vehicles' depth against the "
            f"default point's {tuned['as tuned'][slow]['lost']}") in text
    assert (f"loses {alone['filter held while the fin falls short']['first 1000']['lost']} of them with its filter "
            f"held, and {alone['as tuned']['first 1000']['lost']} without") in text
    assert (f"(g_z x 1.2: {tuned['g_z x 1.2'][slow]['lost']} of the {tuned['g_z x 1.2'][slow]['n']} slow ones lost "
            f"instead of {tuned['as tuned'][slow]['lost']}), at a worst Ms of "
            f"{tuned['g_z x 1.2']['margin_plants']['ms']:.2f}") in text
    assert (f"by {alone['as tuned']['margin_plants']['noise_fin_deg']:.2f} deg RMS (`noise_fin_deg`, the worst margin "
            f"plant), against {tuned['as tuned']['margin_plants']['noise_fin_deg']:.2f} deg") in text
    assert (f"the margins-only point loses {alone['as tuned'][slow]['lost']} under the noise and the default tune's "
            f"point {tuned['as tuned'][slow]['lost']}") in text


def test_the_noise_front_table_is_sixdof_noise_front_json():
    front = result("sixdof_noise_front.json")
    table = rows("| noise bound | worst Ms | worst PM | worst DM |")
    recorded = [front["start"]["worst"]] + [entry["worst"] for entry in front["front"]]
    for cells, worst in zip(table, recorded):
        assert number(cells[1]) == pytest.approx(worst["ms"], abs=5e-3)
        assert number(cells[2]) == pytest.approx(worst["phase_margin_deg"], abs=0.05)
        assert number(cells[3]) == pytest.approx(worst["delay_margin_s"], abs=5e-4)
        assert number(cells[4]) == pytest.approx(worst["noise_fin_deg"], abs=5e-3)
    assert [number(cells[0]) for cells in table[1:3]] == [entry["noise_bound_deg_s"] for entry in front["front"]]
    alone = result("sixdof_noise_holds.json")["points"]["benchmarks/results/sixdof-margins-only/dynamic4/point.json"]
    worst = alone["variants"]["as tuned"]["margin_plants"]
    cells = table[3]
    assert f"{worst['noise_fin_rate_deg_s']:.1f} deg/s" in cells[0] and number(cells[1]) == pytest.approx(worst["ms"], abs=5e-3)
    assert number(cells[2]) == pytest.approx(worst["phase_margin_deg"], abs=0.05)
    assert number(cells[4]) == pytest.approx(worst["noise_fin_deg"], abs=5e-3)
