import numpy as np
import pytest

from vehstab.region import RegionSettings, boundary_sensitivity, first_loss, sweep


@pytest.mark.parametrize("vx,tb", [(30.0, 300.0), (45.0, 100.0)])
def test_sensitivities_match_finite_differences(vehicle, vx, tb):
    s = boundary_sensitivity(vx, tb, vehicle)
    assert s.kind == "fold"
    assert s.delta == pytest.approx(first_loss(vx, tb, vehicle)[0].delta, rel=1e-12)
    for name in ("mu", "beta", "front.Dy", "rear.By", "m", "lf"):
        val = vehicle.get(name)
        h = 1e-4 * val
        up = first_loss(vx, tb, vehicle.with_values({name: val + h}))[0].delta
        dn = first_loss(vx, tb, vehicle.with_values({name: val - h}))[0].delta
        fd = (up - dn) / (2 * h)
        assert s.derivative[s.names.index(name)] == pytest.approx(fd, rel=1e-5, abs=1e-12)
    # speed too
    h = 1e-3
    fd = (first_loss(vx + h, tb, vehicle)[0].delta - first_loss(vx - h, tb, vehicle)[0].delta) / (
        2 * h)
    assert s.derivative[s.names.index("vx")] == pytest.approx(fd, rel=1e-5)
    # a ranking table with the largest elasticities first
    rank = s.ranking()
    assert abs(rank[0][1]) >= abs(rank[-1][1])
    assert "elasticity" in s.table()


def test_sensitivity_needs_a_boundary(vehicle):
    with pytest.raises(ValueError, match="no fold or Hopf boundary"):
        boundary_sensitivity(30.0, 620.0, vehicle)


_ST = RegionSettings(tb_range=(0.0, 600.0), n_tb=5, refine=2)


def test_serial_sweep_shapes(vehicle):
    r = sweep({"mu": [0.9, 1.0], "beta": [0.6, 0.7]}, [30.0], vehicle, _ST, executor="serial",
              progress=False, n_tb_out=11)
    assert r.delta_max.shape == (2, 2, 1, 11) and r.area.shape == (2, 2, 1)
    # without braking less grip means a smaller region; under braking the low-grip front
    # tyre loses lateral force faster (combined slip), so its boundary rises faster
    low, high = r.delta_max[0, 1, 0], r.delta_max[1, 1, 0]
    assert low[0] < high[0]
    assert (low[5] - low[0]) > (high[5] - high[0])
    with pytest.raises(ValueError, match="unknown vehicle parameter"):
        sweep({"grip": [1.0]}, [30.0], vehicle, _ST, executor="serial")


@pytest.mark.dask
@pytest.mark.slow
def test_dask_sweep_equals_serial(vehicle):
    pytest.importorskip("dask.distributed")
    from dask.distributed import Client, LocalCluster

    grid = {"mu": [0.9, 1.0]}
    serial = sweep(grid, [30.0, 40.0], vehicle, _ST, executor="serial", progress=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        par = sweep(grid, [30.0, 40.0], vehicle, _ST, client=client, progress=False)
        # the basin's margin map takes the same executor (issue 24): equal to the serial one
        from vehstab.region.basin import BasinSettings, margin_map

        bst = BasinSettings(n_rays=8)
        mm_d = margin_map(30.0, [0.0, 0.01], [0.0, 300.0], settings=bst, executor=client)
    mm_s = margin_map(30.0, [0.0, 0.01], [0.0, 300.0], settings=bst)
    assert np.array_equal(mm_d.margin, mm_s.margin) and mm_d.status.value == "success"
    assert np.array_equal(par.speeds, serial.speeds)
    assert np.allclose(par.delta_max, serial.delta_max, equal_nan=True, rtol=0, atol=0)
    assert np.allclose(par.area, serial.area, rtol=0, atol=0)
