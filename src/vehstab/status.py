"""Deprecated: :class:`Status` lives in :mod:`vehstab.core.status` (the ground floor).

``from vehstab.status import Status`` keeps working for one release, with a
``DeprecationWarning``.
"""

from __future__ import annotations

from typing import Any

__all__: list[str] = []  # Status is reached through __getattr__ (deprecated)


def __getattr__(name: str) -> Any:
    if name == "Status":
        import warnings

        warnings.warn("vehstab.status moved to vehstab.core.status; the old module goes in "
                      "the next release", DeprecationWarning, stacklevel=2)
        from vehstab.core.status import Status

        return Status
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
