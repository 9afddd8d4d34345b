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
    """``F(z, t3, pv)``, ``FZ(z, t3, pv)`` with ``theta = (t3, pv)``: ``t3 = (vx, delta, Tb)``
    varies per column, the vehicle vector ``pv`` is shared (converting a full theta matrix
    per call would cost more than the model itself)."""
    fns = system_functions()
    n_th = fns["F"].size_in(1)[0]
    z = ca.SX.sym("z", 4)
    t3 = ca.SX.sym("t3", 3)
    pv = ca.SX.sym("pv", n_th - 3)
    f, fz, _ = fns["FJ"](z, ca.vertcat(t3, pv))
    return (ca.Function("F_b", [z, t3, pv], [f]),
            ca.Function("FZ_b", [z, t3, pv], [f, ca.reshape(fz, 16, 1)]))


def batch_newton(Z0: np.ndarray, theta: np.ndarray, tol: float = 1e-10, max_iter: int = 60
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Damped Newton from every column of ``Z0`` (4 x N), for one ``theta`` or one per column
    (``theta`` of shape (len(theta), N)).

    Returns ``(Z, residual_norm, iterations)``: the final points (4 x N), the 2-norm of
    ``f`` there and the iterations used. A point is converged where the norm is <= tol.
    """
    F, FZ = _fns()
    Z = np.array(Z0, float, copy=True)
    n = Z.shape[1]
    theta = np.asarray(theta, float)
    per_col = theta.ndim == 2 and theta.shape[1] > 1
    if per_col:
        if theta.shape[1] != n:
            raise ValueError(f"theta has {theta.shape[1]} columns for {n} starts")
        if not np.all(theta[3:] == theta[3:, :1]):
            raise ValueError("batch_newton: the vehicle part of theta must be shared")
        t3, pv = theta[:3], theta[3:, 0]
    else:
        theta = theta.reshape(-1)
        t3, pv = theta[:3], theta[3:]

    def th(cols: np.ndarray) -> np.ndarray:
        return t3[:, cols] if per_col else t3

    res = np.linalg.norm(np.asarray(F(Z, t3, pv)).reshape(4, n), axis=0)
    its = np.zeros(n, int)
    # iterate past tol to the floating-point floor: quadratic convergence makes the extra
    # step cheap, and the line search stops a point once no step improves it
    inner = tol * 1e-2
    active = np.isfinite(res) & (res > inner)
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        f, fz = FZ(Z[:, idx], th(idx), pv)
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
            rt = np.linalg.norm(np.asarray(F(trial, th(idx[j]), pv)).reshape(4, j.size), axis=0)
            ok = np.isfinite(rt) & (rt <= (1 - 1e-4 * lam[j]) * r0[j])
            newZ[:, j[ok]] = trial[:, ok]
            newr[j[ok]] = rt[ok]
            pending[j[ok]] = False
            lam[j[~ok]] *= 0.5
            # already within tol and the full step does not improve: at the floor, stop
            floor = ~ok & (r0[j] <= tol)
            pending[j[floor]] = False
            good[j[floor]] = False
        stuck = pending | ~good
        Z[:, idx] = newZ
        res[idx] = newr
        its[idx] += 1
        active[idx] = (newr > inner) & ~stuck
    return Z, res, its
