"""Shared checks of the typed settings dataclasses."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

__all__ = ["check_keys"]


def check_keys(cls: type, d: Mapping[str, Any], what: str) -> dict[str, Any]:
    """A copy of ``d`` after rejecting keys that are not fields of the dataclass ``cls``
    (``ValueError`` naming the unknown keys and the allowed ones)."""
    known = {f.name for f in dataclasses.fields(cls)}
    bad = set(d) - known
    if bad:
        raise ValueError(f"unknown {what} setting(s) {sorted(bad)}; allowed: {sorted(known)}")
    return dict(d)
