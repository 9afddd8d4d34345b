"""Interval (ball) evaluation of the model's CasADi Functions (issue 26, first piece).

References: hand-computed natural interval extensions, and the float evaluation of the same
Functions at points inside each box (every float result must lie in its enclosure), on both
vehicle families' right-hand sides, exact Jacobians and the fold-curve system.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

pytest.importorskip("flint")

from vehstab.region.interval import (  # noqa: E402
    IntervalFunction,
    ball,
    is_finite,
    lower,
    split_at,
    upper,
)


def _one(expr, x, lo, hi):
    f = IntervalFunction(ca.Function("f", [x], [expr]))
    out = f([ball(lo, hi)])[0][0, 0]
    return out


def test_hand_computed_enclosures() -> None:
    x = ca.SX.sym("x")
    # ball (midpoint-radius) arithmetic, by hand: x = 1/2 +- 1/2 and 1 - x = 1/2 +- 1/2, so
    # x (1 - x) = 1/4 +- (1/2 1/2 + 1/2 1/2 + 1/2 1/2) = [-1/2, 1] (the range is [0, 1/4]);
    # arb stores radii with 30 bits, so the ends may sit a few 1e-9 further out
    e = _one(x * (1 - x), x, 0.0, 1.0)
    assert -0.5 - 1e-8 < lower(e) <= -0.5 and 1.0 <= upper(e) < 1.0 + 1e-8
    e = _one(ca.fmax(x, 0), x, -1.0, 2.0)
    assert (lower(e), upper(e)) == pytest.approx((0.0, 2.0), abs=1e-8)
    e = _one(ca.fabs(x), x, -1.0, 2.0)
    assert (lower(e), upper(e)) == pytest.approx((0.0, 2.0), abs=1e-8)
    # a conditional the box does not decide: the hull of both sides and 0, [-3, 3]
    e = _one(ca.if_else(x < 0, -x, x), x, -1.0, 2.0)
    assert (lower(e), upper(e)) == pytest.approx((-3.0, 3.0), abs=1e-8)
    # ... and one it decides: exactly the taken side
    e = _one(ca.if_else(x < 0, -x, x), x, 0.5, 2.0)
    assert (lower(e), upper(e)) == pytest.approx((0.5, 2.0), abs=1e-8)
    e = _one(ca.atan(x), x, 0.0, 1.0)
    assert lower(e) <= 0.0 and upper(e) >= math.pi / 4 and upper(e) < math.pi / 4 + 1e-8
    # no sound finite value: never a finite wrong one
    assert not is_finite(_one(ca.sqrt(x), x, -1.0, 1.0))
    assert not is_finite(_one(1 / x, x, -1.0, 1.0))
    # the derivative of |x| over a box holding the kink: both one-sided slopes, [-1, 1]
    d = _one(ca.jacobian(ca.fabs(x), x), x, -0.5, 0.5)
    assert lower(d) <= -1.0 and upper(d) >= 1.0


def test_unknown_instruction_is_refused() -> None:
    x = ca.SX.sym("x")
    with pytest.raises(ValueError, match="OP_FLOOR"):
        IntervalFunction(ca.Function("g", [x], [ca.floor(x)]))


def test_a_sub_box_gives_a_sub_enclosure() -> None:
    from vehstab.region.system import system_functions, theta_vector

    F = IntervalFunction(system_functions()["F"])
    th = [ball(t) for t in theta_vector(30.0, 0.01, 300.0)]
    z = np.array([-0.3, 0.05, 133.0, 133.5])
    big = F([ball(v - 1e-3, v + 1e-3) for v in z], th)[0].ravel()
    (lo, hi), _ = split_at(z - 1e-3, z + 1e-3, 0)
    small = F([ball(a, b) for a, b in zip(lo, hi, strict=True)], th)[0].ravel()
    for s, b in zip(small, big, strict=True):
        assert lower(b) <= lower(s) and upper(s) <= upper(b)


@pytest.mark.parametrize("family", ["paper", "commonroad-std"])
def test_floats_lie_in_their_enclosures(family: str) -> None:
    """The right-hand side, its exact Jacobians (state and parameters) and the fold-curve
    system, on boxes around random states: every float evaluation at a point of the box is
    inside the box's enclosure (up to the float's own rounding)."""
    from vehstab.models.commonroad import commonroad_vehicle
    from vehstab.region.curves import curve_function
    from vehstab.region.system import system_functions, theta_index, theta_vector

    car = None if family == "paper" else commonroad_vehicle("commonroad-1")
    fns = system_functions(family)
    FJ, Fi = fns["FJ"], IntervalFunction(fns["FJ"])
    k1, k2 = theta_index("delta", family), theta_index("Tb", family)
    G = curve_function("fold", k1, k2, family)
    Gi = IntervalFunction(G)
    rng = np.random.default_rng(11)
    re = 0.224 if car is None else car.R_w
    for _ in range(12):
        vx = rng.uniform(10.0, 45.0)
        th = theta_vector(vx, rng.uniform(-0.05, 0.05), rng.uniform(0.0, 800.0), car)
        w = vx / re
        z = np.array([rng.uniform(-2, 2), rng.uniform(-0.5, 0.5), w * rng.uniform(0.8, 1.0),
                      w * rng.uniform(0.8, 1.0)])
        rad = np.abs(z) * 2e-3 + 1e-4
        Z = [ball(a - r, a + r) for a, r in zip(z, rad, strict=True)]
        T = [ball(t) for t in th]
        enc = [a.ravel(order="F") for a in Fi(Z, T)]
        xg = np.r_[z, th[1]]
        genc = Gi([*Z, ball(th[1])], [ball(th[2])], [*T, ball(1.0)])[0].ravel()
        for _ in range(20):
            zp = z + rad * rng.uniform(-1, 1, 4)
            vals = [np.asarray(v, float).ravel(order="F") for v in FJ(zp, th)]
            for E, V in zip(enc, vals, strict=True):
                for e, v in zip(E, V, strict=True):
                    tol = 1e-9 * (1 + abs(v))
                    assert lower(e) - tol <= v <= upper(e) + tol, (family, v, lower(e),
                                                                    upper(e))
            xp = xg.copy()
            xp[:4] = zp
            gv = np.asarray(G(xp, th[2], np.r_[th, 1.0]), float).ravel()
            for e, v in zip(genc, gv, strict=True):
                tol = 1e-9 * (1 + abs(v))
                assert lower(e) - tol <= v <= upper(e) + tol


def test_integer_powers_are_the_exact_hulls() -> None:
    """``x ** n`` of a ball: the image's hull by hand (arb's own power of a ball holding 0
    was NaN, and ``[1.5, 3.5] ** 2`` came out as ``[-0.25, 12.25]``)."""
    from vehstab.region.interval import _ipow

    def ends(a):
        return lower(a), upper(a)

    assert ends(_ipow(ball(-2.0, 3.0), 2)) == pytest.approx((0.0, 9.0), abs=1e-7)
    assert ends(_ipow(ball(1.5, 3.5), 2)) == pytest.approx((2.25, 12.25), abs=1e-7)
    assert ends(_ipow(ball(-3.5, -1.5), 2)) == pytest.approx((2.25, 12.25), abs=1e-7)
    assert ends(_ipow(ball(-1.0, 2.0), 3)) == pytest.approx((-1.0, 8.0), abs=1e-7)
    assert ends(_ipow(ball(-1.0, 2.0), 4)) == pytest.approx((0.0, 16.0), abs=1e-7)
    x = ca.SX.sym("x")
    e = _one(x ** 2, x, -1e-3, 2e-3)  # CasADi's OP_SQ
    assert is_finite(e) and lower(e) > -1e-12 and upper(e) == pytest.approx(4e-6, rel=1e-6)


def test_smooth_flag_says_whether_a_kink_is_in_the_box() -> None:
    """``evaluate`` reports a kink in the box (where only first-order mean values are
    sound): ``fabs`` and ``sign`` of a ball holding 0, an undecided ``fmax``, comparison
    or conditional; none when the box decides them all."""
    x = ca.SX.sym("x")
    for expr in (ca.fabs(x), ca.sign(x), ca.fmax(x, 0.2), ca.if_else(x < 0.1, x, -x)):
        f = IntervalFunction(ca.Function("f", [x], [expr]))
        assert f.evaluate([ball(-0.5, 0.5)])[1] is False
        assert f.evaluate([ball(0.3, 0.5)])[1] is True
    f = IntervalFunction(ca.Function("f", [x], [ca.sin(x) * x]))
    assert f.evaluate([ball(-0.5, 0.5)])[1] is True


def test_logical_instructions_by_hand() -> None:
    """``and``, ``or`` and ``not`` in a conditional: decided on a point or a box on one
    side (the values by hand), the union of both branches where the box straddles a
    comparison (and a kink recorded there)."""
    x = ca.SX.sym("x")
    inside = ca.logic_and(x > 0.1, x < 0.9)
    outside = ca.logic_or(x < 0.1, ca.logic_not(x < 0.9))
    f = IntervalFunction(ca.Function("f", [x], [ca.if_else(inside, x, -x),
                                                 ca.if_else(outside, 1.0, 2.0)]))
    (a, b), smooth = f.evaluate(np.array([0.5]))
    assert float(a[0, 0].mid()) == 0.5 and float(b[0, 0].mid()) == 2.0 and smooth
    (a, b), smooth = f.evaluate([ball(0.95, 1.0)])
    assert lower(a[0, 0]) == pytest.approx(-1.0) and upper(a[0, 0]) == pytest.approx(-0.95)
    assert float(b[0, 0].mid()) == 1.0 and smooth
    (a, b), smooth = f.evaluate([ball(0.05, 0.2)])  # straddles x = 0.1
    assert lower(a[0, 0]) <= -0.2 + 1e-12 and upper(a[0, 0]) >= 0.2 - 1e-12
    assert lower(b[0, 0]) <= 1.0 and upper(b[0, 0]) >= 2.0 and smooth is False
