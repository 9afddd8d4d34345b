"""The region's bound as a constraint set: inner margin, half-planes, cache, the deprecated
aliases."""

import json
import multiprocessing as mp
import warnings

import numpy as np
import pytest
from conftest import TEST_BOUND

from vehstab.region import BoundSettings, RegionBound, RegionSettings, first_loss
from vehstab.region.bound import half_planes, region_bound


def _exact(vx, tb, limit=0.15):
    fl, _ = first_loss(vx, tb, settings=RegionSettings(tb_range=(0.0, 1000.0),
                                                       delta_limit=limit))
    return 0.1 if np.isnan(fl.delta) else min(fl.delta, 0.1)


def test_inner_bound_below_exact_first_loss_at_fresh_points(bound):
    """Points the bound never saw (off both grids), exact scans: delta_max is below every
    one of them."""
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(11, 49, 12), rng.uniform(0, 1000, 12)])
    for vx, tb in pts:
        assert bound(vx, tb) <= _exact(vx, tb) + 1e-12, (vx, tb)
    assert np.all(bound.max_violation <= 0)
    # and it is not vacuous: at 30 m/s, Tb = 0 within 2e-3 rad of the exact 0.0090 rad on
    # this coarse grid (speeds 10 m/s apart; the default grid's 3-5 m/s: 0.4e-3 rad)
    assert 0 < _exact(30.0, 0.0) - float(bound(30.0, 0.0)) < 2e-3


def test_numpy_and_casadi_bounds_agree(bound):
    rng = np.random.default_rng(11)
    T = rng.uniform(-50, 1050, 200)
    V = rng.uniform(10, 50, 200)
    fn = bound.function().map(T.size)
    assert np.abs(bound.delta_max(V, T) - np.asarray(fn(V[None, :], T[None, :])).ravel()
                  ).max() < 1e-12
    # the slope of the CasADi function (its exact derivative) against finite differences
    for vx, tb in ((33.0, 312.0), (47.0, 555.0)):
        fd = (bound.delta_max(vx, tb + 1e-3) - bound.delta_max(vx, tb - 1e-3)) / 2e-3
        assert float(bound.slope(vx, tb)) == pytest.approx(float(fd), rel=1e-6, abs=1e-12)


def test_unbounded_gets_the_cap_and_past_lock_is_zero(bound):
    # 30 m/s, 650 N m: no loss of stability up to the scan limit
    assert np.isnan(bound.exact[0, 2, int(650 / 25)])
    assert float(bound(30.0, 650.0)) == pytest.approx(0.1 - bound.margin[0], abs=2e-4)
    # past front-wheel lock (about 825 N m) straight running itself is unstable
    assert float(bound(30.0, 900.0)) == 0.0


def test_half_planes_inside_the_region(bound):
    rng = np.random.default_rng(3)
    tb_bar = rng.uniform(0, 1000, 25)
    vx_bar = rng.uniform(10, 50, 25)
    c, a, area = half_planes(bound, vx_bar, tb_bar, 150.0)
    for k in range(25):
        T = np.clip(np.linspace(tb_bar[k] - 150, tb_bar[k] + 150, 301), 0, 1000)
        line = c[k] + a[k] * (T - tb_bar[k])
        assert np.all(line <= bound(np.full_like(T, vx_bar[k]), T) + 1e-9)
        assert area[k] >= -1e-12
    # against exact first-loss scans on a grid of the window at one stage
    k = int(np.argmin(np.abs(tb_bar - 300)))
    for T in np.linspace(max(tb_bar[k] - 150, 0), tb_bar[k] + 150, 5):
        assert c[k] + a[k] * (T - tb_bar[k]) <= _exact(vx_bar[k], T) + 1e-12


def test_half_plane_is_the_tangent_where_the_bound_is_convex(bound):
    """Fold-bounded part (30 m/s, 200-400 N m): delta_max is convex in Tb, so the line
    touches the bound at the planned Tb and gives up only a thin sliver."""
    c, a, area = half_planes(bound, np.array([30.0]), np.array([300.0]), 100.0)
    assert c[0] == pytest.approx(float(bound(30.0, 300.0)), abs=1e-9)
    assert a[0] > 0
    assert area[0] < 0.02 * float(bound(30.0, 300.0)) * 200


def test_cache_roundtrip_and_corrupt_file(bound, bound_cache):
    st = BoundSettings(**TEST_BOUND)
    again = region_bound(settings=st, cache=bound_cache)
    assert np.array_equal(again.exact, bound.exact, equal_nan=True)
    path = next(bound_cache.glob("region_bound_*.json"))
    text = path.read_text()
    assert "NaN" not in text and json.loads(text)["schema"]
    # a corrupt file is ignored with a warning and recomputed (here: a tiny grid)
    small = BoundSettings(speeds=(20.0, 30.0), tb_step=250.0)
    t1 = region_bound(settings=small, cache=bound_cache)
    p_small = [p for p in bound_cache.glob("region_bound_*.json") if t1.keys[0] in p.name][0]
    p_small.write_text("{not json")
    with pytest.warns(RuntimeWarning, match="ignoring the cached region bound"):
        t2 = region_bound(settings=small, cache=bound_cache)
    assert np.array_equal(t1.exact, t2.exact, equal_nan=True)
    # a foreign file under this key (another vehicle's bound) is not used
    d = json.loads(p_small.read_text())
    d["vehicle"]["m"] = 999.0
    from vehstab.region.bound import _content_hash

    d["content_sha256"] = _content_hash(d)
    p_small.write_text(json.dumps(d))
    with pytest.warns(RuntimeWarning, match="does not match"):
        region_bound(settings=small, cache=bound_cache)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        region_bound(settings=small, cache=bound_cache)  # rewritten: valid again


def _write(args):
    from vehstab.region import RegionBound as RB

    d, path = args
    RB.from_dict(d).save(path)
    return True


def test_two_processes_writing_at_once(bound, tmp_path):
    path = tmp_path / "t.json"
    d = bound.to_dict()
    with mp.get_context("spawn").Pool(2) as pool:
        assert all(pool.map(_write, [(d, path)] * 4))
    back = json.loads(path.read_text())
    back.pop("metadata")
    assert np.array_equal(RegionBound.from_dict(back).exact, bound.exact, equal_nan=True)
    assert not list(tmp_path.glob(".*.tmp"))


def test_bound_settings_errors():
    with pytest.raises(ValueError, match="speeds"):
        BoundSettings(speeds=(30.0,))
    with pytest.raises(ValueError, match="tb_step"):
        BoundSettings(tb_step=0)
    with pytest.raises(ValueError, match="interpolation"):
        BoundSettings(interpolation="cubic")
    with pytest.raises(ValueError, match="unknown region bound setting"):
        BoundSettings.from_dict({"speed": [1, 2]})
    with pytest.raises(TypeError, match="vehicle"):
        region_bound("x")


def test_the_bound_pickles_as_its_arrays(bound):
    """Handed to workers as an object: it pickles without its CasADi Functions, and the
    copy gives the same values and builds its Function again."""
    import pickle

    bound.function()  # a cached CasADi Function that must not travel
    blob = pickle.dumps(bound)
    copy = pickle.loads(blob)
    assert len(blob) < 200_000
    V, T = np.meshgrid([12.0, 33.0, 48.0], np.linspace(0, 1000, 41))
    assert np.array_equal(copy(V, T), bound(V, T))
    assert float(copy.function()(30.0, 300.0)) == float(bound.function()(30.0, 300.0))


def test_clip_to_bound_by_hand(bound):
    from vehstab.region import clip_to_bound

    b = float(bound(30.0, 300.0))
    assert clip_to_bound(bound, 1.0, 30.0, 300.0) == pytest.approx(b)
    assert clip_to_bound(bound, -1.0, 30.0, 300.0, share=0.5) == pytest.approx(-0.5 * b)
    assert clip_to_bound(bound, 0.1 * b, 30.0, 300.0) == pytest.approx(0.1 * b)
    with pytest.raises(ValueError, match="share"):
        clip_to_bound(bound, 0.0, 30.0, 300.0, share=1.5)


def test_the_deprecated_names_still_work_in_their_old_argument_order(bound, bound_cache):
    """RegionTable(Tb, vx), TableSettings, region_table and half_planes of vehstab.ocp keep
    working for one release, each with a DeprecationWarning, and give the same numbers."""
    from vehstab import ocp

    with pytest.warns(DeprecationWarning, match="region_bound"):
        t = ocp.region_table(settings=BoundSettings(**TEST_BOUND), cache=bound_cache)
    assert float(t(300.0, 30.0)) == float(bound(30.0, 300.0))
    assert float(t.function()(300.0, 30.0)) == float(bound.function()(30.0, 300.0))
    with pytest.warns(DeprecationWarning):
        c0, a0, _ = ocp.half_planes(t, np.array([300.0]), np.array([30.0]), 100.0)
    c1, a1, _ = half_planes(bound, np.array([30.0]), np.array([300.0]), 100.0)
    assert (c0[0], a0[0]) == (c1[0], a1[0])
    with pytest.warns(DeprecationWarning, match="BoundSettings"):
        ocp.TableSettings(speeds=(10.0, 20.0))
    with pytest.warns(DeprecationWarning, match="bound="):
        ocp.LTVMPC(table=bound)


# ----------------------------------------------------------------------------- rounding
def test_a_rounded_kink_by_hand():
    """D relu(x) + _rounded_kink(x, w, D): a convex kink (D = 2, w = 3) is lowered by
    4 w / 27 D = 8/9 at x = -w/3 and not at all outside [-w, 0]; a concave one (D = -2) by
    w / 4 |D| = 1.5 at 0, not outside [-w, w]; both continuously differentiable."""
    from vehstab.region.bound import _rounded_kink

    w = 3.0
    k = lambda x, D: float(_rounded_kink(np.float64(x), w, D, np))  # noqa: E731
    assert k(-1.0, 2.0) == pytest.approx(-8 / 9, abs=1e-15)
    assert k(0.0, -2.0) == pytest.approx(-1.5, abs=1e-15)
    for x in (-4.0, -3.0, 0.0, 0.5, 3.0, 7.0):
        assert k(x, 2.0) == 0.0
    for x in (-4.0, -3.0, 3.0, 7.0):
        assert k(x, -2.0) == 0.0
    xs = np.linspace(-5, 5, 2001)
    for D in (2.0, -2.0):
        f = D * np.maximum(xs, 0) + _rounded_kink(xs, w, D, np)
        assert np.all(f <= D * np.maximum(xs, 0) + 1e-15)  # below the kinked function
        slope = np.diff(f) / np.diff(xs)
        assert np.abs(np.diff(slope)).max() < 0.02  # no jump in slope (C1), 2 |D| before


def test_the_rounded_bound_is_below_the_bound_and_equal_away_from_the_grid_lines(bound, rng):
    """Random (vx, Tb): never above delta_max; equal to it farther than the rounding's
    half-width from every Tb grid line; lowered by at most w/4 of the largest slope change
    along Tb (the concave kink's bound, above the convex one's 4w/27)."""
    V = rng.uniform(10.0, 50.0, 3000)
    T = rng.uniform(0.0, 1000.0, 3000)
    h = bound.tb[1] - bound.tb[0]
    E, _ = bound.values()
    slope = np.diff(E, axis=1) / h
    worst_kink = np.abs(np.diff(slope, axis=1)).max()
    for r in (1.0, 0.4):
        d = bound.rounded(V, T, rounding=r) - bound.delta_max(V, T)
        assert d.max() <= 1e-15
        far = np.abs(T - h * np.round(T / h)) > 0.5 * r * h
        assert far.sum() > (100 if r < 1 else -1)  # at r = 1 no Tb is far from a line
        assert np.all(np.abs(d[far]) < 1e-14)
        assert np.any(d[~far] < -1e-6)  # and it does round somewhere
        assert d.min() >= -(0.5 * r * h) / 4 * worst_kink - 1e-12


def test_the_rounded_bound_is_c1_across_a_tb_grid_line(bound):
    """d/dTb on either side of a Tb grid line agree to the rounding's own curvature; the
    bilinear bound's slope jumps there. Along vx both keep the grid speeds' kinks."""
    import casadi as ca

    f1, f0 = bound.function(None, 1.0), bound.function(None, 0.0)
    v, t = ca.MX.sym("v"), ca.MX.sym("t")
    jumps = {}
    for name, f in (("rounded", f1), ("bilinear", f0)):
        J = ca.Function("J", [v, t], [ca.jacobian(f(v, t), ca.vertcat(v, t))])
        tk = 300.0  # a grid line of the test grid (25 N m steps)
        a = np.array(J(35.0, tk - 1e-7)).ravel()
        b = np.array(J(35.0, tk + 1e-7)).ravel()
        c = np.array(J(30.0 - 1e-7, 410.0)).ravel()
        d = np.array(J(30.0 + 1e-7, 410.0)).ravel()
        jumps[name] = (abs(a[1] - b[1]), abs(c[0] - d[0]))
    big_t, big_v = jumps["bilinear"]
    assert big_t > 1e-6 and big_v > 1e-6  # the grid has kinks there
    assert jumps["rounded"][0] < 1e-4 * big_t
    assert jumps["rounded"][1] > 0.5 * big_v


def test_a_window_of_rows_is_the_whole_grid_there(bound, rng):
    """The parametric form over 3 of the grid's speeds equals the full grid's between
    them (rounded and not), and window() picks the fewest rows covering a span."""
    assert bound.window(21.0, 29.0) == (1, 2)
    assert bound.window(19.0, 31.0) == (0, 4)
    assert bound.window(5.0, 80.0) == (0, 5)
    for r in (0.0, 1.0):
        full = bound.function(None, r)
        f = bound.parametric_function(r, 3)
        E, m = bound.flat_values(None, (1, 3), r)
        for _ in range(20):
            vx, tb = rng.uniform(21.0, 39.0), rng.uniform(0.0, 1000.0)
            assert float(f(vx, tb, E, m)) == pytest.approx(float(full(vx, tb)), abs=1e-14)
    with pytest.raises(ValueError, match=r"rows = 1 is outside the allowed range \[2, 5\]"):
        bound.parametric_function(0.0, 1)
    with pytest.raises(ValueError, match=r"rounding = 2 is outside the allowed range"):
        bound.function(None, 2)
