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

from functools import lru_cache

import casadi as ca
import numpy as np

from .continuation import Branch, ContinuationProblem, ContinuationSettings, continue_branch
from .equilibria import SearchBox
from .system import THETA_NAMES, FastSystem, system_functions, theta_index

__all__ = ["bialternate", "curve_problem", "trace_curve", "fold_null_vector", "CURVE_KINDS"]

CURVE_KINDS = ("fold", "hopf")
_Z_SCALE = np.array([1.0, 0.1, 10.0, 10.0])
_P_SCALE = {"delta": 0.01, "Tb": 100.0, "vx": 5.0, "mu": 0.1, "beta": 0.1}


def bialternate(A: ca.SX | np.ndarray) -> ca.SX | np.ndarray:
    """The bialternate product ``2 A (.) I`` (n(n-1)/2 square) of an n x n matrix.

    Its eigenvalues are ``l_i + l_j`` (i < j) for the eigenvalues ``l`` of ``A``, so its
    determinant vanishes at Hopf points and neutral saddles.
    """
    n = A.shape[0]
    pairs = [(p, q) for p in range(1, n) for q in range(p)]
    m = len(pairs)
    sym = isinstance(A, (ca.SX, ca.MX))
    B = ca.SX.zeros(m, m) if sym else np.zeros((m, m))
    for i, (p, q) in enumerate(pairs):
        for j, (r, s) in enumerate(pairs):
            if r == q:
                val = -A[p, s]
            elif r != p and s == q:
                val = A[p, r]
            elif r == p and s == q:
                val = A[p, p] + A[q, q]
            elif r == p and s != q:
                val = A[q, s]
            elif s == p:
                val = -A[q, r]
            else:
                continue
            B[i, j] = val
    return B


@lru_cache(maxsize=32)
def _curve_function(kind: str, k1: int, k2: int) -> ca.Function:
    F = system_functions()["F"]
    z = ca.SX.sym("z", 4)
    x = ca.SX.sym("x", 5)  # (z, p1)
    lam = ca.SX.sym("lam")
    q = ca.SX.sym("q", len(THETA_NAMES))
    scale = ca.SX.sym("scale")
    th = ca.vertcat(*[x[4] if i == k1 else lam if i == k2 else q[i]
                      for i in range(len(THETA_NAMES))])
    f = F(x[:4], th)
    fz = ca.jacobian(f, x[:4])
    test = ca.det(fz) if kind == "fold" else ca.det(bialternate(fz))
    del z
    g = ca.vertcat(f, test / scale)
    return ca.Function(f"{kind}_curve", [x, lam, ca.vertcat(q, scale)], [g])


def fold_null_vector(fz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right and left null vectors of a (nearly) singular Jacobian (unit, by SVD)."""
    u, _, vt = np.linalg.svd(fz)
    return vt[-1], u[:, -1]


def curve_problem(kind: str, theta: np.ndarray, p1: str = "delta", p2: str = "Tb",
                  box: SearchBox | None = None, p1_range: tuple[float, float] | None = None
                  ) -> ContinuationProblem:
    """The fold or Hopf curve of the equivalent system in ``(p1, p2)`` as a continuation
    problem: unknowns ``(vy, r, wf, wr, p1)``, parameter ``p2``, other entries of ``theta``
    fixed. Events end the curve where it leaves the box, a wheel locks, or ``p1`` leaves
    ``p1_range``."""
    if kind not in CURVE_KINDS:
        raise ValueError(f"kind must be one of {CURVE_KINDS}, got {kind!r}")
    k1, k2 = theta_index(p1), theta_index(p2)
    if k1 == k2:
        raise ValueError("p1 and p2 must differ")
    box = box or SearchBox()
    theta = np.asarray(theta, float)
    fast = FastSystem()
    lo1, hi1 = p1_range if p1_range is not None else (-np.inf, np.inf)

    def th_of(x: np.ndarray, lam: float) -> np.ndarray:
        t = theta.copy()
        t[k1] = x[4]
        t[k2] = lam
        return t

    def jac(x: np.ndarray, lam: float) -> np.ndarray:
        return fast.fj(x[:4], th_of(x, lam))[1]

    # scale of the determinant row: its size at the straight, free-rolling state
    t0 = theta.copy()
    w0 = t0[0] / t0[THETA_NAMES.index("Re")]
    A0 = fast.fj(np.array([0.0, 0.0, w0, w0]), t0)[1]
    d0 = abs(np.linalg.det(A0 if kind == "fold" else bialternate(A0))) or 1.0

    def eig(x: np.ndarray, lam: float, _fz: np.ndarray) -> np.ndarray:
        return np.linalg.eigvals(jac(x, lam))

    w_ref: list[np.ndarray] = []

    def cusp_test(x: np.ndarray, lam: float, _fz: np.ndarray) -> float:
        """a = w . F_zz[v, v]: quadratic in v, so only w needs an orientation; it is kept
        continuous along the curve (w . w_previous > 0)."""
        th = th_of(x, lam)
        A = fast.fj(x[:4], th)[1]
        v, w = fold_null_vector(A)
        if w_ref and w @ w_ref[0] < 0:
            w = -w
        w_ref[:] = [w]
        h = 1e-5
        dA = (fast.fj(x[:4] + h * v, th)[1] - fast.fj(x[:4] - h * v, th)[1]) / (2 * h)
        return float(w @ dA @ v)

    def bt_fold(x: np.ndarray, lam: float, _fz: np.ndarray) -> float:
        ev = np.linalg.eigvals(jac(x, lam))
        rest = np.delete(ev, np.argmin(np.abs(ev)))
        return float(np.prod(rest).real)

    def bt_hopf(x: np.ndarray, lam: float, _fz: np.ndarray) -> float:
        ev = np.linalg.eigvals(jac(x, lam))
        n = ev.size
        i, j = min(((a, b) for a in range(n) for b in range(a + 1, n)),
                   key=lambda ab: abs(ev[ab[0]] + ev[ab[1]]))
        return float((ev[i] * ev[j]).real)

    def events(x: np.ndarray, lam: float) -> np.ndarray:
        return np.array([box.vy_max - abs(x[0]), box.r_max - abs(x[1]), x[2] - 1e-6,
                         x[3] - 1e-6, x[4] - lo1, hi1 - x[4]])

    tests = ({"cusp": cusp_test, "bogdanov_takens": bt_fold} if kind == "fold"
             else {"bogdanov_takens": bt_hopf})
    return ContinuationProblem(
        _curve_function(kind, k1, k2), np.r_[theta, d0],
        z_scale=np.r_[_Z_SCALE, _P_SCALE.get(p1, max(0.1 * abs(theta[k1]), 1e-3))],
        lam_scale=_P_SCALE.get(p2, max(0.1 * abs(theta[k2]), 1e-3)),
        events=events,
        event_names=("left_box", "left_box", "wheel_lock", "wheel_lock", f"{p1}_range",
                     f"{p1}_range"),
        param_name=p2, z_names=("vy", "r", "wf", "wr", p1), tests=tests, eigen_map=eig)


def trace_curve(kind: str, theta: np.ndarray, z: np.ndarray, p1_value: float, p2_value: float,
                p2_range: tuple[float, float], *, p1: str = "delta", p2: str = "Tb",
                p1_range: tuple[float, float] | None = None, box: SearchBox | None = None,
                settings: ContinuationSettings | None = None) -> Branch:
    """Follow a fold or Hopf curve both ways from a point on it (``z`` at ``(p1_value,
    p2_value)``) across ``p2_range``. The returned branch's states are ``(vy, r, wf, wr,
    p1)``, its parameter ``p2``; its special points are the curve's codimension-2 points
    (``cusp``, ``bogdanov_takens``) and its ends."""
    from .bifurcation import merge_halves

    st = settings or ContinuationSettings(detect=(), h_max=0.2)
    prob = curve_problem(kind, theta, p1, p2, box, p1_range)
    x0 = np.r_[z, p1_value]
    fwd = continue_branch(prob, x0, p2_value, p2_range, +1.0, st)
    back = continue_branch(prob, x0, p2_value, p2_range, -1.0, st)
    return merge_halves(back, fwd)
