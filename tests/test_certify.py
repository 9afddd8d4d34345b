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
    assert main(["certify", "--vx", "30", "--stride", "4", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["library"] == "python-flint" and s["proven"] >= 60 and s["failed"] <= 1
    data = json.loads((out / "certificate.json").read_text())
    cert = data["certificate"]
    # every proven box sits on the region's boundary: its delta is delta_max at its Tb
    r = stability_region(30.0)
    for b in cert["boxes"]:
        if b["proven"]:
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
