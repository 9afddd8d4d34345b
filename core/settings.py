"""Shared checks of the typed settings dataclasses."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

__all__ = ["check_keys", "check_fields", "typed"]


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


def typed(value: Any, cls: type, name: str, default: Any = None) -> Any:
    """``value`` checked to be a ``cls``; ``None`` gives ``default()`` (``cls()`` when no
    default is given). A value of another type (a dict where settings are expected, a
    string where a vehicle is) is a ``TypeError`` that names the argument and the type it
    expects, never silently replaced by the default."""
    if value is None:
        return (default or cls)()
    if not isinstance(value, cls):
        hint = " (build it with from_dict)" if isinstance(value, Mapping) and \
            hasattr(cls, "from_dict") else ""
        raise TypeError(f"{name} must be a {cls.__name__} or None, got "
                        f"{type(value).__name__}{hint}")
    return value
