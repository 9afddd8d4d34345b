import casadi as ca
import numpy as np
import pytest

from vehstab.models import combined_slip, magic_formula, tyre_forces


@pytest.mark.parametrize("axle", ["front", "rear"])
def test_pure_slip_curves(vehicle, axle):
    t = getattr(vehicle, axle)
    s = np.linspace(-1, 1, 200001)
    fx, fy = tyre_forces(s, 0.0, vehicle, axle, pure=True)
    _, fy = tyre_forces(0.0, s, vehicle, axle, pure=True)
    # zero at zero slip
    f0x, f0y = tyre_forces(0.0, 0.0, vehicle, axle)
    assert f0x == 0.0 and f0y == 0.0
    # peak value D (C > 1, so sin reaches 1)
    assert fx.max() == pytest.approx(t.Dx, rel=1e-6)
    assert fy.max() == pytest.approx(t.Dy, rel=1e-6)
    # initial slope B C D
    h = 1e-7
    sx = (tyre_forces(h, 0, vehicle, axle)[0] - tyre_forces(-h, 0, vehicle, axle)[0]) / (2 * h)
    sy = (tyre_forces(0, h, vehicle, axle)[1] - tyre_forces(0, -h, vehicle, axle)[1]) / (2 * h)
    assert sx == pytest.approx(t.Bx * t.Cx * t.Dx, rel=1e-6)
    assert sy == pytest.approx(t.By * t.Cy * t.Dy, rel=1e-6)
    # odd in the slip
    assert np.allclose(fx, -fx[::-1], atol=1e-9)


def test_mu_scales_every_peak(vehicle):
    v = vehicle.replace(mu=0.5)
    a = np.linspace(-0.3, 0.3, 31)
    k = np.linspace(-1, 0, 31)
    fx1, fy1 = tyre_forces(k, a, vehicle)
    fx2, fy2 = tyre_forces(k, a, v)
    assert np.allclose(fx2, 0.5 * fx1) and np.allclose(fy2, 0.5 * fy1)


def test_combined_slip_weakens_both(vehicle):
    k = -0.05
    a = 0.05
    fx_p, fy_p = tyre_forces(k, a, vehicle, pure=True)
    fx_c, fy_c = tyre_forces(k, a, vehicle)
    assert 0 < abs(fx_c) < abs(fx_p) and 0 < fy_c < fy_p
    # weights from their closed form
    gx = np.cos(np.arctan(35 * np.cos(np.arctan(40 * k)) * a))
    gy = np.cos(np.arctan(40 * np.cos(np.arctan(35 * a)) * k))
    assert fx_c == pytest.approx(gx * fx_p, rel=1e-12)
    assert fy_c == pytest.approx(gy * fy_p, rel=1e-12)


def test_broadcast_shapes(vehicle):
    fx, fy = tyre_forces(np.zeros((3, 4)), np.linspace(0, 0.1, 4), vehicle)
    assert fx.shape == (3, 4) and fy.shape == (3, 4)


def test_same_code_symbolic_and_numeric(vehicle):
    t = vehicle.front
    coeffs = [t.Bx, t.Cx, t.Dx, t.Ex, t.By, t.Cy, t.Dy, t.Ey]
    for sym in (ca.SX, ca.MX):
        k, a = sym.sym("k"), sym.sym("a")
        fx, fy = combined_slip(k, a, coeffs, 35, 40, 40, 35, 1.0)
        fn = ca.Function("t", [k, a], [fx, fy])
        out = fn(-0.1, 0.04)
        ref = tyre_forces(-0.1, 0.04, vehicle)
        assert float(out[0]) == pytest.approx(float(ref[0]), rel=1e-14)
        assert float(out[1]) == pytest.approx(float(ref[1]), rel=1e-14)
    # and with plain floats
    assert float(magic_formula(0.1, 10, 1.5, 100, 0.5)) == pytest.approx(
        100 * np.sin(1.5 * np.arctan(1.0 - 0.5 * (1.0 - np.arctan(1.0)))))


def test_axle_name_checked(vehicle):
    with pytest.raises(ValueError, match="axle"):
        tyre_forces(0, 0, vehicle, "middle")
