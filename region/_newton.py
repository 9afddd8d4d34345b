"""Vectorised damped Newton over many starts at once (private).

All starts are advanced together: one mapped CasADi call evaluates ``f`` and ``f_z`` at
every active point, ``numpy.linalg.solve`` solves the stacked 4 x 4 systems, and an
Armijo backtracking on ``|f|`` runs on the points that need it. Points whose wheel speeds
would go negative are cut back to the boundary.
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from vehstab.models.family import function_suffix
from vehstab.models.fastcall import FastFunction, per_thread_cache

from .system import p_family, system_functions

__all__ = ["batch_newton", "mapped", "PRUNE_WINDOW"]

#: Iterations over which a pruned start must halve its residual (see :func:`batch_newton`).
PRUNE_WINDOW = 4


@cache
def _fns(fam: str = "paper") -> tuple[ca.Function, ca.Function, ca.Function]:
    """``F(z, t3, pv)``, ``FZ(z, t3, pv)`` with ``theta = (t3, pv)``: ``t3 = (vx, delta, Tb)``
    varies per column, the vehicle vector ``pv`` is shared (converting a full theta matrix
    per call would cost more than the model itself)."""
    fns = system_functions(fam)
    n_th = fns["F"].size_in(1)[0]
    z = ca.SX.sym("z", 4)
    t3 = ca.SX.sym("t3", 3)
    pv = ca.SX.sym("pv", n_th - 3)
    f, fz, fth = fns["FJ"](z, ca.vertcat(t3, pv))
    tag = function_suffix(fam)
    return (ca.Function("F_b" + tag, [z, t3, pv], [f]),
            ca.Function("FZ_b" + tag, [z, t3, pv], [f, ca.reshape(fz, 16, 1)]),
            ca.Function("FZT_b" + tag, [z, t3, pv], [f, ca.reshape(fz, 16, 1),
                                               ca.reshape(fth[:, :3], 12, 1)]))


@cache
def _compiled_fn(which: int, fam: str = "paper") -> ca.Function:
    from vehstab.models.codegen import compile_function

    return compile_function(_fns(fam)[which], "-O3")


@per_thread_cache
def _mapped(which: int, n: int, compiled: bool = False, fam: str = "paper") -> FastFunction:
    # compiled: the single-point Function is compiled once and mapped at every size (a map
    # of the loaded library costs ~1.4x a compiled map, and no size ever waits for gcc)
    fn = _compiled_fn(which, fam) if compiled else _fns(fam)[which]
    return FastFunction(fn.map(f"{_fns(fam)[which].name()}_map{n}", "serial", n, [2], []))


def mapped(which: int, Z: np.ndarray, t3: np.ndarray, pv: np.ndarray, compiled: bool = False
           ) -> tuple[np.ndarray, ...]:
    """``F`` (which=0), ``(F, F_z)`` (which=1) or ``(F, F_z, F_(vx, delta, Tb))`` (which=2)
    at every column of ``Z`` (4 x N) with
    ``t3`` (3 x N, or 3 for all) and the shared vehicle vector ``pv``: a mapped CasADi
    Function called through its buffers, so results land in numpy arrays directly.
    Outputs are ``f`` (4 x N), ``f_z`` (16 x N, column-major 4 x 4 per point) and
    ``f_t3`` (12 x N, column-major 4 x 3). ``compiled`` evaluates generated C of the same
    mapped Function (built once per size, cached on disk; see
    :func:`vehstab.models.codegen.compile_function`). The model family is ``pv``'s."""
    n = Z.shape[1]
    m = _bucket(n)  # a few sizes only: each mapped Function is built once
    t3 = np.asarray(t3, float)
    if t3.ndim == 1 or t3.shape[1] == 1:
        t3 = np.repeat(t3.reshape(3, 1), m, axis=1)
    elif m > n:
        t3 = np.concatenate([t3, np.repeat(t3[:, -1:], m - n, axis=1)], axis=1)
    if m > n:
        Z = np.concatenate([Z, np.repeat(Z[:, -1:], m - n, axis=1)], axis=1)
    out = _mapped(which, m, compiled, p_family(pv).name)(Z, t3, pv)
    return tuple(o.reshape(-1, m)[:, :n] for o in out)


def _bucket(n: int) -> int:
    """Smallest of 2^k, 1.5 * 2^k (>= 4) that is >= n (padding at most 1.5x)."""
    k = 4
    while True:
        if k >= n:
            return k
        if k * 3 // 2 >= n:
            return k * 3 // 2
        k *= 2


def batch_newton(Z0: np.ndarray, theta: np.ndarray, tol: float = 1e-10, max_iter: int = 60,
                 line_search: bool = True, return_jacobian: bool = False,
                 compiled: bool = False, prune_after: int | None = None) -> tuple:
    """Damped Newton from every column of ``Z0`` (4 x N), for one ``theta`` or one per column
    (``theta`` of shape (len(theta), N)).

    Returns ``(Z, residual_norm, iterations)``: the final points (4 x N), the 2-norm of
    ``f`` there and the iterations used. A point is converged where the norm is <= tol.

    ``line_search=False`` takes full Newton steps (one evaluation of f and f_z per
    iteration) for starts already in the quadratic-convergence region, e.g. from a
    first-order predictor; a point whose residual grows is stopped (not converged).
    With ``return_jacobian`` (full steps only) a fourth output holds ``f_z`` (16 x N) at
    the returned points, for their eigenvalues.

    ``prune_after`` (line search only): from that iteration on, a point whose residual did
    not fall by a factor 2 over its last :data:`PRUNE_WINDOW` iterations is stopped (not
    converged). Newton converging to a simple root gains digits each step, and even at a
    double root (a fold) it halves the error, so the residual falls 4x per step; starts
    that wander into locked-wheel corners stall at residuals of 1..100 and would otherwise
    spend the whole budget there.
    """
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

    if not line_search:
        out = _full_steps(Z, t3, pv, per_col, tol, max_iter, compiled)
        return out if return_jacobian else out[:3]
    if return_jacobian:
        raise ValueError("return_jacobian needs line_search=False")
    res = np.linalg.norm(mapped(0, Z, t3, pv, compiled)[0], axis=0)
    its = np.zeros(n, int)
    # iterate past tol to the floating-point floor: quadratic convergence makes the extra
    # step cheap, and the line search stops a point once no step improves it
    inner = tol * 1e-2
    active = np.isfinite(res) & (res > inner)
    hist = [res.copy()] if prune_after is not None else None
    for it in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        f, fz = mapped(1, Z[:, idx], th(idx), pv, compiled)
        A = fz.reshape(4, 4, idx.size, order="F").transpose(2, 0, 1)
        good = np.isfinite(A).all(axis=(1, 2))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            good &= np.abs(np.linalg.det(np.where(good[:, None, None], A, 1.0))) > 1e-300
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
            rt = np.linalg.norm(mapped(0, trial, th(idx[j]), pv, compiled)[0], axis=0)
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
        if hist is not None:
            hist.append(res.copy())
            if it + 1 >= max(prune_after, PRUNE_WINDOW):
                stalled = res > 0.5 * hist[-1 - PRUNE_WINDOW]
                active &= ~stalled
    return Z, res, its


def _full_steps(Z: np.ndarray, t3: np.ndarray, pv: np.ndarray, per_col: bool,
                tol: float, max_iter: int, compiled: bool = False
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Full Newton steps, one evaluation of (f, f_z) per iteration. A step that makes the
    residual grow is undone and the point stopped (at the floating-point floor when it was
    already within tol; diverging otherwise). Also returns f_z (16 x N) at the returned
    points (NaN where never evaluated)."""
    n = Z.shape[1]
    res = np.full(n, np.inf)
    its = np.zeros(n, int)
    active = np.ones(n, bool)
    prev = Z.copy()
    jac = np.full((16, n), np.nan)
    inner = tol * 1e-2
    for _ in range(max_iter + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        f, fz = mapped(1, Z[:, idx], t3[:, idx] if per_col else t3, pv, compiled)
        r = np.linalg.norm(f, axis=0)
        grew = ~(r <= res[idx])  # also NaN
        grew &= np.isfinite(res[idx])
        Z[:, idx[grew]] = prev[:, idx[grew]]
        res[idx[~grew]] = r[~grew]
        jac[:, idx[~grew]] = fz[:, ~grew]
        stop = grew | (r <= inner) | ~np.isfinite(r) | (its[idx] >= max_iter)
        active[idx[stop]] = False
        go = ~stop
        if not go.any():
            break
        sel = idx[go]
        A = fz.reshape(4, 4, idx.size, order="F").transpose(2, 0, 1)[go]
        ok = np.isfinite(A).all(axis=(1, 2))
        with np.errstate(invalid="ignore", over="ignore"):
            ok &= np.abs(np.linalg.det(np.where(ok[:, None, None], A, 1.0))) > 1e-300
        active[sel[~ok]] = False
        sel, A, rhs = sel[ok], A[ok], -f[:, go][:, ok]
        dz = np.linalg.solve(A, rhs.T[..., None])[..., 0].T
        prev[:, sel] = Z[:, sel]
        Z[:, sel] += dz
        Z[2:, sel] = np.maximum(Z[2:, sel], 0.0)
        its[sel] += 1
    return Z, res, its, jac
