"""The floors of docs/ARCHITECTURE.md hold: every import of every module (top-level and
inside functions) points to its own floor or below, core <- models <- region <- ocp <-
cli/report."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: folder -> (package, floor)
FLOORS = {"core": ("vehstab.core", 0), "models": ("vehstab.models", 1),
          "region": ("vehstab.region", 2), "ocp": ("vehstab.ocp", 3),
          "src/vehstab": ("vehstab", 4)}


def _floor_of(module: str) -> int | None:
    if module == "vehstab":  # the package's face: __version__ only
        return 0
    for pkg, floor in sorted(((p, f) for p, f in FLOORS.values()), key=lambda t: -len(t[0])):
        if pkg != "vehstab" and (module == pkg or module.startswith(pkg + ".")):
            return floor
    return 4 if module.startswith("vehstab.") else None


def _imports(path: Path, package: str) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
    return out


@pytest.mark.parametrize("folder", list(FLOORS))
def test_no_import_points_up(folder):
    pkg, floor = FLOORS[folder]
    bad = []
    for path in sorted((ROOT / folder).glob("*.py")):
        for line, mod in _imports(path, pkg):
            f = _floor_of(mod)
            if f is not None and f > floor:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {mod} (floor {f} > {floor})")
    assert not bad, "\n".join(bad)


def test_every_package_folder_is_a_floor():
    """A new folder of the package must be placed on a floor (pyproject's package-dir)."""
    try:
        import tomllib
    except ImportError:  # Python 3.10
        import tomli as tomllib

    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-dir"]
    assert set(dirs.values()) == set(FLOORS)
