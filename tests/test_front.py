"""`remus-jax tune --front`: the Ms sweep's bookkeeping (warm starts, rows, files), on the session's
tiny tune standing in for each level's run (each level is a whole tune of its own, tested in test_tune)."""

import csv
import json

import pytest

from experiments.tune import front
from tiny import TINY


@pytest.mark.slow
def test_the_front_sweeps_the_ms_goal_warm_starts_and_writes_its_files(tmp_path, tiny_tune, monkeypatch):
    _, result, _ = tiny_tune
    calls = []

    def level_run(out, config, *, overwrite=False):
        calls.append(config)
        feasible = config.goals.ms is None or config.goals.ms >= 2.0
        # Each level "finds" knobs of its own, so the warm start can be traced.
        knobs = {"lam": 1.0 + len(calls), "lam_bar": 10.0 + len(calls)}
        return result | knobs | {"feasible": feasible}

    monkeypatch.setattr(front, "tune", level_run)
    done = front.run_front(tmp_path, TINY, levels=(1.5, 2.0, 3.0))
    assert [config.goals.ms for config in calls] == [1.5, 2.0, 3.0, None]
    # The unconstrained run has every goal off.
    assert all(getattr(calls[-1].goals, name) is None for name in front.GOAL_NAMES)
    # Level 1.5 was infeasible: 2.0 starts where the configuration says; 3.0 from 2.0's answer.
    assert calls[0].start == calls[1].start == TINY.start and calls[2].start == (3.0, 12.0)
    assert [row["feasible"] for row in done["rows"]] == [False, True, True]
    assert done["rows"][2]["knobs"] == "lam=4 lam_bar=13"
    assert done["rows"][0]["held_out_ms"] == pytest.approx(result["held_out"]["margins"]["ms"])
    assert [ref["label"] for ref in done["references"]] == ["unconstrained optimum", "paper's values",
                                                             "Prestero PD (paper gains)"]
    rows = list(csv.DictReader(open(tmp_path / "front.csv")))
    assert list(rows[0]) == list(front.COLUMNS) and [float(r["ms_bound"]) for r in rows] == [1.5, 2.0, 3.0]
    assert json.loads((tmp_path / "front.json").read_text())["rows"] == json.loads(json.dumps(done["rows"]))
    assert (tmp_path / "front.png").stat().st_size > 10_000
    assert done["table"].count("\n") == 1 + 3
