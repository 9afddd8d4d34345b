"""Energy-method verification: criteria, settling, maps against the region, CLI."""

import json

import numpy as np
import pytest

from vehstab.cli import main
from vehstab.models import SimulationSettings, paper_case, simulate
from vehstab.region import find_equilibria, stability_region, verify_region
from vehstab.region.verify import energy_share_stable, paper_stable

ENERGY = SimulationSettings(energy=True, max_sideslip=0.5)


def test_paper_criterion_misclassifies_its_stable_cases():
    """Cases 1 and 2 settle to a steady turn; the paper's energy test calls them unstable,
    the energy-share criterion stable."""
    for case in (1, 2):
        x0, u = paper_case(case)
        tr = simulate(x0, u, 5.0, settings=ENERGY)
        E = tr.energy()
        assert not paper_stable(E)
        assert energy_share_stable(E, spun=False)
        assert abs(np.arctan2(tr.x[-1, 1], tr.x[-1, 0])) < 0.05  # it did settle


def test_original_case2_ends_off_the_frozen_speed_equilibrium():
    """The issue's figures: case 2 ends at vx 24.7 m/s, vy -0.46 m/s, against the
    equilibrium's -0.72 m/s at 30 m/s (the speed falls during the run)."""
    x0, u = paper_case(2)
    tr = simulate(x0, u, 5.0)
    assert tr.x[-1, 0] == pytest.approx(24.7, abs=0.05)
    assert tr.x[-1, 1] == pytest.approx(-0.46, abs=0.01)
    eq = [e for e in find_equilibria(30.0, 0.015, 300.0) if e.stable]
    assert len(eq) == 1 and eq[0].vy == pytest.approx(-0.72, abs=0.01)


def test_inertia_force_run_settles_to_the_predicted_equilibrium():
    R = stability_region(30.0)
    x0, u = paper_case(1)  # inside the region
    assert R.contains(u[0], u[1])
    tr = simulate(x0, u, 5.0, form="paper", vx0=30.0, settings=ENERGY)
    eq = [e for e in find_equilibria(float(tr.x[-1, 0]), u[0], u[1]) if e.stable]
    assert len(eq) == 1
    assert abs(tr.x[-1, 1] - eq[0].vy) < 2e-3 and abs(tr.x[-1, 2] - eq[0].r) < 2e-4
    # outside the region it spins
    assert not R.contains(0.03, 100.0)
    out = simulate(x0, [0.03, 100.0], 5.0, form="paper", vx0=30.0, settings=ENERGY)
    assert out.events[-1].kind == "spin"
    assert not energy_share_stable(out.energy(), spun=True)


def test_verify_small_grid_is_consistent():
    d = np.linspace(0.0, 0.04, 6)
    t = np.linspace(0.0, 700.0, 6)
    v = verify_region(30.0, d, t, t_final=4.0)
    s = v.summary
    for f, tag in (("original", ""), ("paper", "_equivalent"), ("frozen", "_frozen")):
        m = v.maps[f]
        a, b = m.stable, v.region_connected
        assert s["agreement" + tag] == pytest.approx(np.mean(a == b))
        assert s["iou" + tag] == pytest.approx(np.sum(a & b) / np.sum(a | b))
        # every disagreement has exactly one reason, agreements none
        assert np.array_equal(v.reasons[f] != "", a != b)
        # a spin is never called stable
        assert not np.any(m.stable & m.spun)
    # the frozen-speed map against "a stable equilibrium exists and the start is in its
    # basin": its runs (LSODA) and the basin's integrator agree; each disagreement explained
    fz, ins = v.maps["frozen"], np.asarray(s["basin_map"], bool)
    assert s["agreement_basin"] == pytest.approx(np.mean(fz.stable == ins))
    assert np.array_equal(v.reasons["basin"] != "", fz.stable != ins)
    assert s["agreement_basin"] >= 0.9 and s["disagreement_basin"]["integrators_disagree"] == 0
    assert not np.any(ins & ~v.region_connected)  # in a basin only where the region is
    assert s["agreement_basin"] >= s["agreement_frozen"]
    assert s["budget_max_rel_error"] < 1e-6
    assert s["failed_runs"] == 0 and not any(m.failed.any() for m in v.maps.values())
    assert s["agreement"] > 0.8 and s["paper_criterion_agreement"] < s["agreement"]
    # the result survives JSON (the paper report caches it)
    import json

    from vehstab.region import Verification

    again = Verification.from_dict(json.loads(json.dumps(v.to_dict())))
    assert again.summary == s and again.status is v.status
    for f in v.maps:
        for k in ("stable", "paper", "spun", "share_end", "budget_error", "failed"):
            assert np.array_equal(getattr(again.maps[f], k), getattr(v.maps[f], k))
        assert np.array_equal(again.reasons[f], v.reasons[f])
    assert np.array_equal(again.region_connected, v.region_connected)
    with pytest.raises(ValueError, match="unknown field"):
        Verification.from_dict({**v.to_dict(), "extra": 1})
    bad = v.maps["original"].to_dict()
    bad["stable"] = bad["stable"][:-1]
    with pytest.raises(ValueError, match="stable has shape"):
        type(v.maps["original"]).from_dict(bad)


def test_cli_verify(tmp_path, capsys):
    out = tmp_path / "v"
    rc = main(["verify", "--vx", "30", "--grid", "4x4", "--t-final", "2", "--workers", "1",
               "--no-plot", "--out", str(out), "--json"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    for k in ("agreement", "iou", "agreement_equivalent", "iou_equivalent",
              "agreement_frozen", "iou_frozen", "agreement_basin", "iou_basin",
              "budget_max_rel_error"):
        assert k in s
    summ = json.loads((out / "summary.json").read_text())
    assert summ["metadata"]["vehstab_version"] and summ["grid"] == [4, 4]
    assert (out / "maps.csv").read_text().count("\n") == 17


def test_cli_verify_bad_grid(capsys):
    assert main(["verify", "--grid", "4by4"]) == 2
    assert "--grid expects" in capsys.readouterr().err
