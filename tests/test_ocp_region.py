"""The region as a constraint set: table, inner margin, half-planes, cache."""

import json
import multiprocessing as mp
import warnings

import numpy as np
import pytest
from conftest import TEST_TABLE

from vehstab.ocp import RegionTable, TableSettings, half_planes, region_table
from vehstab.region import RegionSettings, first_loss


def _exact(vx, tb, limit=0.15):
    fl, _ = first_loss(vx, tb, settings=RegionSettings(tb_range=(0.0, 1000.0),
                                                       delta_limit=limit))
    return 0.1 if np.isnan(fl.delta) else min(fl.delta, 0.1)


def test_inner_bound_below_exact_first_loss_at_fresh_points(table):
    """Points the table never saw (off both grids), exact scans: the inner bound is
    below every one of them."""
    rng = np.random.default_rng(7)
    pts = np.column_stack([rng.uniform(11, 49, 12), rng.uniform(0, 1000, 12)])
    for vx, tb in pts:
        assert table(tb, vx) <= _exact(vx, tb) + 1e-12, (vx, tb)
    assert table.max_violation <= 0
    # and it is not vacuous: at 30 m/s, Tb = 0 within 2e-3 rad of the exact 0.0090 rad on
    # this coarse grid (speeds 10 m/s apart; the default grid's 3-5 m/s: 0.4e-3 rad)
    assert 0 < _exact(30.0, 0.0) - float(table(0.0, 30.0)) < 2e-3


def test_numpy_and_casadi_bounds_agree(table):
    rng = np.random.default_rng(11)
    T = rng.uniform(-50, 1050, 200)
    V = rng.uniform(5, 55, 200)
    fn = table.function().map(T.size)
    assert np.abs(table.evaluate(T, V) - np.asarray(fn(T[None, :], V[None, :])).ravel()
                  ).max() < 1e-12
    # the slope of the CasADi function (its exact derivative) against finite differences
    for tb, vx in ((312.0, 33.0), (555.0, 47.0)):
        fd = (table.evaluate(tb + 1e-3, vx) - table.evaluate(tb - 1e-3, vx)) / 2e-3
        assert float(table.slope(tb, vx)) == pytest.approx(float(fd), rel=1e-6, abs=1e-12)


def test_unbounded_gets_the_cap_and_past_lock_is_zero(table):
    # 30 m/s, 650 N m: no loss of stability up to the scan limit
    assert np.isnan(table.exact[2, int(650 / 25)])
    assert float(table(650.0, 30.0)) == pytest.approx(0.1 - table.margin, abs=2e-4)
    # past front-wheel lock (about 825 N m) straight running itself is unstable
    assert float(table(900.0, 30.0)) < 1e-4


def test_half_planes_inside_the_region(table):
    rng = np.random.default_rng(3)
    tb_bar = rng.uniform(0, 1000, 25)
    vx_bar = rng.uniform(10, 50, 25)
    c, a, area = half_planes(table, tb_bar, vx_bar, 150.0)
    for k in range(25):
        T = np.clip(np.linspace(tb_bar[k] - 150, tb_bar[k] + 150, 301), 0, 1000)
        line = c[k] + a[k] * (T - tb_bar[k])
        assert np.all(line <= table(T, np.full_like(T, vx_bar[k])) + 1e-9)
        assert area[k] >= -1e-12
    # against exact first-loss scans on a grid of the window at one stage
    k = int(np.argmin(np.abs(tb_bar - 300)))
    for T in np.linspace(max(tb_bar[k] - 150, 0), tb_bar[k] + 150, 5):
        assert c[k] + a[k] * (T - tb_bar[k]) <= _exact(vx_bar[k], T) + 1e-12


def test_half_plane_is_the_tangent_where_the_bound_is_convex(table):
    """Fold-bounded part (30 m/s, 200-400 N m): delta_max is convex in Tb, so the line
    touches the bound at the planned Tb and gives up only a thin sliver."""
    c, a, area = half_planes(table, np.array([300.0]), np.array([30.0]), 100.0)
    assert c[0] == pytest.approx(float(table(300.0, 30.0)), abs=1e-9)
    assert a[0] > 0
    assert area[0] < 0.02 * float(table(300.0, 30.0)) * 200


def test_cache_roundtrip_and_corrupt_file(table, table_cache):
    st = TableSettings(**TEST_TABLE)
    again = region_table(settings=st, cache=table_cache)
    assert np.array_equal(again.exact, table.exact, equal_nan=True)
    path = next(table_cache.glob("region_table_*.json"))
    text = path.read_text()
    assert "NaN" not in text and json.loads(text)["schema"]
    # a corrupt file is ignored with a warning and recomputed (here: a tiny grid)
    small = TableSettings(speeds=(20.0, 30.0), tb_step=250.0)
    t1 = region_table(settings=small, cache=table_cache)
    p_small = [p for p in table_cache.glob("region_table_*.json") if t1.key in p.name][0]
    p_small.write_text("{not json")
    with pytest.warns(RuntimeWarning, match="ignoring the cached region table"):
        t2 = region_table(settings=small, cache=table_cache)
    assert np.array_equal(t1.exact, t2.exact, equal_nan=True)
    # a foreign file under this key (another vehicle's table) is not used
    d = json.loads(p_small.read_text())
    d["vehicle"]["m"] = 999.0
    p_small.write_text(json.dumps(d))
    with pytest.warns(RuntimeWarning, match="does not match"):
        region_table(settings=small, cache=table_cache)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        region_table(settings=small, cache=table_cache)  # rewritten: valid again


def _write(args):
    from vehstab.ocp import RegionTable as RT

    d, path = args
    RT.from_dict(d).save(path)
    return True


def test_two_processes_writing_at_once(table, tmp_path):
    path = tmp_path / "t.json"
    d = table.to_dict()
    with mp.get_context("spawn").Pool(2) as pool:
        assert all(pool.map(_write, [(d, path)] * 4))
    back = json.loads(path.read_text())
    back.pop("metadata")
    assert np.array_equal(RegionTable.from_dict(back).exact, table.exact, equal_nan=True)
    assert not list(tmp_path.glob(".*.tmp"))


def test_table_settings_errors():
    with pytest.raises(ValueError, match="speeds"):
        TableSettings(speeds=(30.0,))
    with pytest.raises(ValueError, match="tb_step"):
        TableSettings(tb_step=0)
    with pytest.raises(ValueError, match="interpolation"):
        TableSettings(interpolation="cubic")
    with pytest.raises(ValueError, match="unknown region table setting"):
        TableSettings.from_dict({"speed": [1, 2]})
    with pytest.raises(TypeError, match="vehicle"):
        region_table("x")
