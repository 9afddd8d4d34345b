"""The region's boundary against its definition, the first loss of stability along delta,
and its independence of the sampling settings (trust issue, items 1 and 2)."""

import numpy as np
import pytest

from vehstab.models import paper_vehicle
from vehstab.region import RegionSettings, first_loss, stability_region
from vehstab.region.boundary import SWITCH_TOL


def _truth(vx, tb, st):
    """delta_max by definition: the first loss (the limit where none, 0 where straight
    running is unstable)."""
    fl = first_loss(vx, float(tb), None, st)[0]
    return st.delta_limit if np.isnan(fl.delta) else fl.delta


def _dense_grid(r, step=10.0, near=5.0, fine=0.25, window=0.01):
    """A coarse grid over the range, 0.25 N m steps within 5 N m of every switch and
    segment end, outside +-0.01 N m windows around each located switch."""
    lo, hi = r.settings.tb_range
    pts = [np.arange(lo, hi + 1e-9, step)]
    ends = sorted({sg.tb_lo for sg in r.segments} | {sg.tb_hi for sg in r.segments})
    for e in ends:
        pts.append(np.arange(e - near, e + near + 1e-9, fine))
    g = np.unique(np.clip(np.concatenate(pts), lo, hi))
    sw = np.array([t for t, *_ in r.switches()])
    if sw.size:
        g = g[np.min(np.abs(g[:, None] - sw[None, :]), axis=1) > window]
    return g


@pytest.mark.slow
@pytest.mark.parametrize("vx", [30.0, 40.0, 50.0])
def test_delta_max_equals_first_loss_on_a_dense_grid(vx):
    """Item 1: delta_max is the first loss to 1e-6 rad everywhere outside +-0.01 N m of
    each switch, and every switch is located to 1e-3 N m (it was 7.5e-2 rad off at 589.5
    N m at 30 m/s, interpolated across a fold -> Hopf switch)."""
    r = stability_region(vx)
    assert r.status.ok and not r.failures
    g = _dense_grid(r)
    truth = np.array([_truth(vx, t, r.settings) for t in g])
    err = np.abs(r.delta_max(g) - truth)
    assert err.max() < 1e-6, (g[np.argmax(err)], err.max())
    # every switch is a real change of source, bracketed to SWITCH_TOL by scans
    for t, _k0, _k1 in r.switches():
        a, b = _truth(vx, t - SWITCH_TOL, r.settings), _truth(vx, t + SWITCH_TOL, r.settings)
        assert abs(a - float(r.delta_max(t - SWITCH_TOL))) < 1e-6
        assert abs(b - float(r.delta_max(t + SWITCH_TOL))) < 1e-6


@pytest.mark.slow
def test_the_hopf_stretch_at_30_is_found_and_bounded():
    """At 30 m/s a Hopf curve from the Bogdanov-Takens point bounds the region for about
    1.2 N m past the fold's end: no first-loss sample falls in it."""
    r = stability_region(30.0)
    hopf = [sg for sg in r.segments if sg.kind == "hopf"]
    assert len(hopf) == 1 and 1.0 < hopf[0].tb_hi - hopf[0].tb_lo < 1.5
    assert hopf[0].source.startswith("hopf curve") and hopf[0].exact
    assert r.kind_at(589.0) == "hopf"
    assert float(r.delta_max(589.5)) == pytest.approx(_truth(30.0, 589.5, r.settings), abs=1e-6)
    # the fold segment before it ends at the Bogdanov-Takens point
    bt = [sp for c in r.curves for sp in c.special_points if sp.kind == "bogdanov_takens"]
    assert any(abs(sp.value - hopf[0].tb_lo) < SWITCH_TOL for sp in bt)


@pytest.mark.slow
def test_the_region_does_not_depend_on_the_sampling():
    """Item 2: two scans, 41 scans or a range to 1e6 N m give the default boundary to
    1e-6 rad (n_tb=2 gave 0.062 for 0.026 at 500 N m; tb_range (0, 1e6) a third of the
    area)."""
    ref = stability_region(30.0)
    g = _dense_grid(ref, step=5.0, near=2.0, fine=0.5, window=0.01)
    d0 = ref.delta_max(g)
    for st in (RegionSettings(n_tb=2), RegionSettings(n_tb=41),
               RegionSettings(tb_range=(0.0, 1e6))):
        r = stability_region(30.0, settings=st)
        assert r.status.ok
        err = np.abs(r.delta_max(g) - d0)
        assert err.max() < 1e-6, (st, g[np.argmax(err)], err.max())
        assert [k for _, k, _ in r.switches()][:4] == [k for _, k, _ in ref.switches()][:4]
    # beyond the rolling limit straight running locks a wheel: delta_max = 0
    big = stability_region(30.0, settings=RegionSettings(tb_range=(0.0, 1e6)))
    assert float(big.delta_max(2e5)) == 0.0 and big.kind_at(2e5) == "wheel_lock"
    assert big.area == pytest.approx(ref.area, rel=1e-6)


def test_rolling_torque_limit_is_the_tyres_longitudinal_peak():
    car = paper_vehicle()
    lim = car.rolling_torque_limit
    assert lim == pytest.approx(min(car.mu * car.front.Dx * car.Re / car.beta,
                                    car.mu * car.rear.Dx * car.Re / (1 - car.beta)))
    # above it no rolling straight-running state exists: the first loss is at delta = 0
    fl = first_loss(30.0, 1.05 * lim)[0]
    assert fl.delta == 0.0 and fl.kind == "wheel_lock"


def test_no_bound_and_outside_the_range_are_told_apart(tmp_path):
    """No bound up to the limit is the limit with kind delta_limit (API, CSV, JSON);
    outside the computed range the API gives NaN and nothing is written."""
    r = stability_region(40.0, settings=RegionSettings(tb_range=(600.0, 700.0), n_tb=3))
    assert r.kind_at(650.0) == "delta_limit"
    assert float(r.delta_max(650.0)) == r.settings.delta_limit
    assert np.isnan(r.delta_max(500.0)) and r.kind_at(500.0) == ""
    rows = r.to_csv_text().splitlines()[1:]
    assert all(row.split(",")[1] not in ("", "nan") for row in rows)
    assert any(row.endswith(",delta_limit") for row in rows)
    d = r.to_dict()
    assert None not in d["boundary"]["delta_max"]
    assert "delta_limit" in d["boundary"]["kind"]


def test_a_piece_seeded_at_a_bogdanov_takens_point_starts_on_it():
    """A Hopf curve seeded at a Bogdanov-Takens point has that point as its first curve
    point, where the critical pair is a double zero: real or complex by rounding. The
    piece starts on it either way (a 9e-12 N m shift of the located point once moved the
    piece's start to the next curve point, and split the boundary's Hopf segment)."""
    from vehstab.core.status import Status
    from vehstab.region.boundary import curve_pieces
    from vehstab.region.continuation import Branch, SpecialPoint
    from vehstab.region.stability import _loses_stability

    lam = np.array([588.56, 588.70, 589.0, 589.3])
    z = np.column_stack([np.zeros((4, 4)), [0.0456, 0.0462, 0.0475, 0.0490]])
    stable_rest = [-3.0 + 0j, -20.0 + 0j]
    for pair in ([1e-10 + 0j, -1e-10 + 0j], [0.0 + 1e-8j, 0.0 - 1e-8j]):
        ev = np.array([pair + stable_rest] + [[0.0 + 1j * w, 0.0 - 1j * w] + stable_rest
                                              for w in (0.5, 0.9, 1.2)])
        bt = SpecialPoint("bogdanov_takens", "Tb", 588.56 + 9e-12, z[0], ev[0], 0, 0.0)
        c = Branch("Tb", lam, z, ev, np.zeros(4, bool), (bt,), "range_end", Status.SUCCESS,
                   ("vy", "r", "wf", "wr", "delta"))
        pcs = curve_pieces(c, "hopf", 1, None, _loses_stability)
        assert len(pcs) == 1 and pcs[0].T[0] == lam[0] and pcs[0].T[-1] == lam[-1]


def test_the_stability_guard_finds_a_hopf_pair_inside_one_step():
    """At 30 m/s and 589.75 N m the branch loses stability in a Hopf point at 0.05257 rad
    and regains it at 0.05380 rad. One step of the scans (0.005 rad) spans both, so a scan
    without ``guard_stability`` sees no loss. With it (the region's default) the step is
    halved where the largest real part, as a quadratic through three points, rises above
    zero inside it. The scan then finds the pair that a 25x finer step finds, at one more
    point's cost, and the region is bounded by the Hopf curve up to its turning point in
    Tb, located exactly."""
    off = RegionSettings(scan_options={"guard_stability": False})
    unguarded = first_loss(30.0, 589.75, None, off)
    guarded = first_loss(30.0, 589.75)
    fine = first_loss(30.0, 589.75, None,
                      RegionSettings(scan_options={"h_max": 0.02, "h0": 0.02,
                                                     "guard_stability": False}))[0]
    assert np.isnan(unguarded[0].delta)  # what the guard is for
    assert guarded[0].kind == fine.kind == "hopf"
    assert abs(guarded[0].delta - fine.delta) < 1e-9
    hopf = [s.value for s in guarded[1].special_points if s.kind == "hopf"]
    assert len(hopf) == 2 and hopf[1] - hopf[0] < 2e-3
    assert guarded[1].n_points <= unguarded[1].n_points + 3
    # far from such a pair the guard changes nothing
    a, b = first_loss(30.0, 300.0, None, off)[0], first_loss(30.0, 300.0)[0]
    assert a.kind == b.kind and abs(a.delta - b.delta) < 1e-12
    # the region: the Hopf segment reaches the Hopf curve's turning point in Tb, where
    # the pair merges (a fine scan just past it sees no loss)
    r = stability_region(30.0)
    hopf_seg = [sg for sg in r.segments if sg.kind == "hopf"][0]
    turn = [sp.value for c in r.curves for sp in c.special_points
            if sp.kind == "turning_point"]
    assert float(r.delta_max(589.75)) == pytest.approx(fine.delta, abs=1e-6)
    past = first_loss(30.0, hopf_seg.tb_hi + 2 * SWITCH_TOL, None,
                      RegionSettings(scan_options={"h_max": 0.02, "h0": 0.02}))[0]
    assert np.isnan(past.delta) and 589.755 < hopf_seg.tb_hi < 589.765, (hopf_seg, turn)
    assert min(abs(t - hopf_seg.tb_hi) for t in turn) < SWITCH_TOL


@pytest.mark.slow
def test_the_fold_ends_where_fine_scans_say_at_20_m_s():
    """At 20 m/s the fold boundary ends near 581.5 N m, where the branch's fold pair
    vanishes (past it nothing bounds the region up to the delta limit). Scans with the
    default steps (0.5) used to jump there to another sheet of the branch, 0.003 rad
    away: a scans-only sliver at 0.058 rad up to 581.78 N m. The region now agrees with
    scans 50 times finer, on both sides of its switch."""
    r = stability_region(20.0)
    assert not [sg for sg in r.segments if sg.source == "first-loss scans"]
    sw = [t for t, a, b in r.switches() if (a, b) == ("fold", "delta_limit")]
    assert len(sw) == 1 and 581.4 < sw[0] < 581.6
    fine = RegionSettings(scan_options={"h_max": 0.01, "h0": 0.01})
    tb = np.r_[581.0, 581.3, sw[0] - 2 * SWITCH_TOL, sw[0] + 2 * SWITCH_TOL, 581.7, 581.9]
    truth = np.array([_truth(20.0, t, fine) for t in tb])
    assert np.max(np.abs(r.delta_max(tb) - truth)) < 1e-7, (r.delta_max(tb), truth)


def test_refine_scans_by_hand():
    """A quadratic is reproduced by every stencil (the cubic inside, the quadratic at the
    ends), so every first midpoint agrees: one scan per starting interval (4 by hand), and
    the nodes put in between keep the line within the tolerance; a smooth
    non-polynomial stretch ends within it too, a midpoint of another label is left out,
    and a kink is refined down to the floor."""
    from vehstab.region.stability import refine_scans

    tol = 1e-7
    calls: list[float] = []

    def cubic(t: float) -> float:
        calls.append(t)
        return 0.009 + 0.03 * (t - 0.5) ** 2 - 0.01 * (t - 0.5)

    start = {t: cubic(t) for t in (0.5, 0.55, 0.6, 0.65, 0.7)}
    calls.clear()
    out, unchecked = refine_scans(cubic, start, tol)
    assert len(calls) == 4 and unchecked == 0
    T = np.array(sorted(out))
    tt = np.linspace(0.5, 0.7, 4001)
    assert np.max(np.abs(np.interp(tt, T, [out[t] for t in T]) - [cubic(t) for t in tt])) < tol
    # h^2/8 |f''| <= tol on each of the 8 halves (f'' = 0.06): ceil(0.025 sqrt(0.06 / 8e-7))
    # = 7 pieces each, 8 * 7 + 1 nodes
    assert T.size == 8 * 7 + 1

    def smooth(t: float) -> float:
        return 1e-3 * np.exp(8.0 * t)

    out, _ = refine_scans(smooth, {t: smooth(t) for t in np.linspace(0.0, 0.2, 5)}, tol)
    T = np.array(sorted(out))
    tt = np.linspace(0.0, 0.2, 4001)
    assert np.max(np.abs(np.interp(tt, T, [out[t] for t in T]) - smooth(tt))) < tol

    def other_label(t: float) -> float | None:
        return None if 0.6 < t < 0.65 else cubic(t)

    out, _ = refine_scans(other_label, start, tol)
    assert not any(0.6 < t < 0.65 for t in out)  # no node from the other label's side

    def kink(t: float) -> float:
        return abs(t - 0.5301)

    out, unchecked = refine_scans(kink, {t: kink(t) for t in (0.5, 0.55, 0.6)}, tol,
                                  min_gap=1e-3)
    assert unchecked >= 1  # the interval holding the kink stays unchecked, and says so
    T = np.array(sorted(out))
    assert np.min(np.diff(T[(T > 0.52) & (T < 0.54)])) < 2e-3  # halved to the floor there


def test_newton_form_interpolant_by_hand():
    """Through four points of a cubic the interpolant is the cubic: its value and second
    derivative by hand (f'' = -6 + 3 t); through two points, the line."""
    from vehstab.region.stability import _Newton

    def f(t: float) -> float:
        return 1 + 2 * t - 3 * t**2 + 0.5 * t**3

    x = [0.1, 0.4, 0.5, 0.9]
    p = _Newton(x, [f(t) for t in x])
    assert p(0.3) == pytest.approx(f(0.3), abs=1e-14)
    assert p.second(0.7) == pytest.approx(-6 + 3 * 0.7, abs=1e-12)
    q = _Newton([0.0, 2.0], [1.0, 5.0])
    assert q(0.5) == pytest.approx(2.0) and q.second(1.0) == 0.0
