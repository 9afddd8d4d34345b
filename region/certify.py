"""Interval certificates of equilibria and of their stability (issue 26, first pieces).

Built on :mod:`vehstab.region.interval` (python-flint's ``arb`` balls, outward rounding):

- :func:`certify_equilibrium`: the Krawczyk test on a box ``Z`` in the state, for every
  parameter in a box ``Theta`` (points or intervals: a steering and torque box, say).
  With ``m`` the box's centre, ``Y`` a float inverse of the Jacobian at ``m`` and the
  interval Jacobian ``J(Z, Theta)``,
  ``K = m - Y f(m, Theta) + (I - Y J(Z, Theta)) (Z - m)``; ``K`` inside the interior of
  ``Z`` proves that for every parameter in ``Theta`` the system has exactly one
  equilibrium in ``Z`` (Krawczyk 1969, Moore 1977; the interval Jacobian encloses the
  Clarke Jacobian across the model's kinks, which keeps the mean-value argument sound).
  ``K`` disjoint from ``Z``, or ``f(Z, Theta)`` not holding 0, proves there is none.
- :func:`certify_stable`: the Routh-Hurwitz conditions of the characteristic polynomial
  ``s^4 + a1 s^3 + a2 s^2 + a3 s + a4`` of ``J(Z, Theta)``, each coefficient enclosed over
  the boxes (sums of principal minors): ``a1, a3, a4 > 0``, ``a1 a2 - a3 > 0`` and
  ``a1 a2 a3 - a3^2 - a1^2 a4 > 0`` proven for the whole enclosure prove every Jacobian in
  it Hurwitz, so every equilibrium in ``Z`` for every parameter in ``Theta`` is
  asymptotically stable (where the model is smooth there; a box straddling a kink is
  proven on the hull of both sides, which only makes the test harder to pass).

Together (:func:`certify_box`): every input of the box has exactly one equilibrium in
``Z``, and it is stable. :func:`certify_curve_point` runs the same Krawczyk test on the
augmented fold (or Hopf) system ``(f(z; delta, Tb) = 0, det f_z = 0)`` (Hopf: the
bialternate product's determinant) in ``x = (z, delta)`` at a fixed ``Tb``: a proof that
the box holds exactly one fold (Hopf) point, i.e. one boundary point of that kind. Near a
cusp or a Bogdanov-Takens point the augmented system is singular and the test fails by
construction: those are the exclusion zones. Results are :class:`Certificate` objects with
what was proven.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from .interval import IntervalFunction, ball, is_finite, lower, upper

__all__ = ["Certificate", "certify_equilibrium", "certify_stable", "certify_box",
           "hurwitz_margins", "certify_curve_point", "certify_input_box", "input_box_test",
           "tangent_plane", "float_contraction", "certify_lock"]


@cache
def _fj(fam: str) -> IntervalFunction:
    from .system import system_functions

    return IntervalFunction(system_functions(fam)["FJ"])


@dataclass(frozen=True)
class Certificate:
    """What an interval test proved about a box.

    Attributes
    ----------
    kind : str
        ``"equilibrium"``, ``"stability"`` or ``"stable_equilibrium"``.
    proven : bool
        True only when the property is proven for the whole box.
    claim : str
        What is proven (or, if not, what was tested).
    z_lo, z_hi : ndarray (4,)
        The state box ``(vy [m/s], r [rad/s], wf, wr [rad/s])``.
    theta_lo, theta_hi : ndarray
        The parameter box (``theta`` layout; equal ends for a fixed entry).
    details : dict
        The test's numbers (the Krawczyk image's box, the Routh-Hurwitz margins' lower
        bounds, ``no_zero`` when the box provably holds no equilibrium).
    """

    kind: str
    proven: bool
    claim: str
    z_lo: np.ndarray
    z_hi: np.ndarray
    theta_lo: np.ndarray
    theta_hi: np.ndarray
    details: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "proven": self.proven, "claim": self.claim,
                "z_lo": self.z_lo.tolist(), "z_hi": self.z_hi.tolist(),
                "theta_lo": self.theta_lo.tolist(), "theta_hi": self.theta_hi.tolist(),
                "details": self.details}


def _boxes(z_lo: Any, z_hi: Any, theta_lo: Any, theta_hi: Any | None
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    zl, zh = np.asarray(z_lo, float).ravel(), np.asarray(z_hi, float).ravel()
    tl = np.asarray(theta_lo, float).ravel()
    th = tl.copy() if theta_hi is None else np.asarray(theta_hi, float).ravel()
    if zl.shape != (4,) or zh.shape != (4,) or np.any(zl > zh):
        raise ValueError("z_lo, z_hi must be 4 numbers each with z_lo <= z_hi")
    if tl.shape != th.shape or np.any(tl > th):
        raise ValueError("theta_lo, theta_hi must have one length with theta_lo <= theta_hi")
    return zl, zh, tl, th


def _krawczyk(fj: Any, fjd: Any, lo: np.ndarray, hi: np.ndarray, args: list[Any],
              centre: Any = None) -> tuple[bool, bool, dict[str, Any]]:
    """The Krawczyk test of ``g(x) = 0`` on the box ``[lo, hi]``: ``fj(X, *args) -> (g,
    g_x, ...)`` in balls, ``fjd(m) -> g_x`` in floats at the centre ``m``, ``centre(m)``
    (default ``g`` at the point ``m``) the enclosure of ``g(m)`` over the parameters.
    Returns ``(unique zero proven, no zero proven, details)`` (the parameters' spread
    enters through ``args``)."""
    n = lo.size
    X = [ball(a, b) for a, b in zip(lo, hi, strict=True)]
    gX, JX = fj(X, *args)[:2]
    gX = gX.ravel()
    if any(is_finite(v) and (lower(v) > 0 or upper(v) < 0) for v in gX):
        return False, True, {"no_zero": True, "reason": "g over the box excludes 0"}
    m = 0.5 * (lo + hi)
    gm = fj([ball(v) for v in m], *args)[0].ravel() if centre is None else centre(m)
    try:
        Y = np.linalg.inv(np.asarray(fjd(m), float))
    except np.linalg.LinAlgError:
        return False, False, {"reason": "singular Jacobian at the centre"}
    Yb = np.array([[ball(float(y)) for y in row] for row in Y], dtype=object)
    eye = np.array([[ball(1.0 if i == j else 0.0) for j in range(n)] for i in range(n)],
                   dtype=object)
    D = np.array([X[i] - ball(m[i]) for i in range(n)], dtype=object)
    K = np.array([ball(v) for v in m], dtype=object) - Yb.dot(gm) + (eye - Yb.dot(JX)).dot(D)
    k_lo = np.array([lower(k) for k in K])
    k_hi = np.array([upper(k) for k in K])
    finite = all(is_finite(k) for k in K)
    inside = finite and bool(np.all(k_lo > lo) and np.all(k_hi < hi))
    disjoint = finite and bool(np.any(k_hi < lo) or np.any(k_lo > hi))
    det: dict[str, Any] = {"krawczyk_lo": k_lo.tolist(), "krawczyk_hi": k_hi.tolist()}
    if disjoint:
        det.update(no_zero=True, reason="the Krawczyk image misses the box")
    elif not inside:
        det["reason"] = ("the Krawczyk image is not inside the box" if finite else
                         "an enclosure is unbounded (a division by a ball holding 0)")
    return inside, disjoint, det


@cache
def _curve_fns(kind: str, fam: str) -> tuple[IntervalFunction, Any]:
    import casadi as ca

    from .curves import curve_function
    from .system import theta_index

    G = curve_function(kind, theta_index("delta", fam), theta_index("Tb", fam), fam)
    x = ca.SX.sym("x", 5)
    lam = ca.SX.sym("lam")
    q = ca.SX.sym("q", G.size_in(2)[0])
    g = G(x, lam, q)
    GJ = ca.Function(f"{kind}_gj", [x, lam, q], [ca.densify(g), ca.densify(ca.jacobian(g, x))])
    return IntervalFunction(GJ), GJ


def certify_curve_point(kind: str, x_lo: Any, x_hi: Any, Tb: float, theta: Any
                        ) -> Certificate:
    """Krawczyk on the augmented ``kind`` (``"fold"`` or ``"hopf"``) system in ``x = (vy,
    r, wf, wr, delta)`` at the braking torque ``Tb`` [N m], the other entries of ``theta``
    fixed: proven, the box holds exactly one fold (Hopf) point of the frozen-speed system."""
    from .system import theta_family

    if kind not in ("fold", "hopf"):
        raise ValueError(f"kind must be 'fold' or 'hopf', got {kind!r}")
    lo, hi = np.asarray(x_lo, float).ravel(), np.asarray(x_hi, float).ravel()
    if lo.shape != (5,) or hi.shape != (5,) or np.any(lo > hi):
        raise ValueError("x_lo, x_hi must be 5 numbers each (vy, r, wf, wr, delta), lo <= hi")
    th = np.asarray(theta, float).ravel()
    fi, GJ = _curve_fns(kind, theta_family(th).name)
    q = np.r_[th, 1.0]  # (theta, the test's scale): the scale does not move the zero
    args = [[ball(float(Tb))], [ball(v) for v in q]]

    def fjd(m: np.ndarray) -> np.ndarray:
        return np.asarray(GJ(m, float(Tb), q)[1], float)

    ok, none, det = _krawczyk(fi, fjd, lo, hi, args)
    th_box = th.copy()
    th_box[2] = float(Tb)
    return Certificate(kind, ok, f"exactly one {kind} point of the frozen-speed system in "
                       "the box (vy, r, wf, wr, delta) at this Tb", lo[:4], hi[:4], th_box,
                       th_box, {**det, "delta_lo": float(lo[4]), "delta_hi": float(hi[4])})


def certify_equilibrium(z_lo: Any, z_hi: Any, theta_lo: Any, theta_hi: Any | None = None
                        ) -> Certificate:
    """The Krawczyk test (module docstring) on the state box ``[z_lo, z_hi]`` for every
    ``theta`` in ``[theta_lo, theta_hi]`` (default: the point ``theta_lo``)."""
    from .system import system_functions, theta_family

    zl, zh, tl, th = _boxes(z_lo, z_hi, theta_lo, theta_hi)
    fam = theta_family(tl).name
    fj = _fj(fam)
    T = [ball(a, b) for a, b in zip(tl, th, strict=True)]
    c = 0.5 * (tl + th)

    def centre(m: np.ndarray) -> np.ndarray:
        # f(m, Theta) in the mean-value form in the parameters, f(m, c) + f_theta(m, Theta)
        # (Theta - c), intersected with its direct enclosure (both are enclosures)
        Mb = [ball(v) for v in m]
        fc = fj(Mb, [ball(v) for v in c])[0].ravel()
        fmd, _, Jt = fj(Mb, T)
        dT = np.array([T[k] - ball(c[k]) for k in range(len(T))], dtype=object)
        fmv = fc + Jt.dot(dT)
        return np.array([a.intersection(b) if a.overlaps(b) else a
                         for a, b in zip(fmv, fmd.ravel(), strict=True)], dtype=object)

    def fjd(m: np.ndarray) -> np.ndarray:
        return np.asarray(system_functions(fam)["FJ"](m, c)[1], float)

    ok, _, det = _krawczyk(fj, fjd, zl, zh, [T], centre)
    return Certificate("equilibrium", ok, "exactly one equilibrium in the box for every "
                       "parameter in its box", zl, zh, tl, th, det)


def hurwitz_margins(J: np.ndarray, zero: Any = None) -> list[Any]:
    """Balls of the Routh-Hurwitz quantities ``(a1, a3, a4, a1 a2 - a3,
    a1 a2 a3 - a3^2 - a1^2 a4)`` of the 4 x 4 ball matrix ``J``'s characteristic
    polynomial (all > 0: Hurwitz). ``zero`` is the sums' start (default the ball 0; any
    ring's 0 for symbolic entries)."""
    idx = range(4)

    def minor(rows: tuple[int, ...]) -> Any:  # a principal minor
        return _det(np.array([[J[i, j] for j in rows] for i in rows], dtype=object))

    from itertools import combinations

    z0 = ball(0.0) if zero is None else zero
    s1 = sum((J[i, i] for i in idx), z0)
    s2 = sum((minor(c) for c in combinations(idx, 2)), z0)
    s3 = sum((minor(c) for c in combinations(idx, 3)), z0)
    s4 = minor(tuple(idx))
    a1, a2, a3, a4 = -s1, s2, -s3, s4
    return [a1, a3, a4, a1 * a2 - a3, a1 * a2 * a3 - a3 * a3 - a1 * a1 * a4]


def _det(M: np.ndarray) -> Any:
    """Determinant of a small ball matrix by Laplace expansion along the first row."""
    rows = [list(r) for r in M]
    return _det_rows(rows, list(range(len(rows))))


def _det_rows(rows: list[list[Any]], cols: list[int]) -> Any:
    n = len(cols)
    r = rows[len(rows) - n]
    if n == 1:
        return r[cols[0]]
    if n == 2:
        r2 = rows[len(rows) - 1]
        return r[cols[0]] * r2[cols[1]] - r[cols[1]] * r2[cols[0]]
    total = None
    for k, c in enumerate(cols):
        term = r[c] * _det_rows(rows, cols[:k] + cols[k + 1:])
        total = term if total is None else (total - term if k % 2 else total + term)
    return total


def certify_stable(z_lo: Any, z_hi: Any, theta_lo: Any, theta_hi: Any | None = None
                   ) -> Certificate:
    """The Routh-Hurwitz test (module docstring) of the Jacobian over the boxes."""
    from .system import theta_family

    zl, zh, tl, th = _boxes(z_lo, z_hi, theta_lo, theta_hi)
    Z = [ball(a, b) for a, b in zip(zl, zh, strict=True)]
    T = [ball(a, b) for a, b in zip(tl, th, strict=True)]
    _, JZ, _ = _fj(theta_family(tl).name)(Z, T)
    marg = hurwitz_margins(JZ)
    lows = [lower(v) if is_finite(v) else -np.inf for v in marg]
    ok = all(v > 0 for v in lows)
    return Certificate("stability", ok, "every Jacobian over the boxes is Hurwitz (all "
                       "eigenvalues in the open left half-plane)", zl, zh, tl, th,
                       {"hurwitz_lower_bounds": lows})


def certify_box(z_lo: Any, z_hi: Any, theta_lo: Any, theta_hi: Any | None = None
                ) -> Certificate:
    """Both: for every parameter in the box exactly one equilibrium in the state box, and
    it is stable."""
    e = certify_equilibrium(z_lo, z_hi, theta_lo, theta_hi)
    s = certify_stable(z_lo, z_hi, theta_lo, theta_hi)
    return Certificate("stable_equilibrium", e.proven and s.proven,
                       "exactly one equilibrium in the state box for every parameter in "
                       "its box, and it is asymptotically stable", e.z_lo, e.z_hi,
                       e.theta_lo, e.theta_hi, {"equilibrium": e.details,
                                                "stability": s.details})


# --------------------------------------------------------------------- boxes of inputs
@cache
def _manifold_fns(fam: str) -> tuple[IntervalFunction, IntervalFunction]:
    """The frozen-speed system along its equilibria's tangent plane: with ``q = (d delta,
    d Tb)`` and ``u`` the state's offset from that plane, ``g(q, u) = f(zc + S q + u,
    theta + E q)``. Returns the interval Functions of ``(g, g_u, g_q, d vec(g_u)/dv,
    d vec(g_q)/dq)`` with ``v = (u, q)`` (``g_q`` is needed at ``u = 0`` only: its
    derivatives in ``u`` would cost a fifth more instructions) and of ``(g, g_u, g_q)``
    alone (for the tangent point); inputs ``q, u, zc, S, theta``."""
    import casadi as ca

    from vehstab.models.family import function_suffix

    from .system import system_functions, theta_index

    F = system_functions(fam)["F"]
    n = F.size_in(1)[0]
    E = np.zeros((n, 2))
    E[theta_index("delta", fam), 0] = 1.0
    E[theta_index("Tb", fam), 1] = 1.0
    q, u, zc = ca.SX.sym("q", 2), ca.SX.sym("u", 4), ca.SX.sym("zc", 4)
    S, th = ca.SX.sym("S", 4, 2), ca.SX.sym("theta", n)
    g = F(zc + S @ q + u, th + ca.DM(E) @ q)
    gu, gq = ca.jacobian(g, u), ca.jacobian(g, q)
    v = ca.vertcat(u, q)
    tag = function_suffix(fam)
    M = ca.Function("manifold" + tag, [q, u, zc, S, th],
                    [g, gu, gq, ca.jacobian(ca.vec(gu), v), ca.jacobian(ca.vec(gq), q)])
    P = ca.Function("manifold_point" + tag, [q, u, zc, S, th], [g, gu, gq])
    return IntervalFunction(M), IntervalFunction(P)


def _bmat(A: Any) -> np.ndarray:
    """A float array as an object array of exact point balls."""
    import flint

    A = np.atleast_2d(np.asarray(A, float))
    arb = flint.arb
    out = np.empty(A.size, dtype=object)
    out[:] = [arb(x) for x in A.ravel().tolist()]
    return out.reshape(A.shape)


def _real_basis(A: np.ndarray) -> np.ndarray:
    """Real eigenbasis of ``A`` (a complex pair as its real and imaginary parts), the
    similarity that makes the Hurwitz test of a matrix box near ``A`` nearly diagonal."""
    lam, V = np.linalg.eig(A)
    cols: list[np.ndarray] = []
    used: set[int] = set()
    for k in range(lam.size):
        if k in used:
            continue
        used.add(k)
        if abs(lam[k].imag) > 1e-12 * max(1.0, abs(lam[k])):
            j = min((j for j in range(lam.size) if j not in used),
                    key=lambda j: abs(lam[j] - lam[k].conjugate()))
            used.add(j)
            cols += [V[:, k].real, V[:, k].imag]
        else:
            cols.append(V[:, k].real)
    T = np.column_stack(cols)
    return T if np.linalg.cond(T) < 1e8 else np.eye(A.shape[0])


def _hurwitz_similar(JU: np.ndarray, A: np.ndarray) -> list[Any]:
    """Routh-Hurwitz margins of ``T^-1 J T`` over the ball matrix ``JU``, ``T`` the real
    eigenbasis of the float matrix ``A`` (a similarity keeps the characteristic
    polynomial; ``T^-1`` is enclosed by arb, so the box holds every ``T^-1 J T``)."""
    import flint

    T = _real_basis(A)
    Ti = np.array(flint.arb_mat(T.tolist()).inv().tolist(), dtype=object)
    return hurwitz_margins(Ti.dot(JU).dot(_bmat(T)))


def _isect(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Entrywise intersection of two enclosures of the same quantities."""
    out = np.empty(A.shape, dtype=object)
    for idx in np.ndindex(A.shape):
        a, b = A[idx], B[idx]
        out[idx] = a.intersection(b) if (is_finite(a) and is_finite(b) and a.overlaps(b)) \
            else (a if is_finite(a) else b)
    return out


def input_box_test(zc: Any, S: Any, rho: Any, theta: Any, half_width: Any
                   ) -> dict[str, Any]:
    """The interval test of one box of inputs, for a given tangent-plane parametrisation
    (the proof holds whatever ``zc``, ``S`` and ``rho`` are; they only decide whether it
    succeeds).

    Parameters
    ----------
    zc : array (4,)
        The state at the box's centre (an equilibrium there, in floats) [m/s, rad/s, ...].
    S : array (4, 2)
        Columns: the equilibrium's sensitivity to ``delta`` [per rad] and ``Tb`` [per N m].
    rho : array (4,)
        Half-widths of the offset box ``U`` around the tangent plane (state units).
    theta : array
        The full parameter vector at the box's centre (:func:`theta_vector`).
    half_width : (float, float)
        The box ``Q``: ``delta`` within ``hd`` [rad] and ``Tb`` within ``ht`` [N m] of the
        centre's.

    Returns
    -------
    dict
        ``equilibrium`` (proven: for every input in the box exactly one equilibrium in
        ``zc + S q + U``), ``stable`` (proven: every Jacobian over that set is Hurwitz),
        ``proven`` (both), ``smooth`` (no kink in the box: the second-order form was
        used), ``krawczyk_radius`` (the image's half-widths), ``contraction`` (the row-sum
        norm of ``|I - Y J|``'s magnitude), ``hurwitz_lower_bounds``, ``reason``.
    """
    from .system import theta_family

    zc = np.asarray(zc, float).ravel()
    S = np.asarray(S, float).reshape(4, 2)
    rho = np.asarray(rho, float).ravel()
    th = np.asarray(theta, float).ravel()
    hd, ht = (float(v) for v in half_width)
    if zc.shape != (4,) or rho.shape != (4,) or np.any(rho <= 0) or hd < 0 or ht < 0:
        raise ValueError("zc and rho must be 4 numbers (rho > 0), half_width two >= 0")
    MI, PI = _manifold_fns(theta_family(th).name)
    P = [zc, np.asarray(S.ravel(order="F")), th]  # float points: exact balls
    Q = np.array([ball(-hd, hd), ball(-ht, ht)], dtype=object)
    U = np.array([ball(-r, r) for r in rho], dtype=object)
    # at the tangent point, exactly (point balls): g(0, 0), g_u(0, 0), g_q(0, 0)
    g0, J0, gq0 = PI(np.zeros(2), np.zeros(4), *P)
    g0 = g0.ravel()
    (gN, guN, gqN, H1, H2), smooth = MI.evaluate(list(Q), list(U), *P)
    V = np.r_[U, Q]
    if smooth:
        # second-order: the derivatives' mean values from the tangent point, intersected
        # with the direct enclosures (both hold every value over the box)
        dJ = H1.dot(V).reshape(4, 4, order="F")  # holds J(v) - J(0) over the box
        JU = _isect(J0 + dJ, guN)
        # g_q(0, q) in g_q(0, 0) + d g_q/dq (Q) q: the mean value along q at u = 0
        G = _isect(gq0 + H2.dot(Q).reshape(4, 2, order="F"), gqN)
    else:
        JU, G = guN, gqN
    gQ = g0 + G.dot(Q)
    Jc = np.array([[float(v.mid()) for v in row] for row in J0])
    out: dict[str, Any] = {"equilibrium": False, "stable": False, "proven": False,
                           "smooth": bool(smooth), "reason": ""}
    try:
        Y = np.linalg.inv(Jc)
    except np.linalg.LinAlgError:
        out["reason"] = "singular Jacobian at the centre"
        return out
    eye = _bmat(np.eye(4))
    Yb = _bmat(Y)
    if smooth:
        # a preconditioner affine in q, Y(q) = Y + Y_1 q_1 + Y_2 q_2 with Y_j = -Y J_j Y
        # (J_j = dJ/dq_j, the middle of its enclosure over the box, in floats: any
        # choice is sound), makes I - Y(q) J(q) second order in the box instead of
        # first: its mean value over the box, with dE/du_k = -Y(q) dJ/du_k and
        # dE/dq_j = -Y_j J - Y(q) dJ/dq_j
        Yj = [-Y @ np.array([[float(H1[r + 4 * c, 4 + j].mid()) for c in range(4)]
                             for r in range(4)]) @ Y for j in range(2)]
        Yjb = [_bmat(m) for m in Yj]
        YQ = Yb + Yjb[0] * Q[0] + Yjb[1] * Q[1]
        E = eye - Yb.dot(J0)
        for k in range(6):
            dk = H1[:, k].reshape(4, 4, order="F")
            dE = -YQ.dot(dk) if k < 4 else -Yjb[k - 4].dot(JU) - YQ.dot(dk)
            E = E + dE * V[k]
        C = _isect(E, eye - YQ.dot(JU))
    else:
        YQ = Yb
        C = eye - Yb.dot(JU)
    K = -YQ.dot(gQ) + C.dot(U)
    if not all(is_finite(k) for k in K) or not all(is_finite(c) for c in C.ravel()):
        out["reason"] = "an enclosure is unbounded"
        return out
    kr = np.array([max(-lower(k), upper(k)) for k in K])
    out["krawczyk_radius"] = kr.tolist()
    Cm = np.array([[max(-lower(c), upper(c)) for c in row] for row in C])
    out["contraction"] = float(np.max(Cm.sum(axis=1)))
    out["contraction_matrix"] = Cm.tolist()
    out["equilibrium"] = bool(np.all(kr < rho))
    marg = None
    if smooth:
        # the margins' mean value along the box, h(J(v)) - h(J(0)) in grad h(JU) (J(v) -
        # J(0)), keeps what the entrywise box JU forgets: its entries move together
        hI = _hurwitz_fn()
        h0, _ = hI(list(J0.ravel(order="F")))
        _, gh = hI(list(JU.ravel(order="F")))
        marg = list(h0.ravel() + gh.dot(dJ.ravel(order="F")))
    if marg is None or not all(is_finite(v) and lower(v) > 0 for v in marg):
        # the margins of the whole box JU after a similarity to the centre's eigenbasis
        sim = np.array(_hurwitz_similar(JU, Jc), dtype=object)
        marg = list(sim if marg is None else _isect(sim, np.array(marg, dtype=object)))
    lows = [lower(v) if is_finite(v) else -np.inf for v in marg]
    out["hurwitz_lower_bounds"] = lows
    out["stable"] = bool(all(v > 0 for v in lows))
    out["proven"] = out["equilibrium"] and out["stable"]
    if not out["equilibrium"]:
        out["reason"] = "the Krawczyk image is not inside the offset box"
    elif not out["stable"]:
        out["reason"] = "a Routh-Hurwitz margin is not proven positive"
    return out


@cache
def _hurwitz_fn() -> IntervalFunction:
    """The Routh-Hurwitz quantities of a 4 x 4 matrix and their gradient in its entries
    (column-major), as polynomials (:func:`hurwitz_margins` on symbols)."""
    import casadi as ca

    j = ca.SX.sym("J", 16)
    Jm = np.array([[j[r + 4 * c] for c in range(4)] for r in range(4)], dtype=object)
    h = ca.vertcat(*hurwitz_margins(Jm, zero=0))
    return IntervalFunction(ca.Function("hurwitz_margins", [j], [h, ca.jacobian(h, j)]))


def _points(Z: np.ndarray, T3: np.ndarray, th: np.ndarray, which: int
            ) -> tuple[np.ndarray, ...]:
    """``f`` (and ``f_z``, ``f_(vx, delta, Tb)``) at the columns of ``Z`` with the inputs
    ``T3`` (3 x N: vx, delta, Tb) and ``th``'s vehicle entries, in one mapped call."""
    from ._newton import mapped

    return mapped(which, np.ascontiguousarray(Z, float), np.ascontiguousarray(T3, float),
                  np.ascontiguousarray(th[3:], float))


def tangent_plane(z: Any, theta: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The equilibrium near ``z`` at ``theta`` (Newton, floats), its Jacobian ``f_z`` and
    its sensitivity ``S`` (4 x 2) to ``(delta [rad], Tb [N m])``. ``ValueError`` saying
    why when Newton does not reach an equilibrium (residual > 1e-8)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        from .bifurcation import Z_SCALE
        from .system import theta_family, theta_index

        th = np.asarray(theta, float).ravel()
        fam = theta_family(th).name
        if [theta_index(k, fam) for k in ("vx", "delta", "Tb")] != [0, 1, 2]:
            raise ValueError("theta must start with (vx, delta, Tb)")  # pragma: no cover
        zc = np.asarray(z, float).ravel().copy()
        if zc.shape != (4,) or not np.all(np.isfinite(zc)):
            raise ValueError("the guess z must be 4 finite numbers (vy, r, wf, wr)")
        t3 = th[:3].reshape(3, 1)
        stepped = False  # a last Newton step too small to need a new evaluation
        for _ in range(12):
            f, fz, ft = _points(zc.reshape(4, 1), t3, th, 2)
            Jz = fz.reshape(4, 4, order="F")
            if not (np.all(np.isfinite(Jz)) and np.all(np.isfinite(f))):
                raise ValueError("no finite Jacobian at the Newton iterate")
            if np.max(np.abs(f)) <= 1e-12:
                break
            try:
                dz = np.linalg.solve(Jz, f.ravel())
            except np.linalg.LinAlgError:
                raise ValueError("singular Jacobian at the Newton iterate") from None
            zc = zc - dz
            if np.max(np.abs(dz) / Z_SCALE) < 1e-7:
                # the step's own residual is ~|dz|^2: an equilibrium to 1e-13 or so, and the
                # Jacobian of the last point serves (the tests take any zc and S; these only
                # decide how well they do)
                stepped = True
                break
        r = 0.0 if stepped else float(np.max(np.abs(f)))
        if r > 1e-8:
            raise ValueError(f"Newton did not reach an equilibrium at the centre (residual "
                             f"{r:.3g})")
        Jt = ft.reshape(4, 3, order="F")
        return zc, Jz, -np.linalg.solve(Jz, Jt[:, 1:3])


#: The screen's points: the box's corners and edge midpoints, in units of its half-widths.
_SCREEN = np.array([(a, b) for a in (-1.0, 0.0, 1.0) for b in (-1.0, 0.0, 1.0)
                    if (a, b) != (0.0, 0.0)]).T


def float_contraction(zc: Any, S: Any, theta: Any, half_width: Any
                      ) -> tuple[float, bool, list[float]]:
    """A float forecast of :func:`input_box_test`: the largest spectral radius of ``|I -
    Y(q) f_z(q)|`` over the box's corners and edge midpoints on the tangent plane (``Y(q)``
    the test's preconditioner, affine in the inputs), and whether every one of those
    Jacobians is Hurwitz, and the forecast at the midpoints of the steering edges and of
    the torque edges (which input makes the box too large). Not a proof: a cheap screen
    before one (see :data:`vehstab.region.inner.FORECAST_MAX`)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        th = np.asarray(theta, float).ravel()
        zc, S = np.asarray(zc, float), np.asarray(S, float).reshape(4, 2)
        hd, ht = (float(v) for v in half_width)
        q = _SCREEN * np.array([[hd], [ht]])
        Z = np.c_[zc, zc[:, None] + S @ q]
        T3 = np.repeat(th[:3].reshape(3, 1), q.shape[1] + 1, axis=1)
        T3[1:3, 1:] += q
        _, fz = _points(Z, T3, th, 1)
        J = fz.T.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major per point
        if not np.all(np.isfinite(J)):
            return float("inf"), False, [float("inf"), float("inf")]
        Y = np.linalg.inv(J[0])
        # the test's preconditioner is affine in the inputs, Y(q) = Y - sum_j Y J_j Y q_j
        # (J_j = dJ/dq_j, here by central differences over the box): forecast I - Y(q) J(q)
        pts = [tuple(p) for p in _SCREEN.T]
        J1 = [(J[1 + pts.index((1.0, 0.0))] - J[1 + pts.index((-1.0, 0.0))]) / (2 * hd or 1.0),
              (J[1 + pts.index((0.0, 1.0))] - J[1 + pts.index((0.0, -1.0))]) / (2 * ht or 1.0)]
        YJY = np.array([Y @ J1[j] @ Y for j in range(2)])
        Yq = Y[None] - np.einsum("jab,jk->kab", YJY, q)
        # per point, the spectral radius of |I - Y(q) J(q)|: what decides whether an offset
        # box can contract (row sums mix the states' units; as the forecast they screened
        # out boxes of which about 30 % would have proven)
        rows = np.abs(np.linalg.eigvals(np.abs(np.eye(4) - Yq @ J[1:]))).max(axis=1)
        along = [float(max(rows[pts.index((a, 0.0))] for a in (-1.0, 1.0))),
                 float(max(rows[pts.index((0.0, b))] for b in (-1.0, 1.0)))]
        return float(rows.max()), bool(np.max(np.linalg.eigvals(J[1:]).real) < 0), along


def certify_input_box(z: Any, theta: Any, half_width: Any, *, tries: int = 3,
                      tangent: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                      ) -> Certificate:
    """Prove that every input in a box of ``(delta, Tb)`` has a stable equilibrium.

    The box is ``theta``'s steering within ``hd`` [rad] and braking torque within ``ht``
    [N m] (``half_width = (hd, ht)``), the rest of ``theta`` fixed. ``z`` is a guess of the
    equilibrium at the centre: it is refined by Newton, its sensitivity ``S`` to the two
    inputs spans the tangent plane (:func:`tangent_plane`), and the parametric Krawczyk
    test (:func:`input_box_test`) runs on ``g(q, u) = f(zc + S q + u, theta + q)`` with
    ``u`` in a small box ``U`` (its size found in at most ``tries`` passes). Proven: for
    every input in the box exactly one equilibrium in ``zc + S q + U``, and it is
    asymptotically stable (Routh-Hurwitz over the whole set, after a similarity to the
    centre's eigenbasis). Returns a :class:`Certificate` of kind ``"stable_input_box"``;
    its ``details`` hold ``zc``, ``S`` and ``rho`` (what a check re-runs) and the test's
    numbers. ``tangent``, the result of :func:`tangent_plane` at ``theta`` when the
    caller has it, skips the Newton solve (``z`` is then ignored)."""
    from .bifurcation import Z_SCALE
    from .system import theta_family, theta_index

    th = np.asarray(theta, float).ravel()
    fam = theta_family(th).name
    hd, ht = (float(v) for v in half_width)
    if not (np.isfinite(hd) and np.isfinite(ht) and hd >= 0 and ht >= 0):
        raise ValueError(f"half_width = {half_width!r} must be two numbers >= 0 (steering "
                         "[rad], braking torque [N m])")
    cols = [theta_index("delta", fam), theta_index("Tb", fam)]
    tl, tu = th.copy(), th.copy()
    tl[cols] -= (hd, ht)
    tu[cols] += (hd, ht)
    z0 = np.asarray(z, float).ravel()
    try:
        zc, Jz, S = tangent_plane(z0, th) if tangent is None else tangent
    except ValueError as e:
        return Certificate("stable_input_box", False, _INPUT_CLAIM, z0, z0, tl, tu,
                           {"reason": str(e)})
    if np.max(np.linalg.eigvals(Jz).real) >= 0:
        return Certificate("stable_input_box", False, _INPUT_CLAIM, zc, zc, tl, tu,
                           {"reason": "the equilibrium at the centre is not stable",
                            "zc": zc.tolist(), "S": S.tolist()})
    Y = np.linalg.inv(Jz)
    # the offset's size: the tangent plane's miss at the corners (second order), twelve
    # times (the enclosure of the miss is wider than the miss: at 4x and 8x, half the
    # first tries failed on the paper's car)
    q = np.array([[-hd, -hd, hd, hd], [-ht, ht, -ht, ht]])
    T3 = np.repeat(th[:3].reshape(3, 1), 4, axis=1)
    T3[1:3] += q
    miss = np.abs(Y @ _points(zc[:, None] + S @ q, T3, th, 0)[0]).T
    rho = 12.0 * np.max(miss, axis=0) + 1e-12 * (Z_SCALE + np.abs(zc))
    res: dict[str, Any] = {}
    tested = rho
    for _ in range(max(int(tries), 1)):
        res = input_box_test(zc, S, rho, th, (hd, ht))
        tested = rho
        if res["proven"] or res["equilibrium"] or "krawczyk_radius" not in res:
            break  # proven, or a larger U will not help (stability failed)
        # K <= a + |C| rho with a the part that does not scale with U: an offset box
        # with |C| rho < rho exists exactly when the spectral radius of |C| is below 1
        # (Perron-Frobenius; its row sums mix the states' units and say nothing alone)
        Cm = np.asarray(res["contraction_matrix"])
        if not _spectral_radius(Cm) < _RETRY_CONTRACTION:
            break
        # the smallest U the same enclosures would prove, with a margin: smaller than this
        # one in a state whose image had room to spare (a U that only grows widens the
        # enclosures with it, and the retries diverged), else grown from the image
        kr = np.asarray(res["krawczyk_radius"])
        a = np.maximum(kr - Cm @ rho, 0.0)
        try:
            need = np.linalg.solve(np.eye(4) - 1.25 * Cm, 1.25 * a)
        except np.linalg.LinAlgError:
            need = np.full(4, -1.0)
        rho = need if np.all(need > 0) else np.maximum(1.5 * kr, 2.0 * rho)
    rho = tested  # the offset box of the last test (not the next one it would have tried)
    U_lo = zc - np.abs(S) @ [hd, ht] - rho
    U_hi = zc + np.abs(S) @ [hd, ht] + rho
    return Certificate("stable_input_box", bool(res.get("proven")), _INPUT_CLAIM, U_lo,
                       U_hi, tl, tu, {**res, "zc": zc.tolist(), "S": S.tolist(),
                                      "rho": rho.tolist(), "half_width": [hd, ht]})


#: A failed Krawczyk test is retried with another offset box only where the spectral
#: radius of its contraction matrix ``|C|`` is below this (at 1 or above no offset box can
#: prove it with the same enclosures).
_RETRY_CONTRACTION = 1.0


def _spectral_radius(C: np.ndarray) -> float:
    """The spectral radius of a nonnegative matrix (its Perron root), inf if not finite."""
    if not np.all(np.isfinite(C)):
        return float("inf")
    return float(np.max(np.abs(np.linalg.eigvals(C))))

_INPUT_CLAIM = ("for every steering and braking torque in the box exactly one equilibrium "
                "in zc + S q + U, and it is asymptotically stable")


# ------------------------------------------------------------------------- wheel lock
@cache
def _lock_fns(fam: str) -> tuple[IntervalFunction, Any]:
    """The family's lock margins (:attr:`~vehstab.models.family.ModelFamily.lock_margins`)
    and their derivative in ``Tb``, as a Function of the full ``theta``."""
    import casadi as ca

    from vehstab.models.family import family, function_suffix

    from .system import theta_index, theta_names

    names = theta_names(fam)
    th = ca.SX.sym("theta", len(names))
    p = {n: th[i] for i, n in enumerate(names)}
    m = ca.vertcat(*family(fam).lock_margins(p, th[theta_index("Tb", fam)]))
    fn = ca.Function("lock_margins" + function_suffix(fam), [th],
                     [m, ca.jacobian(m, th[theta_index("Tb", fam)])])
    return IntervalFunction(fn), fn


def certify_lock(kind: str, theta: Any, tb_lo: float, tb_hi: float, wheel: int
                 ) -> Certificate:
    """Interval certificates of straight-braking wheel lock on ``[tb_lo, tb_hi]`` [N m]
    (the rest of ``theta`` fixed), for ``wheel`` 0 (front) or 1 (rear).

    ``kind="lock_point"``: the wheel's lock margin (its tyre's most, ``R_e`` times its peak
    longitudinal force, less its share of ``Tb``) is positive at ``tb_lo``, negative at
    ``tb_hi`` and decreasing over the box: exactly one lock torque lies in it.
    ``kind="locked"``: the margin is negative over the whole box: the wheel's brake
    torque exceeds all its tyre can return, so it has no rolling steady state (the bound
    on the force is the model's own, e.g. ``|F_x| <= mu D_x`` for the paper's tyre)."""
    from .system import theta_family, theta_index

    if kind not in ("lock_point", "locked"):
        raise ValueError(f"kind must be 'lock_point' or 'locked', got {kind!r}")
    if wheel not in (0, 1):
        raise ValueError(f"wheel must be 0 (front) or 1 (rear), got {wheel!r}")
    if not (np.isfinite(tb_lo) and np.isfinite(tb_hi) and tb_lo < tb_hi):
        raise ValueError(f"need tb_lo < tb_hi, got [{tb_lo!r}, {tb_hi!r}]")
    th = np.asarray(theta, float).ravel()
    fam = theta_family(th).name
    it = theta_index("Tb", fam)
    fi, _ = _lock_fns(fam)
    tl, tu = th.copy(), th.copy()
    tl[it], tu[it] = tb_lo, tb_hi

    def at(tb: Any) -> tuple[Any, Any]:
        T = [ball(v) for v in th]
        T[it] = tb
        m, dm = fi(T)
        return m.ravel()[wheel], dm.ravel()[wheel]

    box_m, box_dm = at(ball(tb_lo, tb_hi))
    if kind == "locked":
        ok = is_finite(box_m) and upper(box_m) < 0
        det = {"margin_hi": upper(box_m) if is_finite(box_m) else float("inf")}
        claim = ("the wheel's brake share exceeds what its tyre can return at every Tb in "
                 "the box: no rolling steady state")
    else:
        m_lo, _ = at(ball(tb_lo))
        m_hi, _ = at(ball(tb_hi))
        ok = all(is_finite(v) for v in (m_lo, m_hi, box_dm)) and lower(m_lo) > 0 and \
            upper(m_hi) < 0 and upper(box_dm) < 0
        det = {"margin_at_lo": lower(m_lo), "margin_at_hi": upper(m_hi),
               "slope_hi": upper(box_dm)}
        claim = "exactly one lock torque of the wheel in the box"
    det["wheel"] = "front" if wheel == 0 else "rear"
    return Certificate(kind, bool(ok), claim, np.full(4, np.nan), np.full(4, np.nan), tl,
                       tu, det)


#: Half-widths [N m] tried for a lock point's box, relative to its torque: the first that
#: proves.
LOCK_WIDTHS = (1e-9, 1e-7, 1e-5, 1e-3)


def _lock_boxes(region: Any, vehicle: Any) -> list[dict[str, Any]]:
    """The certificates of the region's straight-running wheel-lock stretches: the lock
    point where one begins (inside the torque range) and the locked torques above it."""
    from .system import theta_vector

    vx = float(region.vx)
    th = theta_vector(vx, 0.0, 0.0, vehicle)
    lt = np.asarray(vehicle.lock_torques, float)
    lo_range = region.settings.tb_range[0]
    out = []
    for sg in region.segments:
        if sg.kind != "wheel_lock" or "straight" not in str(getattr(sg, "source", "")):
            continue
        wheel = int(np.argmin(np.abs(lt - sg.tb_lo)))
        start = float(sg.tb_lo)
        got = None
        if start > lo_range:
            for w in LOCK_WIDTHS:
                h = w * max(start, 1.0)
                c = certify_lock("lock_point", th, start - h, start + h, wheel)
                if c.proven:
                    got = h
                    break
            h = got if got is not None else LOCK_WIDTHS[-1] * max(start, 1.0)
            out.append({"kind": "lock_point", "wheel": wheel, "tb_lo": start - h,
                        "tb_hi": start + h, "Tb": start, "proven": got is not None,
                        "claim": "exactly one lock torque of the wheel in the box"})
            start = start + h
        if start < sg.tb_hi:
            c = certify_lock("locked", th, start, float(sg.tb_hi), wheel)
            out.append({"kind": "locked", "wheel": wheel, "tb_lo": start,
                        "tb_hi": float(sg.tb_hi), "Tb": 0.5 * (start + float(sg.tb_hi)),
                        "proven": c.proven, "claim": c.claim})
    return out


# ----------------------------------------------------------------------------- the boundary
#: Half-widths tried for a boundary point's box, in units of the states' and the steering's
#: scales (vy 1 m/s, r 0.1 rad/s, wheels 10 rad/s, delta 0.01 rad): the first that proves.
BOX_WIDTHS = (1e-6, 1e-8, 1e-10)
_X_SCALE = np.array([1.0, 0.1, 10.0, 10.0, 0.01])
_SCHEMA = "vehstab.certificate/1"


def model_hash(theta: Any) -> str:
    """SHA-256 of what a certificate is about: the frozen-speed system's CasADi Function and
    the lock margins' (their serialisations), the full parameter vector ``theta`` and
    CasADi's version."""
    import hashlib

    import casadi as ca

    from .system import system_functions, theta_family

    th = np.asarray(theta, float).ravel()
    fam = theta_family(th).name
    blob = "|".join([_SCHEMA, fam, ca.__version__, system_functions(fam)["F"].serialize(),
                     _lock_fns(fam)[1].serialize(), ",".join(repr(float(v)) for v in th)])
    return hashlib.sha256(blob.encode()).hexdigest()


def certify_boundary(region: Any, vehicle: Any = None, *, stride: int = 1
                     ) -> dict[str, Any]:
    """Certify the fold and Hopf points of ``region``'s boundary on its traced curves
    (every ``stride``-th point of a curve where it is the region's boundary, within 1e-6
    rad of ``delta_max``): each in the smallest box of
    :data:`BOX_WIDTHS` that proves it the one point of its kind; a point none proves is
    listed as failed, with its distance to the curve's nearest cusp or Bogdanov-Takens
    point (where the augmented system is singular); ``exclusion_zones`` lists each such
    point with the radius that holds its curve's unproven points (in the plane of
    ``Tb / 100 N m`` and ``delta / 0.01 rad``; 0 when every point near it was proven).
    Where the boundary is straight running's wheel lock, its lock point and the locked torques
    above it (:func:`certify_lock`, boxes of kind ``lock_point`` and ``locked``); a fold
    point left unproven at a proven lock point (where the wheel-lock fold curve meets
    straight running) names that box in ``covered_by`` (counted in ``covered``). Returns
    the certificate as plain data (:func:`check_certificate` re-proves it)."""
    from vehstab.models.family import vehicle_arg

    from . import interval
    from .system import theta_vector

    vehicle = vehicle_arg(vehicle)
    vx = float(region.vx)
    boxes = []
    zones: list[dict[str, Any]] = []
    for ci, c in enumerate(region.curves):
        kind = "hopf" if c.kind == "hopf" else "fold"
        codim2 = [(float(sp.value), float(sp.z[4])) for sp in c.special_points
                  if sp.kind in ("cusp", "bogdanov_takens")]
        zones += [{"curve": ci, "kind": sp.kind, "Tb": float(sp.value),
                   "delta": float(sp.z[4]), "radius": 0.0, "unproven": 0}
                  for sp in c.special_points if sp.kind in ("cusp", "bogdanov_takens")]
        # the curve's points on the region's own boundary (a traced curve goes on past it,
        # where it bounds the stability of other equilibria)
        dm = np.asarray(region.delta_max(c.Tb), float)
        on = np.asarray(c.on_boundary, bool) & (np.abs(np.abs(c.delta) - dm) <= 1e-6)
        idx = np.flatnonzero(on)[::max(int(stride), 1)]
        for i in idx:
            tb, d = float(c.Tb[i]), float(c.delta[i])
            x = np.r_[c.z[i], d]
            th = theta_vector(vx, d, tb, vehicle)
            got = None
            for w in BOX_WIDTHS:
                cert = certify_curve_point(kind, x - w * _X_SCALE, x + w * _X_SCALE, tb, th)
                if cert.proven:
                    got = (w, cert)
                    break
            near = min((np.hypot((tb - a) / 100.0, (d - b) / 0.01) for a, b in codim2),
                       default=float("inf"))
            boxes.append({"curve": ci, "kind": kind, "Tb": tb,
                          "x_lo": (x - (got[0] if got else BOX_WIDTHS[0]) * _X_SCALE).tolist(),
                          "x_hi": (x + (got[0] if got else BOX_WIDTHS[0]) * _X_SCALE).tolist(),
                          "proven": got is not None,
                          "claim": f"exactly one {kind} point in the box at this Tb",
                          "codim2_distance": float(near)})
    # the exclusion zones: around each cusp and Bogdanov-Takens point, the unproven
    # boundary points nearest it (their largest distance, in the scaled plane of Tb / 100
    # N m and delta / 0.01 rad)
    for b in boxes:
        if b["proven"] or not np.isfinite(b["codim2_distance"]):
            continue
        own = [z for z in zones if z["curve"] == b["curve"]]
        if own:
            z = min(own, key=lambda z: abs(np.hypot((b["Tb"] - z["Tb"]) / 100.0, (
                0.5 * (b["x_lo"][4] + b["x_hi"][4]) - z["delta"]) / 0.01) -
                b["codim2_distance"]))
            z["radius"] = max(z["radius"], b["codim2_distance"])
            z["unproven"] += 1
    locks = _lock_boxes(region, vehicle)
    for b in boxes:  # a fold point at a proven lock point: the same boundary point
        for k, lb in enumerate(locks):
            if not b["proven"] and lb["kind"] == "lock_point" and lb["proven"] and \
                    lb["tb_lo"] - 1e-6 <= b["Tb"] <= lb["tb_hi"] + 1e-6 and \
                    abs(0.5 * (b["x_lo"][4] + b["x_hi"][4])) <= 1e-6:
                b["covered_by"] = len(boxes) + k
    boxes += locks
    th0 = theta_vector(vx, 0.0, 0.0, vehicle)
    n_ok = sum(b["proven"] for b in boxes)
    return {"schema": _SCHEMA, "vx": vx, "vehicle": vehicle.to_dict(),
            "model_hash": model_hash(th0), "library": "python-flint",
            "library_version": interval.flint_version(), "boxes": boxes,
            "exclusion_zones": zones, "proven": n_ok, "failed": len(boxes) - n_ok,
            "covered": sum("covered_by" in b for b in boxes)}


def check_certificate(cert: dict[str, Any], executor: Any = None, workers: int = 1
                      ) -> dict[str, Any]:
    """Re-check a certificate from scratch: rebuild the model from the vehicle it names,
    compare the model hash, and re-prove every box it claims proven, the boundary points'
    and the inner region's (trusting nothing in the file but the boxes themselves; the
    inner boxes' parametrisations only decide whether a proof succeeds, never what it
    proves). ``executor`` and ``workers`` share the inner boxes out
    (:func:`~vehstab.region.inner.check_inner`). Returns ``{"ok", "hash_ok",
    "reproven", "failed": [indices], "inner_reproven", "inner_failed": [indices],
    "message"}``."""
    from vehstab.models.family import vehicle_from_dict

    from .system import theta_vector

    if cert.get("schema") != _SCHEMA:
        raise ValueError(f"not a vehstab certificate (schema {cert.get('schema')!r})")
    vehicle = vehicle_from_dict(cert["vehicle"])
    vx = float(cert["vx"])
    th0 = theta_vector(vx, 0.0, 0.0, vehicle)
    hash_ok = model_hash(th0) == cert["model_hash"]
    failed, n = [], 0
    for k, b in enumerate(cert["boxes"]):
        if not b.get("proven"):
            continue
        n += 1
        if b["kind"] in ("lock_point", "locked"):
            if not certify_lock(b["kind"], th0, float(b["tb_lo"]), float(b["tb_hi"]),
                                int(b["wheel"])).proven:
                failed.append(k)
            continue
        lo, hi = np.asarray(b["x_lo"], float), np.asarray(b["x_hi"], float)
        d = 0.5 * (lo[4] + hi[4])
        th = theta_vector(vx, d, float(b["Tb"]), vehicle)
        if not certify_curve_point(b["kind"], lo, hi, float(b["Tb"]), th).proven:
            failed.append(k)
    inner_ok, inner_n, inner_failed = True, 0, []
    if cert.get("inner") is not None:
        from .inner import InnerCover, check_inner

        cover = InnerCover.from_dict(cert["inner"])
        if float(cover.vx) != vx:
            raise ValueError(f"the inner cover is at {cover.vx} m/s, the certificate at {vx}")
        r = check_inner(cover, vehicle, executor=executor, workers=workers)
        inner_ok, inner_n, inner_failed = r["ok"], r["reproven"], r["failed"]
    ok = hash_ok and not failed and inner_ok
    n_inner = inner_n + len(inner_failed)
    msg = ("every box re-proven" if ok else
           "the model or its parameters differ from the certificate's" if not hash_ok else
           f"{len(failed)} of {n} boundary boxes and {len(inner_failed)} of {n_inner} inner "
           "boxes not re-proven")
    return {"ok": ok, "hash_ok": hash_ok, "reproven": n - len(failed), "failed": failed,
            "inner_reproven": inner_n, "inner_failed": inner_failed, "message": msg}
