import casadi as ca
import numpy as np
import pytest

from vehstab.core.status import Status
from vehstab.region import (
    ContinuationProblem,
    ContinuationSettings,
    bifurcation_diagram,
    continue_branch,
    find_equilibria,
    solve_equilibrium,
    solve_fold,
    vehicle_problem,
)
from vehstab.region.system import theta_vector


def _problem(expr_fn, n):
    z = ca.SX.sym("z", n)
    p = ca.SX.sym("p")
    q = ca.SX.sym("q", 0)
    return ContinuationProblem(ca.Function("nf", [z, p, q], [expr_fn(z, p)]), param_name="p")


# ------------------------------------------------------------------- normal forms
def test_fold_normal_form():
    """x' = p - x^2: a fold at p = 0, x = 0; the branch turns and comes back."""
    prob = _problem(lambda z, p: p - z[0] ** 2, 1)
    b = continue_branch(prob, [1.0], 1.0, (-1.0, 2.0), direction=-1)
    folds = [s for s in b.special_points if s.kind == "fold"]
    assert len(folds) == 1
    assert abs(folds[0].value) < 1e-10 and abs(folds[0].z[0]) < 1e-5
    assert b.stop_reason == "range_end" and b.lam[-1] == pytest.approx(2.0)
    assert b.z[-1, 0] == pytest.approx(-np.sqrt(2.0), abs=1e-10)
    # stability: the upper half stable (eigenvalue -2x), the lower one unstable
    assert b.stable[0] and not b.stable[-1]


def test_shifted_fold_located_to_1e_8_relative():
    """x' = p - 1.7 - (x - 2)^2 has its fold at p = 1.7."""
    prob = _problem(lambda z, p: p - 1.7 - (z[0] - 2) ** 2, 1)
    b = continue_branch(prob, [3.0], 2.7, (1.0, 3.0), direction=-1)
    f = [s for s in b.special_points if s.kind == "fold"][0]
    assert abs(f.value - 1.7) < 1e-8 * 1.7


def test_hopf_normal_form():
    """Supercritical Hopf normal form: eigenvalues p +- i, Hopf at p = 0, frequency 1."""
    def rhs(z, p):
        x, y = z[0], z[1]
        r2 = x**2 + y**2
        return ca.vertcat(p * x - y - x * r2, x + p * y - y * r2)

    b = continue_branch(_problem(rhs, 2), [0.0, 0.0], -1.0, (-1.0, 1.0))
    hopf = [s for s in b.special_points if s.kind == "hopf"]
    assert len(hopf) == 1
    assert abs(hopf[0].value) < 1e-10 and hopf[0].frequency == pytest.approx(1.0, rel=1e-9)
    assert b.stable[0] and not b.stable[-1]


def test_pitchfork_branch_point():
    """x' = p x - x^3: the trivial branch meets a pitchfork at p = 0 (branch point, no fold)."""
    b = continue_branch(_problem(lambda z, p: p * z[0] - z[0] ** 3, 1), [0.0], -1.0, (-1, 1))
    kinds = [s.kind for s in b.special_points]
    assert kinds == ["branch_point"]
    assert abs(b.special_points[0].value) < 1e-9


def test_a_special_point_is_located_superlinearly(monkeypatch):
    """A test function whose secant iterates alternate sides near its zero (a tanh
    step inside one long continuation step): Illinois locates the zero to 1e-11 in about
    ten corrector calls (the version that also halved after a change of side took about
    40, like bisection)."""
    from vehstab.region import continuation as C

    z = ca.SX.sym("z", 1)
    p = ca.SX.sym("p")
    prob = ContinuationProblem(
        ca.Function("line", [z, p, ca.SX.sym("q", 0)], [z[0] - p]), param_name="p",
        tests={"t": lambda zz, lam, fz: np.tanh(20.0 * (lam - 0.3137)) + 0.1 * (lam - 0.3137)})
    calls = []
    real = C._locate

    def counting(tr, *args):
        n = [0]
        step = tr.at_arclength

        def at_arclength(base, s):
            n[0] += 1
            return step(base, s)

        tr.at_arclength = at_arclength
        try:
            return real(tr, *args)
        finally:
            del tr.at_arclength
            calls.append(n[0])

    monkeypatch.setattr(C, "_locate", counting)
    st = ContinuationSettings(h0=0.5, h_max=0.5, detect=())
    b = continue_branch(prob, [0.0], 0.0, (0.0, 1.0), 1.0, st)
    sp = [s for s in b.special_points if s.kind == "t"]
    assert len(sp) == 1 and abs(sp[0].value - 0.3137) < 1e-10
    assert len(calls) == 1 and calls[0] <= 14  # corrector calls


def test_a_step_that_jumped_to_another_sheet_by_hand():
    """``_jumped`` by hand on a step from p = 1.0 to p = 0.9 (scale 0.01: tolerance 1e-8),
    the parameter rising at the start: a fold of this step is its maximum (>= 1.0), so a
    fold at 0.95 (inside) or at the end 0.9 is the fold test's sign change where the
    corrector changed sheets; at 1.02 it is a genuine turning point. Falling at the start,
    a fold must be the minimum (<= 0.9). With the stability guard, a change of stability
    needs exactly one located fold or Hopf point (a neutral saddle does not count); with
    none or two the step is taken again, shorter."""
    from types import SimpleNamespace

    from vehstab.region.continuation import SpecialPoint, _jumped

    def sp(kind, value):
        return SpecialPoint(kind, "p", value, np.zeros(1), np.zeros(1, complex), 0)

    stable, unstable = np.array([-1.0 + 0j]), np.array([0.5 + 0j])
    a = SimpleNamespace(y=np.array([0.0, 1.0 / 0.01]), t=np.array([0.0, 1.0]), ev=stable)
    b = SimpleNamespace(ev=unstable)
    b_same = SimpleNamespace(ev=stable)

    def jumped(new, a=a, b=b, guard=False):
        return _jumped(new, a, b, 0.9, 0.01, guard)

    assert jumped([sp("fold", 0.95)]) and jumped([sp("fold", 0.9)])
    assert not jumped([sp("fold", 1.02)]) and not jumped([sp("fold", 1.0 - 5e-9)])
    falling = SimpleNamespace(y=a.y, t=np.array([0.0, -1.0]), ev=stable)
    assert jumped([sp("fold", 1.02)], a=falling) and not jumped([sp("fold", 0.85)], a=falling)
    # the guard: one crossing where stability changes, not none or two
    assert not jumped([sp("fold", 1.02)], guard=True)
    assert not jumped([sp("hopf", 0.95)], guard=True)
    assert jumped([], guard=True) and jumped([sp("neutral_saddle", 0.95)], guard=True)
    assert jumped([sp("fold", 1.02), sp("hopf", 0.95)], guard=True)
    assert not jumped([], b=b_same, guard=True) and not jumped([], guard=False)


def test_settings_validation():
    with pytest.raises(ValueError, match="unknown test function"):
        ContinuationSettings(detect=("cusp",))
    with pytest.raises(ValueError, match="unknown continuation setting"):
        ContinuationSettings.from_dict({"step": 1})
    with pytest.raises(ValueError, match="h_min <= h0 <= h_max"):
        ContinuationSettings(h0=1.0, h_max=0.5)
    with pytest.raises(ValueError, match="guard_stability = 'yes' must be True or False"):
        ContinuationSettings(guard_stability="yes")
    z = ca.SX.sym("z", 2)
    F = ca.Function("F", [z, ca.SX.sym("p"), ca.SX.sym("q", 0)], [z])
    with pytest.raises(ValueError, match=r"eigen_block = 3 must be in \[1, 2\]"):
        ContinuationProblem(F, eigen_block=3)


# ------------------------------------------------------------------- the vehicle
@pytest.fixture(scope="module")
def paper_diagram():
    from vehstab.models import paper_vehicle

    return bifurcation_diagram(30, 0.015, 0.0, "Tb", (0.0, 800.0), paper_vehicle())


def test_paper_diagram_counts_and_fold(paper_diagram, augmented_fold):
    d = paper_diagram
    folds = [s for s in d.special_points if s.kind == "fold" and s.value < 400]
    assert len(folds) == 1
    tb_fold = folds[0].value
    assert abs(tb_fold - augmented_fold[0]) < 1e-8 * tb_fold  # independent augmented system
    assert tb_fold < 272  # the paper: "somewhere below 272 N m"
    assert np.all(d.count([0, 100, tb_fold - 1]) == 1)
    assert np.all(d.count([tb_fold + 1, 400, 550]) == 3)
    # a zero eigenvalue at the fold (certificate)
    assert np.min(np.abs(folds[0].eigenvalues)) < 1e-8


def test_diagram_counts_match_direct_search(paper_diagram):
    """Cross-method: the number of branches crossing Tb equals what the box search finds."""
    for tb in (150.0, 350.0, 610.0, 690.0, 760.0):
        assert paper_diagram.count(tb)[0] == len(find_equilibria(30, 0.015, tb)), tb


def test_fold_agrees_with_augmented_system(vehicle, paper_diagram, augmented_fold):
    """The augmented system is started at an equilibrium found at 280 N m (conftest), not
    at the continuation's answer."""
    fold = [s for s in paper_diagram.special_points if s.kind == "fold" and s.value < 400][0]
    lam0, z0 = augmented_fold
    assert abs(lam0 - fold.value) < 1e-8 * fold.value
    assert np.allclose(z0, fold.z, atol=1e-6)
    th = theta_vector(30, 0.015, fold.value, vehicle)
    z, lam, v = solve_fold(vehicle_problem(th, "Tb"), z0, lam0)  # the null vector there
    assert np.allclose(v / np.linalg.norm(v) * np.sign(v[0] * fold.null_vector[0]),
                       fold.null_vector, atol=1e-6)


def test_continuation_matches_newton_before_the_fold(vehicle, paper_diagram):
    """Every continued point is an equilibrium: compare with Newton at the same Tb."""
    b = [b for b in paper_diagram.branches if b.lam.min() < 1.0][0]
    for j in range(0, b.n_points, 7):
        e = solve_equilibrium(30, 0.015, b.lam[j], vehicle, guess=b.z[j])
        assert np.allclose(e.z, b.z[j], atol=1e-8)
        assert e.stable == b.stable[j]


def test_wheel_lock_end_satisfies_the_lock_condition(vehicle, paper_diagram):
    """Where a branch ends in wheel lock, the locked front tyre holds the brake torque:
    -Re Fx(kappa = -1, alpha_f) = beta Tb (the release threshold, ~648 N m)."""
    from vehstab.models import tyre_forces
    from vehstab.region.system import system_functions

    locks = [s for s in paper_diagram.special_points if s.kind == "wheel_lock"]
    assert len(locks) == 1
    s = locks[0]
    assert s.z[2] == pytest.approx(0.0, abs=1e-5)
    th = theta_vector(30, 0.015, s.value, vehicle)
    alpha_f = float(np.asarray(system_functions()["Y"](s.z, th)).ravel()[2])
    fx, _ = tyre_forces(-1.0, alpha_f, vehicle, "front")
    assert -vehicle.Re * float(fx) == pytest.approx(vehicle.beta * s.value, rel=1e-5)
    assert s.value == pytest.approx(648, abs=2)


def test_delta_branches_are_symmetric(vehicle):
    d = bifurcation_diagram(30, 0.0, 300.0, "delta", (-0.05, 0.05), vehicle, n_seeds=3)
    folds = sorted(s.value for s in d.special_points if s.kind == "fold")
    assert len(folds) == 2 and folds[0] == pytest.approx(-folds[1], rel=1e-9)


def test_vehicle_hopf_point_is_a_pure_imaginary_pair(vehicle):
    """At 50 m/s and 600 N m the branch loses stability in a Hopf point as delta grows."""
    th = theta_vector(50.0, 0.03, 600.0, vehicle)
    stable = [q for q in find_equilibria(50.0, 0.03, 600.0, vehicle) if q.stable]
    assert len(stable) == 1
    e = stable[0]
    b = continue_branch(vehicle_problem(th, "delta"), e.z, 0.03, (0.0, 0.2))
    hopf = [s for s in b.special_points if s.kind == "hopf"]
    assert hopf, [s.kind for s in b.special_points]
    h = hopf[0]
    crit = h.eigenvalues[np.argmin(np.abs(h.eigenvalues.real))]
    assert abs(crit.real) < 1e-8 and abs(crit.imag) == pytest.approx(h.frequency)
    assert h.frequency > 0.5
    i = h.index
    assert b.stable[i] != b.stable[i + 1]


def test_unconverged_start_is_reported(vehicle):
    th = theta_vector(30, 0.015, 100.0, vehicle)
    b = continue_branch(vehicle_problem(th, "Tb"), [9.0, 0.9, 1.0, 1.0], 100.0, (0, 800))
    assert b.status is Status.NOT_CONVERGED and b.stop_reason == "start_not_converged"


def test_continuation_in_vx_and_mu(vehicle):
    """Any theta entry is a continuation parameter: speed and road adhesion too. Each
    located fold carries a zero eigenvalue, and Newton at that parameter value agrees."""
    d = bifurcation_diagram(30.0, 0.015, 300.0, "vx", (10.0, 50.0), vehicle, n_seeds=3)
    folds = [s for s in d.special_points if s.kind == "fold"]
    assert folds and all(np.min(np.abs(s.eigenvalues)) < 1e-7 for s in folds)
    f = folds[0]
    e = solve_equilibrium(f.value, 0.015, 300.0, vehicle, guess=f.z)
    assert np.allclose(e.z, f.z, atol=1e-5)
    m = bifurcation_diagram(30.0, 0.0, 300.0, "mu", (0.3, 1.2), vehicle, n_seeds=2)
    assert m.branches and all(b.param == "mu" for b in m.branches)
    # straight running: the front wheel locks where mu Re Dx_f = beta Tb (a fold), and its
    # sliding-side branch ends where the locked tyre holds the torque, mu Re |Fx(-1)| = beta Tb
    from vehstab.models import tyre_forces

    straight = [b for b in m.branches if np.allclose(b.z[:, :2], 0.0, atol=1e-9)][0]
    fold = [s for s in straight.special_points if s.kind == "fold"][0]
    assert fold.value == pytest.approx(vehicle.beta * 300.0 / (vehicle.Re * vehicle.front.Dx),
                                       rel=1e-7)
    lock = [s for s in straight.special_points if s.kind == "wheel_lock"][0]
    fx1 = abs(float(tyre_forces(-1.0, 0.0, vehicle, "front")[0]))
    assert lock.value == pytest.approx(vehicle.beta * 300.0 / (vehicle.Re * fx1), rel=1e-5)
    rolling = straight.z[:, 2] > 0.95 * 30.0 / vehicle.Re  # slip above -0.05: rising side
    assert straight.stable[rolling & (straight.lam > fold.value + 1e-3)].all()


def test_continuation_in_a_tyre_parameter():
    """Trust item 7: a dotted name ("front.Dy") used to break the CasADi Function name.
    The fold it finds is checked independently: the equilibrium count changes by two
    across it."""
    from vehstab.models import paper_vehicle
    from vehstab.region import bifurcation_diagram, find_equilibria

    d = bifurcation_diagram(30.0, 0.015, 300.0, "front.Dy", (2000.0, 3000.0))
    folds = [s.value for s in d.special_points if s.kind == "fold"]
    assert folds
    car = paper_vehicle()
    f = folds[0]
    n_lo = len(find_equilibria(30.0, 0.015, 300.0, car.with_values({"front.Dy": f - 10})))
    n_hi = len(find_equilibria(30.0, 0.015, 300.0, car.with_values({"front.Dy": f + 10})))
    assert abs(n_lo - n_hi) == 2


@pytest.mark.slow
def test_a_huge_tb_range_finds_what_the_small_one_finds(paper_diagram, augmented_fold):
    """Trust item 3: `bifurcation --range 0 1e7` missed the main branch, its fold and the
    wheel lock that 0..800 finds (the seeds fell where no wheel rolls)."""
    from vehstab.region import bifurcation_diagram

    big = bifurcation_diagram(30.0, 0.015, 0.0, "Tb", (0.0, 1e7))
    for kind in ("fold", "wheel_lock"):
        small = [s.value for s in paper_diagram.special_points if s.kind == kind]
        found = [s.value for s in big.special_points if s.kind == kind]
        assert small, kind
        for v in small:
            assert min(abs(np.array(found) - v)) < 1e-6, (kind, v, found)
    fold = min(s.value for s in big.special_points if s.kind == "fold")
    assert abs(fold - augmented_fold[0]) < 1e-8 * fold


# ------------------------------------------------------------- engines (issue 11)
def _recorrect(prob, z, lam):
    """Newton at fixed parameter from z, by the python reference (not the engine under
    test)."""
    from vehstab.region.continuation import solve_at_fixed

    zc = solve_at_fixed(prob, np.asarray(z, float), float(lam), 1e-12, 30, engine="python")
    assert zc is not None
    return zc


def _same_points(prob, a, b):
    """Every interior point of branch a, re-corrected at its parameter value, equals the
    re-correction of the nearest point of b's polyline (interpolated) at that value."""
    S = np.r_[prob.z_scale, prob.lam_scale]
    Yb = np.column_stack([b.z, b.lam]) / S
    for i in range(1, a.n_points - 1, max(1, a.n_points // 12)):
        y = np.r_[a.z[i], a.lam[i]] / S
        j = int(np.argmin(np.linalg.norm(Yb - y, axis=1)))
        zb = b.z[j]
        za = _recorrect(prob, a.z[i], a.lam[i])
        zb = _recorrect(prob, zb, a.lam[i])
        assert np.allclose(za, zb, rtol=1e-12, atol=1e-12), (i, za - zb)


def _same_specials(a, b, tol=1e-9):
    ka = [(s.kind, s.value) for s in a.special_points]
    kb = [(s.kind, s.value) for s in b.special_points]
    assert [k for k, _ in ka] == [k for k, _ in kb], (ka, kb)
    for (_, va), (_, vb) in zip(ka, kb, strict=True):
        assert abs(va - vb) <= tol * max(1.0, abs(va)), (va, vb)


ENGINES = ("compiled", "interpreted")


@pytest.mark.parametrize("engine", ENGINES)
def test_engines_agree_on_a_branch(vehicle, engine):
    """The one-Function corrector (compiled C or CasADi's virtual machine) and the python
    reference locate the same folds and neutral saddle (1e-9 N m) and lie on the same
    branch (re-corrected points equal to 1e-12)."""
    th = theta_vector(30.0, 0.015, 300.0, vehicle)
    prob = vehicle_problem(th, "Tb")
    z0 = find_equilibria(30.0, 0.015, 300.0, vehicle)[0].z
    ref = [continue_branch(prob, z0, 300.0, (0.0, 800.0), d,
                           ContinuationSettings(engine="python")) for d in (-1, 1)]
    got = [continue_branch(prob, z0, 300.0, (0.0, 800.0), d,
                           ContinuationSettings(engine=engine)) for d in (-1, 1)]
    for a, b in zip(got, ref, strict=True):
        assert a.stop_reason == b.stop_reason
        _same_specials(a, b)
        _same_points(prob, a, b)
        assert np.allclose(np.sort_complex(a.eigenvalues[0]), np.sort_complex(b.eigenvalues[0]))
    assert {s.kind for b in got for s in b.special_points} >= {"fold", "neutral_saddle"}


@pytest.mark.parametrize("engine", ENGINES)
def test_engines_agree_on_a_hopf_point(vehicle, engine):
    """A Hopf point in delta at 50 m/s: the compiled engine's test function (the
    bialternate determinant of the Jacobian, no eigenvalues) and the python engine's
    (the product of eigenvalue sums) vanish at the same point."""
    th = theta_vector(50.0, 0.03, 600.0, vehicle)
    e = [q for q in find_equilibria(50.0, 0.03, 600.0, vehicle) if q.stable][0]
    prob = vehicle_problem(th, "delta")
    a = continue_branch(prob, e.z, 0.03, (0.0, 0.2), settings=ContinuationSettings(engine=engine))
    b = continue_branch(prob, e.z, 0.03, (0.0, 0.2), settings=ContinuationSettings(engine="python"))
    assert any(s.kind == "hopf" for s in a.special_points)
    _same_specials(a, b)
    _same_points(prob, a, b)


@pytest.mark.parametrize("kind, vx, tb", [("fold", 30.0, None), ("hopf", 50.0, 600.0)])
def test_engines_agree_on_fold_and_hopf_curves(vehicle, kind, vx, tb):
    """Curve continuation (fold curve from the fold at 267.08 N m; Hopf curve from the
    Hopf point at 50 m/s, 600 N m) with the compiled and python engines: the same
    codimension-2 points and ends, the same curve."""
    from vehstab.region.curves import curve_problem, trace_curve

    if kind == "fold":
        th = theta_vector(vx, 0.015, 300.0, vehicle)
        z0 = find_equilibria(vx, 0.015, 300.0, vehicle)[0].z
        br = continue_branch(vehicle_problem(th, "Tb"), z0, 300.0, (0.0, 800.0), -1)
        sp = [s for s in br.special_points if s.kind == "fold"][0]
        p1 = 0.015
    else:
        th = theta_vector(vx, 0.03, tb, vehicle)
        e = [q for q in find_equilibria(vx, 0.03, tb, vehicle) if q.stable][0]
        br = continue_branch(vehicle_problem(th, "delta"), e.z, 0.03, (0.0, 0.2))
        sp = [s for s in br.special_points if s.kind == "hopf"][0]
        p1 = sp.value
        th = theta_vector(vx, p1, tb, vehicle)
    p2 = sp.value if kind == "fold" else tb
    curves = {}
    for engine in ("compiled", "python"):
        st = ContinuationSettings(detect=(), h_max=0.2, engine=engine)
        curves[engine] = trace_curve(kind, th, sp.z, p1, p2, (0.0, 800.0), settings=st,
                                     p1_range=(-0.2, 0.2))
    a, b = curves["compiled"], curves["python"]
    assert a.stop_reason == b.stop_reason
    _same_specials(a, b)
    _same_points(curve_problem(kind, th, "delta", "Tb", p1_range=(-0.2, 0.2)), a, b)
