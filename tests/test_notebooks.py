"""The notebooks run: their code cells are executed in order in a temporary folder (no
Jupyter needed), with matplotlib on the Agg backend."""

import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs(path, tmp_path, monkeypatch, augmented_fold):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.chdir(tmp_path)
    nb = json.loads(path.read_text(encoding="utf-8"))
    assert nb["nbformat"] == 4
    ns: dict = {"__name__": "__notebook__"}
    for i, cell in enumerate(nb["cells"]):
        if cell["cell_type"] != "code":
            continue
        src = "".join(cell["source"])
        exec(compile(src, f"{path.name}[cell {i}]", "exec"), ns)  # noqa: S102
        if "parameters" in cell.get("metadata", {}).get("tags", []):
            ns["FAST"] = True  # the notebook's fast setting (fewer speeds), as papermill does
        plt.close("all")
    # each notebook's results are the paper's findings, recomputed (independent references)
    if path.name == "02_equilibria_bifurcation.ipynb":
        folds = [s.value for s in ns["d"].special_points if s.kind == "fold"]
        assert any(abs(v - augmented_fold[0]) < 1e-6 for v in folds)
    if path.name == "03_region.ipynb":
        assert ns["R"].fit.validation_max_violation <= 0
        assert ns["r30"].pieces == 1
    if path.name == "04_energy.ipynb":
        s = ns["v"].summary
        assert s["budget_max_rel_error"] < 1e-3 and s["agreement"] > 0.5
    if path.name == "05_mpc.ipynb":
        stable = {r["controller"]: r["stable"] for r in ns["rows"]
                  if r["scenario"] == "brake-in-turn"}
        assert stable["ltv"] and not stable["driver"]


def test_there_is_a_notebook_per_part():
    """One notebook per part of the paper (issue 13), each with a parameters cell."""
    names = [p.name for p in NOTEBOOKS]
    assert names == ["01_model.ipynb", "02_equilibria_bifurcation.ipynb", "03_region.ipynb",
                     "04_energy.ipynb", "05_mpc.ipynb"], names
    for p in NOTEBOOKS:
        nb = json.loads(p.read_text(encoding="utf-8"))
        assert any("parameters" in c.get("metadata", {}).get("tags", []) for c in nb["cells"])
        # stored with outputs: every code cell ran
        assert all(c.get("execution_count") for c in nb["cells"] if c["cell_type"] == "code")
