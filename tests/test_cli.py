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


def test_equilibria_json(capsys):
    assert main(["equilibria", "--vx", "30", "--delta", "0.015", "--tb", "322.56", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    eqs = out["equilibria"]
    assert len(eqs) == 3
    assert [e["vy"] for e in eqs] == sorted(e["vy"] for e in eqs)
    for e in eqs:
        assert set("vx vy r wf wr residual stable type eigenvalues".split()) <= set(e)
        assert e["residual"] <= 1e-10 and len(e["eigenvalues"]) == 4
    assert [e["stable"] for e in eqs] == [False, True, False]
    assert out["parameters"]["Tb"] == 322.56


def test_equilibria_table(capsys):
    assert main(["equilibria", "--vx", "30", "--delta", "0.015", "--tb", "100"]) == 0
    text = capsys.readouterr().out
    assert "1 equilibria" in text and "saddle" in text


@pytest.mark.slow
def test_bifurcation_writes_files(tmp_path, capsys, augmented_fold):
    rc = main(["bifurcation", "--vx", "30", "--delta", "0.015", "--param", "Tb", "--range", "0",
               "800", "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    kinds = [s["kind"] for s in out["special_points"]]
    assert "fold" in kinds and "wheel_lock" in kinds
    assert set(kinds) <= {"fold", "hopf", "branch_point", "wheel_lock"}
    assert {s["kind"] for s in out["other_points"]} <= {"left_box", "neutral_saddle"}
    fold = [s for s in out["special_points"] if s["kind"] == "fold"][0]
    assert abs(fold["value"] - augmented_fold[0]) < 1e-6
    assert fold["parameter"] == "Tb" and fold["vx"] == 30
    assert all({"n_points", "stop_reason"} <= set(b) for b in out["branches"])
    for f in ("bifurcation.png", "branches.csv", "special_points.csv", "bifurcation.json"):
        assert (tmp_path / f).stat().st_size > 100
    rows = (tmp_path / "branches.csv").read_text().splitlines()
    assert all(a != b for a, b in zip(rows[1:-1], rows[2:], strict=True))  # no repeats
    sp = np.genfromtxt(tmp_path / "special_points.csv", delimiter=",", skip_header=1,
                       dtype=None, encoding="utf-8")
    assert any(r[0] == "fold" and abs(r[1] - augmented_fold[0]) < 1e-6 for r in sp)
    saved = json.loads((tmp_path / "bifurcation.json").read_text())
    assert saved["metadata"]["vehstab_version"] and saved["metadata"]["vehicle"]["beta"] == 0.7


def test_bifurcation_user_errors(capsys, tmp_path):
    assert main(["bifurcation", "--param", "foo", "--range", "0", "1", "--out", str(tmp_path)]) == 2
    assert "unknown parameter 'foo'" in capsys.readouterr().err
    assert main(["bifurcation", "--range", "5", "1", "--out", str(tmp_path)]) == 2
    assert "LO < HI" in capsys.readouterr().err
    assert main(["bifurcation", "--range", "-5", "100", "--out", str(tmp_path)]) == 2
    assert "Tb range" in capsys.readouterr().err


def test_phase_portrait_command(tmp_path, capsys):
    assert main(["phase", "--tb", "400", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "phase.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "phase.json").read_text())
    eqs = saved["portrait"]["equilibria"]
    # three equilibria above the fold at 267 N m (the paper's finding), each a root of the
    # equivalent system's equations, checked here by evaluating them
    from vehstab.models import build_model, paper_vehicle

    assert len(eqs) == 3 and sum(e["stable"] for e in eqs) == 1
    m = build_model("equivalent")
    p = m.p(paper_vehicle(), vx=30.0)
    for e in eqs:
        f = np.asarray(m.f([e["vy"], e["r"], e["wf"], e["wr"]], [0.015, 400.0], p), float)
        assert np.abs(f).max() < 1e-8


@pytest.mark.parametrize("argv,needle", [
    (["region", "--vx", "30", "30"], "repeated speed"),
    (["region", "--vx", "30", "--workers", "-1"], "--workers -1"),
    (["sweep", "--grid", "mu=0.8", "--grid", "mu=0.9", "--serial"], "given twice"),
    (["sweep", "--grid", "mu=0.8", "--workers", "-1"], "--workers -1"),
    (["phase", "--vx", "30", "--delta", "0.015", "--tb", "400", "--vy-range", "4", "-4"],
     "--vy-range 4 -4"),
])
def test_refused_inputs_name_the_option(argv, needle, tmp_path, capsys):
    """Trust issue: these used to run (or fail later) without naming what was wrong."""
    rc = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err


def test_every_option_has_help():
    """Usability issue: a subcommand option without a help line fails this test."""
    import argparse

    from vehstab.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = [f"{name} {a.option_strings[0]}" for name, sp in sub.choices.items()
               for a in sp._actions if a.option_strings and a.dest != "help" and not a.help]
    no_desc = [name for name, sp in sub.choices.items() if not sp.description]
    assert not missing and not no_desc, (missing, no_desc)


def test_every_writing_command_holds_one_run_per_folder(tmp_path, capsys):
    """Two runs into one --out do not mix: the folder is replaced whole (trust issue)."""
    from vehstab.core.io import OUTPUT_MARKER

    out = tmp_path / "o"

    def files():
        assert (out / OUTPUT_MARKER).exists()  # every output folder says who wrote it
        return sorted(p.name for p in out.iterdir() if p.name != OUTPUT_MARKER)

    assert main(["simulate", "--case", "1", "2", "--t-final", "0.2", "--out", str(out)]) == 0
    assert files() == ["case1", "case2"]
    assert main(["simulate", "--case", "3", "--t-final", "0.2", "--out", str(out)]) == 0
    assert files() == ["trajectory.csv", "trajectory.meta.json", "trajectory.png"]
    assert main(["phase", "--vx", "30", "--delta", "0.015", "--tb", "400",
                 "--out", str(out)]) == 0
    assert files() == ["phase.json", "phase.png"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left
    capsys.readouterr()


@pytest.mark.parametrize("cmd", [
    ["simulate", "--case", "1"], ["phase", "--vx", "30", "--delta", "0.015", "--tb", "400"],
    ["bifurcation", "--vx", "30", "--delta", "0.015", "--param", "Tb", "--range", "0", "100"],
    ["region", "--vx", "30"], ["sweep", "--grid", "mu=1.0", "--vx", "30", "--serial"]])
def test_out_that_is_a_file_is_refused_before_computing(cmd, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    import time

    t0 = time.perf_counter()
    assert main([*cmd, "--out", str(f)]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert time.perf_counter() - t0 < 5.0  # refused at once, not after the computation


def test_closed_pipe_exits_quietly():
    import subprocess
    import sys

    p = subprocess.run(f"{sys.executable} -m vehstab equilibria --vx 30 --delta 0.015 --tb "
                       "400 --json | head -c 10", shell=True, capture_output=True, text=True,
                       timeout=120)
    assert "Broken pipe" not in p.stderr and "Traceback" not in p.stderr, p.stderr


@pytest.mark.slow
def test_sigint_ends_a_region_run_at_once(tmp_path):
    """Ctrl-C during `vehstab region` ends it within seconds (the pool used to finish every
    queued speed first), exit 130, and leaves no output folder."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "vehstab", "region", "--vx", *[str(v) for v in range(30, 38)],
           "--workers", "2", "--no-fit", "--out", str(out)]
    t0 = time.perf_counter()
    full = subprocess.run([*cmd[:-1], str(tmp_path / "full")], capture_output=True, timeout=600)
    t_full = time.perf_counter() - t0
    assert full.returncode == 0, full.stderr
    def sigint_as_at_a_terminal() -> None:
        # a shell starts background jobs with SIGINT ignored, and a Python started so keeps
        # ignoring it (it installs no KeyboardInterrupt handler): this test failed whenever
        # the suite itself ran in the background. Give the child a terminal's disposition.
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         preexec_fn=sigint_as_at_a_terminal)
    # interrupt once the work has visibly started (the progress bar's first update), not
    # after a guessed delay: under load a fixed delay fell before or after the work
    import os
    import select

    seen = b""
    deadline = time.perf_counter() + 120
    while b"stability regions:" not in seen and time.perf_counter() < deadline:
        ready, _, _ = select.select([p.stderr], [], [], 1.0)
        if ready:
            chunk = os.read(p.stderr.fileno(), 4096)
            if not chunk:
                break
            seen += chunk
    assert b"stability regions:" in seen, seen
    time.sleep(min(0.1 * t_full, 2.0))
    t1 = time.perf_counter()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    err = seen + err
    t_stop = time.perf_counter() - t1
    assert p.returncode == 130, err
    assert t_stop < 0.5 * t_full, (t_stop, t_full)
    assert not out.exists()


def test_negative_numbers_in_exponent_form_are_values(capsys):
    """`--delta -1.2e-07` was read as an option (found by the property-based suite)."""
    assert main(["equilibria", "--vx", "30", "--delta", "-1.2e-07", "--tb", "0",
                 "--json"]) == 0
    assert '"delta": -1.2e-07' in capsys.readouterr().out


def test_inputs_outside_the_models_validity_warn(tmp_path, capsys):
    assert main(["equilibria", "--vx", "30", "--delta", "1.5", "--tb", "0"]) in (0, 1)
    assert "far beyond tyre saturation" in capsys.readouterr().err
    assert main(["simulate", "--vx", "30", "--delta", "0.01", "--tb", "2000", "--t-final",
                 "0.2", "--out", str(tmp_path / "o")]) == 0
    assert "locks both wheels" in capsys.readouterr().err
    assert main(["simulate", "--vx", "30", "--delta", "0.01", "--tb", "300", "--t-final",
                 "0.2", "--out", str(tmp_path / "p")]) == 0
    assert "warning" not in capsys.readouterr().err


@pytest.mark.parametrize("given,expected", [
    (["--delta", "0.86deg"], 0.86 * np.pi / 180), (["--delta", "15mrad"], 0.015),
    (["--delta", "0.015rad"], 0.015),
    (["--delta", "13.8hw", "--steering-ratio", "16"], 13.8 * np.pi / 180 / 16)])
def test_angle_units(given, expected, capsys):
    assert main(["equilibria", "--vx", "30", "--tb", "300Nm", *given, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["parameters"]["delta"] == pytest.approx(expected, rel=1e-12)
    assert out["parameters"]["Tb"] == 300.0  # JSON stays SI


def test_braking_as_a_deceleration_request(capsys):
    from vehstab.models import paper_vehicle

    car = paper_vehicle().with_values({"m": 1600.0})
    assert main(["equilibria", "--vx", "30", "--delta", "0", "--tb", "0.05g", "--set",
                 "m=1600", "--json"]) == 0
    tb = json.loads(capsys.readouterr().out)["parameters"]["Tb"]
    assert tb == pytest.approx(0.05 * car.g * car.m * car.Re, rel=1e-12)
    assert main(["equilibria", "--vx", "30", "--delta", "0", "--tb", "3furlongs"]) == 2
    assert "unknown torque unit" in capsys.readouterr().err


def test_phase_json(tmp_path, capsys):
    assert main(["phase", "--tb", "400", "--json", "--out", str(tmp_path / "o")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["equilibria"]) == 3 and out["parameters"]["Tb"] == 400.0
