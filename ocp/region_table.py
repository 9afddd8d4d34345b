"""Deprecated: the region's bound moved to :mod:`vehstab.region.bound`.

``RegionTable``, ``TableSettings``, ``region_table``, ``half_planes`` and ``cache_dir`` keep
working for one release, each with a ``DeprecationWarning``, in their old argument order
``(Tb, vx)``. Use :class:`~vehstab.region.bound.RegionBound` (``bound(vx, Tb)``),
:class:`~vehstab.region.bound.BoundSettings` and :func:`~vehstab.region.bound.region_bound`.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from vehstab.region.bound import BoundSettings, RegionBound, region_bound
from vehstab.region.bound import half_planes as _half_planes

__all__ = ["TableSettings", "RegionTable", "region_table", "cache_dir", "half_planes"]


def _deprecated(old: str, new: str) -> None:
    warnings.warn(f"vehstab.ocp.{old} is deprecated: use vehstab.region.{new} (arguments "
                  "(vx, Tb)); the old name goes in the next release", DeprecationWarning,
                  stacklevel=3)


class TableSettings(BoundSettings):
    """Deprecated alias of :class:`~vehstab.region.bound.BoundSettings`."""

    def __post_init__(self) -> None:
        _deprecated("TableSettings", "BoundSettings")
        super().__post_init__()


class RegionTable:
    """Deprecated: a :class:`~vehstab.region.bound.RegionBound` read in the old argument
    order ``(Tb, vx)``. ``.bound`` is the new object."""

    def __init__(self, bound: RegionBound) -> None:
        _deprecated("RegionTable", "RegionBound")
        self.bound = bound

    @classmethod
    def compute(cls, vehicle: Any = None, settings: Any = None, *, executor: Any = None,
                progress: bool = False) -> RegionTable:
        return cls(RegionBound.compute(vehicle, settings, executor=executor, progress=progress))

    def __call__(self, Tb: Any, vx: Any) -> np.ndarray:
        return self.bound(vx, Tb)

    def evaluate(self, Tb: Any, vx: Any) -> np.ndarray:
        return self.bound(vx, Tb)

    def slope(self, Tb: Any, vx: Any) -> np.ndarray:
        return self.bound.slope(vx, Tb)

    def function(self) -> Any:
        import casadi as ca

        f = self.bound.function()
        tb, vx = ca.MX.sym("Tb"), ca.MX.sym("vx")
        return ca.Function("delta_max_inner", [tb, vx], [f(vx, tb)], ["Tb", "vx"],
                           ["delta_max"])

    def __getattr__(self, name: str) -> Any:
        b = self.__dict__["bound"]
        if name in ("exact", "check_exact"):
            return getattr(b, name)[0]
        if name in ("margin", "max_violation"):
            return float(getattr(b, name)[0])
        if name == "key":
            return b.keys[0]
        if name == "eroded":
            return b.eroded()
        return getattr(b, name)

    def to_dict(self) -> dict[str, Any]:
        return self.bound.layer_dicts()[0]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RegionTable:
        return cls(RegionBound.from_dict(d))


def region_table(vehicle: Any = None, settings: Any = None, *, cache: bool | str | Path = True,
                 executor: Any = None, progress: bool = False) -> RegionTable:
    """Deprecated: :func:`vehstab.region.bound.region_bound`, wrapped in the old argument
    order."""
    _deprecated("region_table", "region_bound")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return RegionTable(region_bound(vehicle, settings, cache=cache, executor=executor,
                                        progress=progress))


def half_planes(table: Any, Tb_bar: np.ndarray, vx_bar: np.ndarray, window: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deprecated: :func:`vehstab.region.bound.half_planes` (arguments ``(bound, vx_bar,
    Tb_bar, window)``)."""
    _deprecated("half_planes", "bound.half_planes")
    bound = table.bound if isinstance(table, RegionTable) else table
    return _half_planes(bound, vx_bar, Tb_bar, window)


def cache_dir() -> Path:
    """Deprecated: :func:`vehstab.core.cache.cache_dir` (``"tables"``)."""
    _deprecated("cache_dir", "vehstab.core.cache.cache_dir('tables')")
    from vehstab.core.cache import cache_dir as _cd

    return _cd("tables")
