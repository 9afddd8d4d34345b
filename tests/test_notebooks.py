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
    if path.name == "paper_reproduction.ipynb":
        # the notebook's results are the paper's findings, recomputed
        folds = [s.value for s in ns["d"].special_points if s.kind == "fold"]
        assert any(abs(v - augmented_fold[0]) < 1e-6 for v in folds)
        assert ns["R"].fit.validation_max_violation <= 0
        assert ns["r30"].pieces == 1


def test_there_is_a_notebook():
    assert NOTEBOOKS, "notebooks/ must hold the paper's reproduction"
