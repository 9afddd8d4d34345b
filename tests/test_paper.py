"""`vehstab paper`: the whole study as one report (issue 13)."""

import json
import re

import numpy as np
import pytest

from vehstab.cli import main


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "report"
    assert main(["paper", "--fast", "--quiet", "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_report_has_every_part_with_its_figures_and_tables(report):
    md = (report / "report.md").read_text()
    titles = re.findall(r"^## (.+)$", md, flags=re.M)
    assert [t.split(".")[0] for t in titles] == [str(i) for i in range(1, 8)], titles
    figs = re.findall(r"\]\((figures/[^)]+\.png)\)", md)
    assert len(figs) >= 10 and all((report / f).stat().st_size > 5000 for f in figs)
    tables = re.findall(r"\(`(tables/[^`]+\.csv)`\)", md)
    assert len(tables) >= 7
    for t in tables:
        lines = (report / t).read_text().splitlines()
        assert len(lines) >= 2 and len({ln.count(",") for ln in lines}) == 1, t
    html = (report / "report.html").read_text()
    # figures embedded, none referenced as files
    assert html.count("data:image/png;base64,") == len(figs)
    assert 'src="figures/' not in html and "<table>" in html
    meta = json.loads((report / "report.json").read_text())["metadata"]
    assert meta["settings"]["command"] == "paper" and meta["settings"]["fast"] is True
    assert meta["vehstab_version"] and meta["vehicle"]["m"] > 0


@pytest.mark.slow
def test_report_numbers_agree_with_independent_references(report, augmented_fold):
    """The fold against the augmented (fold) system, the equilibria at the floor, the MPC
    stable where the driver spins, and the 500 N m table against the 2-D region's own
    delta_max (two functions answering the same question)."""
    from vehstab.region import stability_region

    num = json.loads((report / "report.json").read_text())["numbers"]
    assert any(abs(v - augmented_fold[0]) < 1e-6 for v in num["folds_Nm"])
    assert num["equilibria_max_residual"] < 1e-10
    assert num["mpc_stable"]["brake-in-turn/ltv/40"] is True
    assert num["mpc_stable"]["brake-in-turn/driver/40"] is False
    assert {"fold", "hopf", "wheel_lock", "delta_limit"} <= set(num["boundary_kinds"])
    rows = {r[0]: r for r in num["at_500Nm"]}
    r30 = stability_region(30.0)
    assert rows[30.0][2] == pytest.approx(float(r30.delta_max(500.0)), abs=1e-6)
    assert rows[30.0][3] == pytest.approx(r30.min_tb(0.02), abs=1e-3)
    # the text says what the model gives about the paper's 500 N m sentence
    md = (report / "report.md").read_text()
    d30, d50 = rows[30.0][2], rows[50.0][2]
    assert f"from {d30:.4f} to {d50:.4f} rad" in md
    assert ("moves **down**" in md) == (d50 < d30)
    assert np.isfinite(num["energy"]["agreement"])


@pytest.mark.slow
def test_a_second_run_reuses_the_cached_parts(report, tmp_path, monkeypatch):
    """Cached regions are reused: a second run computes no region (both functions made to
    fail) and gives the same numbers."""
    import vehstab.region
    from vehstab.core.cache import cache_dir

    assert list(cache_dir("paper").glob("region3d_*.json"))

    def boom(*a, **k):
        raise AssertionError("recomputed a cached region")

    monkeypatch.setattr(vehstab.region, "stability_region", boom)
    monkeypatch.setattr(vehstab.region, "region_over_speed", boom)
    monkeypatch.setattr(vehstab.region, "verify_region", boom)  # the energy maps too
    out = tmp_path / "again"
    assert main(["paper", "--fast", "--quiet", "--out", str(out)]) == 0
    a = json.loads((report / "report.json").read_text())["numbers"]
    b = json.loads((out / "report.json").read_text())["numbers"]
    assert a["at_500Nm"] == b["at_500Nm"] and a["folds_Nm"] == b["folds_Nm"]
    assert a["energy"] == b["energy"]
    # the Python API returns a frozen record of what it wrote
    import dataclasses

    from vehstab.report import PaperSettings, paper_report

    r = paper_report(tmp_path / "api", PaperSettings(fast=True), progress=False)
    assert [t for t, _ in r.sections][0].startswith("1.") and len(r.sections) == 7
    assert all((r.out / f).exists() for f in r.figures + r.tables)
    assert r.numbers["energy"] == a["energy"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.figures = ()
    with pytest.raises(TypeError):
        r.numbers["energy"] = None
