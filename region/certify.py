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
           "hurwitz_margins", "certify_curve_point"]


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


def hurwitz_margins(J: np.ndarray) -> list[Any]:
    """Balls of the Routh-Hurwitz quantities ``(a1, a3, a4, a1 a2 - a3,
    a1 a2 a3 - a3^2 - a1^2 a4)`` of the 4 x 4 ball matrix ``J``'s characteristic
    polynomial (all > 0: Hurwitz)."""
    idx = range(4)

    def minor(rows: tuple[int, ...]) -> Any:  # a principal minor
        return _det(np.array([[J[i, j] for j in rows] for i in rows], dtype=object))

    from itertools import combinations

    s1 = sum((J[i, i] for i in idx), ball(0.0))
    s2 = sum((minor(c) for c in combinations(idx, 2)), ball(0.0))
    s3 = sum((minor(c) for c in combinations(idx, 3)), ball(0.0))
    s4 = minor(tuple(idx))
    a1, a2, a3, a4 = -s1, s2, -s3, s4
    return [a1, a3, a4, a1 * a2 - a3, a1 * a2 * a3 - a3 * a3 - a1 * a1 * a4]


def _det(M: np.ndarray) -> Any:
    n = M.shape[0]
    if n == 1:
        return M[0, 0]
    if n == 2:
        return M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    total = ball(0.0)
    for k in range(n):
        sub = np.delete(np.delete(M, 0, axis=0), k, axis=1)
        total = total + ((-1) ** k) * M[0, k] * _det(sub)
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


# ----------------------------------------------------------------------------- the boundary
#: Half-widths tried for a boundary point's box, in units of the states' and the steering's
#: scales (vy 1 m/s, r 0.1 rad/s, wheels 10 rad/s, delta 0.01 rad): the first that proves.
BOX_WIDTHS = (1e-6, 1e-8, 1e-10)
_X_SCALE = np.array([1.0, 0.1, 10.0, 10.0, 0.01])
_SCHEMA = "vehstab.certificate/1"


def model_hash(theta: Any) -> str:
    """SHA-256 of what a certificate is about: the frozen-speed system's CasADi Function (its
    serialisation), the full parameter vector ``theta`` and CasADi's version."""
    import hashlib

    import casadi as ca

    from .system import system_functions, theta_family

    th = np.asarray(theta, float).ravel()
    fam = theta_family(th).name
    blob = "|".join([_SCHEMA, fam, ca.__version__, system_functions(fam)["F"].serialize(),
                     ",".join(repr(float(v)) for v in th)])
    return hashlib.sha256(blob.encode()).hexdigest()


def certify_boundary(region: Any, vehicle: Any = None, *, stride: int = 1
                     ) -> dict[str, Any]:
    """Certify the fold and Hopf points of ``region``'s boundary on its traced curves
    (every ``stride``-th point of a curve where it is the region's boundary, within 1e-6
    rad of ``delta_max``): each in the smallest box of
    :data:`BOX_WIDTHS` that proves it the one point of its kind; a point none proves is
    listed as failed, with its distance to the curve's nearest cusp or Bogdanov-Takens
    point (where the augmented system is singular: the exclusion zones). Returns the
    certificate as plain data (:func:`check_certificate` re-proves it)."""
    from vehstab.models.family import vehicle_arg

    from . import interval
    from .system import theta_vector

    vehicle = vehicle_arg(vehicle)
    vx = float(region.vx)
    boxes = []
    for ci, c in enumerate(region.curves):
        kind = "hopf" if c.kind == "hopf" else "fold"
        codim2 = [(float(sp.value), float(sp.z[4])) for sp in c.special_points
                  if sp.kind in ("cusp", "bogdanov_takens")]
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
    th0 = theta_vector(vx, 0.0, 0.0, vehicle)
    n_ok = sum(b["proven"] for b in boxes)
    return {"schema": _SCHEMA, "vx": vx, "vehicle": vehicle.to_dict(),
            "model_hash": model_hash(th0), "library": "python-flint",
            "library_version": interval.flint_version(), "boxes": boxes,
            "proven": n_ok, "failed": len(boxes) - n_ok}


def check_certificate(cert: dict[str, Any]) -> dict[str, Any]:
    """Re-check a certificate from scratch: rebuild the model from the vehicle it names,
    compare the model hash, and re-prove every box it claims proven (trusting nothing in
    the file but the boxes themselves). Returns ``{"ok", "hash_ok", "reproven",
    "failed": [indices], "message"}``."""
    from vehstab.models.family import vehicle_from_dict

    from .system import theta_vector

    if cert.get("schema") != _SCHEMA:
        raise ValueError(f"not a vehstab certificate (schema {cert.get('schema')!r})")
    vehicle = vehicle_from_dict(cert["vehicle"])
    vx = float(cert["vx"])
    hash_ok = model_hash(theta_vector(vx, 0.0, 0.0, vehicle)) == cert["model_hash"]
    failed, n = [], 0
    for k, b in enumerate(cert["boxes"]):
        if not b.get("proven"):
            continue
        n += 1
        lo, hi = np.asarray(b["x_lo"], float), np.asarray(b["x_hi"], float)
        d = 0.5 * (lo[4] + hi[4])
        th = theta_vector(vx, d, float(b["Tb"]), vehicle)
        if not certify_curve_point(b["kind"], lo, hi, float(b["Tb"]), th).proven:
            failed.append(k)
    ok = hash_ok and not failed
    msg = ("every box re-proven" if ok else
           "the model or its parameters differ from the certificate's" if not hash_ok else
           f"{len(failed)} of {n} boxes not re-proven")
    return {"ok": ok, "hash_ok": hash_ok, "reproven": n - len(failed), "failed": failed,
            "message": msg}
