"""Wall time of the test suites: the fast one (the default `python -m pytest`) and the slow one
(`python -m pytest -m slow`), each in a fresh pytest process, with their slowest tests.

    python benchmarks/test_durations.py            # both suites
    python benchmarks/test_durations.py --fast     # the fast suite only (the slow one's record is kept)
    python benchmarks/test_durations.py --slow     # the slow suite only (the fast one's record is kept)

Writes benchmarks/results/test_durations.txt (the CPU, each suite's wall time, its counts and
its 25 slowest tests), so the next change can be compared with this one. Run it on an idle
machine: the suites share its two cores with nothing else.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

from machine import describe

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "benchmarks" / "results" / "test_durations.txt"
SLOWEST = 25


def run_suite(marker: str | None) -> dict:
    """One suite in a fresh pytest process: its wall time, closing line and slowest tests."""
    command = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", f"--durations={SLOWEST}"]
    if marker is not None:
        command += ["-m", marker, "-n", "0"]  # one process: the slow suite's timing tests want the cores
    started = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - started
    lines = done.stdout.splitlines()
    closing = next((line.strip("= ") for line in reversed(lines) if re.search(r"\d+ (passed|failed)", line)), "")
    start = next((i for i, line in enumerate(lines) if "slowest" in line and "durations" in line), None)
    slowest = [line for line in lines[start + 1:] if re.match(r"\s*\d+\.\d+s ", line)] if start is not None else []
    failed = [line for line in lines if line.startswith(("FAILED ", "ERROR "))]
    return {"command": " ".join(["python", "-m", "pytest"] + ([] if marker is None else ["-m", marker, "-n", "0"])),
            "failed": failed,
            "wall_s": wall, "status": done.returncode, "closing": closing, "slowest": slowest[:SLOWEST]}


SUITES = ("fast suite (the default)", "slow suite")


def section(name: str, suite: dict) -> str:
    """One suite's record, with the machine and the day it ran on."""
    lines = [f"## {name}: `{suite['command']}`", "", f"on {describe()}; {time.strftime('%Y-%m-%d')}",
             f"wall time {suite['wall_s']:.1f} s ({suite['wall_s'] / 60:.2f} min), exit status {suite['status']}",
             f"{suite['closing']}", *suite["failed"], "", f"slowest {SLOWEST}:"] + suite["slowest"] + [""]
    return "\n".join(lines)


def recorded_sections(text: str) -> dict[str, str]:
    """The suites' sections of an earlier result file, by name."""
    sections = {}
    for part in text.split("\n## ")[1:]:
        name = part.split(":", 1)[0]
        sections[name] = "## " + part.rstrip("\n") + "\n"
    return sections


def report(sections: dict[str, str]) -> str:
    header = "Test suites, each on the machine and day it names; written by benchmarks/test_durations.py\n"
    return "\n".join([header] + [sections[name] for name in SUITES if name in sections])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="the fast suite only")
    parser.add_argument("--slow", action="store_true", help="the slow suite only")
    args = parser.parse_args()
    suites = {}
    if not args.slow:
        suites[SUITES[0]] = run_suite(None)
    if not args.fast:
        suites[SUITES[1]] = run_suite("slow")
    sections = recorded_sections(RESULT.read_text()) if RESULT.exists() else {}
    sections |= {name: section(name, suite) for name, suite in suites.items()}
    text = report(sections)
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    partial = RESULT.with_suffix(".txt.partial")
    partial.write_text(text)
    partial.replace(RESULT)
    print(text)
    if any(suite["status"] not in (0, 5) for suite in suites.values()):
        sys.exit(1)


if __name__ == "__main__":
    main()
