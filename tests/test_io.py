"""Result files: strict JSON, file modes, one run per output folder."""

import json
import math
import os

import numpy as np
import pytest

from vehstab.cli import main
from vehstab.core.io import atomic_write_text, dumps, fresh_output_dir, write_json


def test_strict_json_has_no_nan():
    text = dumps({"a": float("nan"), "b": [1.0, np.inf, np.float64(np.nan)],
                  "c": np.array([1.0, np.nan]), "d": {"e": -math.inf}})
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None, None], "c": [1.0, None],
                                "d": {"e": None}}


def test_result_files_follow_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        p = atomic_write_text(tmp_path / "x.txt", "hi")
        q = write_json(tmp_path / "y.json", {"v": 1})
    finally:
        os.umask(old)
    assert p.stat().st_mode & 0o777 == 0o644 and q.stat().st_mode & 0o777 == 0o644


def test_fresh_output_dir_replaces_whole_and_checks_first(tmp_path):
    out = tmp_path / "o"
    with fresh_output_dir(out) as d:
        (d / "old.txt").write_text("1")
    with fresh_output_dir(out) as d:
        (d / "new.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [".vehstab-output", "new.txt"]
    with pytest.raises(RuntimeError), fresh_output_dir(out) as d:
        (d / "half.txt").write_text("3")
        raise RuntimeError("interrupted")
    assert sorted(p.name for p in out.iterdir()) == [".vehstab-output", "new.txt"]  # untouched
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        fresh_output_dir(f)


def test_simulate_refuses_wheel_speeds_with_case(tmp_path, capsys):
    rc = main(["simulate", "--case", "1", "--wf", "10", "--out", str(tmp_path)])
    assert rc == 2 and "not both" in capsys.readouterr().err
