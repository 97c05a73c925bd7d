"""Result files (`experiments.outputs`): written atomically, JSON-ready, in folders that must be writable."""

import json
import math
import os

import numpy as np
import pytest

from experiments import outputs
from remus_jax.validation import RemusValueError


def test_numbers_become_json_and_non_finite_ones_none():
    value = {"a": np.float32(1.5), "b": np.arange(3), 4: (np.int64(2), math.nan), "c": [math.inf, -1.0]}
    assert outputs.jsonable(value) == {"a": 1.5, "b": [0, 1, 2], "4": [2, None], "c": [None, -1.0]}


def test_a_write_replaces_the_file_whole_and_leaves_no_temporary(tmp_path):
    path = outputs.write_json(tmp_path / "result.json", {"x": np.float64(2.0)})
    assert json.loads(path.read_text()) == {"x": 2.0}
    outputs.write_json(path, {"x": 3.0})
    assert json.loads(path.read_text()) == {"x": 3.0}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]
    # The usual permissions, not mkstemp's 0600.
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    np.testing.assert_array_equal(np.load(outputs.write_npz(tmp_path / "a.npz", z=np.ones(4)))["z"], np.ones(4))


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = outputs.write_json(tmp_path / "result.json", {"finished": True})

    class Unwritable:
        def __len__(self):
            raise RuntimeError("the run failed mid-write")

    with pytest.raises(TypeError):
        outputs.write_bytes(path, Unwritable())
    assert json.loads(path.read_text()) == {"finished": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_an_output_folder_that_cannot_be_a_folder_is_a_clear_error(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(RemusValueError, match="cannot create output folder"):
        outputs.ensure_dir(tmp_path / "file" / "run")
    assert outputs.ensure_dir(tmp_path / "new" / "run").is_dir()
