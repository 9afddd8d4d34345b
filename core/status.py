"""One status vocabulary for every solver of vehstab (rootfinder, Ipopt, OSQP, ODE)."""

from __future__ import annotations

import enum

__all__ = ["Status"]


class Status(str, enum.Enum):
    """Outcome of a computation.

    ``SUCCESS``          converged / reached the end as asked.
    ``EVENT_STOP``       an ODE run stopped at a terminal event (e.g. low speed).
    ``NOT_CONVERGED``    a solver stopped without meeting its tolerance.
    ``MAX_ITERATIONS``   an iteration or step limit was hit.
    ``INFEASIBLE``       the problem has no solution in the allowed set.
    ``PARTIAL``          a composite result with a failed piece (its ``failures`` say which).
    ``DEADLINE``         a time limit was reached before the solver finished.
    ``FAULT``            an injected fault made the computation fail (fault injection).
    ``FAILED``           anything else (the message says what).
    """

    SUCCESS = "success"
    EVENT_STOP = "event_stop"
    NOT_CONVERGED = "not_converged"
    MAX_ITERATIONS = "max_iterations"
    INFEASIBLE = "infeasible"
    PARTIAL = "partial"
    DEADLINE = "deadline"
    FAULT = "fault"
    FAILED = "failed"

    @property
    def ok(self) -> bool:
        """True for ``SUCCESS`` and ``EVENT_STOP`` (a result you may use)."""
        return self in (Status.SUCCESS, Status.EVENT_STOP)
