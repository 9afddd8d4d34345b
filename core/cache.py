"""The one cache root of vehstab.

Everything vehstab keeps between runs lives under one folder, named in the README:

``$VEHSTAB_CACHE``, else ``$XDG_CACHE_HOME/vehstab``, else ``~/.cache/vehstab``,

with one subfolder per kind: ``tables/`` (region bounds), ``compiled/`` (shared libraries
of generated C, keyed by content), ``paper/`` (the paper report's parts). Every entry is
keyed by what it was computed from and proves itself when read; deleting the folder is
always safe.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_root", "cache_dir", "KINDS"]

#: The subfolders of the cache root.
KINDS = ("tables", "compiled", "paper")


def cache_root() -> Path:
    """``$VEHSTAB_CACHE``, else ``$XDG_CACHE_HOME/vehstab``, else ``~/.cache/vehstab``
    (read at each call: the environment may change between runs of one process)."""
    env = os.environ.get("VEHSTAB_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "vehstab"


def cache_dir(kind: str, root: str | Path | None = None, create: bool = True) -> Path:
    """The folder of one kind of cache entry (:data:`KINDS`) under ``root`` (default
    :func:`cache_root`), created unless ``create`` is false."""
    if kind not in KINDS:
        raise ValueError(f"kind = {kind!r} is not one of {', '.join(KINDS)}")
    path = (Path(root) if root is not None else cache_root()) / kind
    if create:
        path.mkdir(parents=True, exist_ok=True)
    return path
