"""Vectorised damped Newton over many starts at once (private).

All starts are advanced together: one mapped CasADi call evaluates ``f`` and ``f_z`` at
every active point, ``numpy.linalg.solve`` solves the stacked 4 x 4 systems, and an
Armijo backtracking on ``|f|`` runs on the points that need it. Points whose wheel speeds
would go negative are cut back to the boundary.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .system import system_functions

__all__ = ["batch_newton"]


@lru_cache(maxsize=1)
def _fns() -> tuple[ca.Function, ca.Function]:
    fns = system_functions()
    z = ca.SX.sym("z", 4)
    th = ca.SX.sym("theta", fns["F"].size_in(1)[0])
    f, fz, _ = fns["FJ"](z, th)
    return (ca.Function("F_b", [z, th], [f]),
            ca.Function("FZ_b", [z, th], [f, ca.reshape(fz, 16, 1)]))


def batch_newton(Z0: np.ndarray, theta: np.ndarray, tol: float = 1e-10, max_iter: int = 60
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Damped Newton from every column of ``Z0`` (4 x N) for one ``theta``.

    Returns ``(Z, residual_norm, iterations)``: the final points (4 x N), the 2-norm of
    ``f`` there and the iterations used. A point is converged where the norm is <= tol.
    """
    F, FZ = _fns()
    Z = np.array(Z0, float, copy=True)
    n = Z.shape[1]
    res = np.linalg.norm(np.asarray(F(Z, theta)).reshape(4, n), axis=0)
    its = np.zeros(n, int)
    active = np.isfinite(res) & (res > tol)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        f, fz = FZ(Z[:, idx], theta)
        f = np.asarray(f).reshape(4, idx.size)
        A = np.asarray(fz).reshape(4, 4, idx.size, order="F").transpose(2, 0, 1)
        good = np.isfinite(A).all(axis=(1, 2)) & (np.abs(np.linalg.det(A)) > 1e-300)
        dz = np.zeros((4, idx.size))
        if good.any():
            dz[:, good] = np.linalg.solve(A[good], -f[:, good].T[..., None])[..., 0].T
        # keep wheel speeds >= 0: shorten the step to the boundary
        lam = np.ones(idx.size)
        for k in (2, 3):
            neg = Z[k, idx] + dz[k] < 0
            lam[neg] = np.minimum(lam[neg], 0.99 * Z[k, idx[neg]] / -dz[k, neg])
        lam[~good] = 0.0
        r0 = res[idx]
        pending = good.copy()
        newZ = Z[:, idx].copy()
        newr = r0.copy()
        for _ls in range(12):
            if not pending.any():
                break
            j = np.flatnonzero(pending)
            trial = Z[:, idx[j]] + lam[j] * dz[:, j]
            rt = np.linalg.norm(np.asarray(F(trial, theta)).reshape(4, j.size), axis=0)
            ok = np.isfinite(rt) & (rt <= (1 - 1e-4 * lam[j]) * r0[j])
            newZ[:, j[ok]] = trial[:, ok]
            newr[j[ok]] = rt[ok]
            pending[j[ok]] = False
            lam[j[~ok]] *= 0.5
        stuck = pending | ~good
        Z[:, idx] = newZ
        res[idx] = newr
        its[idx] += 1
        active[idx] = (newr > tol) & ~stuck
    return Z, res, its
