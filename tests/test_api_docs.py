"""The API reference builds from the installed package's docstrings without a warning
(people issue): ``sphinx-build -W -E docs/api``."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_api_reference_builds_without_warnings(tmp_path):
    sphinx = pytest.importorskip("sphinx.cmd.build")
    rc = sphinx.build_main(["-W", "-E", "-q", "-b", "html", str(ROOT / "docs" / "api"),
                            str(tmp_path / "html")])
    assert rc == 0
    page = (tmp_path / "html" / "region.html").read_text(encoding="utf-8")
    # the main entry points are documented, with their units
    for name in ("stability_region", "first_loss", "BoundarySegment", "find_equilibria"):
        assert name in page
    assert "[N m]" in page and "[rad]" in page
