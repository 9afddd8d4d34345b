"""Two-parameter continuation of fold and Hopf curves (minimally augmented systems).

A fold curve in the parameter plane ``(p1, p2)`` (default ``(delta, Tb)``) is the solution
set of ``F(z; p1, p2) = 0, det F_z(z; p1, p2) = 0``; a Hopf curve replaces ``det F_z`` by the
determinant of the bialternate product ``2 F_z (.) I``, which vanishes when two eigenvalues
sum to zero (a pair ``+- i w``: Hopf; a real pair ``+- a``: neutral saddle, reported as
such). The unknowns are ``(z, p1)``, the continuation parameter ``p2``: the generic
pseudo-arclength code of :mod:`vehstab.region.continuation` follows them, with exact
derivatives (second derivatives of the model included) from CasADi.

Codimension-2 points are located on the way by extra test functions: on a fold curve a
**cusp** (the normal-form coefficient ``a = w . F_zz[v, v]`` changes sign) and a
**Bogdanov-Takens** point (a second eigenvalue through zero); on a Hopf curve a
Bogdanov-Takens point (the critical pair's product ``w^2`` through zero).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.linalg import eigvals
from vehstab.core.settings import typed
from vehstab.models.fastcall import shared_fast_function

from .continuation import (
    Branch,
    ContinuationProblem,
    ContinuationSettings,
    bialternate,
    continue_branch,
    critical_pair,
)
from .equilibria import SearchBox
from .system import system_functions, theta_family, theta_names, wheel_radius

__all__ = ["curve_problem", "curve_function", "trace_curve", "fold_null_vector", "CURVE_KINDS"]

CURVE_KINDS = ("fold", "hopf")
_Z_SCALE = np.array([1.0, 0.1, 10.0, 10.0])
_P_SCALE = {"delta": 0.01, "Tb": 100.0, "vx": 5.0, "mu": 0.1, "beta": 0.1}


def _build_curve_function(F: ca.Function, kind: str, k1: int, k2: int) -> ca.Function:
    """``G(x, lam, (q, scale)) = (F(z; theta), test / scale)`` with ``x = (z, p1)``."""
    n, m = F.size_in(0)[0], F.size_in(1)[0]
    x = ca.SX.sym("x", n + 1)  # (z, p1)
    lam = ca.SX.sym("lam")
    q = ca.SX.sym("q", m)
    scale = ca.SX.sym("scale")
    th = ca.vertcat(*[x[n] if i == k1 else lam if i == k2 else q[i] for i in range(m)])
    f = F(x[:n], th)
    fz = ca.jacobian(f, x[:n])
    test = ca.det(fz) if kind == "fold" else ca.det(bialternate(fz))
    g = ca.vertcat(f, test / scale)
    return ca.Function(f"{kind}_curve", [x, lam, ca.vertcat(q, scale)], [g])


@lru_cache(maxsize=64)
def curve_function(kind: str, k1: int, k2: int, fam: str = "paper") -> ca.Function:
    """The vehicle's fold (``kind="fold"``) or Hopf curve system in the parameters of
    indices ``k1`` (an unknown) and ``k2`` (the continuation parameter) of ``theta``:
    ``G(x, lam, (theta, scale))`` with ``x = (z, p1)`` (see :func:`curve_problem`), for
    the model family ``fam``."""
    return _build_curve_function(system_functions(fam)["F"], kind, k1, k2)


_GENERIC: dict[tuple[int, str, int, int], tuple[ca.Function, ca.Function]] = {}


def _generic_curve_function(F: ca.Function, kind: str, k1: int, k2: int) -> ca.Function:
    key = (id(F), kind, k1, k2)
    hit = _GENERIC.get(key)
    if hit is None or hit[0] is not F:
        hit = (F, _build_curve_function(F, kind, k1, k2))  # holds F: its id stays unique
        _GENERIC[key] = hit
    return hit[1]


# derived Functions of a system, by (what, id of the system); each entry holds the system,
# so its id cannot be reused meanwhile
_DERIVED: dict[tuple[str, int], tuple[ca.Function, ca.Function]] = {}


def _jacobian_function(F: ca.Function) -> ca.Function:
    """``(z, theta) -> F_z`` (dense, column-major) of a system ``F(z, theta)``, built
    once per Function."""
    hit = _DERIVED.get(("jz", id(F)))
    if hit is None or hit[0] is not F:
        z = ca.SX.sym("z", F.size_in(0)[0])
        t = ca.SX.sym("t", F.size_in(1)[0])
        hit = (F, ca.Function("jz", [z, t], [ca.densify(ca.jacobian(F(z, t), z))]))
        _DERIVED[("jz", id(F))] = hit
    return hit[1]


def _second_derivative_function(F: ca.Function) -> ca.Function:
    """``(z, theta, v) -> F_zz[v, v]`` (exact, two directional derivatives) of a system
    ``F(z, theta)``, built once per Function: the cusp test's quadratic coefficient."""
    key = ("fzz_vv", id(F))
    hit = _DERIVED.get(key)
    if hit is None or hit[0] is not F:
        z = ca.SX.sym("z", F.size_in(0)[0])
        t = ca.SX.sym("t", F.size_in(1)[0])
        v = ca.SX.sym("v", F.size_in(0)[0])
        d1 = ca.jtimes(F(z, t), z, v)
        hit = (F, ca.Function("fzz_vv", [z, t, v], [ca.densify(ca.jtimes(d1, z, v))]))
        _DERIVED[key] = hit
    return hit[1]


#: Largest system size whose cusp test takes its null vectors from the adjugate (in one
#: CasADi Function); larger systems use the SVD (:func:`fold_null_vector`).
ADJUGATE_MAX = 6


def _cusp_function(F: ca.Function) -> ca.Function:
    """``(z, theta) -> (a, w, e)``: the cusp coefficient ``a = w . F_zz[v, v]`` of a
    system ``F(z, theta)`` at a fold, with unit null vectors from the adjugate of ``F_z``:
    at a fold ``adj F_z = c v w^T`` (rank one), so its longest column is along ``v`` and
    its longest row along ``w`` (no SVD; continuous through the fold curve). ``w``'s sign
    is the caller's to orient. ``e = trace(adj F_z)``, the product of the eigenvalues
    other than the zero one: the Bogdanov-Takens test. Built once per Function."""
    key = ("cusp", id(F))
    hit = _DERIVED.get(key)
    if hit is None or hit[0] is not F:
        n = F.size_in(0)[0]
        z = ca.SX.sym("z", n)
        t = ca.SX.sym("t", F.size_in(1)[0])
        A = ca.jacobian(F(z, t), z)
        if n == 1:
            adj = ca.SX.ones(1, 1)
        else:
            adj = ca.SX.zeros(n, n)
            for i in range(n):
                rows = [k for k in range(n) if k != i]
                for j in range(n):
                    cols = [k for k in range(n) if k != j]
                    adj[j, i] = (-1) ** (i + j) * ca.det(A[rows, cols])

        def longest(vecs: list[ca.SX]) -> ca.SX:
            best, size = vecs[0], ca.norm_2(vecs[0])
            for u in vecs[1:]:
                longer = ca.norm_2(u) > size
                best = ca.if_else(longer, u, best)
                size = ca.fmax(size, ca.norm_2(u))
            return best / size

        v = longest([adj[:, j] for j in range(n)])
        w = longest([adj[i, :].T for i in range(n)])
        a = ca.dot(w, _second_derivative_function(F)(z, t, v))
        # trace(adj F_z) = e_{n-1} of the eigenvalues: at a fold (one eigenvalue 0) the
        # product of the others, zero at a Bogdanov-Takens point
        hit = (F, ca.Function("cusp_test", [z, t],
                              [ca.densify(ca.vertcat(a, w, ca.trace(adj)))]))
        _DERIVED[key] = hit
    return hit[1]


def fold_null_vector(fz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right and left null vectors of a (nearly) singular Jacobian (unit, by SVD)."""
    u, _, vt = np.linalg.svd(fz)
    return vt[-1], u[:, -1]


def curve_problem(kind: str, theta: np.ndarray, p1: str = "delta", p2: str = "Tb",
                  box: SearchBox | None = None, p1_range: tuple[float, float] | None = None,
                  *, system: ca.Function | None = None, names: Sequence[str] | None = None,
                  z_scale: Any = None) -> ContinuationProblem:
    """The fold or Hopf curve in ``(p1, p2)`` as a continuation problem: unknowns
    ``(z, p1)``, parameter ``p2``, the other entries of ``theta`` fixed.

    By default the system is the vehicle's equivalent system (``theta`` as in
    :data:`~vehstab.region.THETA_NAMES`), and events end the curve where it leaves the box,
    a wheel locks, or ``p1`` leaves ``p1_range``. Any other system ``F(z, theta)`` may be
    given as ``system`` with its parameter ``names`` (then only ``p1_range`` ends it).
    """
    if kind not in CURVE_KINDS:
        raise ValueError(f"kind must be one of {CURVE_KINDS}, got {kind!r}")
    vehicle = system is None
    theta = np.asarray(theta, float)
    fam = theta_family(theta).name if vehicle else ""
    pnames = theta_names(fam) if vehicle else tuple(names or ())
    if p1 not in pnames or p2 not in pnames:
        raise ValueError(f"p1, p2 must be among the parameters {', '.join(pnames)}")
    k1, k2 = pnames.index(p1), pnames.index(p2)
    if k1 == k2:
        raise ValueError("p1 and p2 must differ")
    box = typed(box, SearchBox, "box")
    lo1, hi1 = p1_range if p1_range is not None else (-np.inf, np.inf)
    if vehicle:
        n = 4
        G = curve_function(kind, k1, k2, fam)
        zs = _Z_SCALE if z_scale is None else np.asarray(z_scale, float)
    else:
        n = system.size_in(0)[0]
        G = _generic_curve_function(system, kind, k1, k2)
        zs = np.ones(n) if z_scale is None else np.asarray(z_scale, float)
    # (shared buffers: every input is written before each evaluation)
    base = system_functions(fam)["F"] if vehicle else system
    adjugate = kind == "fold" and n <= ADJUGATE_MAX  # the fold tests from one call
    if adjugate:
        cusp = shared_fast_function(_cusp_function(base))
        c_z, c_t = cusp.input_buffers
        c_out = cusp.output_buffers[0]
    else:
        D2 = shared_fast_function(_second_derivative_function(base))
        d2z, d2t, d2v = D2.input_buffers
        d2out = D2.output_buffers[0]

    def th_of(x: np.ndarray, lam: float) -> np.ndarray:
        t = theta.copy()
        t[k1] = x[n]
        t[k2] = lam
        return t

    last: list[Any] = [None, None, None]  # (curve Jacobian, F_z, eigenvalues) of the last point

    def jac(x: np.ndarray, lam: float, gx: np.ndarray) -> np.ndarray:
        """F_z of the underlying system at the curve point: the leading n x n block of the
        curve system's Jacobian ``gx`` (its first n rows are F), which every test is
        handed; kept per point."""
        if last[0] is not gx:
            last[:] = [gx, np.array(gx[:n, :n]), None]
        return last[1]

    def jac_eig(x: np.ndarray, lam: float, gx: np.ndarray) -> np.ndarray:
        """Eigenvalues of the underlying system at (x, lam), computed once per point (the
        stability, Bogdanov-Takens and Hopf tests all ask for them)."""
        jac(x, lam, gx)
        if last[2] is None:
            last[2] = eigvals(last[1])
        return last[2]

    if vehicle:  # scale of the determinant row: its size at the straight, free-rolling state
        w0 = theta[0] / wheel_radius(theta)
        A0 = shared_fast_function(_jacobian_function(base))(
            np.array([0.0, 0.0, w0, w0]), theta)[0].reshape(n, n, order="F")
        d0 = abs(np.linalg.det(A0 if kind == "fold" else bialternate(A0))) or 1.0
    else:
        d0 = 1.0

    def eig(x: np.ndarray, lam: float, gx: np.ndarray) -> np.ndarray:
        return jac_eig(x, lam, gx).copy()

    w_ref: list[np.ndarray] = []
    fold_at: list[Any] = [None, 0.0, 0.0]  # (curve Jacobian, a, e) of the last point

    def orient(w: np.ndarray, a: float) -> float:
        """a = w . F_zz[v, v] is quadratic in v, so only w needs an orientation; it is
        kept continuous along the curve (w . w_previous > 0)."""
        if w_ref and w @ w_ref[0] < 0:
            w, a = -w, -a
        w_ref[:] = [w]
        return a

    def fold_tests(x: np.ndarray, lam: float, gx: np.ndarray) -> list[Any]:
        """The cusp and Bogdanov-Takens tests of a fold-curve point, one compiled call
        per point (:func:`_cusp_function`)."""
        if fold_at[0] is not gx:
            c_z[:] = x[:n]
            c_t[:] = th_of(x, lam)
            cusp.evaluate()
            fold_at[:] = [gx, orient(c_out[1:n + 1].copy(), float(c_out[0])),
                          float(c_out[n + 1])]
        return fold_at

    def cusp_test(x: np.ndarray, lam: float, gx: np.ndarray) -> float:
        if adjugate:
            return fold_tests(x, lam, gx)[1]
        v, w = fold_null_vector(jac(x, lam, gx))
        d2z[:] = x[:n]
        d2t[:] = th_of(x, lam)
        d2v[:] = v
        D2.evaluate()
        return orient(w, float(w @ d2out))

    def bt_fold(x: np.ndarray, lam: float, gx: np.ndarray) -> float:
        """The product of the eigenvalues other than the one nearest zero (from the
        adjugate's trace where the cusp test has it; else from the eigenvalues, as Python
        numbers: a 4-vector costs more in numpy's call overhead than in arithmetic)."""
        if adjugate:
            return fold_tests(x, lam, gx)[2]
        ev = jac_eig(x, lam, gx).tolist()
        k = min(range(len(ev)), key=lambda m: abs(ev[m]))
        prod = 1.0 + 0j
        for m, e in enumerate(ev):
            if m != k:
                prod *= e
        return float(prod.real)

    def bt_hopf(x: np.ndarray, lam: float, gx: np.ndarray) -> float:
        ev = jac_eig(x, lam, gx).tolist()
        i, j = critical_pair(ev)
        return float((ev[i] * ev[j]).real)

    if vehicle:
        def events(x: np.ndarray, lam: float) -> list[float]:
            vy, r, wf, wr, p = x.tolist()
            return [box.vy_max - abs(vy), box.r_max - abs(r), wf - 1e-6, wr - 1e-6, p - lo1,
                    hi1 - p]

        enames = ("left_box", "left_box", "wheel_lock", "wheel_lock", f"{p1}_range",
                  f"{p1}_range")
        znames = ("vy", "r", "wf", "wr", p1)
    else:
        def events(x: np.ndarray, lam: float) -> list[float]:
            p = float(x[n])
            return [p - lo1, hi1 - p]

        enames = (f"{p1}_range", f"{p1}_range")
        znames = tuple(f"z{i}" for i in range(n)) + (p1,)
    tests = ({"cusp": cusp_test, "bogdanov_takens": bt_fold} if kind == "fold"
             else {"bogdanov_takens": bt_hopf})
    return ContinuationProblem(
        G, np.r_[theta, d0],
        z_scale=np.r_[zs, _P_SCALE.get(p1, max(0.1 * abs(theta[k1]), 1e-3))],
        lam_scale=_P_SCALE.get(p2, max(0.1 * abs(theta[k2]), 1e-3)),
        events=events, event_names=enames, param_name=p2, z_names=znames, tests=tests,
        # (fold curves with the adjugate tests need no eigenvalues per point: they are
        # taken for the whole curve at its end)
        eigen_map=None if adjugate else eig, eigen_block=n if adjugate else None)


def trace_curve(kind: str, theta: np.ndarray, z: np.ndarray, p1_value: float, p2_value: float,
                p2_range: tuple[float, float], *, p1: str = "delta", p2: str = "Tb",
                p1_range: tuple[float, float] | None = None, box: SearchBox | None = None,
                settings: ContinuationSettings | None = None, system: ca.Function | None = None,
                names: Sequence[str] | None = None) -> Branch:
    """Follow a fold or Hopf curve both ways from a point on it (``z`` at ``(p1_value,
    p2_value)``) across ``p2_range``. The returned branch's states are ``(vy, r, wf, wr,
    p1)``, its parameter ``p2``; its special points are the curve's codimension-2 points
    (``cusp``, ``bogdanov_takens``), the points where it turns back in ``p2``
    (``turning_point``, located where ``settings.detect`` holds ``fold``, the default)
    and its ends."""
    from .bifurcation import merge_halves

    st = settings or ContinuationSettings(detect=("fold",), h_max=0.2)
    prob = curve_problem(kind, theta, p1, p2, box, p1_range, system=system, names=names)
    x0 = np.r_[z, p1_value]
    fwd = continue_branch(prob, x0, p2_value, p2_range, +1.0, st)
    back = continue_branch(prob, x0, p2_value, p2_range, -1.0, st)
    c = merge_halves(back, fwd)
    # a fold of the curve's own branch is where it turns back in p2: a turning point
    sps = tuple(dataclasses.replace(sp, kind="turning_point") if sp.kind == "fold" else sp
                for sp in c.special_points)
    return dataclasses.replace(c, special_points=sps)
