"""Tests for the bugs the trust issue planted and the suite used to miss: each fails on
its planted version."""

import numpy as np
import pytest

from vehstab.models import InputSignal, SimulationSettings, build_model, paper_vehicle, simulate
from vehstab.region import EqType, classify, find_equilibria, solve_equilibria, stability_region
from vehstab.region.boundary import BoundarySegment
from vehstab.region.stability import StabilityRegion, _crossings

FOLD = 267.079421  # N m, the fold at 30 m/s, 0.015 rad (augmented system, test_continuation)


def test_stable_means_all_eigenvalues_in_the_left_half_plane_near_a_fold():
    """1e-6 N m past the fold the newborn saddle's leading eigenvalue is about +2e-4: a
    threshold of +1e-3 instead of 0 would call it stable."""
    eqs = find_equilibria(30.0, 0.015, FOLD + 1e-6)
    assert len(eqs) == 3
    tiny = [e for e in eqs if 0 < max(e.eigenvalues.real) < 1e-3]
    assert tiny, "the test point must hold a barely unstable equilibrium"
    for e in eqs:
        assert e.stable == bool(np.all(e.eigenvalues.real < 0))
        assert e.type == classify(e.eigenvalues)
        assert e.stable == (e.type in (EqType.STABLE_NODE, EqType.STABLE_FOCUS))
    # the batched path agrees, started at each equilibrium
    n = len(eqs)
    g = solve_equilibria(np.full(n, 30.0), np.full(n, 0.015), np.full(n, FOLD + 1e-6),
                         guess=np.array([e.z for e in eqs]))
    assert np.array_equal(g.stable, [e.stable for e in eqs])


class _Line:
    """A synthetic straight piece delta = d0 + k (Tb - t0) (exact = guess)."""

    def __init__(self, t0, t1, d0, k):
        self.T = np.linspace(t0, t1, 11)
        self.X = np.zeros((11, 5))
        self.X[:, 4] = d0 + k * (self.T - t0)

    def guess(self, tb):
        return np.r_[np.zeros(4), np.interp(tb, self.T, self.X[:, 4])]

    exact = guess


def test_two_crossing_pieces_switch_where_they_cross():
    """Overlapping pieces (planted bug: the upper instead of the lower one): their
    crossing is located, and at a switch the region takes the smaller side."""
    a, b = _Line(0.0, 200.0, 0.020, 1e-4), _Line(50.0, 150.0, 0.010, 4e-4)
    # a: 0.025 at 50, b: 0.010 at 50; equal where 0.02 + 1e-4 t = 0.01 + 4e-4 (t - 50)
    t_x = (0.02 - 0.01 + 0.02) / 3e-4  # 100 N m
    (c,) = _crossings(a, b, 0.0, 150.0)
    assert c == pytest.approx(t_x, abs=1e-6)
    from vehstab.region import RegionSettings

    st = RegionSettings(tb_range=(0.0, 150.0))
    segs = (BoundarySegment("hopf", 0.0, 50.0, np.array([0.0, 50.0]), np.array([0.01, 0.01]),
                            "test"),
            BoundarySegment("fold", 50.0, 150.0, np.array([50.0, 150.0]),
                            np.array([0.03, 0.04]), "test"))
    r = StabilityRegion(30.0, st, (), (), np.zeros(0), np.zeros(0), (), segments=segs)
    assert float(r.delta_max(50.0)) == pytest.approx(0.01)  # the smaller side
    assert float(r.delta_max(49.0)) == pytest.approx(0.01)
    assert float(r.delta_max(100.0)) == pytest.approx(0.035)
    assert np.isnan(r.delta_max(151.0)) and r.kind_at(120.0) == "fold"


def test_boundary_csv_tb_column_in_newton_metres(tmp_path):
    r = stability_region(30.0)
    data = np.genfromtxt(r.to_csv(tmp_path / "b.csv"), delimiter=",", skip_header=1,
                         usecols=(0, 1))
    head = (tmp_path / "b.csv").read_text().splitlines()[0]
    assert head.startswith("Tb,delta_max")
    assert np.allclose(data[:, 0], r.boundary_tb)  # N m, not kN m
    assert data[:, 0].max() == pytest.approx(900.0) and data[0, 0] == 0.0
    # and the value at 250 N m read from the file matches the region's
    i = int(np.argmin(np.abs(data[:, 0] - 250.0)))
    assert data[i, 1] == pytest.approx(float(r.delta_max(data[i, 0])), abs=1e-9)


@pytest.mark.parametrize("band", [1.0, 60.0])
def test_release_inside_a_segment_respects_the_lock_band(band):
    """The brake torque falls linearly inside one segment: the front wheel, locked,
    rolls again only where its lock margin reaches the band (not where it crosses 0)."""
    car = paper_vehicle()
    w = 30 / car.Re
    sig = InputSignal([0.0, 0.6, 2.6], [[0.0, 1400.0], [0.0, 1400.0], [0.0, 200.0]],
                      kind="linear")
    run = simulate([30, 0, 0, w, w], sig, 2.6, car,
                   settings=SimulationSettings(lock_band=band))
    rel = [e for e in run.events if e.kind == "release" and e.wheel == "front"]
    lock = [e for e in run.events if e.kind == "lock" and e.wheel == "front"]
    assert lock and rel and lock[0].t < 0.6 < rel[0].t < 2.6  # released inside a segment
    model = build_model("original")
    p = model.p(car)
    i = int(np.argmin(np.abs(run.t - rel[0].t)))
    x = run.x[i].copy()
    x[3] = 0.0  # the locked state at the release instant
    margin = float(np.asarray(model.lock(x, sig(rel[0].t), p))[0, 0])
    assert margin == pytest.approx(band, abs=0.05 * band + 0.5)
