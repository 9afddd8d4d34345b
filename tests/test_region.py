import json

import numpy as np
import pytest

from vehstab.cli import main
from vehstab.region import (
    NotConvergedError,
    Region3D,
    RegionSettings,
    StabilityRegion,
    continue_branch,
    curve_problem,
    find_equilibria,
    region_over_speed,
    solve_equilibrium,
    stability_region,
    vehicle_problem,
)
from vehstab.region.continuation import solve_at_fixed
from vehstab.region.equilibria import EquilibriumSettings
from vehstab.region.system import theta_vector


@pytest.fixture(scope="module")
def region30():
    return stability_region(30.0)


def _march(vx, tb, deltas, vehicle):
    """Independent brute force: natural-parameter steps in delta from straight running,
    each a Newton solve warm-started at the last solution; inside while it converges and
    is stable (no arclength, no test functions)."""
    w = vx / vehicle.Re
    z = [0.0, 0.0, 0.97 * w, 0.97 * w]
    inside = []
    ok = True
    for d in deltas:
        if ok:
            try:
                e = solve_equilibrium(vx, d, tb, vehicle, guess=z,
                                      settings=EquilibriumSettings(method="newton"))
                jump = abs(e.vy - z[0]) > 0.5  # Newton jumped to another branch: the fold
                ok = e.stable and not jump
                z = e.z
            except NotConvergedError:
                ok = False
        inside.append(ok)
    return np.array(inside)


def test_region_agrees_with_brute_force_grid(region30, vehicle):
    deltas = np.linspace(0.0, 0.06, 121)
    tbs = np.linspace(0.0, 560.0, 15)
    spacing = deltas[1] - deltas[0]
    checked = 0
    for tb in tbs:
        brute = _march(30.0, tb, deltas, vehicle)
        dm = float(region30.delta_max(tb))
        traced = region30.contains(deltas, tb)
        far = np.abs(deltas - dm) > spacing  # cells not cut by the boundary
        assert np.array_equal(brute[far], traced[far]), tb
        checked += far.sum()
    assert checked > 1500


def test_fold_curve_passes_through_the_paper_fold(region30, vehicle):
    """The traced fold curve meets delta = 0.015 at the Tb of the one-parameter fold
    (267.0794 N m, test_continuation): solved exactly on the curve, with delta fixed."""
    fold = [c for c in region30.curves if c.kind == "fold"][0]
    k = int(np.argmin(np.abs(fold.delta - 0.015) + 1e3 * ~fold.on_boundary))
    th = theta_vector(30.0, 0.015, fold.Tb[k], vehicle)
    prob = curve_problem("fold", th, p1="Tb", p2="delta")
    x = solve_at_fixed(prob, np.r_[fold.z[k], fold.Tb[k]], 0.015, 1e-10, 30)
    assert x is not None
    # the same fold by one-parameter continuation in Tb at delta = 0.015
    e = [q for q in find_equilibria(30.0, 0.015, 400.0, vehicle) if q.stable][0]
    b = continue_branch(vehicle_problem(theta_vector(30.0, 0.015, 400.0, vehicle), "Tb"), e.z,
                        400.0, (0.0, 800.0), -1.0)
    tb_fold = [s for s in b.special_points if s.kind == "fold"][0].value
    assert x[4] == pytest.approx(tb_fold, abs=1e-6)
    assert float(region30.delta_max(tb_fold)) == pytest.approx(0.015, abs=2e-6)
    assert region30.min_tb(0.015) == pytest.approx(tb_fold, abs=0.05)


def test_symmetry_in_delta(region30, vehicle):
    """Steering the other way meets the mirror-image boundary."""
    for tb in (100.0, 400.0):
        w = 30.0 / vehicle.Re
        e = solve_equilibrium(30.0, 0.0, tb, vehicle, guess=[0, 0, 0.97 * w, 0.97 * w])
        b = continue_branch(vehicle_problem(theta_vector(30.0, 0.0, tb, vehicle), "delta"), e.z,
                            0.0, (-0.2, 0.0), -1.0)
        fold = [s for s in b.special_points if s.kind == "fold"][0]
        assert -fold.value == pytest.approx(float(region30.delta_max(tb)), rel=1e-7)
    assert region30.contains(-0.005, 100.0) and not region30.contains(-0.02, 100.0)


def test_known_shape_at_30(region30, vehicle):
    """Fold-bounded up to a little below 600 N m, then stable over a wide range, then
    front-wheel lock: the lock boundary reaches delta = 0 at the pure-slip bound."""
    kinds = {s.Tb: s.kind for s in region30.samples}
    assert all(kinds[t] == "fold" for t in kinds if t <= 550)
    assert kinds[600.0] == "none" and kinds[650.0] == "none"
    assert kinds[750.0] == "wheel_lock" and kinds[900.0] == "wheel_lock"
    lock = [c for c in region30.curves if c.kind == "wheel_lock"][0]
    tb_pure = vehicle.Re * vehicle.front.Dx / vehicle.beta
    assert lock.Tb.max() == pytest.approx(tb_pure, abs=0.05)
    assert float(region30.delta_max(900.0)) == 0.0
    # delta_max rises with Tb along the fold curve (braking weakens the front tyre)
    tb = np.linspace(0, 550, 23)
    assert np.all(np.diff(region30.delta_max(tb)) > 0)
    assert region30.pieces == 1 and region30.area > 0


@pytest.mark.slow
def test_hopf_gap_at_50():
    r = stability_region(50.0, settings=RegionSettings(tb_range=(500.0, 700.0), n_tb=5))
    s600 = [s for s in r.samples if s.Tb == 600.0][0]
    assert s600.kind == "hopf" and s600.delta == pytest.approx(0.04226, abs=1e-4)
    assert s600.stretches and s600.stretches[0][0] > s600.delta  # stable again past the gap
    assert any(c.kind == "hopf" for c in r.curves)
    assert any(sp.kind == "bogdanov_takens" for c in r.curves for sp in c.special_points)


@pytest.fixture(scope="module")
def small3d():
    st = RegionSettings(tb_range=(0.0, 600.0), n_tb=7)
    return region_over_speed([30.0, 40.0, 50.0], settings=st, validation_speeds=[35.0, 45.0],
                             deg_vx=2, deg_tb=5)


def test_inner_approximation_lies_inside(small3d):
    f = small3d.fit
    assert f.rms < 2e-3 and f.max_error < 5e-3
    for r in (*small3d.regions, *small3d.validation):
        fold = np.array(r.boundary_kind) == "fold"
        tb = r.boundary_tb[(r.boundary_tb <= f.tb_domain[1]) & fold]
        assert np.all(f.inner(r.vx, tb) <= r.delta_max(tb) + 1e-12)
        # and the inner set is really stable: a point just inside it is in the region
        mid = tb[len(tb) // 2]
        assert r.contains(0.999 * float(f.inner(r.vx, mid)), mid)
    assert f.validation_max_violation <= 0


def test_save_load_round_trip(small3d, tmp_path):
    path = small3d.save(tmp_path / "region.json")
    meta = json.loads(path.read_text())["metadata"]
    assert meta["vehstab_version"] and meta["vehicle"]["m"] == 1500
    assert meta["settings"]["region_settings"]["n_tb"] == 7
    again = Region3D.load(path)
    for a, b in zip(again.regions, small3d.regions, strict=True):
        assert np.array_equal(a.boundary_tb, b.boundary_tb)
        assert np.allclose(a.boundary_delta, b.boundary_delta, equal_nan=True)
        assert a.boundary_kind == b.boundary_kind
    tb = np.linspace(0, 580, 7)
    assert np.allclose(again.fit.inner(37.0, tb), small3d.fit.inner(37.0, tb))
    one = StabilityRegion.from_dict(small3d.regions[0].to_dict())
    assert one.area == pytest.approx(small3d.regions[0].area)


def test_settings_validation():
    with pytest.raises(ValueError, match="tb_range"):
        RegionSettings(tb_range=(100.0, 10.0))
    with pytest.raises(ValueError, match="unknown region setting"):
        RegionSettings.from_dict({"ntb": 3})
    with pytest.raises(ValueError, match="unknown continuation setting"):
        RegionSettings(scan_options={"stepsize": 1})
    with pytest.raises(ValueError, match="delta_limit"):
        RegionSettings(delta_limit=0.0)


def test_region_cli(tmp_path, capsys):
    rc = main(["region", "--vx", "30", "--tb-range", "0", "600", "--n-tb", "5", "--out",
               str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["speeds"] == [30.0]
    lines = (tmp_path / "boundary_vx30.csv").read_text().splitlines()
    assert lines[0] == "Tb,delta_max,kind"
    rows = [ln.split(",") for ln in lines[1:]]
    assert all(r[2] in ("fold", "hopf", "wheel_lock", "delta_limit") for r in rows)
    assert all(r[1] != "" for r in rows)  # no blanks: no bound is the limit itself
    assert float(rows[0][1]) == pytest.approx(0.009, abs=1e-4)
    assert (tmp_path / "region.json").exists() and (tmp_path / "regions_2d.png").exists()
    assert main(["region", "--tb-range", "5", "1", "--out", str(tmp_path)]) == 2
    assert "tb_range" in capsys.readouterr().err


# ------------------------------------------------------------- codimension 2, components
def test_cusp_normal_form():
    """x' = a + b x - x^3: the fold curve (b = 3 x^2, a = -2 x^3) has its cusp at (0, 0)."""
    import casadi as ca

    from vehstab.region import trace_curve

    z, th = ca.SX.sym("z", 1), ca.SX.sym("th", 2)
    F = ca.Function("cusp", [z, th], [th[0] + th[1] * z[0] - z[0] ** 3])
    c = trace_curve("fold", np.array([-2.0, 3.0]), np.array([1.0]), -2.0, 3.0, (-1.0, 5.0),
                    p1="a", p2="b", system=F, names=("a", "b"))
    cusps = [s for s in c.special_points if s.kind == "cusp"]
    assert len(cusps) == 1
    assert abs(cusps[0].value) < 1e-10 and abs(cusps[0].z[1]) < 1e-10
    # every curve point satisfies the fold condition analytically
    assert np.allclose(c.lam, 3 * c.z[:, 0] ** 2, atol=1e-9)
    assert np.allclose(c.z[:, 1], -2 * c.z[:, 0] ** 3, atol=1e-9)


def test_cusp_in_a_coupled_system_and_the_adjugate_null_vectors():
    """x' = a + b x - x^3 - y, y' = x - 2 y (so y = x / 2 at rest): the reduced equation
    a + (b - 1/2) x - x^3 = 0 has its cusp at (a, b) = (0, 1/2), found with non-trivial
    null vectors (coupled rows and columns). The adjugate-based test agrees with the SVD
    null vectors (w . F_zz[v, v], up to w's sign) along the curve, and its
    Bogdanov-Takens test with the eigenvalues."""
    import casadi as ca

    from vehstab.region import trace_curve
    from vehstab.region.curves import (
        _cusp_function,
        _second_derivative_function,
        fold_null_vector,
    )

    z, th = ca.SX.sym("z", 2), ca.SX.sym("th", 2)
    F = ca.Function("cusp2", [z, th], [ca.vertcat(th[0] + th[1] * z[0] - z[0] ** 3 - z[1],
                                                  z[0] - 2 * z[1])])
    x0 = 1.0  # on the fold: b - 1/2 = 3 x^2, a = 2 x^3
    c = trace_curve("fold", np.array([2.0, 3.5]), np.array([x0, 0.5 * x0]), 2.0, 3.5,
                    (-1.0, 5.0), p1="a", p2="b", system=F, names=("a", "b"))
    cusps = [s for s in c.special_points if s.kind == "cusp"]
    assert len(cusps) == 1
    assert abs(cusps[0].value - 0.5) < 1e-10 and abs(cusps[0].z[2]) < 1e-10
    jac = ca.Function("j", [z, th], [ca.jacobian(F(z, th), z)])
    for k in range(0, c.n_points, max(1, c.n_points // 7)):
        zz, t = c.z[k, :2], np.array([c.z[k, 2], c.lam[k]])
        v, w = fold_null_vector(np.array(jac(zz, t)))
        ref = float(w @ np.array(_second_derivative_function(F)(zz, t, v)).ravel())
        out = np.array(_cusp_function(F)(zz, t)).ravel()
        assert abs(abs(out[0]) - abs(ref)) < 1e-9 * max(1.0, abs(ref))
        assert abs(abs(out[1:3] @ w) - 1.0) < 1e-9  # the same left null vector, up to sign
        # the Bogdanov-Takens test: trace(adj F_z), the product of the other eigenvalues
        ev = np.linalg.eigvals(np.array(jac(zz, t)))
        assert abs(out[3] - np.prod(ev[np.argsort(np.abs(ev))[1:]]).real) < 1e-9


def test_curve_turning_points_are_located():
    """x' = 1 - a^2 - b^2 - x^2: the fold curve (x = 0) is the unit circle in (a, b).
    Traced with b as the continuation parameter, it turns back in b at b = +-1 (a = 0);
    both turning points are located exactly."""
    import casadi as ca

    from vehstab.region import trace_curve

    z, th = ca.SX.sym("z", 1), ca.SX.sym("th", 2)
    F = ca.Function("circle", [z, th], [1 - th[0] ** 2 - th[1] ** 2 - z[0] ** 2])
    c = trace_curve("fold", np.array([0.8, 0.6]), np.array([0.0]), 0.8, 0.6, (-2.0, 2.0),
                    p1="a", p2="b", system=F, names=("a", "b"), p1_range=(-0.5, 2.0))
    turns = sorted(s.value for s in c.special_points if s.kind == "turning_point")
    assert len(turns) == 2 and abs(turns[0] + 1) < 1e-9 and abs(turns[1] - 1) < 1e-9
    for s in c.special_points:
        if s.kind == "turning_point":
            assert abs(s.z[1]) < 1e-5 and abs(s.z[0]) < 1e-8  # a = 0, x = 0
    assert np.allclose(c.z[:, 1] ** 2 + c.lam ** 2, 1.0, atol=1e-9)


def test_bogdanov_takens_normal_form():
    """x' = y, y' = b1 + b2 x + x^2 - x y: fold curve b1 = b2^2 / 4, BT point at (0, 0)."""
    import casadi as ca

    from vehstab.region import trace_curve

    z, th = ca.SX.sym("z", 2), ca.SX.sym("th", 2)
    F = ca.Function("bt", [z, th], [ca.vertcat(z[1], th[0] + th[1] * z[0] + z[0] ** 2
                                               - z[0] * z[1])])
    c = trace_curve("fold", np.array([0.25, 1.0]), np.array([-0.5, 0.0]), 0.25, 1.0,
                    (-1.0, 1.0), p1="b1", p2="b2", system=F, names=("b1", "b2"))
    bt = [s for s in c.special_points if s.kind == "bogdanov_takens"]
    assert len(bt) == 1 and abs(bt[0].value) < 1e-10 and abs(bt[0].z[2]) < 1e-10
    assert np.allclose(c.z[:, 2], c.lam**2 / 4, atol=1e-9)


def test_vehicle_bogdanov_takens_has_a_double_zero_eigenvalue(region30):
    bts = [sp for c in region30.curves for sp in c.special_points
           if sp.kind == "bogdanov_takens"]
    assert bts
    ev = np.sort(np.abs(bts[0].eigenvalues))
    assert ev[0] < 1e-6 and ev[1] < 1e-4 and ev[2] > 0.1


@pytest.mark.slow
def test_other_stable_component_with_a_hopf_edge():
    """From a few hundred N m on, a second stable branch exists at large delta, not
    connected to straight running; its edge is a Hopf point."""
    r = stability_region(30.0, settings=RegionSettings(components=True, tb_range=(300.0, 500.0),
                                                       n_tb=3))
    assert len(r.components) >= 3
    for c in r.components:
        assert c["delta_lo"] > float(r.delta_max(c["Tb"]))
        assert c["lower_edge"] == "hopf"
    # independent check: a stable equilibrium exists just inside, none on the connected branch
    c = r.components[1]
    eqs = find_equilibria(30.0, c["delta_lo"] + 0.003, c["Tb"])
    assert any(e.stable for e in eqs)


def test_threads_do_not_share_buffers(vehicle):
    """Regions computed concurrently in two threads equal the serial ones (the fast call
    paths keep their buffers per thread)."""
    from concurrent.futures import ThreadPoolExecutor

    st = RegionSettings(tb_range=(0.0, 600.0), n_tb=5, refine=1)
    speeds = [30.0, 45.0, 35.0, 50.0]
    serial = [stability_region(v, vehicle, st) for v in speeds]
    with ThreadPoolExecutor(2) as ex:
        threaded = list(ex.map(lambda v: stability_region(v, vehicle, st), speeds))
    for a, b in zip(serial, threaded, strict=True):
        assert np.array_equal(a.boundary_tb, b.boundary_tb)
        assert np.array_equal(a.boundary_delta, b.boundary_delta, equal_nan=True)
    with ThreadPoolExecutor(2) as ex:
        eqs = list(ex.map(lambda tb: find_equilibria(30.0, 0.015, tb, vehicle), [300.0, 400.0] * 2))
    assert [len(e) for e in eqs] == [3, 3, 3, 3]
    assert all(np.allclose(a.z, b.z) for a, b in zip(eqs[0], eqs[2], strict=True))


def test_sweep_cli(tmp_path, capsys):
    rc = main(["sweep", "--grid", "mu=0.9,1.0", "--vx", "30", "--tb-range", "0", "600",
               "--n-tb", "5", "--serial", "--out", str(tmp_path), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["names"] == ["mu"] and np.array(out["area"]).shape == (2, 1)
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    assert rows[0].startswith("mu,vx,area,delta_max_Tb0") and len(rows) == 3
    meta = json.loads((tmp_path / "sweep.json").read_text())["metadata"]
    assert meta["vehstab_version"]
    assert main(["sweep", "--grid", "mu", "--serial", "--out", str(tmp_path)]) == 2
    assert "NAME=V1,V2" in capsys.readouterr().err


def test_rear_braking_makes_straight_running_unstable(vehicle):
    """All braking on the rear axle (beta = 0) weakens the rear tyre: straight running
    itself loses stability (a real divergence) before the rear wheel locks, and the region
    reports it as a fold at delta = 0 there, wheel lock past the rear lock torque."""
    v = vehicle.replace(beta=0.0)
    w = 30.0 / v.Re
    lead = [solve_equilibrium(30.0, 0.0, tb, v, guess=[0, 0, 0.97 * w, 0.97 * w]).eigenvalues[0]
            for tb in (200.0, 250.0)]
    assert lead[0].real < 0 < lead[1].real and abs(lead[1].imag) < 1e-12
    r = stability_region(30.0, v, RegionSettings(tb_range=(200.0, 450.0), n_tb=6, refine=0))
    kinds = {s.Tb: (s.kind, s.delta) for s in r.samples}
    assert kinds[250.0] == ("fold", 0.0) and kinds[350.0] == ("fold", 0.0)
    tb_rear_lock = v.Re * v.rear.Dx / (1 - v.beta)
    assert 350.0 < tb_rear_lock < 400.0 and kinds[400.0][0] == "wheel_lock"


def test_failed_boundary_piece_is_reported_not_dropped(monkeypatch, tmp_path, capsys):
    """Trust item 4: a curve that cannot be traced used to vanish with status SUCCESS."""
    import json

    import vehstab.region.stability as stab
    from vehstab.cli import main
    from vehstab.core.status import Status

    def broken(*a, **k):
        raise np.linalg.LinAlgError("singular matrix (injected)")

    monkeypatch.setattr(stab, "trace_curve", broken)
    r = stab.stability_region(30.0, settings=stab.RegionSettings(tb_range=(0.0, 500.0),
                                                                  n_tb=6))
    assert r.status is Status.PARTIAL and not r.status.ok
    assert r.failures and "fold curve" in r.failures[0] and "injected" in r.failures[0]
    back = stab.StabilityRegion.from_dict(json.loads(json.dumps(r.to_dict())))
    assert back.status is Status.PARTIAL and back.failures == r.failures
    out = tmp_path / "o"
    rc = main(["region", "--vx", "30", "--tb-range", "0", "500", "--n-tb", "6", "--no-fit",
               "--workers", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 1 and "failed" in err and "fold curve" in err
    data = json.loads((out / "region.json").read_text())
    assert data["region"]["regions"][0]["status"] == "partial"


def test_settings_reach_the_solvers(monkeypatch):
    """Trust item 5: hard-coded ContinuationSettings / EquilibriumSettings inside
    stability.py ignored the user's box and options."""
    import vehstab.region.stability as stab
    from vehstab.region import SearchBox

    seen = {"eq": [], "curve": []}
    real_solve, real_trace = stab.solve_equilibrium_at, stab.trace_curve

    def solve(th, z, settings):
        seen["eq"].append(settings)
        return real_solve(th, z, settings)

    def trace(*a, **k):
        seen["curve"].append(k["settings"])
        return real_trace(*a, **k)

    monkeypatch.setattr(stab, "solve_equilibrium_at", solve)
    monkeypatch.setattr(stab, "trace_curve", trace)
    box = SearchBox(vy_max=8.0, r_max=0.9)
    st = stab.RegionSettings(tb_range=(0.0, 400.0), n_tb=4, box=box,
                             equilibrium=stab.EquilibriumSettings(tol=1e-11),
                             curve_options={"h_max": 0.05})
    stab.stability_region(30.0, settings=st)
    assert seen["eq"] and all(s.box == box and s.tol == 1e-11 for s in seen["eq"])
    assert seen["curve"] and all(s.h_max == 0.05 and s.detect == ("fold",)
                                 for s in seen["curve"])
    with pytest.raises(ValueError, match="unknown"):
        stab.RegionSettings(curve_options={"hmax": 0.1})


def test_the_rolling_limit_shortcut_agrees_with_the_solver():
    """first_loss answers 'no rolling state' above Vehicle.rolling_torque_limit without
    solving; the solver itself finds no straight rolling equilibrium just above it and
    finds one just below it (the shortcut is exact, not a guess)."""
    from vehstab.models import paper_vehicle
    from vehstab.region import first_loss, solve_equilibrium_at

    car = paper_vehicle()
    lim = car.rolling_torque_limit
    w = 30.0 / car.Re
    z0 = np.array([0.0, 0.0, 0.97 * w, 0.97 * w])
    st = EquilibriumSettings()
    below = solve_equilibrium_at(theta_vector(30.0, 0.0, lim * (1 - 1e-6), car), z0, st)
    assert below.residual < 1e-10 and min(below.wf, below.wr) > 0
    with pytest.raises(NotConvergedError):
        solve_equilibrium_at(theta_vector(30.0, 0.0, lim * (1 + 1e-6), car), z0, st)
    fl, branch = first_loss(30.0, lim * (1 + 1e-6))
    assert fl.branch_stop == "no_rolling_state" and fl.kind == "wheel_lock" and branch is None
