import json
import subprocess
import sys

import numpy as np
import pytest

from vehstab.cli import main


def test_simulate_case(tmp_path, capsys):
    assert main(["simulate", "--case", "3", "--t-final", "1", "--out", str(tmp_path)]) == 0
    csv = tmp_path / "trajectory.csv"
    assert csv.exists() and (tmp_path / "trajectory.png").exists()
    meta = json.loads((tmp_path / "trajectory.meta.json").read_text())
    assert meta["vehstab_version"] and meta["vehicle"]["m"] == 1500 and meta["u"] == [0.015, 600]
    d = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert d[0, 1] == 30 and d[-1, 0] == pytest.approx(1.0)


def test_simulate_custom_with_overrides(tmp_path, capsys):
    rc = main(["simulate", "--vx", "20", "--delta", "0.01", "--tb", "100", "--t-final", "0.5",
               "--set", "mu=0.5", "--set", "front.Dy=2000", "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["runs"][0]["status"] == "success"
    meta = json.loads((tmp_path / "trajectory.meta.json").read_text())
    assert meta["vehicle"]["mu"] == 0.5 and meta["vehicle"]["front"]["Dy"] == 2000


def test_params_file_and_print(tmp_path, capsys):
    f = tmp_path / "car.toml"
    f.write_text("m = 1700\n")
    assert main(["params", "--params", str(f), "--set", "beta=0.6"]) == 0
    text = capsys.readouterr().out
    assert "m = 1700.0" in text and "beta = 0.6" in text and "[front]" in text


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["params", "--set", "foo=1"], "unknown vehicle parameter 'foo'"),
        (["params", "--set", "mu=-1"], "mu = -1.0 is outside the allowed range"),
        (["params", "--set", "mu"], "NAME=VALUE"),
        (["params", "--set", "mu=abc"], "not a number"),
        (["params", "--params", "/nonexistent.toml"], "cannot read"),
        (["simulate", "--vx", "30"], "needs --case or --delta, --tb"),
        (["simulate", "--vx", "30", "--delta", "0", "--tb", "-1"], "Tb = -1"),
    ],
)
def test_user_errors_one_line_exit_2(argv, fragment, capsys, tmp_path):
    rc = main(argv + (["--out", str(tmp_path)] if argv[0] == "simulate" else []))
    err = capsys.readouterr().err
    assert rc == 2
    assert fragment in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_entry_point_runs_as_a_process(tmp_path):
    p = subprocess.run([sys.executable, "-m", "vehstab", "simulate", "--vx", "-3"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "--vx = -3 is outside the allowed range" in p.stderr
    h = subprocess.run([sys.executable, "-m", "vehstab", "--help"], capture_output=True, text=True)
    assert h.returncode == 0 and "simulate" in h.stdout
