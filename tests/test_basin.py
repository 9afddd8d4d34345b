"""The basin of attraction (region/basin.py): checked against an independent integrator
(SciPy's LSODA with the hybrid wheel-lock plant), a dense grid of starts, the model's
mirror symmetry, the region, and hand-computed geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehstab.models import SimulationSettings, paper_vehicle, simulate
from vehstab.region import first_loss, stability_region
from vehstab.region.basin import (
    Basin,
    BasinSettings,
    NoStableEquilibrium,
    Outcome,
    _polygon_margin,
    _shoelace,
    basin,
    basin_grid,
    classify_starts,
    margin_map,
    yaw_scale,
)
from vehstab.region.system import polyline_distance

POINT = (30.0, 0.012, 250.0)  # the issue's point: 0.0024 rad inside the fold boundary


@pytest.fixture(scope="module")
def b30() -> Basin:
    return basin(*POINT)


def _returns(b: Basin, z0: np.ndarray, t_final: float = 15.0) -> bool:
    """The independent check: LSODA on the hybrid plant's equivalent form; returned when
    the end state is within 1e-3 (relative) of the equilibrium."""
    run = simulate(z0, [b.delta, b.Tb], t_final, paper_vehicle(), form="equivalent", vx=b.vx,
                   dt=0.05, settings=SimulationSettings(max_sideslip=0.5))
    z = b.equilibrium.z
    end = run.x[-1]
    return bool(np.all(np.isfinite(end))
                and abs(end[0] - z[0]) < 1e-2 and abs(end[1] - z[1]) < 1e-3)


def _start(b: Basin, k: int, factor: float) -> np.ndarray:
    s = factor * b.radius[k] * np.array([math.cos(b.angles[k]), math.sin(b.angles[k])])
    beta = math.atan2(b.equilibrium.vy, b.vx) + s[0] * b.scale[0]
    return np.array([b.vx * math.tan(beta), b.equilibrium.r + s[1] * b.scale[1],
                     b.equilibrium.wf, b.equilibrium.wr])


def test_boundary_separates_returning_from_not(b30: Basin) -> None:
    assert b30.status.value == "success"
    assert b30.equilibrium.stable and b30.equilibrium.type.value == "stable_focus"
    closed = np.flatnonzero(~b30.open)
    assert closed.size >= 40
    for k in closed[np.linspace(0, closed.size - 1, 6).round().astype(int)]:
        assert _returns(b30, _start(b30, k, 0.97)), f"ray {k}: 3 % inside does not return"
        assert not _returns(b30, _start(b30, k, 1.03)), f"ray {k}: 3 % outside returns"


def test_issue_yaw_disturbance(b30: Basin) -> None:
    # the issue's independent model: about +0.065 rad/s of yaw rate from the steady turn
    # already ends in a spin
    r_plus = b30.distance(math.pi / 2) * b30.scale[1]
    assert 0.055 < r_plus < 0.075
    assert b30.scale[1] == pytest.approx(yaw_scale(30.0, paper_vehicle()))
    v = paper_vehicle()
    assert b30.scale[1] == pytest.approx((v.front.Dy + v.rear.Dy) / v.m / 30.0)


def test_grid_agrees_with_rays(b30: Basin) -> None:
    g = basin_grid(b30, 31)
    inside = b30.contains(g.vy, g.r).reshape(g.vy.shape)
    assert np.mean(inside == g.returned) >= 0.95
    S = b30.to_scaled(g.vy.ravel(), g.r.ravel())
    poly = np.column_stack([b30.radius * np.cos(b30.angles), b30.radius * np.sin(b30.angles)])
    poly = np.r_[poly, poly[:1]]
    spacing = max(g.s1[1] - g.s1[0], g.s2[1] - g.s2[0])
    # the rays never claim a start that does not return, beyond the grid's resolution
    over = (inside & ~g.returned).ravel()
    for s in S[over]:
        assert polyline_distance(poly, s) <= spacing
    # a grid start that returns from outside the rays' boundary lies past a start on its
    # own ray that does not: the basin is not star-shaped there (the rays give its first exit)
    under = np.flatnonzero((~inside & g.returned).ravel())
    far = [i for i in under if polyline_distance(poly, S[i]) > spacing]
    for i in far[:: max(1, len(far) // 4)][:4]:
        seg = np.linspace(0.05, 0.95, 19)[:, None] * S[i][None, :]
        b0 = math.atan2(b30.equilibrium.vy, b30.vx)
        Z = np.column_stack([b30.vx * np.tan(b0 + seg[:, 0] * b30.scale[0]),
                             b30.equilibrium.r + seg[:, 1] * b30.scale[1],
                             np.full(19, b30.equilibrium.wf), np.full(19, b30.equilibrium.wr)])
        code, _ = classify_starts(Z, *POINT, equilibrium=b30.equilibrium)
        assert np.any(code != Outcome.RETURNED)


def test_lyapunov_estimate_returns(b30: Basin) -> None:
    ly = b30.lyapunov
    assert not ly.capped and ly.level > 0
    # its slice lies inside the rays' boundary
    el = ly.slice_ellipse(90)
    assert np.all(b30.contains(el[:, 0], el[:, 1]))
    # starts on the 4-D level set return (independent integrator)
    rng = np.random.default_rng(3)
    L = np.linalg.cholesky(ly.P)
    for _ in range(5):
        u = rng.standard_normal(4)
        u /= np.linalg.norm(u)
        y = np.linalg.solve(L.T, u) * math.sqrt(ly.level)
        z0 = ly.z_eq + y / ly.scale
        assert ly.V(z0)[0] == pytest.approx(ly.level, rel=1e-9)
        assert _returns(b30, z0)
    assert ly.margin(ly.z_eq)[0] == pytest.approx(1.0)


def test_mirror_symmetry(b30: Basin) -> None:
    # (delta, vy, r) -> (-delta, -vy, -r) maps the model onto itself: the basin at -delta
    # is the point reflection of the one at +delta
    m = basin(30.0, -0.012, 250.0)
    assert m.equilibrium.vy == pytest.approx(-b30.equilibrium.vy, rel=1e-9)
    n = b30.angles.size
    mirrored = np.roll(m.radius, -n // 2)
    tol = 2 * b30.settings.rtol * b30.radius + 2 * b30.settings.atol
    assert np.all(np.abs(mirrored - b30.radius) <= tol)
    assert m.margin == pytest.approx(b30.margin, rel=0.03)


def test_sampling_settings_resolve(b30: Basin) -> None:
    # a finer step and twice the rays: the same boundary within what the settings resolve
    fine = basin(*POINT, settings=BasinSettings(dt=0.01, n_rays=128))
    same = fine.radius[::2]
    closed = ~b30.open & ~fine.open[::2]
    rel = np.abs(same - b30.radius)[closed] / b30.radius[closed]
    assert np.median(rel) < 0.01 and np.quantile(rel, 0.9) < 0.03
    assert fine.margin == pytest.approx(b30.margin, rel=0.05)


def test_return_set_does_not_move_the_boundary() -> None:
    # the Lyapunov samples and their seed set the return test's level, not where the
    # boundary is; nor does a return test at a sixteenth of the level instead of a quarter
    import dataclasses

    import vehstab.region.basin as B

    a = basin(*POINT, settings=BasinSettings(n_rays=16, lyapunov_samples=2400, seed=5))
    b = basin(*POINT, settings=BasinSettings(n_rays=16))
    tol = 2 * (a.settings.rtol * b.radius + a.settings.atol)
    assert np.all(np.abs(a.radius - b.radius) <= tol)
    orig = B._frame_for

    def smaller(eq, theta, st, others=()):
        fr, ly = orig(eq, theta, st, others)
        return dataclasses.replace(fr, c_return=fr.c_return / 4), ly

    B._frame_for = smaller
    try:
        a = basin(*POINT, settings=BasinSettings(n_rays=16))
    finally:
        B._frame_for = orig
    tol = 2 * (a.settings.rtol * b.radius + a.settings.atol)
    assert np.all(np.abs(a.radius - b.radius) <= tol)


def test_geometry_by_hand() -> None:
    # a square of side 2 around the origin: margin 1 towards an edge's middle, area 4
    sq = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [-1.0, 1.0], [-1.0, 0.0], [-1.0, -1.0],
                   [0.0, -1.0], [1.0, -1.0]])
    m, d = _polygon_margin(sq)
    assert m == pytest.approx(1.0)
    assert abs(d[0]) == pytest.approx(1.0) or abs(d[1]) == pytest.approx(1.0)
    assert _shoelace(sq) == pytest.approx(4.0)
    # a triangle (0,0), (3,0), (0,4) shifted by (-1,-1): distance from the origin to the
    # hypotenuse 4x + 3y = 5 is 1 (the two legs are at distance 1 too)
    tri = np.array([[-1.0, -1.0], [2.0, -1.0], [-1.0, 3.0]])
    assert _polygon_margin(tri)[0] == pytest.approx(1.0)
    assert _shoelace(tri) == pytest.approx(6.0)


def test_no_stable_equilibrium_names_what_exists() -> None:
    fl, _ = first_loss(30.0, 250.0)
    with pytest.raises(NoStableEquilibrium, match="saddle") as e:
        basin(30.0, fl.delta + 0.01, 250.0)
    assert e.value.equilibria and not any(q.stable for q in e.value.equilibria)


def test_settings_and_roundtrip(b30: Basin) -> None:
    with pytest.raises(ValueError, match="n_rays"):
        BasinSettings(n_rays=4)
    with pytest.raises(ValueError, match="spin_sideslip"):
        BasinSettings(spin_sideslip=0.2)
    with pytest.raises(ValueError, match="unknown basin setting"):
        BasinSettings.from_dict({"rays": 3})
    back = Basin.from_dict(b30.to_dict())
    assert np.array_equal(back.radius, b30.radius) and back.margin == b30.margin
    assert back.open_rays == b30.open_rays
    assert np.allclose(back.boundary, b30.boundary)


def test_margin_map_zero_outside_the_region() -> None:
    d = np.array([0.0, 0.01, 0.03])
    t = np.array([0.0, 300.0])
    st = BasinSettings(n_rays=16)
    mm = margin_map(30.0, d, t, settings=st)
    reg = stability_region(30.0)
    inside = np.array([[bool(reg.contains(di, ti)) for ti in t] for di in d])
    assert np.array_equal(mm.margin > 0, inside)
    assert np.all(mm.area[~inside] == 0)
    # one cell against its own basin
    assert mm.margin[1, 1] == pytest.approx(basin(30.0, 0.01, 300.0, settings=st).margin)


def test_frozen_form_spin_stop() -> None:
    # the frozen-speed form honours max_sideslip (it used to ignore it): a start far
    # outside the basin stops as a spin at |atan(vy / vx)| = 0.5 rad
    run = simulate([0.0, 0.4, 130.8, 132.8], [0.012, 250.0], 10.0, form="equivalent",
                   vx=30.0, settings=SimulationSettings(max_sideslip=0.5))
    assert run.events and run.events[-1].kind == "spin"
    assert abs(math.atan2(run.x[-1, 0], 30.0)) == pytest.approx(0.5, abs=1e-6)
    assert run.t[-1] < 10.0


def test_basin_metrics_by_hand(b30: Basin) -> None:
    from vehstab.ocp.metrics import basin_metrics, held_durations

    assert np.allclose(held_durations([0.0, 0.1, 0.3], 0.5), [0.1, 0.2, 0.2])
    # a run of 2 s at 50 Hz held at the steady turn, except from 1.0 s to 1.5 s, where the
    # yaw rate is 0.3 rad/s off it (far outside the basin: it spins) and from 1.5 to 1.7 s,
    # where the steering is past the fold (no stable equilibrium at all): 0.7 s outside
    t = np.round(np.arange(0, 101) * 0.02, 10)
    z = b30.equilibrium.z
    x = np.tile(np.r_[30.0, z], (t.size, 1))
    u = np.tile([0.012, 250.0], (t.size, 1))
    off = (t >= 1.0 - 1e-9) & (t < 1.5 - 1e-9)
    x[off, 2] += 0.3
    nofold = (t >= 1.5 - 1e-9) & (t < 1.7 - 1e-9)
    u[nofold, 0] = 0.03
    m = basin_metrics(t, x, u, paper_vehicle())
    assert m["time_outside_basin_s"] == pytest.approx(0.7)
    assert m["time_outside_basin_estimate_s"] == pytest.approx(0.7)
    assert m["min_basin_margin"] < 0
    # held at the turn throughout: never outside, margin 1 (the equilibrium itself)
    m = basin_metrics(t, np.tile(np.r_[30.0, z], (t.size, 1)), np.tile([0.012, 250.0],
                                                                      (t.size, 1)),
                      paper_vehicle())
    assert m["time_outside_basin_s"] == 0.0
    assert m["min_basin_margin"] == pytest.approx(1.0, abs=1e-6)
    # inside the basin but outside the Lyapunov estimate: counted by the estimate only
    k = int(np.argmax(b30.radius))
    s = 0.6 * b30.radius[k] * np.array([math.cos(b30.angles[k]), math.sin(b30.angles[k])])
    zz = _start(b30, k, 0.6)
    assert b30.lyapunov.margin(zz)[0] < 0 and np.hypot(*s) > 0
    x2 = np.tile(np.r_[30.0, z], (t.size, 1))
    x2[off, 1:5] = zz
    m = basin_metrics(t, x2, np.tile([0.012, 250.0], (t.size, 1)), paper_vehicle())
    assert m["time_outside_basin_s"] == 0.0
    assert m["time_outside_basin_estimate_s"] == pytest.approx(0.5)


def test_cli_basin(tmp_path, capsys) -> None:
    import json

    from vehstab.cli import main

    out = tmp_path / "b"
    rc = main(["basin", "--vx", "30", "--delta", "0.012", "--tb", "250", "--rays", "16",
               "--no-plot", "--out", str(out), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    d = json.loads((out / "basin.json").read_text())
    assert d["metadata"]["vehstab_version"] and len(d["equilibrium"]) == 4
    assert len(d["boundary"]) == 16 and all(len(p) == 4 for p in d["boundary"])
    assert s["margin"] == pytest.approx(d["margin"]) and d["settings"]["n_rays"] == 16
    assert Basin.from_dict(d["basin"]).margin == d["margin"]
    # outside the region: one line, exit 1; no point given: a user error, exit 2
    assert main(["basin", "--vx", "30", "--delta", "0.03", "--tb", "250", "--out",
                 str(tmp_path / "c")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no stable equilibrium" in err[0]
    assert main(["basin", "--vx", "30", "--out", str(tmp_path / "d")]) == 2
    assert "--delta and --tb" in capsys.readouterr().err
    assert main(["basin", "--vx", "30", "--grid", "3x3", "--rays", "4", "--out",
                 str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err
    assert "--rays" in err and "[8, 4096]" in err and len(err.strip().splitlines()) == 1


def test_basin_metrics_follow_the_road(b30: Basin) -> None:
    from vehstab.ocp.metrics import basin_metrics

    # held at the dry road's turn while the road turns to snow (mu 0.3) at 1.0 s: the snow
    # has no stable turn at 0.012 rad and 250 N m (its region is far smaller), so the
    # second second counts as outside; judged on the dry road throughout, it would not
    t = np.round(np.arange(0, 101) * 0.02, 10)
    x = np.tile(np.r_[30.0, b30.equilibrium.z], (t.size, 1))
    u = np.tile([0.012, 250.0], (t.size, 1))
    mu = np.where(t < 1.0 - 1e-9, 1.0, 0.3)
    car = paper_vehicle()
    assert basin_metrics(t, x, u, car)["time_outside_basin_s"] == 0.0
    assert basin_metrics(t, x, u, car, road_mu=mu)["time_outside_basin_s"] == pytest.approx(1.0)


def test_failed_solves_are_said_not_dropped(b30: Basin, monkeypatch) -> None:
    import dataclasses

    import vehstab.region.basin as B
    from vehstab.ocp.metrics import basin_metrics
    from vehstab.region.equilibria import NotConvergedError
    from vehstab.region.system import theta_vector

    real = B.connected_equilibrium

    def failing(vx, delta, Tb, *a, **kw):
        if abs(delta - 0.03) < 1e-12:
            raise NotConvergedError("forced", B.Status.FAILED, 1.0, np.zeros(4))
        return real(vx, delta, Tb, *a, **kw)

    monkeypatch.setattr(B, "connected_equilibrium", failing)
    # the hand-made run of test_basin_metrics_by_hand: the checks at 1.5 and 1.6 s (steering
    # 0.03 rad) now fail to solve; they are counted as failed, not as outside
    t = np.round(np.arange(0, 101) * 0.02, 10)
    x = np.tile(np.r_[30.0, b30.equilibrium.z], (t.size, 1))
    u = np.tile([0.012, 250.0], (t.size, 1))
    x[(t >= 1.0 - 1e-9) & (t < 1.5 - 1e-9), 2] += 0.3
    u[(t >= 1.5 - 1e-9) & (t < 1.7 - 1e-9), 0] = 0.03
    m = basin_metrics(t, x, u, paper_vehicle())
    assert m["basin_failed_checks"] == 2 and m["time_outside_basin_s"] == pytest.approx(0.5)
    # one start over a (delta, Tb) grid: the failed cell says so
    so = B.start_outcomes([0.1, 0.1, 130.0, 130.0], 30.0, [0.005, 0.03], [100.0],
                          settings=BasinSettings(n_rays=8))
    assert so.failed.tolist() == [[False], [True]]
    assert not so.connected_stable[1, 0] and so.outcome[1, 0] == -1
    # an empty Lyapunov estimate gives no return test: an error, not a basin of radius 0
    theta = theta_vector(*POINT)
    empty = dataclasses.replace(b30.lyapunov, level=0.0)
    with pytest.raises(NotConvergedError, match="Lyapunov estimate is empty"):
        B._frame_for(b30.equilibrium, theta, b30.settings, ly=empty)
