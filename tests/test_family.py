"""The model family interface, and the pipeline on CommonRoad's car (issue 25).

Independent references: hand formulas of the CommonRoad car's derived quantities, an
eigenvalue scan for the wheel-rate bound, CommonRoad's own implementation
(``commonroad-vehicle-models``) for the stability of straight braking, the energy identity
for the CommonRoad car's powers, and the region's two public answers (``delta_max`` and
``first_loss``) against each other.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vehstab.models import paper_vehicle
from vehstab.models.commonroad import (
    build_commonroad_model,
    commonroad_from_mapping,
    commonroad_vehicle,
)
from vehstab.models.family import (
    FAMILIES,
    VEHICLE_PROPERTIES,
    family,
    family_of_p,
    vehicle_arg,
    vehicle_from_dict,
)


def test_every_family_offers_the_interface() -> None:
    cars = {"paper": paper_vehicle(), "commonroad-std": commonroad_vehicle("commonroad-1")}
    lengths = set()
    for name in FAMILIES:
        fam = family(name)
        car = cars[name]
        assert family(car) is fam and fam.default().__class__ is fam.vehicle_type
        for k in VEHICLE_PROPERTIES:
            assert getattr(car, k) is not None
        p = car.to_vector()
        assert p.size == fam.n_p and family_of_p(p) is fam
        assert fam.param_names[fam.mu_index] == "mu" and p[fam.mu_index] == car.mu
        assert vehicle_from_dict(car.to_dict()) == car
        for form in fam.forms:
            m = fam.model(form)
            assert m.x_names[-2:] == ("wf", "wr") and m.u_names == ("delta", "Tb")
        lengths.add(fam.n_p)
    assert len(lengths) == len(FAMILIES)  # a vector never reads as another family's
    with pytest.raises(ValueError, match="no model family"):
        family_of_p(np.zeros(7))
    with pytest.raises(ValueError, match="inertia-force form belongs to the paper"):
        family("commonroad-std").model("paper")
    with pytest.raises(TypeError, match="vehicle_from_dict"):
        vehicle_arg({"m": 1500.0})


def test_commonroad_derived_quantities_by_hand() -> None:
    v = commonroad_vehicle("commonroad-2")
    g, L = 9.81, v.a + v.b
    fzf, fzr = v.m * g * v.b / L, v.m * g * v.a / L
    assert v.static_loads == pytest.approx((fzf, fzr), rel=1e-15)
    k = abs(v.tyre["p_ky1"])
    assert v.cornering_stiffnesses == pytest.approx((k * fzf, k * fzr), rel=1e-15)
    # stiffness proportional to the load: b / Cf = a / Cr, a neutral linear car
    assert abs(v.understeer_gradient) < 1e-18
    assert v.max_lateral_acceleration == pytest.approx(v.tyre["p_dy1"] * g, rel=1e-15)
    assert v.front_brake_share == v.T_sb and (v.lf, v.lr, v.Re) == (v.a, v.b, v.R_w)
    wet = v.with_values({"mu": 0.5})
    assert wet.rolling_torque_limit_on(1.0) == pytest.approx(v.rolling_torque_limit, rel=1e-14)
    # not proportional to the road: the load moves with the torque
    assert wet.rolling_torque_limit != pytest.approx(0.5 * v.rolling_torque_limit, rel=1e-3)
    B, C, E = v.rear_lateral_shape
    assert B * C * v.mu * v.tyre["p_dy1"] * fzr == pytest.approx(k * fzr, rel=1e-14)


@pytest.mark.parametrize("name", ["commonroad-1", "commonroad-3"])
def test_wheel_rate_bounds_the_wheel_eigenvalues(name: str) -> None:
    """The RK4 sub-steps are set from ``wheel_rate``: it must bound |lambda| vx of the
    stiff wheel modes over braking states (scanned here, up to the acceleration limit)."""
    v = commonroad_vehicle(name)
    jac, p = build_commonroad_model("original").jac, v.to_vector()
    worst = 0.0
    for vx in (5.0, 20.0, 40.0):
        for tb in (0.0, 0.5 * v.tb_max, v.tb_max):
            for kap in (0.0, -0.05):
                w = vx * (1 + kap) / v.R_w
                A = np.asarray(jac([vx, 0.0, 0.0, w, w], [0.0, tb], p)[0])
                worst = max(worst, float(np.max(np.abs(np.linalg.eigvals(A).real))) * vx)
    rate = family(v).wheel_rate(v)
    assert worst <= rate <= 1.3 * worst
    assert rate > 10 * family("paper").wheel_rate(paper_vehicle())


def test_search_box_counts_slip_from_free_rolling() -> None:
    """``slip_max = 0`` counted from the family's free-rolling slip: CommonRoad's wheel
    rolls free at kappa = +0.0015 (its tyre's shifts), inside a box with
    ``rolling_slip = 0.01`` and outside the paper car's (0)."""
    from vehstab.region.equilibria import SearchBox

    box, z = SearchBox(), np.array([0.0, 0.0, 100.0, 100.0])
    assert not box.contains(z, np.array([0.0015, 0.001]))
    assert box.contains(z, np.array([0.0015, 0.001]), rolling_slip=0.01)
    assert not box.contains(z, np.array([0.011, 0.0]), rolling_slip=0.01)
    assert family("commonroad-std").rolling_slip == 0.01 and family("paper").rolling_slip == 0


def test_commonroad_energy_budget_closes() -> None:
    """The CommonRoad car's powers (its own forces, the torque after its acceleration limit)
    sum to the rate of its kinetic energy, through lock and release and a spin."""
    from vehstab.models import SimulationSettings, simulate

    v = commonroad_vehicle("commonroad-2")
    w = 30.0 / v.R_w
    for u in ([0.01, 1500.0], [0.02, 1.05 * v.tb_max]):
        tr = simulate([30.0, 0.0, 0.0, w, w], u, 2.0, v,
                      settings=SimulationSettings(energy=True, rtol=1e-9, atol=1e-9))
        assert tr.energy().max_relative_error < 1e-7


def test_straight_braking_instability_confirmed_by_commonroad() -> None:
    """Braking moves load to the front axle; with cornering stiffness proportional to the
    load the car oversteers, and above a speed-dependent torque even straight braking is
    unstable. The region says where (delta_max = 0 at 50 m/s beyond ~800 N m); CommonRoad's
    own code, integrating its own state, agrees: a yaw-rate kick decays below and grows
    above."""
    from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
    from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

    from vehstab.region import RegionSettings, first_loss

    v, pcr = commonroad_vehicle("commonroad-2"), parameters_vehicle2()
    st = RegionSettings(tb_range=(0.0, 2500.0))
    low, high = 300.0, 2000.0
    assert first_loss(50.0, low, v, st)[0].delta > 1e-4
    assert first_loss(50.0, high, v, st)[0].delta == 0.0

    def kick_growth(tb: float) -> float:
        def rhs(t, z):
            vv, beta, r, wf, wr = z
            out = vehicle_dynamics_std([0, 0, 0.0, vv, 0, r, beta, wf, wr],
                                       [0.0, -tb / (v.m * v.R_w)], pcr)
            return [out[3], out[6], out[5], out[7], out[8]]

        w = 50.0 / v.R_w * 0.99
        s = solve_ivp(rhs, (0, 0.3), [50.0, 0.0, 0.0, w, w], rtol=1e-8, atol=1e-8).y[:, -1]
        s[2] += 0.005
        end = solve_ivp(rhs, (0, 1.5), s, rtol=1e-8, atol=1e-8).y[2, -1]
        return abs(end) / 0.005

    assert kick_growth(low) < 0.5
    assert kick_growth(high) > 5.0


@pytest.fixture(scope="module")
def cr_region():
    from vehstab.region import stability_region

    return stability_region(40.0, commonroad_vehicle("commonroad-2"))


def test_commonroad_region_delta_max_and_first_loss_agree(cr_region) -> None:
    from vehstab.region import first_loss

    v = commonroad_vehicle("commonroad-2")
    lo, hi = cr_region.settings.tb_range
    assert (lo, hi) == (0.0, v.tb_max)  # the family's default axis
    assert cr_region.status.ok
    kinds = {k for _, a, b in cr_region.switches() for k in (a, b)}
    assert {"fold", "wheel_lock", "delta_limit"} <= kinds
    for tb in (100.0, 600.0, 1000.0, 2500.0):
        fl = first_loss(40.0, tb, v, cr_region.settings)[0]
        assert float(cr_region.delta_max(tb)) == pytest.approx(fl.delta, abs=2e-6)


def test_commonroad_region_begins_at_the_cusp_as_fine_scans_say(cr_region) -> None:
    """Below a cusp of the fold curve (1.115 N m on commonroad-2 at 40 m/s) the branch has
    no fold, only a steep bend whose two sheets lie closer than a scan's step. Scans used to
    jump between them and report a fold from 1.020 N m on. Now the region leaves the
    delta limit at the cusp (within the switch bracket), and agrees there with scans 50
    times finer."""
    from vehstab.region import RegionSettings, first_loss
    from vehstab.region.boundary import SWITCH_TOL

    v = commonroad_vehicle("commonroad-2")
    tol = SWITCH_TOL * family(v).torque_scale(v)
    sw = [t for t, a, b in cr_region.switches() if (a, b) == ("delta_limit", "fold")]
    cusps = [float(sp.value) for c in cr_region.curves for sp in c.special_points
             if sp.kind == "cusp"]
    assert len(sw) == 1 and min(abs(sw[0] - c) for c in cusps) < tol
    fine = RegionSettings(scan_options={"h_max": 0.01, "h0": 0.01})
    for tb in (1.03, 1.1, sw[0] - 2 * tol, sw[0] + 2 * tol, 1.2):
        fl = first_loss(40.0, tb, v, fine)[0]
        want = cr_region.settings.delta_limit if np.isnan(fl.delta) else fl.delta
        assert float(cr_region.delta_max(tb)) == pytest.approx(want, abs=1e-7), tb


def test_a_segment_starting_just_past_a_turning_point_stops_its_nodes_there() -> None:
    """On commonroad-1 at 30 m/s the fold boundary starts at the fold curve's cusp, where
    the curve turns in Tb (3.221167 N m). The switch, the middle of its bracket, lies
    4.5e-4 N m below it, where Newton at fixed Tb finds no point of the piece (this
    region was partial for that). Now the segment's nodes start at the traced turning
    point (within the switch bracket), the region is complete, and the boundary there is
    the curve's value at its turning point."""
    from vehstab.region import stability_region
    from vehstab.region.boundary import SWITCH_TOL

    v = commonroad_vehicle("commonroad-1")
    r = stability_region(30.0, v)
    assert r.status.ok and not r.failures
    sg = next(g for g in r.segments if g.kind == "fold" and g.source.startswith("fold"))
    turns = [(float(sp.value), float(sp.z[4])) for c in r.curves for sp in c.special_points
             if sp.kind == "turning_point"]
    tol = SWITCH_TOL * family(v).torque_scale(v)
    assert 0.0 < sg.Tb[0] - sg.tb_lo <= tol
    t, d = min(turns, key=lambda x: abs(x[0] - sg.Tb[0]))
    assert abs(t - sg.Tb[0]) < 1e-9 and abs(sg.delta[0] - d) < 1e-9
    assert float(r.delta_max(sg.tb_lo + 0.5 * (sg.Tb[0] - sg.tb_lo))) == pytest.approx(d, abs=1e-9)


def test_commonroad_region_does_not_depend_on_the_scan_count() -> None:
    from vehstab.region import RegionSettings, stability_region

    v = commonroad_vehicle("commonroad-1")
    a = stability_region(30.0, v, RegionSettings(n_tb=7))
    b = stability_region(30.0, v, RegionSettings(n_tb=13))
    tb = np.linspace(50.0, 0.9 * v.rolling_torque_limit, 25)
    assert np.allclose(a.delta_max(tb), b.delta_max(tb), atol=1e-5)


def test_the_paper_pipeline_holds_no_commonroad_theta() -> None:
    """A CommonRoad theta is never evaluated with the paper's equations (or the reverse):
    the family comes with the vector."""
    from vehstab.region import find_equilibria_at, theta_vector
    from vehstab.region.equilibria import EquilibriumSettings
    from vehstab.region.system import system_functions, theta_family

    v = commonroad_vehicle("commonroad-3")
    th = theta_vector(30.0, 0.0, 500.0, v)
    assert theta_family(th).name == "commonroad-std"
    with pytest.raises(RuntimeError):
        system_functions("paper")["F"](np.zeros(4), th)
    eqs = find_equilibria_at(th, EquilibriumSettings())
    straight = [e for e in eqs if abs(e.vy) < 0.05]
    assert len(straight) == 1 and straight[0].stable
    # CommonRoad's own right-hand side is zero there (vx held: its d_v is the inertia force)
    from vehiclemodels.parameters_vehicle3 import parameters_vehicle3
    from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

    e = straight[0]
    vv, beta = math.hypot(30.0, e.vy), math.atan2(e.vy, 30.0)
    out = vehicle_dynamics_std([0, 0, 0.0, vv, 0, e.r, beta, e.wf, e.wr],
                               [0.0, -500.0 / (v.m * v.R_w)], parameters_vehicle3())
    assert abs(out[5]) < 1e-8 and abs(out[7]) < 1e-6 and abs(out[8]) < 1e-6


def test_commonroad_parameter_file(tmp_path) -> None:
    from vehstab.models import load_vehicle, save_vehicle

    path = tmp_path / "car.toml"
    path.write_text('family = "commonroad-std"\nbase = "commonroad-1"\nm = 1300.0\n'
                    '[tyre]\np_dy1 = 1.0\n', encoding="utf-8")
    car = load_vehicle(path)
    ref = commonroad_vehicle("commonroad-1")
    assert car.m == 1300.0 and car.tyre["p_dy1"] == 1.0 and car.a == ref.a
    back = save_vehicle(car, tmp_path / "again.json")
    assert load_vehicle(back) == car
    with pytest.raises(ValueError, match="missing CommonRoad vehicle field"):
        commonroad_from_mapping({"family": "commonroad-std", "m": 1300.0})
    with pytest.raises(ValueError, match="unknown CommonRoad vehicle field"):
        commonroad_from_mapping({"family": "commonroad-std", "base": "commonroad-2",
                                 "Iz": 1.0})


def test_cli_runs_the_region_of_a_commonroad_car(tmp_path, capsys) -> None:
    from vehstab.cli import main

    out = tmp_path / "r"
    assert main(["region", "--vehicle", "commonroad-2", "--vx", "40", "--out", str(out),
                 "--json"]) == 0
    data = json.loads((out / "region.json").read_text())
    assert data["metadata"]["model_family"] == "commonroad-std"
    assert data["metadata"]["vehicle"]["name"].startswith("BMW 320i")
    summary = json.loads(capsys.readouterr().out)
    assert summary["vehicle"] == data["metadata"]["vehicle"]["name"]
    # the summary's torques are the car's own axis: 0, a quarter and a half of it
    assert list(summary["delta_max_at_Tb"]) == ["0.0", "1000.0", "2000.0"]
    # the family's own parameter names, in continuation too
    assert main(["bifurcation", "--vehicle", "commonroad-2", "--vx", "30", "--delta", "0.01",
                 "--tb", "500", "--param", "T_sb", "--range", "0.4", "0.8", "--out",
                 str(tmp_path / "b")]) == 0
    capsys.readouterr()
    # a file of the other family with --vehicle is refused in one line
    f = tmp_path / "p.toml"
    f.write_text("m = 1500.0\n", encoding="utf-8")
    assert main(["region", "--vehicle", "commonroad-1", "--params", str(f), "--out",
                 str(tmp_path / "x")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def cr_bound():
    from vehstab.region import BoundSettings, region_bound

    v = commonroad_vehicle("commonroad-2")
    return v, region_bound(v, BoundSettings(speeds=(15.0, 22.0, 30.0, 34.0), tb_step=100.0),
                           cache=False)


def test_commonroad_bound_is_below_fresh_scans(cr_bound) -> None:
    from vehstab.region import RegionSettings, first_loss

    v, b = cr_bound
    assert b.model == "commonroad-std" and b.settings.tb_max >= v.tb_max
    rng = np.random.default_rng(7)
    st = RegionSettings(tb_range=(0.0, v.tb_max), delta_limit=b.settings.delta_scan)
    for vx, tb in zip(rng.uniform(15.0, 34.0, 6), rng.uniform(0.0, 0.8 * v.tb_max, 6),
                      strict=True):
        exact = first_loss(float(vx), float(tb), v, st)[0].delta
        exact = b.settings.delta_cap if np.isnan(exact) else min(exact, b.settings.delta_cap)
        assert float(b.delta_max(vx, tb)) <= exact + 1e-9


def test_commonroad_controller_in_closed_loop(cr_bound) -> None:
    """The LTV-MPC on CommonRoad's car: its prediction is the car's own model, the
    scenario's torques are scaled to its brakes, and it keeps the plant inside the plant's
    true region where the driver alone spins."""
    from vehstab.ocp import LTVMPC, MPCSettings, scenario
    from vehstab.ocp.closed_loop import DriverController, RunSettings, run_closed_loop

    v, b = cr_bound
    st = MPCSettings.default_for(v)
    k = family(v).torque_scale(v)
    assert st.limits.tb_max == pytest.approx(1000.0 * k) and k > 3.0
    sc = scenario("brake-in-turn", 30.0, v, t_final=3.0)
    assert sc.params["tb"] == pytest.approx(300.0 * k)
    ctrl = LTVMPC(v, b, st)
    assert ctrl.pred.family == "commonroad-std"
    res = run_closed_loop(sc, ctrl, v, bound=b, plant_bound=b, run=RunSettings.ideal())
    drv = run_closed_loop(sc, DriverController(v, b), v, bound=b, plant_bound=b,
                          run=RunSettings.ideal())
    m, md = res.metrics, drv.metrics
    assert md["max_sideslip_rad"] >= 0.5 and not md["stable"]  # the driver spins
    assert m["stable"] and m["max_sideslip_rad"] < 0.1
    # judged without the controller's table: the exact first loss of stability (fresh
    # scans of the region's own definition) at the applied inputs, every 0.25 s
    from vehstab.region import RegionSettings, first_loss

    st_r = RegionSettings(tb_range=(0.0, v.tb_max))
    for k in range(0, res.t.size - 1, 12):
        vx, (d, tb) = float(res.x[k, 0]), res.u[k]
        exact = first_loss(vx, float(tb), v, st_r)[0].delta
        assert np.isnan(exact) or abs(d) <= exact + 1e-6, (res.t[k], d, exact)


def test_commonroad_basin_and_verification() -> None:
    """The basin of a CommonRoad car's turn separates returning from spinning starts
    (checked with LSODA on the hybrid plant, an independent integrator), and the energy
    verification runs its two systems (no inertia-force system in this family)."""
    from vehstab.models import simulate
    from vehstab.region import verify_region
    from vehstab.region.basin import basin

    v = commonroad_vehicle("commonroad-2")
    from vehstab.models import SimulationSettings

    b = basin(30.0, 0.005, 300.0, v)
    assert b.status.ok and b.margin > 0
    closed = np.flatnonzero(~b.open)
    assert closed.size >= 16
    z_eq = b.equilibrium.z
    for k in closed[np.linspace(0, closed.size - 1, 3).round().astype(int)]:
        for factor, back in ((0.97, True), (1.03, False)):
            s = factor * b.radius[k] * np.array([math.cos(b.angles[k]), math.sin(b.angles[k])])
            beta = math.atan2(z_eq[0], 30.0) + s[0] * b.scale[0]
            z0 = [30.0 * math.tan(beta), z_eq[1] + s[1] * b.scale[1], z_eq[2], z_eq[3]]
            tr = simulate(z0, [0.005, 300.0], 15.0, v, form="equivalent", vx=30.0, dt=0.05,
                          settings=SimulationSettings(max_sideslip=0.5))
            end = tr.x[-1]
            ret = bool(np.all(np.isfinite(end)) and abs(end[0] - z_eq[0]) < 1e-2
                       and abs(end[1] - z_eq[1]) < 1e-3)
            assert ret is back, f"ray {k}, {factor}: returned = {ret}"
    ver = verify_region(30.0, np.linspace(0.0, 0.03, 3), np.linspace(0.0, 3000.0, 3), v,
                        t_final=2.0)
    s = ver.summary
    assert s["forms"] == ["original", "frozen"] and s["agreement_equivalent"] is None
    assert s["budget_max_rel_error"] < 1e-6 and s["failed_runs"] == 0
    assert 0.0 <= s["agreement"] <= 1.0


def test_straight_braking_limit_against_the_linear_load_transfer_formula(cr_region) -> None:
    """Where the region closes to straight running (delta_max = 0), against the linear
    single-track car with CommonRoad's load-proportional cornering stiffness: its
    understeer gradient under a deceleration a is
    ``K(a) = (b / (g b + h a) - a_cg / (g a_cg - h a)) / (|p_ky1| L)``, and straight
    running is unstable once ``K vx^2 < -1``. The nonlinear model's limit lies a few per
    cent below it (braking slip also lowers the tyres' lateral stiffness)."""
    from scipy.optimize import brentq

    v = commonroad_vehicle("commonroad-2")
    k, g, h = abs(v.tyre["p_ky1"]), 9.81, v.h_s

    def K(acc: float) -> float:
        return (v.b / (g * v.b + h * acc) - v.a / (g * v.a - h * acc)) / (k * v.L)

    linear = v.m * v.R_w * brentq(lambda acc: K(acc) * 40.0**2 + 1.0, 1e-6, 9.0)
    tb = np.linspace(200.0, 3000.0, 2801)
    closed = tb[np.asarray(cr_region.delta_max(tb)) == 0.0]
    assert closed.size and 0.9 * linear < closed[0] < linear  # 1208 against 1249 N m


def test_commonroad_straight_lock_switch_where_the_rolling_states_end(cr_region) -> None:
    """The switch between two straight-running kinds with wheel lock on one side is put
    at the fold in Tb of the straight states (continued in Tb, ``_straight_fold``); an
    independent search over the whole box (multi-start Newton) finds a rolling straight
    state just below the switch and none just above it."""
    from vehstab.region.equilibria import find_equilibria_at
    from vehstab.region.system import theta_vector

    v = commonroad_vehicle("commonroad-2")
    sw = [(t, a, b) for t, a, b in cr_region.switches() if t > 0.5 * v.rolling_torque_limit
          and "wheel_lock" in (a, b) and float(cr_region.delta_max(t - 1.0)) == 0.0]
    assert sw, cr_region.switches()
    t = sw[-1][0]
    assert t < v.rolling_torque_limit  # the load transfer's own limit lies below

    def rolling(tb: float) -> list:
        eqs = find_equilibria_at(theta_vector(40.0, 0.0, tb, v),
                                 cr_region.settings.equilibrium_settings())
        return [e for e in eqs if min(e.slips[:2]) > -0.5 and abs(e.vy) < 0.5]

    assert rolling(t - 5e-3)
    assert not rolling(t + 5e-3)
