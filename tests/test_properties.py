"""Property-based tests over the CLI (``main(argv)`` in-process) and the public API: random
valid inputs never give a traceback, a NaN or a negative wheel speed; random invalid ones
are refused with exit 2 / ValueError naming the field (trust issue). Derandomized, no
example database, bounded examples: the suite stays in its time budget."""

import json
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vehstab.cli import main
from vehstab.models import PARAMETER_RANGES, paper_vehicle, simulate

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=12,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
TYRE = ("Bx", "By", "Cx", "Cy", "Dx", "Dy", "Ex", "Ey")


def _flat_name(name, axle):
    return f"{axle}.{name}" if name in TYRE else name


@settings(SETTINGS, max_examples=5)
@given(vx=st.floats(5.0, 50.0), delta=st.floats(-0.06, 0.06), tb=st.floats(0.0, 900.0))
def test_equilibria_cli_never_gives_nan_or_negative_wheel_speeds(vx, delta, tb, capsys):
    rc = main(["equilibria", "--vx", f"{vx:.6g}", "--delta", f"{delta:.6g}", "--tb",
               f"{tb:.6g}", "--json"])
    out, err = capsys.readouterr()
    assert rc in (0, 1), err  # 1: a solver failure, said in one line
    assert "Traceback" not in err and "RuntimeWarning" not in err
    if rc == 0:
        assert "NaN" not in out and "Infinity" not in out
        data = json.loads(out)
        for e in data["equilibria"]:
            assert e["wf"] >= 0 and e["wr"] >= 0
            assert all(math.isfinite(v) for v in (e["vy"], e["r"], e["residual"]))


@SETTINGS
@given(vy=st.floats(-1.0, 1.0), r=st.floats(-0.3, 0.3), delta=st.floats(-0.1, 0.1),
       tb=st.floats(0.0, 2000.0), vx=st.floats(3.0, 50.0))
def test_simulate_never_raises_nor_turns_a_wheel_backwards(vy, r, delta, tb, vx):
    car = paper_vehicle()
    w = vx / car.Re
    traj = simulate([vx, vy, r, w, w], [delta, tb], 0.5, car)
    assert traj.status.value in ("success", "event_stop", "failed")
    assert np.all(np.isfinite(traj.x))
    assert np.all(traj.x[:, 3:5] >= -1e-9)


_NAMES = [(n, ax) for n in PARAMETER_RANGES for ax in (("front", "rear") if n in TYRE
                                                        else ("",))]


@SETTINGS
@given(item=st.sampled_from(_NAMES), side=st.sampled_from(("low", "high")),
       scale=st.floats(1.5, 1e6))
def test_out_of_range_parameters_are_refused_by_name(item, side, scale, capsys):
    name, axle = item
    lo, hi, incl, _unit, _why = PARAMETER_RANGES[name]
    if side == "low":
        value = lo - (abs(lo) + 1.0) * (scale - 1.0) if incl else lo - abs(lo) * 0.5 - 1.0
    else:
        value = hi + (abs(hi) + 1.0) * (scale - 1.0)
    flat = _flat_name(name, axle)
    try:
        paper_vehicle().with_values({flat: value})
    except ValueError as exc:
        assert flat in str(exc) and "allowed range" in str(exc)
    else:
        raise AssertionError(f"{flat} = {value} accepted")
    rc = main(["params", "--set", f"{flat}={value!r}"])
    err = capsys.readouterr().err
    assert rc == 2 and flat in err and err.count("\n") == 1


@SETTINGS
@given(argv=st.sampled_from([
    ["equilibria", "--vx", "-3", "--delta", "0", "--tb", "0"],
    ["equilibria", "--vx", "30", "--delta", "2", "--tb", "0"],
    ["equilibria", "--vx", "30", "--delta", "0", "--tb", "-1"],
    ["simulate", "--vx", "30", "--delta", "0", "--tb", "0", "--dt", "0"],
    ["phase", "--vy-range", "4", "-4"],
    ["sweep", "--grid", "mu=0.8", "--workers", "-1"],
    ["region", "--vx", "30", "30"],
    ["params", "--set", "nosuch=1"],
    ["params", "--set", "m=abc"],
]), junk=st.sampled_from(["", "--json"]))
def test_invalid_command_lines_exit_2_with_one_line(argv, junk, capsys, tmp_path):
    extra = [junk] if junk and argv[0] not in ("params",) else []
    rc = main([*argv, *extra, *(["--out", str(tmp_path / "o")] if argv[0] in (
        "simulate", "phase", "sweep", "region") else [])])
    err = capsys.readouterr().err
    assert rc == 2, (argv, err)
    assert err.count("\n") == 1 and "Traceback" not in err
