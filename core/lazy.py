"""Lazy public names of a subpackage: its submodules are imported on first use.

``import vehstab.region`` then costs no more than the package file itself, and
``from vehstab.region import find_equilibria`` imports only what that function needs (the
start-up budget of the speed issue). Used by ``vehstab.region`` and ``vehstab.ocp``.
"""

from __future__ import annotations

import importlib
import sys
import types
from collections.abc import Callable
from typing import Any

__all__ = ["lazy_package"]


def lazy_package(name: str, where: dict[str, str]
                 ) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """Make package ``name`` resolve the public names ``where`` (name -> submodule) on
    first use. Returns its module-level ``__getattr__`` and ``__dir__``.

    The package's module type is replaced so that when the import system sets a loaded
    submodule as the package's attribute (it does, on loading ``.region_table``) and a
    public name is spelled the same (the function ``region_table``), the public name
    wins."""
    module = sys.modules[name]

    def __getattr__(attr: str) -> Any:
        mod = where.get(attr)
        if mod is None:
            raise AttributeError(f"module {name!r} has no attribute {attr!r}")
        sub = importlib.import_module(f".{mod}", name)
        # every public name of that submodule at once
        for n, m in where.items():
            if m == mod:
                setattr(module, n, getattr(sub, n))
        return getattr(module, attr)

    def __dir__() -> list[str]:
        return sorted(set(vars(module)) | set(where))

    class _Package(types.ModuleType):
        def __setattr__(self, attr: str, value: Any) -> None:
            if (isinstance(value, types.ModuleType) and where.get(attr) == attr
                    and value.__name__ == f"{name}.{attr}" and hasattr(value, attr)):
                value = getattr(value, attr)
            super().__setattr__(attr, value)

    module.__class__ = _Package
    return __getattr__, __dir__
