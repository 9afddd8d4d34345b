import numpy as np
import pytest
from conftest import central_jacobian

from vehstab.core.status import Status
from vehstab.models import build_model
from vehstab.reference import paper_table_saddle
from vehstab.region import (
    EqType,
    Equilibrium,
    EquilibriumSettings,
    NotConvergedError,
    classify,
    find_equilibria,
    solve_equilibrium,
)
from vehstab.region.system import FastSystem, theta_vector


def _rows():
    t = paper_table_saddle()
    return [{k: v[i] for k, v in t.items()} for i in range(len(t["Tb"]))]


@pytest.mark.parametrize("row", _rows(), ids=lambda r: f"Tb={r['Tb']:.2f}")
def test_paper_table_reproduced(row):
    """Each row: residual <= 1e-10, unstable, and the printed state within the stated
    tolerances; Tb = 302.40 is the row where the paper's solver stopped short."""
    guess = [row["vy"], row["r"], row["wf"], row["wr"]]
    e = solve_equilibrium(row["vx"], 0.015, row["Tb"], guess=guess)
    assert e.residual <= 1e-10
    assert not e.stable and e.type in (EqType.SADDLE, EqType.SADDLE_FOCUS)
    d = e.z - np.array(guess)
    within = abs(d[0]) < 0.005 and abs(d[1]) < 0.0005 and np.all(np.abs(d[2:]) < 0.05)
    if abs(row["Tb"] - 302.40) < 1e-6:
        assert not within  # vy is off by about 0.008 m/s there
        assert abs(d[0]) == pytest.approx(0.0081, abs=0.0005)
    else:
        assert within, d
    # the cold search over the box finds the same equilibrium among all of them
    eqs = find_equilibria(row["vx"], 0.015, row["Tb"])
    assert min(np.abs(q.z - e.z).max() for q in eqs) < 1e-7


def test_eigenvalues_match_finite_difference_jacobian(vehicle):
    fast = FastSystem()
    for tb in (100.0, 400.0, 700.0):
        th = theta_vector(30, 0.015, tb, vehicle)
        for e in find_equilibria(30, 0.015, tb):
            Jfd = central_jacobian(lambda z, _th=th: fast.f(z, _th), e.z, h=1e-7)
            ev_fd = np.sort_complex(np.linalg.eigvals(Jfd))
            assert np.allclose(np.sort_complex(e.eigenvalues), ev_fd, rtol=1e-5, atol=1e-5)
            assert e.stable == bool(np.all(ev_fd.real < 0))


def test_paper_configuration_branch_structure():
    """One (unstable) equilibrium at small Tb, three past the fold (one stable)."""
    low = find_equilibria(30, 0.015, 100.0)
    assert len(low) == 1 and not low[0].stable
    assert low[0].vy == pytest.approx(1.93, abs=0.02)
    assert low[0].r == pytest.approx(-0.08, abs=0.005)
    high = find_equilibria(30, 0.015, 400.0)
    assert len(high) == 3
    assert [e.stable for e in high] == [False, True, False]
    assert high[1].type is EqType.STABLE_FOCUS
    for e in high:
        assert e.residual <= 1e-10
        assert -1 <= e.slips[0] <= 0 and -1 <= e.slips[1] <= 0


def test_symmetry(vehicle):
    a = find_equilibria(30, 0.015, 400.0)
    b = find_equilibria(30, -0.015, 400.0)
    assert len(a) == len(b)
    for e in a:
        m = min(b, key=lambda q: np.abs(q.z - e.z * [-1, -1, 1, 1]).max())
        assert np.allclose(m.z, e.z * [-1, -1, 1, 1], atol=1e-8)
        assert np.allclose(np.sort_complex(m.eigenvalues), np.sort_complex(e.eigenvalues),
                           atol=1e-8)


def test_straight_line_is_stable_up_to_front_lock(vehicle):
    """MODEL.md: with delta = 0 straight running is stable at 30, 40, 50 m/s for every
    braking torque below front wheel lock (pure slip: beta Tb < Re Dx_front)."""
    tb_lock = vehicle.Re * vehicle.front.Dx / vehicle.beta
    for vx in (30.0, 40.0, 50.0):
        w = vx / vehicle.Re
        for tb in np.linspace(0, 0.99 * tb_lock, 6):
            e = solve_equilibrium(vx, 0.0, tb, vehicle, guess=[0, 0, 0.99 * w, 0.99 * w])
            assert abs(e.vy) < 1e-9 and abs(e.r) < 1e-9
            assert e.stable, (vx, tb, e.eigenvalues)


def test_hard_start_uses_ipopt():
    # Newton and damped Newton fail from these wheel speeds; the Ipopt fallback succeeds
    e = solve_equilibrium(30, 0.015, 400, guess=[1.5, -0.3, 30.0, 200.0])
    assert e.residual <= 1e-10 and e.method == "ipopt"
    assert any(np.allclose(e.z, q.z, atol=1e-7) for q in find_equilibria(30, 0.015, 400))
    only = solve_equilibrium(30, 0.015, 400, guess=[1.5, -0.3, 30.0, 200.0],
                             settings=EquilibriumSettings(method="ipopt"))
    assert only.method == "ipopt" and np.allclose(only.z, e.z, atol=1e-8)


def test_failure_is_reported_not_returned():
    with pytest.raises(NotConvergedError) as err:
        solve_equilibrium(30, 0.015, 100, guess=[-5, 0.9, 130, 130],
                          settings=EquilibriumSettings(method="newton", max_iter=5))
    assert err.value.status is Status.NOT_CONVERGED
    assert err.value.residual > 1e-10
    assert "best residual" in str(err.value)


def test_classify():
    assert classify(np.array([-1, -2, -3, -4])) is EqType.STABLE_NODE
    assert classify(np.array([-1 + 2j, -1 - 2j, -3, -4])) is EqType.STABLE_FOCUS
    assert classify(np.array([1, -2, -3, -4])) is EqType.SADDLE
    assert classify(np.array([1 + 1j, 1 - 1j, -3, -4])) is EqType.SADDLE_FOCUS
    assert classify(np.array([1, 2, 3, 4])) is EqType.UNSTABLE_NODE
    assert classify(np.array([3 + 1j, 3 - 1j, 1, 2])) is EqType.UNSTABLE_FOCUS
    # the leading eigenvalue decides node or focus
    assert classify(np.array([1 + 1j, 1 - 1j, 3, 4])) is EqType.UNSTABLE_NODE


def test_round_trip_and_equilibrium_is_an_equilibrium_of_the_model(vehicle):
    e = find_equilibria(30, 0.015, 400.0)[1]
    again = Equilibrium.from_dict(e.to_dict())
    assert np.allclose(again.x, e.x) and again.type is e.type
    assert np.allclose(again.eigenvalues, e.eigenvalues)
    model = build_model("original")
    f = model.rhs(e.x, [0.015, 400.0], model.p(vehicle))
    assert np.linalg.norm(f[1:]) < 1e-9  # the 5-state model agrees (vx row aside)


@pytest.mark.parametrize(
    "args,fragment",
    [((0, 0.01, 100), "vx = 0"), ((30, 0.01, -1), "Tb = -1"), ((30, 2.0, 1), "delta = 2.0"),
     ((float("nan"), 0.0, 1), "vx = nan")],
)
def test_bad_parameters(args, fragment):
    with pytest.raises(ValueError, match=None) as err:
        solve_equilibrium(*args)
    assert fragment in str(err.value)


def test_settings_validation():
    with pytest.raises(ValueError, match="method"):
        EquilibriumSettings(method="ga")
    with pytest.raises(ValueError, match="unknown equilibrium setting"):
        EquilibriumSettings.from_dict({"tolerance": 1})
    s = EquilibriumSettings.from_dict({"box": {"vy_max": 5.0}, "tol": 1e-11})
    assert s.box.vy_max == 5.0


def test_grid_solve_matches_single_solves(vehicle):
    """Cross-method: the vectorised, warm-started grid solve equals one-by-one solves."""
    from vehstab.region import solve_equilibria

    tb = np.linspace(0.0, 500.0, 300)
    centre = [2.0, -0.1, 120.0, 120.0]
    g = solve_equilibria(30.0, 0.015, tb, vehicle, guess=centre)
    assert g.converged.all() and g.residual.max() <= 1e-10
    for j in (0, 77, 150, 299):
        e = solve_equilibrium(30.0, 0.015, tb[j], vehicle, guess=g.x[j, 1:])
        assert np.allclose(e.x, g.x[j], atol=1e-9)
        assert np.allclose(np.sort_complex(e.eigenvalues), np.sort_complex(g.eigenvalues[j]),
                           atol=1e-8)
    # a failing point is flagged, never returned as an equilibrium
    bad = solve_equilibria(30.0, 0.015, [100.0, 200.0], vehicle, guess=[9.5, 0.95, 1.0, 1.0],
                           settings=EquilibriumSettings(max_iter=3))
    assert not bad.converged.all()
    assert np.all(np.isnan(bad.x[~bad.converged, 1:]))


def test_small_grid_solve_matches_single_solves(vehicle):
    """Up to 64 points each go through the single solve's compiled Newton (the paper's
    table values): the same states, residuals and eigenvalues as one-by-one solves."""
    from vehstab.region import solve_equilibria

    tb = np.r_[np.arange(1, 9) * 60.48, 272.16 + 50.4 * np.arange(5)]
    centre = [2.0, -0.1, 120.0, 120.0]
    g = solve_equilibria(30.0, 0.015, tb, vehicle, guess=centre)
    assert g.converged.all() and g.residual.max() <= 1e-10
    for j, t in enumerate(tb):
        e = solve_equilibrium(30.0, 0.015, t, vehicle, guess=centre)
        assert np.allclose(e.x, g.x[j], rtol=0, atol=1e-12)
        assert e.residual == pytest.approx(g.residual[j], abs=1e-15)
        assert np.allclose(e.eigenvalues, g.eigenvalues[j], atol=1e-9)
        assert e.iterations == g.iterations[j]


def test_compiled_batch_equals_interpreted(vehicle, tmp_path, monkeypatch):
    """Generated C of the mapped model gives the same equilibria (cross-check of the two
    evaluation paths)."""
    import shutil

    from vehstab.region import solve_equilibria

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("VEHSTAB_CACHE", str(tmp_path))
    tb = np.linspace(0.0, 500.0, 100)
    a = solve_equilibria(30.0, 0.015, tb, vehicle, guess=[2.0, -0.1, 120.0, 120.0],
                         settings=EquilibriumSettings(compiled=False))
    b = solve_equilibria(30.0, 0.015, tb, vehicle, guess=[2.0, -0.1, 120.0, 120.0],
                         settings=EquilibriumSettings(compiled=True))
    assert a.converged.all() and b.converged.all()
    assert np.allclose(a.x, b.x, rtol=1e-12, atol=1e-10)
    assert np.allclose(a.eigenvalues, b.eigenvalues, rtol=1e-8, atol=1e-8)


def test_the_newton_path_reports_its_iterations():
    """Trust item 4: the single-solve Newton path reported 0 iterations (CasADi's
    rootfinder keeps no statistics through its buffer call); it now counts them, and a
    start on the solution takes none."""
    from vehstab.region import solve_equilibrium

    e = solve_equilibrium(30.0, 0.015, 400.0)
    assert e.method == "newton" and 2 <= e.iterations <= 14 and e.residual < 1e-10
    again = solve_equilibrium(30.0, 0.015, 400.0, guess=e.z)
    assert again.iterations == 0 and np.allclose(again.z, e.z, atol=1e-12)


def test_single_solve_agrees_with_the_reference_newton_and_the_dataclass(vehicle):
    """The single solve's compiled Newton, the same Function interpreted, and the
    python damped Newton (batch_newton) from the same cold start reach the same point;
    the result built without the dataclass's __init__ is the same object as one built
    with it, and its eigenvalues are numpy's of the exact Jacobian, sorted."""
    import dataclasses

    from vehstab.region._newton import batch_newton
    from vehstab.region.equilibria import _certificate

    centre = np.array([2.0, -0.1, 120.0, 120.0])
    for tb in (60.48, 302.4, 483.84):
        th = theta_vector(30.0, 0.015, tb, vehicle)
        a = solve_equilibrium(30.0, 0.015, tb, vehicle, guess=centre)
        b = solve_equilibrium(30.0, 0.015, tb, vehicle, guess=centre,
                              settings=EquilibriumSettings(compiled=False))
        Z, res, _ = batch_newton(centre[:, None], th, 1e-10, 60)
        assert a.method == b.method == "newton" and res[0] <= 1e-10
        assert np.allclose(a.z, Z[:, 0], rtol=0, atol=1e-9)
        assert np.allclose(a.x, b.x, rtol=0, atol=1e-12) and a.iterations == b.iterations
        f, fz, sl = _certificate(a.z, th)
        ev = np.linalg.eigvals(fz)
        assert np.allclose(a.eigenvalues, ev[np.lexsort((ev.imag, -ev.real))], atol=1e-10)
        assert abs(a.residual - np.linalg.norm(f)) < 1e-15 and np.allclose(a.slips, sl)
        built = Equilibrium(**{fl.name: getattr(a, fl.name) for fl in dataclasses.fields(a)})
        assert repr(built) == repr(a) and dataclasses.replace(a).to_dict() == a.to_dict()
        assert a.stable is False and a.type is classify(ev)
        with pytest.raises(dataclasses.FrozenInstanceError):
            a.residual = 0.0


def test_compiled_search_finds_what_the_vectorised_search_finds(vehicle):
    """find_equilibria with the compiled model runs each start through one generated C
    Function; the vectorised solver (the interpreted path) follows the same rule. Both
    find the same equilibria, to 1e-8, at 40 random (vx, delta, Tb) and at points with
    three, four and six equilibria."""
    import shutil

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    rng = np.random.default_rng(3)
    pts = [(30.0, 0.015, 400.0), (30.0, 0.015, 700.0), (20.0, 0.0, 650.0)]
    pts += [(rng.uniform(10, 50), rng.uniform(-0.1, 0.1), rng.uniform(0, 900))
            for _ in range(40)]
    fast, ref = EquilibriumSettings(compiled=True), EquilibriumSettings(compiled=False)
    counts = []
    for vx, d, tb in pts:
        a = find_equilibria(vx, d, tb, vehicle, settings=fast)
        b = find_equilibria(vx, d, tb, vehicle, settings=ref)
        assert len(a) == len(b), (vx, d, tb)
        for x, y in zip(a, b, strict=True):
            assert np.allclose(x.x, y.x, rtol=0, atol=1e-8) and x.stable == y.stable
            assert x.residual <= 1e-10 and x.type is y.type
        counts.append(len(a))
    assert counts[:3] == [3, 4, 6] and max(counts) >= 3


def _dense_independent_search(vx, delta, tb, vehicle, n=13):
    """Every equilibrium in the default box by MINPACK's hybrid Powell method (its own
    finite-difference Jacobian, no line search, nothing shared with vehstab's solver but
    the model's right-hand side) from a dense grid: n x n in (vy, r) times three wheel
    slips per wheel (rolling, near the peak, sliding)."""
    from scipy.optimize import root

    from vehstab.region.system import FastSystem, theta_vector

    th = theta_vector(vx, delta, tb, vehicle)
    fs = FastSystem()
    f = lambda z: fs.f(z, th)  # noqa: E731
    out = []
    for vy in np.linspace(-10, 10, n):
        for r in np.linspace(-1, 1, n):
            for kf in (-0.01, -0.2, -0.9):
                for kr in (-0.01, -0.2, -0.9):
                    z0 = np.array([vy, r, vx * (1 + kf) / vehicle.Re, vx * (1 + kr) / vehicle.Re])
                    z = root(f, z0, method="hybr", options={"xtol": 1e-13}).x
                    if (np.linalg.norm(f(z)) < 1e-8 and abs(z[0]) <= 10 and abs(z[1]) <= 1
                            and min(z[2], z[3]) >= 0
                            and not any(np.allclose(z, s, rtol=1e-6, atol=1e-8) for s in out)):
                        out.append(z)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("vx, delta, tb", [
    (30.0, 0.015, 400.0),     # three equilibria, one stable
    (30.0, 0.015, 267.0795),  # 4e-4 N m above the fold: two of them nearly merged
    (30.0, 0.015, 700.0),     # four, between the folds at 673.88 and 709.11 N m
    (20.0, 0.0, 650.0),       # six, mirror pairs and the straight ones
    (45.0, 0.005, 590.0),     # three at high speed
    (10.0, 0.1, 200.0),       # one, large steering
])
def test_find_equilibria_is_complete_against_a_dense_independent_search(vx, delta, tb, vehicle):
    """Issue 11: the pruned, 11 x 11 search finds every equilibrium that an independent
    dense search (another method, 13 x 13 x 9 starts) finds, and nothing else; so does the
    interpreted evaluation path."""
    ref = _dense_independent_search(vx, delta, tb, vehicle)
    assert ref
    for compiled in (True, False):
        got = find_equilibria(vx, delta, tb, vehicle,
                              settings=EquilibriumSettings(compiled=compiled))
        assert len(got) == len(ref), (compiled, [e.z for e in got], ref)
        for z in ref:
            assert min(np.abs(e.z - z).max() for e in got) < 1e-7
