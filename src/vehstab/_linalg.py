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

__all__ = ["eigvals"]

try:  # NumPy >= 1.x ships it; private, so guarded
    from numpy.linalg import _umath_linalg as _ul

    _GUFUNC = _ul.eigvals
except (ImportError, AttributeError):  # pragma: no cover - depends on NumPy's internals
    _GUFUNC = None


def eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of a real square matrix (complex array), as
    :func:`numpy.linalg.eigvals`; non-finite entries give NaNs instead of an error."""
    A = np.asarray(A, float)
    if not math.isfinite(float(A.sum())):
        return np.full(A.shape[0], np.nan + 0j)
    if _GUFUNC is not None:
        ev = _GUFUNC(A, signature="d->D")
        if math.isfinite(float(abs(ev.sum()))):
            return ev
    # LAPACK did not converge (NaN): numpy's own function says so (LinAlgError)
    return np.linalg.eigvals(A).astype(complex)
