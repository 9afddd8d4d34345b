"""Small dense linear algebra at low call overhead (private).

``numpy.linalg.eigvals`` spends ~30 us of Python wrapping on a 4 x 4 matrix; LAPACK's
``dgeev`` called through SciPy's thin binding does the same work in a fifth of that. Used
where eigenvalues are taken once per point (equilibria, continuation points).
"""

from __future__ import annotations

import numpy as np

__all__ = ["eigvals"]

_DGEEV = None


def eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of a real square matrix (complex array, LAPACK's order), as
    :func:`numpy.linalg.eigvals`; non-finite entries give NaNs instead of an error."""
    global _DGEEV
    if _DGEEV is None:
        from scipy.linalg import lapack

        _DGEEV = lapack.dgeev
    A = np.asarray(A, float)
    if not np.isfinite(A).all():
        return np.full(A.shape[0], np.nan + 0j)
    wr, wi, _, _, info = _DGEEV(A, compute_vl=0, compute_vr=0, overwrite_a=0)
    if info != 0:
        return np.linalg.eigvals(A)  # let numpy raise its LinAlgError
    return wr + 1j * wi
