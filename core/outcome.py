"""One solve's outcome, the same for every back-end, and one adapter per back-end.

Each adapter maps the back-end's own status (OSQP's ``status_val``; CasADi's
``return_status`` for Ipopt, its ``unified_return_status`` for sqpmethod and the conic
interfaces) through an explicit table to :class:`~vehstab.core.status.Status`, never by
reading text, and keeps the back-end's raw statistics beside it (``stats``, as CVXPY keeps
``solver_stats``). A status the table does not know is ``FAILED`` with the back-end's
text in the message.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from vehstab.core.status import Status

__all__ = ["SolveOutcome", "osqp_outcome", "ipopt_outcome", "casadi_outcome",
           "OSQP_STATUS", "IPOPT_STATUS", "CASADI_UNIFIED_STATUS", "injected_fault"]

#: OSQP ``info.status_val`` (``osqp.SolverStatus``) -> Status.
OSQP_STATUS: Mapping[int, Status] = MappingProxyType({
    1: Status.SUCCESS,          # OSQP_SOLVED
    2: Status.NOT_CONVERGED,    # OSQP_SOLVED_INACCURATE
    3: Status.INFEASIBLE,       # OSQP_PRIMAL_INFEASIBLE
    4: Status.INFEASIBLE,       # OSQP_PRIMAL_INFEASIBLE_INACCURATE
    5: Status.FAILED,           # OSQP_DUAL_INFEASIBLE (unbounded: a malformed QP)
    6: Status.FAILED,           # OSQP_DUAL_INFEASIBLE_INACCURATE
    7: Status.MAX_ITERATIONS,   # OSQP_MAX_ITER_REACHED
    8: Status.DEADLINE,         # OSQP_TIME_LIMIT_REACHED
    9: Status.FAILED,           # OSQP_NON_CVX
    10: Status.FAILED,          # OSQP_SIGINT
    11: Status.NOT_CONVERGED,   # OSQP_UNSOLVED
})

#: Ipopt's ``return_status`` (CasADi ``nlpsol('ipopt')`` stats) -> Status.
IPOPT_STATUS: Mapping[str, Status] = MappingProxyType({
    "Solve_Succeeded": Status.SUCCESS,
    "Solved_To_Acceptable_Level": Status.SUCCESS,
    "Feasible_Point_Found": Status.SUCCESS,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Maximum_CpuTime_Exceeded": Status.DEADLINE,
    "Maximum_WallTime_Exceeded": Status.DEADLINE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Restoration_Failed": Status.NOT_CONVERGED,
    "Search_Direction_Becomes_Too_Small": Status.NOT_CONVERGED,
    "Diverging_Iterates": Status.NOT_CONVERGED,
    "User_Requested_Stop": Status.FAILED,
    "Error_In_Step_Computation": Status.FAILED,
    "Not_Enough_Degrees_Of_Freedom": Status.FAILED,
    "Invalid_Problem_Definition": Status.FAILED,
    "Invalid_Option": Status.FAILED,
    "Invalid_Number_Detected": Status.FAILED,
    "Unrecoverable_Exception": Status.FAILED,
    "NonIpopt_Exception_Thrown": Status.FAILED,
    "Insufficient_Memory": Status.FAILED,
    "Internal_Error": Status.FAILED,
})

#: CasADi's ``unified_return_status`` (every nlpsol and conic plugin) -> Status.
CASADI_UNIFIED_STATUS: Mapping[str, Status] = MappingProxyType({
    "SOLVER_RET_SUCCESS": Status.SUCCESS,
    "SOLVER_RET_LIMITED": Status.MAX_ITERATIONS,
    "SOLVER_RET_INFEASIBLE": Status.INFEASIBLE,
    "SOLVER_RET_NAN": Status.FAILED,
    "SOLVER_RET_EXCEPTION": Status.FAILED,
    "SOLVER_RET_UNKNOWN": Status.NOT_CONVERGED,
})


@dataclass(frozen=True)
class SolveOutcome:
    """One solve's outcome, the same for every back-end.

    Attributes
    ----------
    status : Status
    iterations : int
        The back-end's iteration count (-1 where it reports none).
    solve_time_s : float
        Wall time of the solve [s].
    primal_residual, dual_residual : float
        The largest constraint violation and the dual infeasibility (NaN where the
        back-end reports none).
    message : str
        One line: what happened.
    backend : str
        ``osqp``, ``ipopt``, ``sqpmethod``, ``piqp`` ...
    backend_status : str
        The back-end's own status (its code or text), as it reported it.
    stats : Mapping
        The back-end's raw statistics (read-only).
    """

    status: Status
    iterations: int
    solve_time_s: float
    primal_residual: float
    dual_residual: float
    message: str
    backend: str = ""
    backend_status: str = ""
    stats: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def __post_init__(self) -> None:
        if not isinstance(self.status, Status):
            raise TypeError(f"status must be a Status, got {type(self.status).__name__}")
        if not isinstance(self.stats, MappingProxyType):
            object.__setattr__(self, "stats", MappingProxyType(dict(self.stats)))

    @property
    def ok(self) -> bool:
        """Did the solve succeed (a result to use)?"""
        return self.status is Status.SUCCESS

    def replace(self, **changes: Any) -> SolveOutcome:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (the raw statistics as far as they are JSON numbers and text)."""
        return {"status": self.status.value, "iterations": self.iterations,
                "solve_time_s": self.solve_time_s, "primal_residual": self.primal_residual,
                "dual_residual": self.dual_residual, "message": self.message,
                "backend": self.backend, "backend_status": self.backend_status,
                "stats": _plain(self.stats)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SolveOutcome:
        return cls(Status(d["status"]), int(d["iterations"]), float(d["solve_time_s"]),
                   _num(d["primal_residual"]), _num(d["dual_residual"]), str(d["message"]),
                   str(d.get("backend", "")), str(d.get("backend_status", "")),
                   MappingProxyType(dict(d.get("stats", {}))))


def _num(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _plain(stats: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in stats.items():
        if isinstance(v, bool) or isinstance(v, str) or v is None:
            out[str(k)] = v
        elif isinstance(v, (int, float)):
            out[str(k)] = v if math.isfinite(float(v)) else None
    return out


def osqp_outcome(info: Any, solve_time_s: float | None = None) -> SolveOutcome:
    """The outcome of an OSQP solve from its ``info`` (``status_val`` through
    :data:`OSQP_STATUS`)."""
    code = int(info.status_val)
    status = OSQP_STATUS.get(code, Status.FAILED)
    stats = {k: getattr(info, k) for k in ("status", "status_val", "status_polish", "iter",
                                           "obj_val", "prim_res", "dual_res", "setup_time",
                                           "solve_time", "update_time", "polish_time",
                                           "run_time", "rho_updates", "rho_estimate")
             if hasattr(info, k)}
    t = float(info.solve_time) if solve_time_s is None else float(solve_time_s)
    return SolveOutcome(status, int(info.iter), t, float(info.prim_res), float(info.dual_res),
                        f"osqp: {info.status}", "osqp", str(info.status),
                        MappingProxyType(stats))


def ipopt_outcome(stats: Mapping[str, Any], solve_time_s: float, primal_residual: float,
                  dual_residual: float = float("nan")) -> SolveOutcome:
    """The outcome of a CasADi ``nlpsol('ipopt')`` solve from its ``stats()``
    (``return_status`` through :data:`IPOPT_STATUS`, else the unified status)."""
    text = str(stats.get("return_status", ""))
    status = IPOPT_STATUS.get(text)
    if status is None:
        status = CASADI_UNIFIED_STATUS.get(str(stats.get("unified_return_status", "")),
                                           Status.FAILED)
    return SolveOutcome(status, int(stats.get("iter_count", -1)), float(solve_time_s),
                        float(primal_residual), float(dual_residual), f"ipopt: {text}",
                        "ipopt", text, MappingProxyType(_scalars(stats)))


def casadi_outcome(stats: Mapping[str, Any], backend: str, solve_time_s: float,
                   primal_residual: float, dual_residual: float = float("nan")
                   ) -> SolveOutcome:
    """The outcome of a CasADi nlpsol (sqpmethod) or conic (piqp, ...) solve from its
    ``stats()`` (``unified_return_status`` through :data:`CASADI_UNIFIED_STATUS`)."""
    uni = str(stats.get("unified_return_status", ""))
    text = str(stats.get("return_status", uni))
    status = CASADI_UNIFIED_STATUS.get(uni, Status.FAILED)
    if status is Status.FAILED and uni == "" and stats.get("success"):
        status = Status.SUCCESS  # a plugin that reports success alone
    iters = stats.get("iter_count", stats.get("iter", -1))
    return SolveOutcome(status, int(iters if iters is not None else -1), float(solve_time_s),
                        float(primal_residual), float(dual_residual), f"{backend}: {text}",
                        backend, text, MappingProxyType(_scalars(stats)))


def _scalars(stats: Mapping[str, Any]) -> dict[str, Any]:
    """The statistics' scalar entries (CasADi's per-iteration lists are left out)."""
    return {k: v for k, v in stats.items() if isinstance(v, (bool, int, float, str))}


def injected_fault(kind: str, solve_time_s: float = 0.0) -> SolveOutcome:
    """The outcome of a solve an injected fault made fail (``solver``: it reports failure;
    ``stall``: it exceeds its deadline)."""
    status = Status.DEADLINE if kind == "stall" else Status.FAULT
    return SolveOutcome(status, 0, float(solve_time_s), float("nan"), float("nan"),
                        f"injected fault: {kind}", "fault", kind)
