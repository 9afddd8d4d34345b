"""Tests for the bugs the trust issue planted and the suite used to miss: each fails on
its planted version."""

import numpy as np
import pytest

from vehstab.models import InputSignal, SimulationSettings, build_model, paper_vehicle, simulate
from vehstab.region import EqType, classify, find_equilibria, solve_equilibria, stability_region
from vehstab.region.stability import FirstLoss, _envelope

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


def test_envelope_is_the_lower_one():
    """Overlapping pieces: the boundary is the first loss, the smaller delta."""
    pieces = [("fold", np.array([0.0, 100.0]), np.array([0.020, 0.030])),
              ("hopf", np.array([50.0, 150.0]), np.array([0.010, 0.050]))]
    samples = [FirstLoss(0.0, 0.020, "fold", np.zeros(4))]
    tb, dl, kd = _envelope(samples, pieces)
    # at 50 N m: fold 0.025 against hopf 0.010 -> the hopf piece bounds the region
    j = int(np.flatnonzero(np.isclose(tb, 50.0))[0])
    assert dl[j] == pytest.approx(0.010) and kd[j] == "hopf"
    # at 100 N m both give 0.030 (hopf: 0.010 + 0.04 * 50/100)
    k = int(np.flatnonzero(np.isclose(tb, 100.0))[0])
    assert dl[k] == pytest.approx(0.030)
    assert dl[0] == 0.020 and kd[0] == "fold"  # the sample itself at its own Tb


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
