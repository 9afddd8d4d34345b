"""Interval certificates of equilibria and their stability (issue 26, first pieces), with
the issue's negative controls: a box holding two equilibria, a box without one, and an
unstable equilibrium beside the boundary must each fail to certify."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("flint")

from vehstab.region import find_equilibria, first_loss, theta_vector  # noqa: E402
from vehstab.region.certify import (  # noqa: E402
    certify_box,
    certify_equilibrium,
    certify_stable,
)
from vehstab.region.system import system_functions  # noqa: E402

S = np.array([1.0, 0.1, 10.0, 10.0])  # the states' scales: m/s, rad/s, rad/s, rad/s


@pytest.fixture(scope="module")
def turn():
    th = theta_vector(30.0, 0.01, 300.0)
    eqs = find_equilibria(30.0, 0.01, 300.0)
    return th, eqs


def test_a_stable_turn_is_certified_and_a_box_of_inputs_too(turn) -> None:
    th, eqs = turn
    e = next(x for x in eqs if x.stable)
    c = certify_box(e.z - 1e-3 * S, e.z + 1e-3 * S, th)
    assert c.proven and c.kind == "stable_equilibrium"
    # the Krawczyk image lies strictly inside the box, and holds the float solution
    lo, hi = (np.array(c.details["equilibrium"][k]) for k in ("krawczyk_lo", "krawczyk_hi"))
    assert np.all(lo > e.z - 1e-3 * S) and np.all(hi < e.z + 1e-3 * S)
    assert np.all(lo <= e.z) and np.all(e.z <= hi)
    # every steering within 1e-5 rad and torque within 0.5 N m of the point: the state box
    # sized from the equilibrium's sensitivity (exact Jacobians), three times over
    _, fz, ft = (np.asarray(a, float) for a in system_functions()["FJ"](e.z, th))
    sens = np.abs(np.linalg.solve(fz, ft[:, 1:3]))
    rad = 3 * (sens[:, 0] * 1e-5 + sens[:, 1] * 0.5) + 1e-5 * S
    tl, th_ = th.copy(), th.copy()
    tl[1:3] -= (1e-5, 0.5)
    th_[1:3] += (1e-5, 0.5)
    assert certify_box(e.z - rad, e.z + rad, tl, th_).proven


def test_hurwitz_margins_by_hand() -> None:
    """diag(-1, -2, -3, -4): (s+1)(s+2)(s+3)(s+4) = s^4 + 10 s^3 + 35 s^2 + 50 s + 24, so
    a1 = 10, a3 = 50, a4 = 24, a1 a2 - a3 = 300, a1 a2 a3 - a3^2 - a1^2 a4 = 12600; with
    +1 for -1 the constant term is -24 and the test fails."""
    from vehstab.region.certify import hurwitz_margins
    from vehstab.region.interval import ball, lower, upper

    def margins(diag):
        J = np.array([[ball(diag[i] if i == j else 0.0) for j in range(4)]
                      for i in range(4)], dtype=object)
        return [(lower(v), upper(v)) for v in hurwitz_margins(J)]

    for (lo, hi), ref in zip(margins([-1.0, -2.0, -3.0, -4.0]), (10, 50, 24, 300, 12600),
                             strict=True):
        assert lo == pytest.approx(ref, abs=1e-9) and hi == pytest.approx(ref, abs=1e-9)
    assert margins([1.0, -2.0, -3.0, -4.0])[2] == pytest.approx((-24.0, -24.0), abs=1e-9)


def test_negative_controls(turn) -> None:
    th, eqs = turn
    e = next(x for x in eqs if x.stable)
    saddle = eqs[0]
    assert not saddle.stable
    # a box holding two equilibria (the turn and a saddle): uniqueness cannot be proven
    lo = np.minimum(saddle.z, e.z) - 0.01 * S
    hi = np.maximum(saddle.z, e.z) + 0.01 * S
    assert not certify_equilibrium(lo, hi, th).proven
    # a box beside the turn holding none: not certified, and proven empty
    c = certify_equilibrium(e.z + 0.05 * S, e.z + 0.06 * S, th)
    assert not c.proven and c.details.get("no_zero")
    # the saddle is certified an equilibrium, but not stable
    assert certify_equilibrium(saddle.z - 1e-4 * S, saddle.z + 1e-4 * S, th).proven
    assert not certify_stable(saddle.z - 1e-4 * S, saddle.z + 1e-4 * S, th).proven
    # just past the region's boundary (the fold at Tb = 300 N m): the unstable partner of
    # the turn, a hair inside, fails the stability test; the turn itself passes
    fl, _ = first_loss(30.0, 300.0)
    d = fl.delta - 2e-5
    th2 = theta_vector(30.0, d, 300.0)
    near = sorted(find_equilibria(30.0, d, 300.0), key=lambda x: np.linalg.norm(
        (x.z - fl.z) / S))[:2]
    assert {x.stable for x in near} == {True, False}
    for x in near:
        r = 1e-6 * S
        assert certify_equilibrium(x.z - r, x.z + r, th2).proven
        assert certify_stable(x.z - r, x.z + r, th2).proven is bool(x.stable)


def test_commonroad_turn_is_certified() -> None:
    from vehstab.models.commonroad import commonroad_vehicle

    v = commonroad_vehicle("commonroad-2")
    th = theta_vector(30.0, 0.005, 300.0, v)
    e = next(x for x in find_equilibria(30.0, 0.005, 300.0, v) if x.stable)
    assert certify_box(e.z - 1e-4 * S, e.z + 1e-4 * S, th).proven


def test_boundary_points_are_certified_folds_and_hopf_points(turn) -> None:
    """The region's boundary at 30 m/s: the fold at 300 N m and the Hopf point in the
    Hopf stretch (589 N m) are each proven the one point of their kind in a small box; a
    box around a regular point of the branch (a stable turn, no fold) is not."""
    from vehstab.region import stability_region
    from vehstab.region.certify import certify_curve_point

    S5 = np.r_[S, 0.01]
    fl, _ = first_loss(30.0, 300.0)
    x = np.r_[fl.z, fl.delta]
    c = certify_curve_point("fold", x - 1e-4 * S5, x + 1e-4 * S5, 300.0,
                            theta_vector(30.0, fl.delta, 300.0))
    assert c.proven and c.kind == "fold"
    assert c.details["delta_lo"] < fl.delta < c.details["delta_hi"]
    hopf = next(sg for sg in stability_region(30.0).segments if sg.kind == "hopf")
    tb = 0.5 * (hopf.tb_lo + hopf.tb_hi)
    fh, _ = first_loss(30.0, tb)
    assert fh.kind == "hopf"
    xh = np.r_[fh.z, fh.delta]
    assert certify_curve_point("hopf", xh - 1e-6 * S5, xh + 1e-6 * S5, tb,
                               theta_vector(30.0, fh.delta, tb)).proven
    # negative control: a regular equilibrium on the branch, no fold in its box
    th, eqs = turn
    e = next(x for x in eqs if x.stable)
    xr = np.r_[e.z, 0.01]
    c = certify_curve_point("fold", xr - 1e-4 * S5, xr + 1e-4 * S5, 300.0, th)
    assert not c.proven and c.details.get("no_zero")


def test_cli_certifies_the_boundary_and_checks_it_from_scratch(tmp_path, capsys) -> None:
    """``vehstab certify`` proves the region's boundary points at 30 m/s; ``--check``
    re-proves them; a certificate whose vehicle was changed, or whose box was moved off
    its fold, is refused (exit 1)."""
    import json

    from vehstab.cli import main
    from vehstab.region import stability_region

    out = tmp_path / "c"
    assert main(["certify", "--vx", "30", "--stride", "4", "--out", str(out), "--json",
                 "--inner-budget", "3", "--inner-tb", "300", "340", "--workers", "1"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["library"] == "python-flint" and s["proven"] >= 60 and s["failed"] <= 1
    assert s["inner"]["boxes"] >= 1 and 0 < s["inner"]["fraction"] <= 1
    data = json.loads((out / "certificate.json").read_text())
    cert = data["certificate"]
    # every proven box sits on the region's boundary: its delta is delta_max at its Tb
    r = stability_region(30.0)
    # the straight-running lock: its point at the paper car's front lock torque, by hand
    # mu Dx Re / beta = 1 * 2574.8 N * 0.224 m / 0.7 = 823.936 N m, and the torques above
    lock = [b for b in cert["boxes"] if b["kind"] in ("lock_point", "locked")]
    assert [b["kind"] for b in lock] == ["lock_point", "locked"] and all(
        b["proven"] for b in lock)
    assert lock[0]["tb_lo"] < 2574.8 * 0.224 / 0.7 < lock[0]["tb_hi"]
    assert lock[0]["tb_hi"] - lock[0]["tb_lo"] < 1e-3 and lock[1]["tb_hi"] == 900.0
    for b in cert["boxes"]:
        if b["proven"] and b not in lock:
            d = 0.5 * (b["x_lo"][4] + b["x_hi"][4])
            assert abs(abs(d) - float(r.delta_max(b["Tb"]))) <= 1e-6
    assert main(["certify", "--check", str(out / "certificate.json")]) == 0
    capsys.readouterr()
    bad = json.loads(json.dumps(data))
    bad["certificate"]["vehicle"]["mu"] = 0.9
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    assert main(["certify", "--check", str(tmp_path / "bad.json")]) == 1
    assert "DIFFERS" in capsys.readouterr().out
    moved = json.loads(json.dumps(data))
    b = next(b for b in moved["certificate"]["boxes"] if b["proven"])
    w = b["x_hi"][4] - b["x_lo"][4]
    b["x_lo"][4] += 2 * w  # the box beside its fold: no fold in it
    b["x_hi"][4] += 2 * w
    (tmp_path / "moved.json").write_text(json.dumps(moved))
    assert main(["certify", "--check", str(tmp_path / "moved.json")]) == 1
    assert "1 of" in capsys.readouterr().out
    # a locked stretch reaching below the lock torque is refused
    low = json.loads(json.dumps(data))
    lb = next(b for b in low["certificate"]["boxes"] if b["kind"] == "locked")
    lb["tb_lo"] -= 10.0
    (tmp_path / "low.json").write_text(json.dumps(low))
    assert main(["certify", "--check", str(tmp_path / "low.json"), "--workers", "1"]) == 1
    capsys.readouterr()
    # an inner box stretched past what was proven is refused too
    grown = json.loads(json.dumps(data))
    ib = grown["certificate"]["inner"]["boxes"][0]
    ib["half_width"] = [20 * v for v in ib["half_width"]]
    (tmp_path / "grown.json").write_text(json.dumps(grown))
    assert main(["certify", "--check", str(tmp_path / "grown.json"), "--workers", "1"]) == 1
    import re

    assert re.search(r"0 of \d+ boundary boxes and 1 of \d+ inner boxes not re-proven",
                     capsys.readouterr().out)
    assert main(["certify", "--vx", "30", "--inner-budget", "-1", "--out",
                 str(tmp_path / "x")]) == 2
    assert "--inner-budget" in capsys.readouterr().err


# ------------------------------------------------------------------ boxes of inputs (inner)
def test_an_input_box_is_proven_and_its_claim_holds_at_sampled_inputs(turn) -> None:
    """A box of 2e-4 rad x 4 N m around (0.01 rad, 300 N m) at 30 m/s is proven; at 40
    random inputs in it, Newton (floats, independent of the proof) finds the equilibrium
    within the claimed set ``zc + S q + U`` and numpy's eigenvalues call it stable; the
    stored parametrisation re-proves it."""
    from vehstab.region.certify import certify_input_box, input_box_test

    th, eqs = turn
    e = next(x for x in eqs if x.stable)
    hw = (1e-4, 2.0)
    c = certify_input_box(e.z, th, hw)
    assert c.proven and c.kind == "stable_input_box"
    zc, S_, rho = (np.asarray(c.details[k]) for k in ("zc", "S", "rho"))
    _claim_holds_at_sampled_inputs(c, th, hw, seed=7, residual=1e-10)
    assert input_box_test(zc, S_, rho, th, hw)["proven"]


def _claim_holds_at_sampled_inputs(c, th, hw, seed: int, residual: float) -> None:
    """At 40 random inputs in the box ``hw`` around ``th``, Newton in floats (independent
    of the proof) from the tangent plane finds an equilibrium (``|f| < residual``) inside
    the certificate's claimed set ``zc + S q + U``, stable by numpy's eigenvalues."""
    from vehstab.region.system import system_functions

    zc, S_, rho = (np.asarray(c.details[k]) for k in ("zc", "S", "rho"))
    FJ = system_functions()["FJ"]
    rng = np.random.default_rng(seed)
    for q in rng.uniform(-1, 1, (40, 2)) * hw:
        t = th.copy()
        t[1:3] += q
        z = zc + S_ @ q
        for _ in range(30):
            f, J, _ = (np.asarray(a, float) for a in FJ(z, t))
            z = z - np.linalg.solve(J, f.ravel())
        assert np.max(np.abs(np.asarray(FJ(z, t)[0], float))) < residual
        assert np.all(np.abs(z - zc - S_ @ q) <= rho)
        assert np.max(np.linalg.eigvals(np.asarray(FJ(z, t)[1], float)).real) < 0


def test_a_retry_whose_row_sums_exceed_one_proves_its_box() -> None:
    """The retry of a failed Krawczyk test asks whether an offset box can prove it: the
    spectral radius of the contraction matrix ``|C|`` below 1 (Perron-Frobenius), not
    its row sums, which mix the states' units (the wheel speed's row dominates).
    ``_spectral_radius`` by hand: ``[[0, 2], [1/8, 0]]`` has row sums 2 and spectral radius
    ``sqrt(2/8) = 0.5``. Under the wheel-lock fold at 50 m/s (0.143 rad, 710 N m), a box
    of 1e-3 rad x 0.8 N m first fails with row sums above 1 (the old retry rule gave up
    there) and is proven by the retry; at 40 random inputs in it an independent Newton
    solve finds the equilibrium inside the claimed set, stable by numpy's eigenvalues."""
    from vehstab.region import first_loss
    from vehstab.region.certify import (
        _spectral_radius,
        certify_input_box,
        input_box_test,
    )

    assert _spectral_radius(np.array([[0.0, 2.0], [0.125, 0.0]])) == pytest.approx(0.5)
    assert _spectral_radius(np.array([[np.inf, 0.0], [0.0, 0.0]])) == np.inf
    vx, d, tb = 50.0, 0.1434, 710.0
    _, b = first_loss(vx, tb)
    z = np.array([np.interp(d, b.lam, b.z[:, i]) for i in range(4)])
    th = theta_vector(vx, d, tb)
    hw = (1e-3, 0.8)
    first = certify_input_box(z, th, hw, tries=1)
    assert not first.proven and first.details["contraction"] > 1.0
    assert _spectral_radius(np.asarray(first.details["contraction_matrix"])) < 1.0
    c = certify_input_box(z, th, hw)
    assert c.proven
    zc, S_, rho = (np.asarray(c.details[k]) for k in ("zc", "S", "rho"))
    assert input_box_test(zc, S_, rho, th, hw)["proven"]  # the stored U is the tested one
    _claim_holds_at_sampled_inputs(c, th, hw, seed=11, residual=1e-9)


def test_the_forecast_is_second_order_and_rates_a_provable_box_under_one() -> None:
    """The cover's float forecast is the spectral radius of ``|I - Y(q) J(q)|`` over the
    box's corners and edge midpoints (scale-free, as the retry's test): for the box under
    the lock fold that the retry proves it is below 1 (the row sums there exceed 1), and
    it is second order in each input's half-width (4x the torque half-width: its torque
    share 16x, within 8-32x)."""
    from vehstab.region.certify import float_contraction, tangent_plane

    vx, d, tb = 50.0, 0.1434, 710.0
    _, b = first_loss(vx, tb)
    z = np.array([np.interp(d, b.lam, b.z[:, i]) for i in range(4)])
    th = theta_vector(vx, d, tb)
    zc, _, S_ = tangent_plane(z, th)
    fc, hurwitz, along = float_contraction(zc, S_, th, (1e-3, 0.8))
    assert hurwitz and fc < 1.0
    small = float_contraction(zc, S_, th, (1e-6, 0.05))[2][1]
    large = float_contraction(zc, S_, th, (1e-6, 0.2))[2][1]
    assert 8.0 < large / small < 32.0


def test_input_boxes_across_the_boundary_fail(turn) -> None:
    """Negative controls: a box reaching past the fold at 300 N m; a box on the unstable
    partner of the turn just inside the fold; a box just past the Hopf boundary (an
    unstable focus): none is proven."""
    from vehstab.region import stability_region
    from vehstab.region.certify import certify_input_box

    fl, _ = first_loss(30.0, 300.0)
    d = fl.delta - 1e-4
    th = theta_vector(30.0, d, 300.0)
    eq = sorted(find_equilibria(30.0, d, 300.0), key=lambda x: np.linalg.norm(
        (x.z - fl.z) / S))[:2]
    stable = next(x for x in eq if x.stable)
    saddle = next(x for x in eq if not x.stable)
    assert certify_input_box(stable.z, th, (1e-5, 0.1)).proven  # inside: proven
    assert not certify_input_box(stable.z, th, (3e-4, 0.1)).proven  # reaches the fold
    c = certify_input_box(saddle.z, th, (1e-5, 0.1))
    assert not c.proven and "not stable" in c.details["reason"]
    hopf = next(sg for sg in stability_region(30.0).segments if sg.kind == "hopf")
    tb = 0.5 * (hopf.tb_lo + hopf.tb_hi)
    fh, _ = first_loss(30.0, tb)
    dh = fh.delta + 2e-4
    c = certify_input_box(fh.z, theta_vector(30.0, dh, tb), (1e-5, 0.1))
    assert not c.proven


def test_inner_cover_by_hand_and_checked_from_scratch() -> None:
    """The cover of 300-340 N m at 30 m/s, run to its smallest boxes (deterministic):
    every box inside the traced region, no two overlapping, the certified area their sum
    (by hand: 4 hd ht each), the traced area the trapezoid of 2 delta_max; every box
    re-proven from the boxes alone, and a box stretched 8 times is refused. A finer
    smallest box only adds boxes."""
    from vehstab.region import stability_region
    from vehstab.region.inner import (
        InnerBox,
        InnerCover,
        InnerSettings,
        certify_inner,
        check_inner,
    )

    r = stability_region(30.0)
    st = InnerSettings(time_budget=None, tb_range=(300.0, 340.0),
                       start_half_width=(2e-3, 10.0), min_half_width=(2.5e-4, 1.25))
    cov = certify_inner(r, settings=st)
    assert cov.status.value == "success" and cov.remaining_area == 0.0
    assert len(cov.boxes) >= 10
    for b in cov.boxes:
        tb = np.linspace(b.Tb - b.half_width[1], b.Tb + b.half_width[1], 21)
        assert abs(b.delta) + b.half_width[0] <= np.min(r.delta_max(tb)) + 1e-12
        assert 300.0 <= b.Tb - b.half_width[1] and b.Tb + b.half_width[1] <= 340.0
    lo = np.array([(b.delta - b.half_width[0], b.Tb - b.half_width[1]) for b in cov.boxes])
    hi = np.array([(b.delta + b.half_width[0], b.Tb + b.half_width[1]) for b in cov.boxes])
    for i in range(len(lo)):  # interiors pairwise disjoint
        overlap = np.all((lo[i] < hi - 1e-12) & (lo < hi[i] - 1e-12), axis=1)
        overlap[i] = False
        assert not overlap.any()
    assert cov.certified_area == pytest.approx(
        sum(4 * b.half_width[0] * b.half_width[1] for b in cov.boxes), rel=1e-12)
    g = np.linspace(300.0, 340.0, 20001)
    traced = float(np.trapezoid(2 * r.delta_max(g), g))
    assert cov.traced_area == pytest.approx(traced, rel=1e-4)
    assert cov.fraction == pytest.approx(cov.certified_area / traced, rel=1e-4)
    assert 0.5 < cov.fraction <= 1.0
    assert InnerBox(0.0, 0.0, (1e-3, 2.0), (0,) * 4, (0,) * 8, (1,) * 4).area == 0.008
    assert check_inner(InnerCover.from_dict(cov.to_dict()))["ok"]
    d = cov.to_dict()
    d["boxes"][3]["half_width"] = [8 * v for v in d["boxes"][3]["half_width"]]
    assert check_inner(d)["failed"] == [3]
    finer = certify_inner(r, settings=InnerSettings(
        time_budget=None, tb_range=(300.0, 340.0), start_half_width=(2e-3, 10.0),
        min_half_width=(1.25e-4, 0.625)))
    assert finer.certified_area >= cov.certified_area


def test_inner_cover_without_an_executor_covers_every_strip() -> None:
    """``workers`` only shares the strips out to an executor's processes: without one,
    every strip is covered here (it had skipped every other strip with ``workers=2``),
    the same queue, tests and boxes as with one worker."""
    from vehstab.region import stability_region
    from vehstab.region.inner import InnerSettings, certify_inner

    r = stability_region(30.0)
    st = InnerSettings(time_budget=None, max_tests=3, tb_range=(300.0, 400.0))
    one, two = (certify_inner(r, settings=st, workers=w) for w in (1, 2))
    assert two.remaining_area == pytest.approx(one.remaining_area, rel=1e-12)
    assert two.stats["popped"] == one.stats["popped"] and len(two.boxes) == len(one.boxes)
    assert one.remaining_area > 0.9 * r.area_between(300.0, 400.0)  # all strips queued


def test_inner_settings_are_checked() -> None:
    from vehstab.region.inner import InnerSettings

    with pytest.raises(ValueError, match="time_budget"):
        InnerSettings(time_budget=-1.0)
    with pytest.raises(ValueError, match="min_half_width"):
        InnerSettings(min_half_width=(0.0, 1.0))
    with pytest.raises(ValueError, match="start_half_width must be at least"):
        InnerSettings(start_half_width=(1e-6, 1.0), min_half_width=(1e-5, 0.1))
    with pytest.raises(ValueError, match="tb_range"):
        InnerSettings(tb_range=(10.0, 5.0))
    with pytest.raises(ValueError, match="unknown inner setting"):
        InnerSettings.from_dict({"budget": 3})
    st = InnerSettings(time_budget=5.0, tb_range=(0.0, 100.0))
    assert InnerSettings.from_dict(st.to_dict()) == st


def test_lock_certificates_and_their_negative_controls() -> None:
    """The lock margin vanishes at each family's lock torque (two formulas of one limit:
    the vehicles' lock_torques and the families' symbolic margins); a lock point is proven
    in a box around it and not in one beside it; 'locked' holds above it, not below."""
    from vehstab.models import paper_vehicle
    from vehstab.models.commonroad import commonroad_vehicle
    from vehstab.models.family import family
    from vehstab.region.certify import certify_lock

    for v in (paper_vehicle(), commonroad_vehicle("commonroad-2")):
        F = family(v)
        p = dict(zip(F.param_names, v.to_vector(), strict=True))
        for wheel, tl in enumerate(v.lock_torques):
            if np.isfinite(tl):
                assert F.lock_margins(p, tl)[wheel] == pytest.approx(0.0, abs=1e-9 * tl)
    v = paper_vehicle()
    th = theta_vector(30.0, 0.0, 0.0, v)
    tl = v.lock_torques[0]
    assert certify_lock("lock_point", th, tl - 1e-3, tl + 1e-3, 0).proven
    assert not certify_lock("lock_point", th, tl + 1e-3, tl + 1.0, 0).proven
    assert certify_lock("locked", th, tl + 1e-3, 900.0, 0).proven
    assert not certify_lock("locked", th, tl - 1.0, 900.0, 0).proven
    with pytest.raises(ValueError, match="kind"):
        certify_lock("lock", th, 1.0, 2.0, 0)


def test_area_between_is_the_region_area_in_pieces() -> None:
    """One area formula: over the whole range it is ``area``; two pieces add up to it (to
    the 401-point grid per segment's resolution, ~1e-6); a piece agrees with the trapezoid
    of 2 delta_max on a fine grid (an independent sum)."""
    from vehstab.region import stability_region

    r = stability_region(30.0)
    assert r.area_between(*r.settings.tb_range) == r.area
    assert r.area_between(0.0, 300.0) + r.area_between(300.0, 900.0) == pytest.approx(
        r.area, rel=1e-5)
    g = np.linspace(300.0, 340.0, 20001)
    assert r.area_between(300.0, 340.0) == pytest.approx(
        float(np.trapezoid(2 * r.delta_max(g), g)), rel=1e-4)
