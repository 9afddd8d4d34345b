"""Trust, third round: each silently wrong result, traceback, hang and drifted claim the
issue found is a test here that failed on the code before the fix; and every metric and
set-valued result has a hand-computed case."""

import json
import os

import numpy as np
import pytest

from vehstab.cli import main
from vehstab.models import paper_vehicle

# --------------------------------------------------------------------------- silently wrong


def test_simulate_refuses_a_steering_angle_outside_the_model(tmp_path, capsys):
    """`simulate --delta 1e9` used to run; `--delta 1.6` failed as "chattering"."""
    from vehstab.models import InputSignal, simulate

    for d in ("1e9", "1.6", "-1.6"):
        assert main(["simulate", "--vx", "30", "--delta", d, "--tb", "300", "--t-final",
                     "0.2", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert "outside the allowed range (-pi/2, pi/2)" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(ValueError, match="delta = 2"):
        simulate([30.0, 0, 0, 134, 134], [2.0, 0.0], 0.1)
    with pytest.raises(ValueError, match="delta = 1.6"):
        InputSignal([0.0, 1.0], [[0.0, 0.0], [1.6, 0.0]])


def test_verify_refuses_steering_beyond_the_model_and_counts_failed_runs(tmp_path, capsys,
                                                                         monkeypatch):
    """`verify --delta-max 2` marked 1 and 2 rad as stable; its printed line said
    `failed_run: 0` while summary.json said `failed_runs: 2`."""
    assert main(["verify", "--grid", "3x3", "--delta-max", "2", "--out", str(tmp_path)]) == 2
    assert "--delta-max 2 rad is outside the allowed range (0, 0.35]" in capsys.readouterr().err
    from vehstab.region import verify as V

    with pytest.raises(ValueError, match="delta: 1 rad is outside"):
        V.energy_map(30.0, [0.0, 1.0], [0.0, 100.0])
    # failed runs outside the region are reasons too (they were dropped), never stable
    real = V.energy_map

    def with_failures(vx, d, t, vehicle=None, **kw):
        m = real(vx, d, t, vehicle, **kw)
        failed = np.zeros_like(m.failed)
        failed[-1, -1] = failed[0, -1] = True  # outside and inside the region
        import dataclasses
        return dataclasses.replace(m, failed=failed, stable=m.stable & ~failed,
                                   paper=m.paper & ~failed)

    monkeypatch.setattr(V, "energy_map", with_failures)
    v = V.verify_region(30.0, [0.0, 0.05], [0.0, 850.0], t_final=0.5)
    for tag in ("", "_equivalent"):
        assert v.summary["disagreement" + tag]["failed_run"] == 2
    # two failed cells in each of the three systems' maps
    assert v.summary["failed_runs"] == 6 and v.status.value == "partial"
    assert not v.maps["original"].stable[-1, -1] and not v.maps["original"].stable[0, -1]


def test_a_params_file_uses_or_refuses_every_key(tmp_path, capsys):
    f = tmp_path / "mixed.toml"
    f.write_text("m = 99999\n[vehicle]\nmu = 0.5\n")
    assert main(["params", "--params", str(f)]) == 2
    err = capsys.readouterr().err
    assert "['m'] beside its [vehicle] table" in err
    g = tmp_path / "nested.toml"
    g.write_text("[vehicle]\nmu = 0.5\n")
    assert main(["params", "--params", str(g)]) == 0
    assert "mu = 0.5" in capsys.readouterr().out


def test_an_altered_region_bound_cache_is_caught_and_replaced(bound, bound_cache):
    """A well-formed but altered cache (values x3, all null, +0.01 rad) was accepted."""
    from vehstab.region import RegionBound, region_bound
    from vehstab.region.bound import _content_hash, spot_check

    d = bound.layer_dicts()[0]
    assert RegionBound.from_dict(json.loads(json.dumps(d))).keys == bound.keys  # round trip
    for alter in (lambda a: 3 * a, lambda a: a + 0.01, lambda a: np.full_like(a, np.nan)):
        bad = dict(d, exact=[[None if np.isnan(x) else float(x) for x in row]
                             for row in alter(bound.exact[0])])
        with pytest.raises(ValueError, match="content hash"):
            RegionBound.from_dict(bad)
        # written by other code (its hash made to fit): fresh scans disagree
        bad["content_sha256"] = _content_hash(bad)
        try:
            t2 = RegionBound.from_dict(bad)
        except ValueError as e:  # the stored margin no longer fits the values
            assert "margin" in str(e)
            continue
        assert spot_check(t2)
    assert spot_check(bound) == []
    # end to end: the loader warns once, recomputes and replaces the file atomically
    path = next(bound_cache.glob(f"region_bound_{bound.keys[0]}.json"))
    saved = path.read_text()
    try:
        bad = json.loads(saved)
        bad["exact"][2][3] = 0.5
        path.write_text(json.dumps(bad))
        with pytest.warns(RuntimeWarning, match="content does not match"):
            t = region_bound(settings=bound.settings, cache=bound_cache)
        assert np.array_equal(t.exact, bound.exact, equal_nan=True)
        assert json.loads(path.read_text())["content_sha256"] == d["content_sha256"]
        for junk in ("[]", '"hello"', "{}", "\xff\xfe"):
            path.write_bytes(junk.encode("latin-1"))
            with pytest.warns(RuntimeWarning, match="ignoring the cached region bound"):
                t = region_bound(settings=bound.settings, cache=bound_cache)
            assert t.keys == bound.keys
    finally:
        path.write_text(saved)


@pytest.mark.parametrize("call", [
    lambda: __import__("vehstab.region", fromlist=["x"]).stability_region(30, settings={}),
    lambda: __import__("vehstab.region", fromlist=["x"]).stability_region(30, vehicle="x"),
    lambda: __import__("vehstab.region", fromlist=["x"]).region_bound(settings={}),
    lambda: __import__("vehstab.ocp", fromlist=["x"]).scenario("brake-in-turn", 40.0,
                                                               vehicle="x"),
    lambda: __import__("vehstab.models", fromlist=["x"]).simulate([30, 0, 0, 134, 134],
                                                                  [0, 0], 1.0, settings={}),
])
def test_a_wrong_type_is_an_error_not_the_default(call):
    """`settings={}` passed through `settings or Default()` and ran with the defaults."""
    with pytest.raises(TypeError, match="must be "):
        call()


# --------------------------------------------------------------------------- tracebacks


def test_api_type_errors_say_what_was_expected():
    from vehstab.ocp import DriverController, run_closed_loop, scenario
    from vehstab.region import StabilityRegion

    sc = scenario("step-steer-brake", 30.0, t_final=0.2)
    with pytest.raises(TypeError, match="sc must be a Scenario"):
        run_closed_loop("sc", DriverController())
    with pytest.raises(TypeError, match="controller must have step"):
        run_closed_loop(sc, "ctrl")
    with pytest.raises(ValueError, match="missing field"):
        StabilityRegion.from_dict({})
    with pytest.raises(ValueError, match="t_final = -1"):
        scenario("brake-in-turn", 40.0, t_final=-1)


@pytest.mark.parametrize("argv,needle", [
    (["mpc", "--t-final", "0.01"], "--t-final 0.01 s is outside the allowed range"),
    (["mpc", "--dt", "1e-4"], "--dt 0.0001 s is outside the allowed range"),
    (["mpc", "--controller", "nmpc", "--dt", "1"], "--dt 1 s is outside the allowed range"),
    (["mpc", "--dt", "0.005", "--t-final", "60.01"], "--t-final 60.01"),
    (["verify", "--t-final", "1e6"], "--t-final 1e+06 s is outside the allowed range"),
    (["verify", "--t-final", "1e-6"], "--t-final 1e-06 s is outside the allowed range"),
    (["simulate", "--vx", "30", "--delta", "0.01", "--tb", "-0.2g"], "--tb -0.2g"),
])
def test_bounded_requests_are_refused_before_computing(argv, needle, tmp_path, capsys):
    """`mpc --dt 1e-4` (80,000 steps) and `mpc --controller nmpc --dt 1` (gcc on a
    1024-substep stage) hung; `mpc --t-final 0.01` raised IndexError; verify's messages
    named a `dt` it does not have."""
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and "dt = 0.05" not in err
    assert err.strip().endswith(f"(see vehstab {argv[0]} --help)")
    assert not (tmp_path / "o").exists()


def test_a_damaged_paper_cache_entry_is_recomputed(tmp_path, monkeypatch):
    from vehstab import report

    monkeypatch.setenv("VEHSTAB_CACHE", str(tmp_path))
    calls = []

    def compute():
        calls.append(1)
        return {"value": 3}

    def decode(d):
        return d["value"]

    assert report._cached("part", {}, paper_vehicle(), compute, decode) == 3
    path = next((tmp_path / "paper").glob("part_*.json"))
    for junk in (b"[]", b'{"foo": 1}', b"\xff\xfe\x00", b"{trunc"):
        path.write_bytes(junk)
        with pytest.warns(RuntimeWarning, match="damaged paper cache entry"):
            assert report._cached("part", {}, paper_vehicle(), compute, decode) == 3
    assert len(calls) == 5
    assert report._cached("part", {}, paper_vehicle(), compute, decode) == 3
    assert len(calls) == 5


# --------------------------------------------------------------------------- output folders


def test_out_is_checked_before_computing(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    base = ["simulate", "--case", "1", "--t-final", "0.1"]
    for out, needle in ((".", "is the current folder"), ("", "an empty name"),
                        (str(tmp_path), "is the current folder"),
                        (str(tmp_path.parent), "is the current folder")):
        assert main([*base, "--out", out]) == 2
        assert needle in capsys.readouterr().err
    proj = tmp_path / "proj"
    proj.mkdir()
    (proj / "car.toml").write_text("mu = 0.9\n")
    (proj / "notes.txt").write_text("mine")
    assert main([*base, "--params", str(proj / "car.toml"), "--out", str(proj)]) == 2
    assert "did not write" in capsys.readouterr().err
    (proj / "notes.txt").unlink()
    from vehstab.core.io import OUTPUT_MARKER

    (proj / OUTPUT_MARKER).write_text("{}")
    assert main([*base, "--params", str(proj / "car.toml"), "--out", str(proj)]) == 2
    assert "an input of this run" in capsys.readouterr().err
    assert (proj / "car.toml").exists()
    # a run writes its marker; a second run may replace its own folder
    assert main([*base, "--out", "o"]) == 0
    assert (tmp_path / "o" / OUTPUT_MARKER).exists()
    assert main([*base, "--out", "o"]) == 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    capsys.readouterr()


def test_a_killed_runs_temporary_folder_is_removed_by_the_next_run(tmp_path, capsys):
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()  # a pid that no longer runs
    stale = tmp_path / f".o.{p.pid}.abcd.tmp"
    stale.mkdir()
    (stale / "half.csv").write_text("1,2")
    live = tmp_path / f".o.{os.getpid()}.efgh.tmp"  # this process: alive, kept
    live.mkdir()
    assert main(["simulate", "--case", "1", "--t-final", "0.1", "--out",
                 str(tmp_path / "o")]) == 0
    assert not stale.exists() and live.exists()
    capsys.readouterr()


# --------------------------------------------------------------------------- messages


def test_negative_values_with_units_are_values(capsys, tmp_path):
    assert main(["equilibria", "--vx", "30", "--delta", "-0.86deg", "--tb", "100",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["parameters"]["delta"] == pytest.approx(-0.86 * np.pi / 180)


def test_warnings_are_one_line_and_once(tmp_path, capsys):
    """Raw matplotlib / numpy warnings with file paths leaked (`phase --tb 1e6`)."""
    assert main(["phase", "--vx", "30", "--delta", "0.015", "--tb", "1e6", "--out",
                 str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err and all(line.startswith("vehstab phase: warning: ") for line in err), err
    assert len(err) == len(set(err))
    assert not any(".py:" in line for line in err)


def test_simulate_help_shows_its_defaults(capsys):
    assert main(["simulate", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "end time [s] (default 5)" in text and "output step [s] (default 0.01)" in text


def test_stopping_distance_only_for_a_run_that_stopped():
    """The report said `stopping_distance_m 250.2` for a run that ended at its time limit."""
    from vehstab.ocp import DriverController, run_closed_loop, scenario

    sc = scenario("step-steer-brake", 30.0, t_final=1.0)
    m = run_closed_loop(sc, DriverController()).metrics
    assert m["stopped_by"] == "end_time" and m["stopping_distance_m"] is None
    assert m["braking_distance_m"] == pytest.approx(30.0 * 0.5, rel=0.05)  # braking from 0.5 s


def test_docs_claims_that_fell_are_corrected():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    assert "6x faster" not in readme and "about a minute" not in readme
    assert "(~30 s)" not in (root / "docs" / "MPC.md").read_text()


def test_many_speeds_plot_says_how_many_were_computed():
    from vehstab.region.plots import plot_region

    fig = plot_region([_hand_region(30.0), _hand_region(40.0)], computed=21)
    assert "2 of 21 computed speeds" in fig.axes[0].get_title()


# --------------------------------------------------------------------------- planted bugs


def test_the_bound_stays_inside_the_region_across_the_wheel_lock_drop(bound):
    """Planted bug: the erosion ignoring the right-hand Tb neighbour made the inner bound
    read 0.0012 rad just past front lock, where the exact first loss is 0. The drop is
    scanned finely at every table speed and between two of them."""
    from vehstab.region import RegionSettings, first_loss

    car = paper_vehicle()
    lock = car.lock_torques[0]
    step = bound.settings.tb_step
    tbs = np.unique(np.r_[np.linspace(lock - 2 * step, min(lock + step, bound.tb[-1]), 33),
                          lock + np.array([1e-3, 0.01, 0.1, 0.3, 1.0, 2.0])])
    st = RegionSettings(tb_range=(0.0, float(bound.tb[-1])), delta_limit=0.15)
    for vx in (*bound.speeds, 15.0):
        exact = np.array([first_loss(float(vx), float(t), car, st)[0].delta for t in tbs])
        exact = np.where(np.isnan(exact), bound.settings.delta_cap, exact)
        inner = bound(vx, tbs)
        assert np.all(inner <= exact + 1e-9), (vx, tbs[inner > exact + 1e-9])
        assert np.all(inner >= 0.0)


def test_the_bound_is_never_negative(bound):
    """Past wheel lock the smoothed maximum dipped to -3.8e-5 rad: an input clipped to it
    failed |delta| <= bound."""
    tbs = np.linspace(0.0, bound.tb[-1], 801)
    for vx in (10.0, 25.0, 50.0):
        assert np.min(bound(vx, tbs)) >= 0.0
        f = bound.function()
        assert min(float(f(vx, t)) for t in tbs[::20]) >= 0.0


def test_time_outside_counts_both_signs_by_hand():
    """Planted bug: a signed excess (every tested scenario steered positive)."""
    from vehstab.ocp.metrics import time_outside

    t = [0.0, 0.1, 0.2, 0.35, 0.5, 0.6]
    delta = [0.01, -0.05, 0.05, -0.02, 0.031]
    bound = [0.03, 0.03, 0.03, 0.03, 0.03]
    # outside: steps 1 (0.1 s), 2 (0.15 s), 4 (0.1 s)
    assert time_outside(t, delta, bound) == pytest.approx(0.35)
    assert time_outside(t, -np.array(delta), bound) == pytest.approx(0.35)
    assert time_outside(t, delta, [np.nan] * 5) == 0.0


def test_the_fallback_clips_to_the_bound_at_the_applied_torque(bound):
    """Planted bug: the shifted plan's input clipped at the wrong argument (the existing
    test reached only the path that had already clipped)."""
    from vehstab.ocp import DriverRequest, MPCSettings
    from vehstab.ocp.safety import fallback_input

    st = MPCSettings(horizon=5)
    x = np.array([30.0, 0.0, 0.0, 30 / 0.224, 30 / 0.224])
    # near front lock the bound is small, smaller than at a torque near 0: clipping at the
    # wrong argument (the steering angle read as a torque) lets the angle through
    tb = bound.settings.tb_grid[np.searchsorted(bound.settings.tb_grid, 790.0)]
    assert float(bound(x[0], tb)) < float(bound(x[0], 0.09))
    plan = np.tile([0.09, tb], (5, 1))  # far outside the region
    u_prev = np.array([0.089, tb])
    u, _, _ = fallback_input(plan, x, DriverRequest(0.09, tb), u_prev, st, bound)
    assert abs(u[0]) <= float(bound(x[0], u[1])) + 1e-12


def test_agreement_and_iou_by_hand():
    """Planted bug: the IoU with the wrong union (one set inside the other on the test
    grid, so both formulas agreed)."""
    from vehstab.region.verify import agreement_and_iou

    a = np.array([[1, 1, 0, 0], [1, 0, 0, 0]], bool)
    b = np.array([[0, 1, 1, 0], [1, 0, 0, 0]], bool)
    # agree on 6 of 8 cells; |a & b| = 2, |a | b| = 4
    assert agreement_and_iou(a, b) == (0.75, 0.5)
    assert agreement_and_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) == (1.0, 1.0)


# --------------------------------------------------------------------------- hand-computed


def test_closed_loop_metrics_by_hand():
    from vehstab.ocp.metrics import (
        integral_of_shortfall,
        lock_intervals,
        lock_times,
        min_margin,
        path_length,
        rms,
    )

    t = [0.0, 0.5, 1.0, 2.0]
    assert integral_of_shortfall(t, [300, 300, 100], [100, 300, 150]) == pytest.approx(100.0)
    assert min_margin([0.01, -0.04, 0.02], [0.05, 0.05, 0.015]) == pytest.approx(-0.005)
    assert min_margin([0.01], [np.nan]) is None
    assert rms([3.0, -4.0]) == pytest.approx(np.sqrt(12.5))
    assert path_length([0, 3, 3], [0, 4, 10]) == pytest.approx(11.0)
    ev = [{"t": 1.0, "kind": "lock", "wheel": "front"},
          {"t": 1.3, "kind": "release", "wheel": "front"},
          {"t": 2.0, "kind": "lock", "wheel": "front"},
          {"t": 2.5, "kind": "lock", "wheel": "rear"},
          {"t": 2.7, "kind": "release", "wheel": "rear"}]
    assert lock_intervals(ev, "front", 3.0) == [(1.0, 1.3), (2.0, 3.0)]
    from vehstab.ocp.metrics import longest_stretch, time_where

    mask = [True, True, False, True]
    tt = [0.0, 0.1, 0.3, 0.4, 1.0]
    assert time_where(tt, mask) == pytest.approx(0.9)
    assert longest_stretch(tt, mask) == pytest.approx(0.6)
    lt = lock_times(ev, 3.0)
    assert lt["front"] == pytest.approx(1.3) and lt["front_longest"] == pytest.approx(1.0)
    assert lt["rear"] == pytest.approx(0.2) and lt["longest"] == pytest.approx(1.0)


def _hand_region(vx=30.0):
    """A region whose boundary is two straight segments: delta_max falls from 0.02 to
    0.01 rad over 0..400 N m (fold), then 0 (wheel lock) to 900 N m."""
    from vehstab.region import RegionSettings, StabilityRegion
    from vehstab.region.boundary import BoundarySegment

    segs = (BoundarySegment("fold", 0.0, 400.0, np.array([0.0, 400.0]),
                            np.array([0.02, 0.01]), "first-loss scans", exact=False),
            BoundarySegment("wheel_lock", 400.0, 900.0, np.array([400.0, 900.0]),
                            np.array([0.0, 0.0]), "straight running"))
    return StabilityRegion(vx, RegionSettings(), (), (), np.array([0.0, 400.0, 400.0, 900.0]),
                           np.array([0.02, 0.01, 0.0, 0.0]),
                           ("fold", "fold", "wheel_lock", "wheel_lock"), segments=segs)


def test_region_area_and_containment_by_hand():
    """The two-segment region of :func:`_hand_region`: its area, delta_max, contains and
    min_tb are known exactly."""
    r = _hand_region()
    # |delta| < 0.02 - 2.5e-5 Tb on [0, 400]: area 2 * (0.02 + 0.01) / 2 * 400 = 12 rad N m
    assert r.area == pytest.approx(12.0, rel=1e-9)
    assert r.delta_max(200.0) == pytest.approx(0.015)
    assert r.delta_max(400.0) == 0.0  # at a switch the smaller side holds
    assert bool(r.contains(-0.0149, 200.0)) and not bool(r.contains(0.0151, 200.0))
    assert r.min_tb(0.0) == 0.0 and np.isnan(r.min_tb(0.03))
    assert r.pieces == 1
