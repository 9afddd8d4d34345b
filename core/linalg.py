"""Small dense linear algebra at low call overhead (private).

``numpy.linalg.eigvals`` spends ~30 us of Python wrapping on a 4 x 4 matrix (argument
checks, type dispatch, the real/complex decision); the generalized ufunc behind it does
the same LAPACK work (``geev``) in a fifth of that. Used where eigenvalues are taken once
per point (equilibria, continuation points). The ufunc lives in a private NumPy module:
where it is missing the public function is used (same values).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["eigvals", "eigvals_finite"]

try:  # NumPy >= 1.x ships it; private, so guarded
    from numpy.linalg import _umath_linalg as _ul

    _GUFUNC = _ul.eigvals
except (ImportError, AttributeError):  # pragma: no cover - depends on NumPy's internals
    _GUFUNC = None


def eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of a real square matrix (complex array), as
    :func:`numpy.linalg.eigvals`; non-finite entries give NaNs instead of an error."""
    A = np.asarray(A, float)
    # finiteness tested on Python floats (a numpy reduction costs more than the sum; a
    # sum that overflows is told apart by the full test): a NaN entry must not reach
    # LAPACK through the ufunc, which then returns numbers
    if math.isfinite(sum(A.ravel().tolist())) or np.all(np.isfinite(A)):
        return eigvals_finite(A)
    return np.full(A.shape[0], np.nan + 0j)


def eigvals_finite(A: np.ndarray) -> np.ndarray:
    """:func:`eigvals` of a float array whose entries are known to be finite (checked by
    the caller, e.g. inside a compiled Function): the input check is skipped."""
    if _GUFUNC is not None:
        ev = _GUFUNC(A, signature="d->D")
        if math.isfinite(abs(sum(ev.tolist()))):
            return ev
    # LAPACK did not converge (NaN): numpy's own function answers (or raises LinAlgError)
    return np.linalg.eigvals(A).astype(complex)
