"""Shared checks of the typed settings dataclasses."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

__all__ = ["check_keys", "check_fields"]


def check_keys(cls: type, d: Mapping[str, Any], what: str) -> dict[str, Any]:
    """A copy of ``d`` after rejecting keys that are not fields of the dataclass ``cls``
    (``ValueError`` naming the unknown keys and the allowed ones)."""
    known = {f.name for f in dataclasses.fields(cls)}
    bad = set(d) - known
    if bad:
        raise ValueError(f"unknown {what} setting(s) {sorted(bad)}; allowed: {sorted(known)}")
    return dict(d)


def check_fields(cls: type, d: Mapping[str, Any], what: str) -> dict[str, Any]:
    """A copy of ``d`` after checking that it holds exactly the fields of the result
    dataclass ``cls`` (``ValueError`` naming the unknown and the missing ones): the
    ``from_dict`` check of results, whose fields have no defaults."""
    known = {f.name for f in dataclasses.fields(cls)}
    bad, missing = sorted(set(d) - known), sorted(known - set(d))
    if bad or missing:
        raise ValueError(f"{what}: unknown field(s) {bad}, missing {missing}; "
                         f"fields: {sorted(known)}")
    return dict(d)
