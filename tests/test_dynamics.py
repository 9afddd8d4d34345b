import numpy as np
import pytest
from conftest import central_jacobian
from scipy.optimize import root

from vehstab.models import ModelForm, build_model, linearize, modes
from vehstab.reference import paper_table_saddle


def _random_point(rng, vx_range=(5, 50)):
    vx = rng.uniform(*vx_range)
    vy = rng.uniform(-2, 2)
    r = rng.uniform(-0.5, 0.5)
    w0 = vx / 0.224
    wf, wr = w0 * rng.uniform(0.6, 1.02), w0 * rng.uniform(0.6, 1.02)
    u = np.array([rng.uniform(-0.1, 0.1), rng.uniform(0, 900)])
    return np.array([vx, vy, r, wf, wr]), u


@pytest.mark.parametrize("form", list(ModelForm))
def test_jacobians_match_finite_differences(vehicle, rng, form):
    model = build_model(form)
    for _ in range(20):
        x5, u = _random_point(rng)
        if form is ModelForm.EQUIVALENT:
            x, p = x5[1:], model.p(vehicle, vx=x5[0])
        else:
            x, p = x5, model.p(vehicle, vx0=30.0) if form is ModelForm.PAPER else model.p(vehicle)
        A, B = (np.asarray(m) for m in model.jac(x, u, p))
        Afd = central_jacobian(lambda z: model.rhs(z, u, p), x)
        Bfd = central_jacobian(lambda v: model.rhs(x, v, p), u)
        assert np.allclose(A, Afd, rtol=1e-5, atol=1e-6 * max(1, np.abs(A).max()))
        assert np.allclose(B, Bfd, rtol=1e-5, atol=1e-6 * max(1, np.abs(B).max()))


def test_parameter_jacobian_is_exact_too(vehicle, rng):
    """p is an input of every Function, so derivatives in p are exact as well."""
    import casadi as ca

    model = build_model("equivalent")
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", model.n_p)
    Jp = ca.Function("jp", [x, u, p], [ca.jacobian(model.f(x, u, p), p)])
    x5, uu = _random_point(rng)
    pp = model.p(vehicle, vx=x5[0])
    Jfd = central_jacobian(lambda q: model.rhs(x5[1:], uu, q), pp, h=1e-7)
    assert np.allclose(np.asarray(Jp(x5[1:], uu, pp)), Jfd, rtol=1e-4, atol=1e-6)


def test_symmetry(vehicle, rng):
    model = build_model("original")
    p = model.p(vehicle)
    S = np.diag([1, -1, -1, 1, 1])
    for _ in range(20):
        x, u = _random_point(rng)
        f1 = model.rhs(x, u, p)
        f2 = model.rhs(S @ x, u * [-1, 1], p)
        assert np.allclose(S @ f1, f2, rtol=1e-12, atol=1e-10)
        A1 = np.asarray(model.jac(x, u, p)[0])
        A2 = np.asarray(model.jac(S @ x, u * [-1, 1], p)[0])
        assert np.allclose(S @ A1 @ S, A2, rtol=1e-10, atol=1e-9)


def test_equivalent_is_original_without_vx_row(vehicle, rng):
    mo, me, mp = (build_model(f) for f in ("original", "equivalent", "paper"))
    for _ in range(5):
        x, u = _random_point(rng)
        fo = mo.rhs(x, u, mo.p(vehicle))
        fe = me.rhs(x[1:], u, me.p(vehicle, vx=x[0]))
        fp = mp.rhs(x, u, mp.p(vehicle, vx0=30.0))
        assert np.allclose(fo[1:], fe, rtol=1e-14, atol=1e-12)
        assert np.allclose(fo[1:], fp[1:], rtol=1e-14, atol=1e-12)
        fwx0 = 0.5 * 1.2258 * 0.3 * 1.7 * 30**2
        assert fp[0] - fo[0] == pytest.approx((u[1] / 0.224 + fwx0) / 1500, rel=1e-12)


def test_drag_can_be_switched_off(vehicle):
    model = build_model("original")
    v0 = vehicle.replace(Cair_x=0.0, Cair_y=0.0)
    x, u = np.array([30, 0.0, 0.0, 30 / 0.224, 30 / 0.224]), np.array([0.0, 0.0])
    assert model.rhs(x, u, model.p(v0))[0] == pytest.approx(0.0, abs=1e-12)
    assert model.rhs(x, u, model.p(vehicle))[0] == pytest.approx(
        -0.5 * 1.2258 * 0.3 * 1.7 * 900 / 1500, rel=1e-9)


# ----------------------------------------------------------------------- paper table
_ROUND = 5e-5  # every state is printed to 4 decimals


def _table_rows():
    t = paper_table_saddle()
    return [{k: v[i] for k, v in t.items()} for i in range(len(t["Tb"]))]


@pytest.mark.parametrize("row", _table_rows(), ids=lambda r: f"Tb={r['Tb']:.2f}")
def test_paper_table_satisfies_the_equations(vehicle, row):
    """Each printed state solves the lateral, yaw and both wheel equations up to what its
    4-decimal rounding explains: |f_i| <= sum_j |J_ij| 5e-5 (first order, plus a 20 %
    allowance for the printed rates' own rounding). The Tb = 302.40 row is the exception:
    the paper's solver stopped short there (printed yaw residual -0.0030)."""
    model = build_model("paper")
    p = model.p(vehicle, vx0=30.0)
    x = np.array([row["vx"], row["vy"], row["r"], row["wf"], row["wr"]])
    u = np.array([0.015, row["Tb"]])
    f = model.rhs(x, u, p)
    A = np.asarray(model.jac(x, u, p)[0])
    bound = 1.2 * np.abs(A) @ np.full(5, _ROUND) + 5e-5
    ratio = np.abs(f[1:]) / bound[1:]
    if abs(row["Tb"] - 302.40) < 1e-6:
        # yaw equation: violated, by the paper's own printed residual
        assert ratio[1] > 5.0
        assert f[2] == pytest.approx(row["dr"], abs=2e-4)
        assert np.all(ratio[[0, 2, 3]] < 1.0)  # the other equations hold to their rounding
    else:
        assert np.all(ratio < 1.0), (f, bound)
    # the paper-form inertia force reproduces the printed dvx column
    assert f[0] == pytest.approx(row["dvx"], abs=5e-4)


def test_paper_table_302_row_report(vehicle):
    """Quantify the exception: the yaw residual at Tb = 302.40 against its bound."""
    row = [r for r in _table_rows() if abs(r["Tb"] - 302.40) < 1e-6][0]
    model = build_model("paper")
    p = model.p(vehicle, vx0=30.0)
    x = np.array([row["vx"], row["vy"], row["r"], row["wf"], row["wr"]])
    u = np.array([0.015, row["Tb"]])
    f = model.rhs(x, u, p)
    A = np.asarray(model.jac(x, u, p)[0])
    bound = 1.2 * np.abs(A[2]) @ np.full(5, _ROUND) + 5e-5
    # about 0.0030 rad/s^2 against a rounding bound near 2e-4: 10x or more
    assert abs(f[2]) == pytest.approx(0.0030, abs=1e-4)
    assert abs(f[2]) / bound > 10


# ----------------------------------------------------------------------- linear limit
def test_small_steer_yaw_gain_matches_linear_bicycle(vehicle):
    """Steady yaw-rate gain at delta = 1e-4 rad, no braking: vx / (L (1 + K vx^2))."""
    model = build_model("equivalent")
    K = vehicle.understeer_gradient
    for vx in (10.0, 20.0, 30.0):
        p = model.p(vehicle, vx=vx)
        u = np.array([1e-4, 0.0])
        w0 = vx / vehicle.Re
        sol = root(lambda z: model.rhs(z, u, p), [0, 0, w0, w0],
                   jac=lambda z: np.asarray(model.jac(z, u, p)[0]), tol=1e-12)
        assert np.linalg.norm(model.rhs(sol.x, u, p)) < 1e-9
        gain = sol.x[1] / 1e-4
        lin = vx / (vehicle.L * (1 + K * vx**2))
        assert gain == pytest.approx(lin, rel=0.01)
        # and that equilibrium is stable (understeer)
        assert modes(np.asarray(model.jac(sol.x, u, p)[0])).stable


def test_wheel_mode_eigenvalue(vehicle):
    """MODEL.md: the wheel modes are stiff, about -1136/vx 1/s. At frozen speed and in
    straight running they decouple exactly: lambda = -Re^2 (B C D)_x / (J vx)."""
    for vx in (10.0, 30.0, 50.0):
        w = vx / vehicle.Re
        ev = modes(linearize([0, 0, w, w], [0, 0], vehicle, form="equivalent", vx=vx)).eigenvalues
        for axle in (vehicle.front, vehicle.rear):
            expected = -vehicle.Re**2 * axle.longitudinal_stiffness / (vehicle.J * vx)
            assert np.min(np.abs(ev - expected)) < 1e-8 * abs(expected)
        front = -vehicle.Re**2 * vehicle.front.longitudinal_stiffness / (vehicle.J * vx)
        assert front == pytest.approx(-1136 / vx, rel=0.01)
    # in the full model the wheel mode also moves the car: factor 1 + J / (m Re^2)
    x = [30.0, 0, 0, 30 / vehicle.Re, 30 / vehicle.Re]
    ev = modes(linearize(x, [0, 0], vehicle)).eigenvalues.real
    assert ev.min() < -38.0
