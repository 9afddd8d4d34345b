"""The boundary of the connected stability region as segments, each with one source.

``delta_max(Tb)`` of the connected region is, by definition, the first loss of stability
along delta of the branch connected to straight running (:func:`~vehstab.region.first_loss`).
Traced fold and Hopf curves give it exactly, but only where the first loss really lies on
them; between two kinds of boundary (a fold curve ending in a Bogdanov-Takens point, a
Hopf curve taking over, a wheel-lock fold, straight running itself turning unstable) the
boundary jumps or kinks, and interpolating across such a switch is wrong. So the boundary
is built as *segments*:

1. **Probes**: first-loss scans at the region's sampled torques, on a grid no coarser than
   :data:`PROBE_SPACING` up to the torque at which no wheel can roll any more
   (:attr:`~vehstab.models.Vehicle.rolling_torque_limit`; above it straight running locks a
   wheel), and just inside
   both ends of every traced piece (a piece narrower than the grid still gets a probe).
2. **Curves**: every bounded probe that lies on no traced curve seeds a fold (or Hopf)
   curve over the whole Tb range, and every Bogdanov-Takens point seeds the Hopf curve
   through it; the stretches of a curve where crossing it loses stability (every other
   eigenvalue in the open left half plane) and Tb is monotone are its *pieces*.
3. **Labels**: a probe lies on a piece when the piece, corrected by Newton at the probe's
   Tb, gives its first-loss delta to :data:`MATCH_TOL`; otherwise it is "no bound up to the
   delta limit", "straight running unstable" (delta_max = 0), or "scans only".
4. **Switches**: between neighbouring probes of different labels the switch is located by
   bisection with first-loss scans to :data:`SWITCH_TOL`; a third label met on the way
   becomes a probe of its own.
5. **Segments**: between switches the boundary has one source. On a piece it is a monotone
   cubic through exact points of the curve (Newton at fixed Tb), refined until the cubic
   is within :data:`REFINE_TOL` of the curve at every midpoint; "no bound" is the delta
   limit with kind ``delta_limit``; "scans only" is linear between the scans and is
   reported in the region's notes (it is not exact).

The result therefore does not depend on the sampling beyond what the sampling resolves:
any ``n_tb >= 2`` and any ``tb_range`` give the same segments where they overlap.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .continuation import Branch, ContinuationProblem, solve_at_fixed
from .curves import curve_problem

__all__ = ["BoundarySegment", "PROBE_SPACING", "SWITCH_TOL",
           "MATCH_TOL", "REFINE_TOL"]

#: Largest Tb step [N m] between probes.
PROBE_SPACING = 50.0
#: Width [N m] to which a switch between two boundary sources is located.
SWITCH_TOL = 1e-3
#: A first-loss delta lies on a piece when they agree to this [rad].
MATCH_TOL = 1e-6
#: Largest distance [rad] between a segment's cubic and its curve at the nodes' midpoints.
REFINE_TOL = 1e-7


@dataclass(frozen=True)
class BoundarySegment:
    """One stretch of the boundary ``delta_max(Tb)`` with a single source.

    Attributes
    ----------
    kind : str
        ``fold``, ``hopf``, ``wheel_lock`` (what is lost there) or ``delta_limit`` (no bound
        up to the region's delta limit).
    tb_lo, tb_hi : float
        Its Tb interval [N m] (ends: located switches, or the range's ends).
    Tb, delta : ndarray
        Its nodes [N m], [rad]: exact points of the source curve, ends included.
    source : str
        ``fold curve k``, ``hopf curve k``, ``straight running`` (delta_max = 0),
        ``delta limit`` or ``first-loss scans`` (no traced curve: linear between scans).
    exact : bool
        Nodes are exact points of a traced curve (or exact constants).
    """

    kind: str
    tb_lo: float
    tb_hi: float
    Tb: np.ndarray
    delta: np.ndarray
    source: str
    exact: bool = True
    _fn: Any = field(default=None, repr=False, compare=False)

    def __call__(self, Tb: Any) -> np.ndarray:
        """The boundary [rad] at ``Tb`` [N m] (within the segment)."""
        Tb = np.asarray(Tb, float)
        if self.Tb.size == 1 or np.ptp(self.delta) == 0:
            return np.full(Tb.shape, float(self.delta[0]))
        if not self.exact or self.Tb.size == 2:
            return np.interp(Tb, self.Tb, self.delta)
        fn = self._fn
        if fn is None:
            fn = _cubic(self.Tb, self.delta)
            object.__setattr__(self, "_fn", fn)  # cache: the instance is frozen
        return fn(np.clip(Tb, self.Tb[0], self.Tb[-1]))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "tb_lo": self.tb_lo, "tb_hi": self.tb_hi,
                "Tb": self.Tb.tolist(), "delta": self.delta.tolist(), "source": self.source,
                "exact": self.exact}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BoundarySegment:
        return cls(d["kind"], float(d["tb_lo"]), float(d["tb_hi"]),
                   np.asarray(d["Tb"], float), np.asarray(d["delta"], float), d["source"],
                   bool(d.get("exact", True)))


def _cubic(T: np.ndarray, D: np.ndarray) -> Any:
    """The interpolant of a segment's exact nodes: a not-a-knot cubic spline (the curve is
    smooth inside a segment; switches and kinks are segment ends)."""
    from scipy.interpolate import CubicSpline

    return CubicSpline(T, D) if T.size >= 4 else (lambda t: np.interp(t, T, D))


# --------------------------------------------------------------------------- pieces
@dataclass
class _Piece:
    kind: str  # curve kind: fold | hopf
    curve: int
    T: np.ndarray  # ascending
    X: np.ndarray  # (n, 5): (vy, r, wf, wr, delta)
    problem: ContinuationProblem
    engine: str = "auto"  # the curve settings' corrector engine, for exact points

    def covers(self, tb: float) -> bool:
        return self.T[0] - 1e-9 <= tb <= self.T[-1] + 1e-9

    @functools.cached_property
    def _t_list(self) -> list[float]:
        """``T`` as Python floats (a scalar search on them costs less than numpy's)."""
        return self.T.tolist()

    def guess(self, tb: float) -> np.ndarray:
        """The traced points linearly interpolated at ``tb`` (clamped to the ends)."""
        T = self._t_list
        if tb <= T[0]:
            return self.X[0].copy()
        if tb >= T[-1]:
            return self.X[-1].copy()
        k = bisect.bisect_left(T, tb)  # T[k-1] < tb <= T[k]
        w = (tb - T[k - 1]) / (T[k] - T[k - 1])
        return (1.0 - w) * self.X[k - 1] + w * self.X[k]

    def exact(self, tb: float) -> np.ndarray | None:
        """The curve's point at ``tb``: a traced point where ``tb`` is one (converged by
        the continuation; at a turning point in Tb, a piece's located end, Newton at fixed
        Tb is singular), else Newton at fixed Tb from the interpolated guess."""
        T = self._t_list
        for k in (0, len(T) - 1):
            if abs(tb - T[k]) <= 1e-9:
                return self.X[k].copy()
        g = self.guess(tb)
        # (None where Newton failed or met a non-finite value)
        x = solve_at_fixed(self.problem, g, float(tb), 1e-11, 25, self.engine)
        if x is None:
            return None
        # the corrected point must stay on this piece (not jump to another part)
        return None if abs(x[4] - g[4]) > 2e-3 else x


def curve_pieces(curve: Branch, kind: str, curve_index: int, problem: ContinuationProblem,
                 loses: Callable[[np.ndarray, str], bool], engine: str = "auto"
                 ) -> list[_Piece]:
    """The stretches of a traced curve on which crossing it loses stability, split where
    Tb turns (each piece is a function of Tb). A stretch ends at the located
    codimension-2 point (cusp, Bogdanov-Takens) where stability changes, and a split at
    the located turning point in Tb, not at the last curve point before them."""
    keep = np.array([loses(curve.eigenvalues[k], kind) for k in range(curve.n_points)], bool)
    # located points between two curve points, inserted where they end a stretch
    lam, zz = list(curve.lam), list(curve.z)
    keep_l = list(keep)
    changes = [i for i in range(curve.n_points - 1) if keep[i] != keep[i + 1]]
    inserts = []
    for sp in curve.special_points:
        if sp.kind == "turning_point" and 0 <= sp.index < curve.n_points - 1:
            # where the curve turns back in Tb, located exactly: both pieces end on it
            if min(abs(sp.value - lam[sp.index]), abs(sp.value - lam[sp.index + 1])) > 1e-9:
                inserts.append((sp.index, sp, bool(loses(sp.eigenvalues, kind))))
            continue
        if sp.kind not in ("cusp", "bogdanov_takens"):
            continue
        # the change of stability that this point locates: bracketing it in Tb, nearest
        near = [i for i in changes
                if min(lam[i], lam[i + 1]) - 1e-9 <= sp.value <= max(lam[i], lam[i + 1]) + 1e-9]
        if not near:
            continue
        i = min(near, key=lambda j: abs(zz[j][4] - sp.z[4]))
        at = [j for j in (i, i + 1) if abs(sp.value - lam[j]) <= 1e-9]
        if not at:
            inserts.append((i, sp, True))
        else:
            # the curve point is the located point (a curve seeded there): the stretch
            # ends on it, whatever the rounding makes of its degenerate eigenvalues (at
            # a Bogdanov-Takens point the pair is a double zero: real or complex by 1e-9)
            keep_l[min(at, key=lambda j: abs(sp.value - lam[j]))] = True
    for i, sp, kp in sorted(inserts, key=lambda w: -w[0]):
        lam.insert(i + 1, float(sp.value))
        zz.insert(i + 1, np.asarray(sp.z, float))
        keep_l.insert(i + 1, kp)
    lamv, zv = np.asarray(lam, float), np.asarray(zz, float)
    keep = np.asarray(keep_l, bool)
    out: list[_Piece] = []
    i, n = 0, keep.size
    while i < n:
        if not keep[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and keep[j + 1]:
            j += 1
        idx = np.arange(i, j + 1)
        d = np.sign(np.diff(lamv[idx]))
        turns = [k for k in range(1, d.size) if d[k] != 0 and d[k - 1] != 0 and d[k] != d[k - 1]]
        bounds = [0, *turns, idx.size - 1]
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            sub = idx[a:b + 1]  # a turning point belongs to both sides
            Ts = lamv[sub]
            order = np.argsort(Ts, kind="stable")
            Ts, Xs = Ts[order], zv[sub][order]
            uniq = np.r_[True, np.diff(Ts) > 1e-12]  # a repeated point (a seed) once
            if uniq.sum() >= 2:
                out.append(_Piece(kind, curve_index, Ts[uniq], Xs[uniq], problem, engine))
        i = j + 1
    return out


def piece_problem(kind: str, theta: np.ndarray, box: Any, delta_limit: float
                  ) -> ContinuationProblem:
    """The continuation problem of a traced curve (for Newton at fixed Tb on it)."""
    return curve_problem(kind, theta, "delta", "Tb", box, (0.0, delta_limit))


# --------------------------------------------------------------------------- segments
def refine_nodes(piece: _Piece, a: float, b: float, tol: float = REFINE_TOL,
                 max_rounds: int = 8) -> tuple[np.ndarray, np.ndarray, bool, float, float]:
    """Exact nodes of ``piece`` on [a, b]: its traced points inside, exact end points, and
    midpoints inserted until the cubic through the nodes is within ``tol`` of the curve
    at every midpoint. Returns ``(Tb, delta, ok, error, where)``: ``ok`` is false when
    Newton failed at an end; ``error`` [rad] is the largest distance left between the
    cubic and the curve at the last midpoints checked, ``where`` [N m] its Tb (a curve
    that reaches delta = 0 with an infinite slope in Tb keeps a few 1e-6 rad within about
    1e-4 N m of its end)."""
    pts: dict[float, float] = {}
    ok = True
    for t in (a, b):
        x = piece.exact(t)
        if x is None:
            ok = False
            x = piece.guess(t)
        pts[float(t)] = float(x[4])
    inner = (piece.T > a) & (piece.T < b)
    for t, x in zip(piece.T[inner], piece.X[inner], strict=True):
        pts[float(t)] = float(x[4])  # traced points: converged by the continuation already
    if b - a < 1e-9:
        return np.array([a]), np.array([pts[float(a)]]), ok, 0.0, float(a)
    # at least a few nodes on short segments
    if len(pts) < 4:
        for t in np.linspace(a, b, 5)[1:-1]:
            x = piece.exact(float(t))
            if x is not None:
                pts[float(t)] = float(x[4])
    checked: dict[float, float] = {}  # midpoint -> the curve's delta there (exact)
    error, where = 0.0, float(a)
    for _ in range(max_rounds):
        T = np.array(sorted(pts))
        D = np.array([pts[t] for t in T])
        if T.size < 3:
            break
        f = _cubic(T, D)  # global: every interval is checked again after a change
        error, where, added = 0.0, float(a), False
        mids = []
        for t in (0.5 * (T[:-1] + T[1:])).tolist():
            if t not in checked:
                x = piece.exact(t)
                if x is None:
                    continue
                checked[t] = float(x[4])
            mids.append(t)
        if not mids:
            break
        # the cubic at every midpoint in one call
        for t, ft in zip(mids, np.asarray(f(np.array(mids)), float).tolist(), strict=True):
            e = abs(ft - checked[t])
            if e > tol:
                pts[t] = checked[t]
                added = True
            if e > error:
                error, where = e, t
        if not added:
            break
    T = np.array(sorted(pts))
    return T, np.array([pts[t] for t in T]), ok, error, where


def spacing_grid(lo: float, hi: float, spacing: float = PROBE_SPACING) -> np.ndarray:
    """Probe torques on [lo, hi], at most ``spacing`` apart, on multiples of it."""
    if hi <= lo:
        return np.array([lo])
    k0, k1 = math.ceil(lo / spacing), math.floor(hi / spacing)
    inner = [k * spacing for k in range(k0, k1 + 1)]
    return np.unique(np.r_[lo, inner, hi])
