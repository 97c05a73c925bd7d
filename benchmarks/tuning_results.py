"""The tuning results README quotes: default H2 and PD tunes, their Ms fronts, the paper scenario's fin authority.

    python benchmarks/tuning_results.py [--skip-front] [--sixdof | --sixdof-only]

Runs, each in a fresh process on the idle machine (the H2 tune with the compilation
cache off, so its wall time is a cold start):
- `remus-jax tune` (defaults: deployment scenario, H2) into benchmarks/results/tuning/h2;
- `remus-jax tune --controller pd` into .../pd;
- `remus-jax tune --front` for H2 and PD into .../front-h2 and .../front-pd (held-out 2000 vehicles per level);
with `--sixdof`, the heave-aware H2 tuned on the 6-DOF fleet (`benchmarks/sixdof_tune.toml`: 64 training and
256 held-out vehicles, margin goals off, no measurement noise) into .../sixdof-h2_heave, the same with the noise
(`sixdof_tune_noisy.toml`) into .../sixdof-h2_heave-noisy, Prestero's PD (rate derivative) tuned on the same
fleet into .../sixdof-pd, the heave-aware H2 with the Ms goal on (`sixdof_tune_ms.toml`) into
.../sixdof-h2_heave-ms, then `benchmarks/sixdof_fleet.py` at the first's values and the default 6-DOF tune's PD
(`tune_time.json`);
`remus-jax steps` (the recorded 6-DOF tunes' values as --heave and --rate-pd, where there are
some) into benchmarks/results/steps; and writes .../paper_authority.json: how many of 10,000
vehicles of the paper's uncertainty set no controller can hold at depth in the paper's scenario
with the 13.6 deg fin. `--sixdof-only` runs the 6-DOF part, the fleets and the steps alone.
Checkpoint files and recordings are removed; result.json, report.md and the figures stay.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent / "results" / "tuning"
SIXDOF_CONFIG = Path(__file__).resolve().with_name("sixdof_tune.toml")


def run(arguments: list[str], out: Path, *, cache: bool = True) -> float:
    env = dict(os.environ)
    if not cache:
        env["REMUS_JAX_CACHE"] = ""
    started = time.perf_counter()
    # --overwrite: each run replaces the recorded one in its folder.
    subprocess.run([sys.executable, "-m", "experiments.cli", "tune", "--out", str(out), "--rerun", "off", "--overwrite",
                    *arguments], check=False, env=env)
    for path in list(out.rglob("checkpoint*")) + list(out.rglob("*.rrd")):
        path.unlink()
    return time.perf_counter() - started


def steps(out: Path) -> None:
    """`remus-jax steps` with its defaults and the recorded 6-DOF tunes' values (`sixdof_values`) into `out`."""
    heave, pd = sixdof_values("sixdof-h2_heave"), sixdof_values("sixdof-pd")
    subprocess.run([sys.executable, "-m", "experiments.cli", "steps", "--out", str(out), "--rerun", "off", "--overwrite",
                    *(["--heave", *heave] if heave else []), *(["--rate-pd", *pd] if pd else [])], check=False)


def sixdof_values(folder: str) -> list[str]:
    """A recorded 6-DOF tune's knobs as the command line takes them: (lam, lam_bar, k_q) of
    sixdof-h2_heave, (Kp, tau_d, gamma) of sixdof-pd (a PD tuned by its loop gains gives its
    `as_pd` form); empty when it has not been tuned."""
    path = ROOT / folder / "result.json"
    if not path.exists():
        return []
    result = json.loads(path.read_text())
    return pd_values(result.get("as_pd") or result) if "lam" not in result else [
        f"{result[name]:.4g}" for name in ("lam", "lam_bar", "k_q")]


def pd_values(knobs: dict) -> list[str]:
    """(Kp, tau_d, gamma) as the command line takes them."""
    return [f"{knobs[name]:.4g}" for name in ("Kp", "tau_d", "gamma")]


def default_sixdof_pd() -> list[str]:
    """Where the default 6-DOF tune ends (`benchmarks/results/tune_time.json`), in Prestero's form: the PD
    the 1000-vehicle fleet flies; the recorded sixdof-pd tune's where that file has none."""
    path = ROOT.parent / "tune_time.json"
    knobs = json.loads(path.read_text())["runs"].get("nonlinear cold", {}).get("knobs", {}) if path.exists() else {}
    return pd_values(knobs["as_pd"]) if knobs.get("as_pd") else sixdof_values("sixdof-pd")


def paper_authority() -> dict:
    """The paper's scenario with the 13.6 deg fin, over its held-out fleet of 10,000 vehicles."""
    from experiments.tune.fleet import authority_report, sample_fleet
    from experiments.tune.config import scenario_base

    config = scenario_base("paper")
    return authority_report(config, sample_fleet(config, config.held_out_seed, config.held_out_samples))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-front", action="store_true", help="only the two point tunes and the authority count")
    parser.add_argument("--sixdof", action="store_true", help="also tune h2_heave on the 6-DOF fleet and validate it")
    parser.add_argument("--sixdof-only", action="store_true", help="only the 6-DOF tunes, fleets and steps")
    args = parser.parse_args()
    ROOT.mkdir(parents=True, exist_ok=True)
    timings = {}
    if not args.sixdof_only:
        timings |= {"h2_cold_s": run([], ROOT / "h2", cache=False), "pd_s": run(["--controller", "pd"], ROOT / "pd")}
    if not (args.skip_front or args.sixdof_only):
        timings["front_h2_s"] = run(["--front", "--held-out", "2000"], ROOT / "front-h2")
        timings["front_pd_s"] = run(["--front", "--controller", "pd", "--held-out", "2000"], ROOT / "front-pd")
    if args.sixdof or args.sixdof_only:
        timings["sixdof_h2_heave_s"] = run(["--plant", "nonlinear", "--controller", "h2_heave", "--config",
                                            str(SIXDOF_CONFIG)], ROOT / "sixdof-h2_heave")
        timings["sixdof_h2_heave_noisy_s"] = run(["--plant", "nonlinear", "--controller", "h2_heave", "--config",
                                                  str(SIXDOF_CONFIG.with_name("sixdof_tune_noisy.toml"))],
                                                 ROOT / "sixdof-h2_heave-noisy")
        timings["sixdof_pd_s"] = run(["--plant", "nonlinear", "--controller", "pd", "--config", str(SIXDOF_CONFIG)],
                                     ROOT / "sixdof-pd")
        timings["sixdof_h2_heave_ms_s"] = run(["--plant", "nonlinear", "--controller", "h2_heave", "--config",
                                               str(SIXDOF_CONFIG.with_name("sixdof_tune_ms.toml"))],
                                              ROOT / "sixdof-h2_heave-ms")
        subprocess.run([sys.executable, str(Path(__file__).with_name("sixdof_fleet.py")),
                        "--heave", *sixdof_values("sixdof-h2_heave"), "--pd", *default_sixdof_pd()], check=False)
    # The steps table includes the recorded 6-DOF tunes even when they are not re-tuned here.
    steps(ROOT.parent / "steps")
    if not args.sixdof_only:
        (ROOT / "paper_authority.json").write_text(json.dumps(paper_authority(), indent=2) + "\n")
    (ROOT / "timings.json").write_text(json.dumps(timings, indent=2) + "\n")
    print(json.dumps(timings, indent=2))


if __name__ == "__main__":
    main()
