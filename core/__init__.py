"""The ground floor of vehstab: what every other package stands on.

``vehstab.core`` imports nothing of ``models``, ``region``, ``ocp`` or the command line; they
all import from it. Its modules:

``status``
    :class:`Status`, the one outcome vocabulary of every computation.
``outcome``
    :class:`SolveOutcome` and one adapter per solver back-end (OSQP, Ipopt, CasADi's
    sqpmethod and conic interfaces) mapping the back-end's own status through an explicit
    table, with its raw statistics kept beside it.
``settings``
    Checks shared by the typed settings dataclasses (unknown keys, argument types).
``io``
    Atomic result files, the metadata every result carries, output folders.
``cache``
    The one cache root (tables, compiled libraries, the paper's parts).
``executor``
    Process pools whose workers die with the run, Dask clients, ``parallel_map``.
``proc``
    Parent-death signals and parent checks for workers and child programs.
``linalg``, ``lazy``
    Small eigenvalue problems at low overhead; lazily imported public names.
"""

from __future__ import annotations

from vehstab.core.lazy import lazy_package

_WHERE: dict[str, str] = {
    "Status": "status",
    "SolveOutcome": "outcome",
    "cache_root": "cache",
    "cache_dir": "cache",
    "parallel_map": "executor",
    "process_pool": "executor",
    "shut_down_after": "executor",
    "stop_executor": "executor",
}

__all__ = list(_WHERE)
__getattr__, __dir__ = lazy_package(__name__, _WHERE)
