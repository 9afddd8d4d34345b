"""Pseudo-arclength continuation with fold, Hopf and branch-point detection.

Generic: a :class:`ContinuationProblem` wraps any CasADi Function ``F(z, lam, q) -> f``
(state ``z``, continuation parameter ``lam``, the other parameters ``q`` held fixed) and
builds its exact derivatives. The vehicle's problems come from
:func:`vehstab.region.bifurcation.vehicle_problem`; textbook normal forms are built the
same way in the tests.

Algorithm (in scaled variables ``y = (z / z_scale, lam / lam_scale)``):

* predictor: the unit tangent ``t`` (null vector of ``[F_z, F_lam]``), oriented so that
  ``t_k . t_{k+1} > 0``;
* corrector: Newton on the bordered system ``F(y) = 0, t . (y - y_pred) = 0``;
* step size: grows after quick corrections, shrinks after slow or failed ones and when the
  tangent turns by more than ``max_turn``;
* test functions: fold ``t_lam``; branch point ``det [[F_y], [t^T]]``; Hopf the bialternate
  product ``prod_{i<j} (l_i + l_j)`` of the eigenvalues (a sign change with no purely
  imaginary pair is a neutral saddle, reported as such and not as a Hopf point);
* each sign change is located by bracketed secant (Illinois) on the arclength, every
  evaluation being a corrected point, to ``locate_tol``;
* a branch ends with a stop reason: ``range_end``, a problem event (``left_box``,
  ``wheel_lock`` ...), ``corrector_failed`` or ``max_steps``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.linalg import eigvals
from vehstab.core.settings import check_keys, typed
from vehstab.core.status import Status
from vehstab.models.fastcall import FastFunction, shared_fast_function

__all__ = [
    "ContinuationProblem",
    "ContinuationSettings",
    "SpecialPoint",
    "Branch",
    "continue_branch",
    "solve_fold",
    "hopf_test",
    "critical_pair",
    "bialternate",
    "solve_at_fixed",
]


_DERIVED: dict[int, tuple[ca.Function, ca.Function, ca.Function]] = {}


def _derived_functions(F: ca.Function) -> tuple[ca.Function, ca.Function]:
    """``(f, f_z, f_lam)`` and the fold system of ``F``, built once per Function (they do not
    depend on the values of q, so every problem of the same F shares them)."""
    hit = _DERIVED.get(id(F))
    if hit is not None and hit[0] is F:
        return hit[1], hit[2]
    n, nq = F.size_in(0)[0], F.size_in(2)[0]
    z = ca.SX.sym("z", n)
    lam = ca.SX.sym("lam")
    qs = ca.SX.sym("q", nq)
    f = F(z, lam, qs)
    fz = ca.jacobian(f, z)
    fl = ca.jacobian(f, lam)
    d = ca.densify
    fj_fn = ca.Function("cont_fj", [z, lam, qs], [d(f), d(fz), d(fl)])
    # fold system: F = 0, F_z v = 0, c . v = 1 in w = (z, lam, v)
    v = ca.SX.sym("v", n)
    c = ca.SX.sym("c", n)
    G = ca.vertcat(f, ca.mtimes(fz, v), ca.dot(c, v) - 1)
    w = ca.vertcat(z, lam, v)
    fold_fn = ca.Function("fold_sys", [w, qs, c], [d(G), d(ca.jacobian(G, w))])
    if len(_DERIVED) > 64:
        _DERIVED.clear()
    _DERIVED[id(F)] = (F, fj_fn, fold_fn)  # holds F: its id cannot be reused meanwhile
    return fj_fn, fold_fn


_CORRECTORS: dict[tuple, tuple[ca.Function, FastFunction | None]] = {}
SX_DET_MAX = 6  # largest matrix whose determinant the corrector expands symbolically


def _corrector_function(F: ca.Function, max_newton: int, tol: float
                        ) -> tuple[ca.Function, int]:
    """One continuation step's corrector as one Function: Newton on the bordered system
    ``F(y) = 0, t . (y - y_pred) = 0`` in scaled variables, unrolled ``max_newton`` times,
    then the tangent and the branch-point determinant at the result.

    ``(y_pred, t, q, s) -> (y, ok, iterations, bp, hopf, f, t_new, vec(f_z))`` packed in
    one vector, with ``s`` the scales ``(z_scale, lam_scale)``. The rule is the python
    corrector's: converged after a step shorter than 1e-6 once ``|f| <= tol``; ``ok`` is 0
    where it did not converge or met a non-finite value. ``t_new`` solves
    ``[F_y; t] t_new = e`` (unit, oriented along ``t``), ``bp = det [F_y; t_new]``.
    Also returns the SX instruction count of one Newton iteration (its largest part).
    """
    n, nq = F.size_in(0)[0], F.size_in(2)[0]
    yp = ca.SX.sym("y_pred", n + 1)
    t = ca.SX.sym("t", n + 1)
    q = ca.SX.sym("q", nq)
    sc = ca.SX.sym("s", n + 1)
    y = ca.SX.sym("y", n + 1)
    zs = ca.SX.sym("z", n)
    ls = ca.SX.sym("l")
    f_expr = F(zs, ls, q)
    fj = ca.Function("cfj", [zs, ls, q], [f_expr, ca.jacobian(f_expr, zs),
                                            ca.jacobian(f_expr, ls)])

    def bordered(y: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        x = y * sc
        f, fz, fl = fj(x[:n], x[n], q)
        return f, fz, ca.horzcat(fz * ca.repmat(sc[:n].T, n, 1), fl * sc[n])

    # one Newton iteration on the state (y, done, ok, last, its); its generated C is held
    # once and called max_newton times (gcc compiles it in about a second)
    done, ok, last, its, first = (ca.SX.sym(k) for k in ("done", "ok", "last", "its", "first"))
    f, _, M = bordered(y)
    nf = ca.norm_2(f)
    conv = ca.logic_and(ca.logic_and(last < 1e-6, nf <= tol), first < 0.5)
    ok_n = ca.if_else(done, ok, ca.if_else(conv, 1, ok))
    done_n = ca.logic_or(done, conv)
    dy = -ca.solve(ca.vertcat(M, t.T), ca.vertcat(f, ca.dot(t, y - yp)))
    it_args = [y, yp, t, q, sc, done, ok, last, its, first]
    it_fn = ca.Function("cont_newton_iter", it_args,
                        [ca.if_else(done_n, y, y + dy), done_n, ok_n,
                         ca.if_else(done_n, last, ca.norm_2(dy)),
                         its + ca.if_else(done_n, 0, 1)])
    # once done, an iteration returns its state unchanged (what it_fn gives then) and
    # evaluates nothing: a conditional over the two Functions (short-circuit, in C and in
    # the virtual machine alike)
    idle = ca.Function("cont_newton_idle", it_args, [y, done, ok, last, its])
    gate = ca.Function.if_else("cont_newton_gate", idle, it_fn)
    # the end: convergence at the last iterate, new tangent, test functions
    f, fz, M = bordered(y)
    nf = ca.norm_2(f)
    ok_e = ca.if_else(done, ok, ca.if_else(nf <= tol, 1, 0))
    e = ca.DM.zeros(n + 1)
    e[n] = 1.0
    tn = ca.solve(ca.vertcat(M, t.T), e)
    tn = tn / ca.norm_2(tn)
    # determinants by expansion: only where small (NaN: the caller takes numpy's)
    bp = ca.det(ca.vertcat(M, tn.T)) if n + 1 <= SX_DET_MAX else ca.SX(np.nan)
    finite = ca.logic_and(ca.logic_and(nf < ca.inf, ca.norm_2(tn) < ca.inf),
                          ca.norm_inf(y) < ca.inf)  # (NaN compares false)
    ok_e = ca.if_else(finite, ok_e, 0)
    hb = (ca.SX(1.0) if n == 1 else _bialternate_det(fz) if n * (n - 1) // 2 <= SX_DET_MAX
          else ca.SX(np.nan))
    # one packed output: one copy per call
    end_fn = ca.Function("cont_newton_end", [y, t, q, sc, done, ok, its],
                         [ca.densify(ca.vertcat(y, ok_e, its + 1, bp, hb, f, tn, ca.vec(fz)))])
    YP, T = ca.MX.sym("y_pred", n + 1), ca.MX.sym("t", n + 1)
    Q, SC = ca.MX.sym("q", nq), ca.MX.sym("s", n + 1)
    yk, dn, okk, lst, itk = YP, ca.MX(0), ca.MX(0), ca.MX(ca.inf), ca.MX(0)
    for it in range(max_newton):
        yk, dn, okk, lst, itk = gate(dn, yk, YP, T, Q, SC, dn, okk, lst, itk,
                                     1.0 if it == 0 else 0.0)
    packed = end_fn(yk, T, Q, SC, dn, okk, itk)
    return ca.Function("cont_corrector", [YP, T, Q, SC], [packed]), int(it_fn.n_instructions())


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


def _bialternate_det(A: Any) -> Any:
    """``det(2 A (.) I) = prod_{i<j} (l_i + l_j)``: the Hopf test of the compiled engine,
    from the Jacobian alone (no eigenvalues; same sign as :func:`hopf_test`). SX or numpy."""
    B = bialternate(A)
    return ca.det(B) if isinstance(B, ca.SX) else float(np.linalg.det(B))


#: ``engine="auto"`` compiles a corrector whose Newton iteration has at most this many
#: SX instructions (the vehicle's branches: ~2,500, compiled in ~0.5 s); larger ones (fold
#: and Hopf curves, whose systems hold second derivatives: ~30,000, 7-40 s of gcc) run in
#: CasADi's virtual machine.
COMPILE_MAX_INSTRUCTIONS = 10_000


def _compile_choice(engine: str) -> bool | None:
    """``compiled`` argument of :func:`_corrector` for a ``ContinuationSettings.engine``
    (``auto``: None, i.e. by size, where a C compiler exists, else interpreted)."""
    if engine in ("compiled", "interpreted"):
        return engine == "compiled"
    from vehstab.models.codegen import have_compiler

    return None if have_compiler() else False


def _corrector(F: ca.Function, max_newton: int, tol: float, compiled: bool | None
               ) -> FastFunction:
    """The corrector Function of ``F``, compiled (C, cached on disk by content) or not
    (``None``: compiled if small, see :data:`COMPILE_MAX_INSTRUCTIONS`); built once per
    Function and settings in this process. Its buffers are this thread's shared ones
    (:func:`~vehstab.models.fastcall.shared_fast_function`): callers write every input
    before each evaluation."""
    key = (id(F), max_newton, tol, compiled)
    hit = _CORRECTORS.get(key)
    if hit is not None and hit[0] is F:
        return shared_fast_function(hit[1])
    fn, size = _corrector_function(F, max_newton, tol)
    if compiled is None:  # auto: compile where gcc takes about a second, not a minute
        compiled = size <= COMPILE_MAX_INSTRUCTIONS
    if compiled:
        from vehstab.models.codegen import compile_function

        fn = compile_function(fn, "-O1")
    if len(_CORRECTORS) > 64:
        _CORRECTORS.clear()
    _CORRECTORS[key] = (F, fn)  # holds F: its id cannot be reused meanwhile
    return shared_fast_function(fn)


class ContinuationProblem:
    """``F(z, lam; q) = 0`` with exact derivatives, for continuation in ``lam``.

    Parameters
    ----------
    F : casadi.Function
        ``(z, lam, q) -> f`` with ``z`` (n,), ``lam`` scalar, ``q`` (m,).
    q : array_like
        Values of the fixed parameters.
    z_scale : array_like, optional
        Typical size of each state (arclength is measured in ``z / z_scale``).
    lam_scale : float
        Typical size of a change of ``lam``.
    events : callable, optional
        ``events(z, lam) -> array`` of values that must stay > 0 on the branch; where one
        crosses zero the branch ends there, with the matching name of ``event_names``.
    event_names : sequence of str
    param_name : str
        Name of ``lam`` (for reports).
    z_names : sequence of str
    tests : dict of str to callable, optional
        Extra test functions ``test(z, lam, f_z) -> float``; a sign change between two
        points is located like the built-in ones and reported with the test's name
        (e.g. ``cusp``, ``bogdanov_takens`` on a fold curve).
    eigen_map : callable, optional
        ``eigen_map(z, lam, f_z) -> eigenvalues`` used for stability along the branch
        (default: eigenvalues of ``f_z``), evaluated at every point; curve problems
        report the eigenvalues of the underlying system here.
    eigen_block : int, optional
        Stability from the eigenvalues of the leading ``eigen_block`` square block of
        ``f_z`` (a curve system whose first rows are the underlying system), computed like
        the default: when first asked for, or for a whole branch at its end. Exclusive
        with ``eigen_map``.
    """

    def __init__(self, F: ca.Function, q: Any = (), *, z_scale: Any = None,
                 lam_scale: float = 1.0, events: Callable[[np.ndarray, float], np.ndarray] | None
                 = None, event_names: Sequence[str] = (), param_name: str = "lam",
                 z_names: Sequence[str] | None = None,
                 tests: dict[str, Callable[[np.ndarray, float, np.ndarray], float]] | None = None,
                 eigen_map: Callable[[np.ndarray, float, np.ndarray], np.ndarray] | None = None,
                 eigen_block: int | None = None) -> None:
        self.tests = dict(tests or {})
        self.eigen_map = eigen_map
        n = F.size_in(0)[0]
        nq = F.size_in(2)[0]
        if eigen_block is not None and not (eigen_map is None and 1 <= eigen_block <= n):
            raise ValueError(f"eigen_block = {eigen_block!r} must be in [1, {n}] and "
                             "without eigen_map")
        #: the size of f_z's block that gives stability (n: f_z itself)
        self.eigen_block = n if eigen_block is None else int(eigen_block)
        self.n = n
        self.q = np.asarray(q, float).reshape(nq) if nq else np.zeros(0)
        self.z_scale = np.ones(n) if z_scale is None else np.asarray(z_scale, float)
        self.lam_scale = float(lam_scale)
        self.events = events
        self.event_names = tuple(event_names)
        self.param_name = param_name
        self.z_names = tuple(z_names) if z_names else tuple(f"z{i}" for i in range(n))
        self.F = F
        self._fixed: dict[tuple[float, str], tuple[FastFunction, np.ndarray, np.ndarray]] = {}
        fj_fn, fold_fn = _derived_functions(F)
        self._fj = shared_fast_function(fj_fn)  # called with all inputs each time
        self._fold = shared_fast_function(fold_fn)

    def fj(self, z: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(f, f_z, f_lam)`` at ``(z, lam)``."""
        f, fz, fl = self._fj(z, lam, self.q)
        return f, fz.reshape(self.n, self.n, order="F"), fl.reshape(-1)

    def fixed_newton(self, z: Any, lam: float, tol: float, engine: str = "auto"
                     ) -> np.ndarray | None:
        """Full Newton steps at fixed ``lam`` from ``z`` (12 at most) in one call of the
        corrector Function (``engine`` as in :class:`ContinuationSettings`, not
        ``python``); the converged state, or None."""
        hit = self._fixed.get((tol, engine))
        if hit is None:
            e_lam = np.zeros(self.n + 1)
            e_lam[-1] = 1.0
            hit = self._fixed[(tol, engine)] = (
                _corrector(self.F, 12, tol, _compile_choice(engine)), e_lam,
                np.r_[self.z_scale, self.lam_scale])
        fast, e_lam, scales = hit
        yp, t, qb, sb = fast.input_buffers  # shared buffers: every input, every call
        n = self.n
        yp[:n] = np.asarray(z, float) / self.z_scale
        yp[n] = lam / self.lam_scale
        t[:] = e_lam
        qb[:] = self.q
        sb[:] = scales
        fast.evaluate()
        out = fast.output_buffers[0]
        if out[n + 1] != 1.0:  # (not converged, or a non-finite value: tested in C)
            return None
        return out[:n] * self.z_scale

    def event_values(self, z: np.ndarray, lam: float) -> list[float]:
        """The event values at ``(z, lam)`` as Python floats (a handful per point: cheaper
        to test as a list than as an array)."""
        if self.events is None:
            return []
        v = self.events(z, lam)
        return v if type(v) is list else np.asarray(v, float).ravel().tolist()


@dataclass(frozen=True)
class ContinuationSettings:
    """Settings of :func:`continue_branch`.

    Attributes
    ----------
    h0, h_min, h_max : float
        Initial, smallest and largest step in scaled arclength.
    max_steps : int
    tol : float
        Corrector tolerance on ``|F|`` (the problem's units).
    max_newton : int
        Corrector iterations per step.
    max_turn : float
        Largest angle [rad] between successive tangents (larger: step rejected).
    guard_stability : bool
        Reject a step between two stable points where the largest real part of the
        eigenvalues, as a quadratic through this and the last two points in arclength,
        rises above zero inside the step: a pair of crossings (two Hopf points or two
        folds close together) that no test function sees at the step's ends. The step is
        halved down to :data:`GUARD_MIN_STEP`. Costs the eigenvalues at every point.
    detect : tuple of str
        Which test functions to monitor: ``"fold"``, ``"hopf"``, ``"branch_point"``.
    locate_tol : float
        Bracket width in scaled arclength at which a special point is accepted.
    stop_on : tuple of str
        Kinds of special point that end the branch where they are located (stop reason:
        the kind), e.g. ``("fold",)``.
    engine : {"auto", "compiled", "interpreted", "python"}
        How a step's corrector runs. ``compiled``: the whole corrector (Newton iterations
        on the bordered system, the new tangent, the branch-point determinant) is one
        CasADi Function, generated as C and compiled once per problem Function (cached on
        disk by content); ``interpreted``: the same Function in CasADi's virtual machine;
        ``python``: the reference loop, one CasADi call per Newton iteration. ``auto``:
        ``compiled`` where a C compiler exists, else ``interpreted``. All locate the same
        points (tests/test_continuation.py).
    """

    h0: float = 0.05
    h_min: float = 1e-7
    h_max: float = 0.25
    max_steps: int = 4000
    tol: float = 1e-10
    max_newton: int = 8
    max_turn: float = 0.3
    detect: tuple[str, ...] = ("fold", "hopf", "branch_point")
    locate_tol: float = 1e-11
    stop_on: tuple[str, ...] = ()
    engine: str = "auto"
    guard_stability: bool = False

    def __post_init__(self) -> None:
        if not (0 < self.h_min <= self.h0 <= self.h_max):
            raise ValueError("steps must satisfy 0 < h_min <= h0 <= h_max")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise ValueError(f"max_steps = {self.max_steps!r} must be an integer >= 1")
        bad = set(self.detect) - {"fold", "hopf", "branch_point"}
        if bad:
            raise ValueError(f"unknown test function(s) {sorted(bad)}; "
                             "allowed: fold, hopf, branch_point")
        if not (0 < self.tol < 1):
            raise ValueError(f"tol = {self.tol!r} is outside the allowed range (0, 1)")
        if self.engine not in ("auto", "compiled", "interpreted", "python"):
            raise ValueError(f"engine = {self.engine!r}; allowed: auto, compiled, "
                             "interpreted, python")
        if not (isinstance(self.max_newton, int) and 1 <= self.max_newton <= 30):
            raise ValueError(f"max_newton = {self.max_newton!r} must be an integer in [1, 30]")
        if not isinstance(self.guard_stability, bool):
            raise ValueError(f"guard_stability = {self.guard_stability!r} must be True or False")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ContinuationSettings:
        d = check_keys(cls, d, "continuation")
        for key in ("detect", "stop_on"):
            if key in d:
                d[key] = tuple(d[key])
        return cls(**d)


@dataclass(frozen=True)
class SpecialPoint:
    """A located bifurcation (or end) point of a branch.

    Attributes
    ----------
    kind : str
        ``fold``, ``hopf``, ``branch_point``, ``neutral_saddle`` or an event name
        (``wheel_lock``, ``left_box``).
    param : str
    value : float
        Parameter value there.
    z : ndarray
        State there.
    eigenvalues : ndarray (complex)
    index : int
        Index of the branch point after which it lies.
    test_value : float
        The test function at the located point (about 0).
    frequency : float
        Angular frequency [rad/s] of the critical pair (Hopf points), else 0.
    null_vector : ndarray or None
        Right null vector of ``F_z`` (folds).
    """

    kind: str
    param: str
    value: float
    z: np.ndarray
    eigenvalues: np.ndarray
    index: int
    test_value: float = 0.0
    frequency: float = 0.0
    null_vector: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind, "parameter": self.param, "value": self.value,
            "z": self.z.tolist(),
            "eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
            "index": self.index, "test_value": self.test_value, "frequency": self.frequency,
            "null_vector": None if self.null_vector is None else self.null_vector.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SpecialPoint:
        return cls(kind=d["kind"], param=d["parameter"], value=d["value"],
                   z=np.asarray(d["z"], float),
                   eigenvalues=np.array([complex(a, b) for a, b in d["eigenvalues"]]),
                   index=d["index"], test_value=d.get("test_value", 0.0),
                   frequency=d.get("frequency", 0.0),
                   null_vector=None if d.get("null_vector") is None
                   else np.asarray(d["null_vector"], float))


@dataclass(frozen=True)
class Branch:
    """A continued branch of equilibria.

    Attributes
    ----------
    param : str
        Continuation parameter.
    lam : ndarray (N,)
        Parameter values.
    z : ndarray (N, n)
        States.
    eigenvalues : ndarray (N, n) complex
    stable : ndarray (N,) bool
    special_points : tuple of SpecialPoint
    stop_reason : str
    status : Status
    z_names : tuple of str
    """

    param: str
    lam: np.ndarray
    z: np.ndarray
    eigenvalues: np.ndarray
    stable: np.ndarray
    special_points: tuple[SpecialPoint, ...]
    stop_reason: str
    status: Status
    z_names: tuple[str, ...]
    n_newton: int = 0

    @property
    def n_points(self) -> int:
        return int(self.lam.size)

    def to_dict(self) -> dict[str, Any]:
        return {
            "param": self.param, "lam": self.lam.tolist(), "z": self.z.tolist(),
            "eigenvalues_re": self.eigenvalues.real.tolist(),
            "eigenvalues_im": self.eigenvalues.imag.tolist(),
            "stable": self.stable.tolist(),
            "special_points": [s.to_dict() for s in self.special_points],
            "stop_reason": self.stop_reason, "status": self.status.value,
            "z_names": list(self.z_names), "n_points": self.n_points, "n_newton": self.n_newton,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Branch:
        ev = np.asarray(d["eigenvalues_re"], float) + 1j * np.asarray(d["eigenvalues_im"], float)
        return cls(param=d["param"], lam=np.asarray(d["lam"], float),
                   z=np.asarray(d["z"], float), eigenvalues=ev,
                   stable=np.asarray(d["stable"], bool),
                   special_points=tuple(SpecialPoint.from_dict(s) for s in d["special_points"]),
                   stop_reason=d["stop_reason"], status=Status(d["status"]),
                   z_names=tuple(d["z_names"]), n_newton=int(d.get("n_newton", 0)))


# --------------------------------------------------------------------------- test functions
def critical_pair(eigenvalues: np.ndarray) -> tuple[int, int]:
    """Indices ``(i, j)``, ``i < j``, of the two eigenvalues whose sum is closest to zero
    (the pair that crosses at a Hopf point or forms a neutral saddle)."""
    ev = np.asarray(eigenvalues, complex).ravel().tolist()  # Python numbers
    n = len(ev)
    return min(((a, b) for a in range(n) for b in range(a + 1, n)),
               key=lambda ab: abs(ev[ab[0]] + ev[ab[1]]))


def hopf_test(eigenvalues: np.ndarray) -> float:
    """Bialternate-product test ``prod_{i<j} (l_i + l_j)`` (real); zero at a Hopf point
    (a pair ``+-i w``) and at a neutral saddle (a real pair ``+-a``)."""
    ev = np.asarray(eigenvalues, complex)
    n = ev.size
    prod = 1.0 + 0j
    for i in range(n):
        for j in range(i + 1, n):
            s = ev[i] + ev[j]
            prod *= s / max(1.0, abs(s))  # normalised: sign is what matters
    return float(prod.real)


class _Point:
    """A corrected point: scaled ``y = (z, lam)``, unit tangent ``t``, ``f_z``, test and
    event values; its eigenvalues (sorted) are computed on first use (a branch's are
    computed together at its end)."""

    __slots__ = ("y", "t", "fz", "tests", "events", "_eig", "_ev")

    def __init__(self, y: np.ndarray, t: np.ndarray, fz: np.ndarray, tests: dict[str, float],
                 events: np.ndarray, eig: Callable[[], np.ndarray]) -> None:
        self.y, self.t, self.fz, self.tests, self.events = y, t, fz, tests, events
        self._eig = eig
        self._ev: np.ndarray | None = None

    @property
    def ev(self) -> np.ndarray:
        if self._ev is None:
            ev = self._eig()
            self._ev = ev[np.lexsort((ev.imag, -ev.real))]
        return self._ev


class _Tracer:
    def __init__(self, prob: ContinuationProblem, st: ContinuationSettings) -> None:
        self.p = prob
        self.st = st
        self.S = np.r_[prob.z_scale, prob.lam_scale]
        self.n = prob.n
        self.n_newton = 0
        self._want = tuple(k in st.detect for k in ("fold", "branch_point", "hopf"))
        self.step = None
        if st.engine != "python":
            self.step = _corrector(prob.F, st.max_newton, st.tol, _compile_choice(st.engine))
            self._yp, self._t, self._q, self._s = self.step.input_buffers
            self._out = self.step.output_buffers[0]

    def unscale(self, y: np.ndarray) -> tuple[np.ndarray, float]:
        x = y * self.S
        return x[:-1], float(x[-1])

    def eval(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        z, lam = self.unscale(y)
        f, fz, fl = self.p.fj(z, lam)
        M = np.column_stack([fz * self.p.z_scale[None, :], fl * self.p.lam_scale])
        return f, M, fz

    def tangent(self, M: np.ndarray, t_prev: np.ndarray | None, direction: float) -> np.ndarray:
        if t_prev is None:
            _, _, vt = np.linalg.svd(M)
            t = vt[-1]
            if t[-1] * direction < 0 or (t[-1] == 0 and direction < 0):
                t = -t
            return t / np.linalg.norm(t)
        A = np.vstack([M, t_prev])
        rhs = np.zeros(self.n + 1)
        rhs[-1] = 1.0
        t = np.linalg.solve(A, rhs)
        return t / np.linalg.norm(t)

    def correct(self, y_pred: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, tuple] | None:
        """Newton on F(y) = 0, t . (y - y_pred) = 0. Returns the point and the evaluation
        there (reused for its tangent and eigenvalues), or None."""
        if self.step is not None:
            n = self.n
            self._yp[:] = y_pred  # shared buffers: every input, every call
            self._t[:] = t
            self._q[:] = self.p.q
            self._s[:] = self.S
            self.step.evaluate()
            out = self._out.copy()
            self.n_newton += int(out[n + 2])
            y = out[:n + 1]
            if out[n + 1] != 1.0:  # (not converged, or a non-finite value: tested in C)
                return None
            k = n + 5
            fz = out[k + 2 * n + 1:].reshape(n, n, order="F")
            tn = out[k + n:k + 2 * n + 1]
            bp, hb = float(out[n + 3]), float(out[n + 4])
            if bp != bp:  # NaN: too large to expand in the Function
                M = self.eval(y)[1]
                bp = float(np.linalg.det(np.vstack([M, tn])))
            return y, (out[k:k + n], None, fz, tn, bp, None if hb != hb else hb)
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging try is rejected
            return self._correct(y_pred, t)

    def _correct(self, y_pred: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, tuple] | None:
        y = y_pred.copy()
        last = np.inf
        for it in range(self.st.max_newton + 1):
            ev = self.eval(y)
            f, M, _ = ev
            self.n_newton += 1
            if not np.all(np.isfinite(f)):
                return None
            g = np.r_[f, t @ (y - y_pred)]
            # converged: within tol after a step that was already small (quadratic
            # convergence: the next one would be below 1e-12 of the scaled state)
            if it > 0 and last < 1e-6 and np.linalg.norm(f) <= self.st.tol:
                return y, ev
            if it == self.st.max_newton:
                break
            try:
                dy = np.linalg.solve(np.vstack([M, t]), -g)
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(dy)):
                return None
            y = y + dy
            last = float(np.linalg.norm(dy))
            if last < 1e-13 * (1 + np.linalg.norm(y)):
                ev = self.eval(y)
                return (y, ev) if np.linalg.norm(ev[0]) <= self.st.tol else None
        return (y, ev) if np.linalg.norm(ev[0]) <= self.st.tol else None

    def point(self, y: np.ndarray, t_ref: np.ndarray | None, direction: float = 1.0,
              ev: tuple | None = None) -> _Point:
        hb = None
        if ev is not None and len(ev) == 6:  # from the one-Function corrector
            f, M, fz, t, bp, hb = ev
        else:
            f, M, fz = ev if ev is not None else self.eval(y)
            t = self.tangent(M, t_ref, direction)
            bp = None
        z, lam = self.unscale(y)
        tests: dict[str, float] = {}
        pt = _Point(y, t, fz, tests, self.p.event_values(z, lam), self._eig(z, lam, fz))
        if self.p.eigen_map is not None:
            pt.ev  # noqa: B018 - now, while the problem's per-point caches hold this point
        want = self._want
        if want[0]:
            tests["fold"] = float(t[-1])
        if want[1]:
            tests["branch_point"] = (bp if bp is not None
                                     else float(np.linalg.det(np.vstack([M, t]))))
        if want[2]:
            if self.step is not None and self.p.eigen_map is None and (
                    self.p.eigen_block == self.n):
                tests["hopf"] = hb if hb is not None else _bialternate_det(fz)
            else:
                tests["hopf"] = hopf_test(pt.ev)
        for name, fn in self.p.tests.items():
            tests[name] = float(fn(z, lam, fz))
        return pt

    def _eig(self, z: np.ndarray, lam: float, fz: np.ndarray) -> Callable[[], np.ndarray]:
        if self.p.eigen_map is not None:
            return lambda: self.p.eigen_map(z, lam, fz)
        k = self.p.eigen_block
        return (lambda: eigvals(fz)) if k == self.n else (lambda: eigvals(fz[:k, :k]))

    def at_arclength(self, base: _Point, s: float) -> _Point | None:
        res = self.correct(base.y + s * base.t, base.t)
        if res is None:
            return None
        return self.point(res[0], base.t, ev=res[1])


def _locate(tr: _Tracer, base: _Point, h: float, value: Callable[[_Point], float],
            end: _Point | None = None) -> tuple[_Point | None, float]:
    """Illinois (regula falsi with halving) on s in (0, h) for value(point(s)) = 0,
    starting from the bracket ``(base, end)``; ``end`` is the point at arclength ``h``
    (computed here when not given).

    The bracket ``(a, b)`` keeps opposite signs, ``b`` the newest iterate: a new iterate
    of ``b``'s sign replaces it and halves the value kept at ``a`` (Illinois), one of
    ``a``'s sign moves ``a`` to the old ``b``. (The earlier version also halved after a
    change of side, which made alternating iterates converge only linearly: 36
    corrector calls for one Hopf point, against about 10 now.)"""
    a, fa = 0.0, value(base)
    if end is None:
        end = tr.at_arclength(base, h)
        if end is None:
            return None, h
    b, fb = h, value(end)
    best, best_s = end, h
    for _ in range(60):
        if abs(b - a) < tr.st.locate_tol:
            break
        s = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not (min(a, b) < s < max(a, b)):
            s = 0.5 * (a + b)
        pt = tr.at_arclength(base, s)
        if pt is None:
            s = 0.5 * (a + b)
            pt = tr.at_arclength(base, s)
            if pt is None:
                break
        fs = value(pt)
        best, best_s = pt, s
        if fs == 0:
            break
        if (fs > 0) == (fb > 0):
            fa *= 0.5  # a kept again: Illinois
        else:
            a, fa = b, fb
        b, fb = s, fs
    return best, best_s


def continue_branch(
    problem: ContinuationProblem,
    z0: Any,
    lam0: float,
    lam_range: tuple[float, float],
    direction: float = 1.0,
    settings: ContinuationSettings | None = None,
) -> Branch:
    """Follow the branch through ``(z0, lam0)`` until it leaves ``lam_range`` or stops.

    Parameters
    ----------
    problem : ContinuationProblem
    z0 : array_like
        A point on (or close to) the branch; it is first corrected at fixed ``lam0``.
    lam0 : float
    lam_range : (float, float)
        The branch ends where the parameter leaves this interval (a last point is solved
        exactly at the bound).
    direction : {+1, -1}
        Initial direction in the parameter.
    settings : ContinuationSettings, optional

    Returns
    -------
    Branch
    """
    st = typed(settings, ContinuationSettings, "settings")
    lo, hi = sorted(map(float, lam_range))
    if not (lo <= lam0 <= hi):
        raise ValueError(f"{problem.param_name} = {lam0:g} is outside the range [{lo:g}, {hi:g}]")
    tr = _Tracer(problem, st)
    z0 = np.asarray(z0, float)
    zc = solve_at_fixed(problem, z0, lam0, st.tol, 30, st.engine)
    if zc is None:
        return Branch(problem.param_name, np.array([lam0]), z0[None, :],
                      np.full((1, problem.n), np.nan + 0j), np.zeros(1, bool), (),
                      "start_not_converged", Status.NOT_CONVERGED, problem.z_names)
    y0 = np.r_[zc / problem.z_scale, lam0 / problem.lam_scale]
    pts = [tr.point(y0, None, direction)]
    specials: list[SpecialPoint] = []
    h = st.h0
    stop = "max_steps"
    status = Status.MAX_ITERATIONS
    cos_turn = float(np.cos(st.max_turn))
    lam_scale = float(tr.S[-1])
    has_events = bool(pts[0].events)
    h_prev = 0.0  # the last accepted step (for the stability guard)
    for _ in range(st.max_steps):
        cur = pts[-1]
        nxt = None
        while h >= st.h_min:
            cand = tr.at_arclength(cur, h)
            if cand is not None and float(cand.t @ cur.t) > cos_turn:
                if not (st.guard_stability and h > GUARD_MIN_STEP and len(pts) >= 2
                        and _hides_instability(pts[-2], h_prev, cur, cand, h)):
                    nxt = cand
                    break
            h *= 0.5
        if nxt is None:
            stop, status = "corrector_failed", Status.NOT_CONVERGED
            break
        # end of range: solve exactly at the bound and stop
        lam_n = float(nxt.y[-1]) * lam_scale
        if lam_n > hi or lam_n < lo:
            bound = hi if lam_n > hi else lo
            lam_c = tr.unscale(cur.y)[1]
            frac = (bound - lam_c) / (lam_n - lam_c)
            z_guess, _ = tr.unscale(cur.y + frac * (nxt.y - cur.y))
            zb = solve_at_fixed(problem, z_guess, bound, st.tol, 30, st.engine)
            if zb is not None:
                yb = np.r_[zb / problem.z_scale, bound / problem.lam_scale]
                last = tr.point(yb, cur.t)
                _detect(tr, cur, last, float(np.linalg.norm(yb - cur.y)), specials, len(pts) - 1)
                pts.append(last)
            stop, status = "range_end", Status.SUCCESS
            break
        # events (box, wheel lock): locate the crossing and stop there
        if has_events and min(nxt.events) <= 0:
            k = nxt.events.index(min(nxt.events))  # the first of the smallest
            pt, _s = _locate(tr, cur, h, lambda p, _k=k: float(p.events[_k]), nxt)
            _detect(tr, cur, pt or nxt, h, specials, len(pts) - 1)
            end = pt or nxt
            pts.append(end)
            zc_e, lam_e = tr.unscale(end.y)
            specials.append(SpecialPoint(problem.event_names[k], problem.param_name, lam_e, zc_e,
                                         end.ev, len(pts) - 1, float(end.events[k])))
            stop, status = problem.event_names[k], Status.EVENT_STOP
            break
        n_before = len(specials)
        _detect(tr, cur, nxt, h, specials, len(pts) - 1, b_at_h=True)
        if h > GUARD_MIN_STEP and _jumped(specials[n_before:], cur, nxt, lam_n, lam_scale,
                                          st.guard_stability):
            # the corrector landed on another sheet of the branch (two sheets closer than
            # the step, as by a cusp): a shorter step
            del specials[n_before:]
            h *= 0.5
            continue
        pts.append(nxt)
        if len(specials) > n_before and st.stop_on:
            hit = [sp for sp in specials[n_before:] if sp.kind in st.stop_on]
            if hit:
                stop, status = hit[0].kind, Status.SUCCESS
                break
        # step-size adaptation on the number of corrector iterations is implicit in the
        # failures above; grow gently after a success
        h_prev = h
        h = min(st.h_max, h * 1.3)
    X = np.array([p.y for p in pts]) * tr.S
    lam_arr, z_arr = X[:, -1].copy(), X[:, :-1].copy()
    todo = [i for i, p in enumerate(pts) if p._ev is None]
    if todo and problem.eigen_map is None:  # all at once, sorted together
        k = problem.eigen_block
        E = np.linalg.eigvals(np.stack([pts[i].fz[:k, :k] for i in todo])).astype(complex)
        E = np.take_along_axis(E, np.lexsort((E.imag, -E.real), axis=-1), axis=-1)
        for i, e in zip(todo, E, strict=True):
            pts[i]._ev = e
    ev = np.array([p.ev for p in pts])
    specials.sort(key=lambda s: (s.index, s.value))
    return Branch(problem.param_name, lam_arr, z_arr, ev, np.all(ev.real < 0, axis=1),
                  tuple(specials), stop, status, problem.z_names, tr.n_newton)


#: How far [share of ``lam_scale``] a located fold's parameter may lie inside the range of
#: its step's ends (a fold is a turning point: its parameter is the step's extremum).
TURN_TOL = 1e-6


def _jumped(new: Sequence[SpecialPoint], a: _Point, b: _Point, lam_b: float,
            lam_scale: float, guard: bool) -> bool:
    """Must the step from ``a`` to ``b`` (at parameter ``lam_b``; ``new`` the special
    points located on it) be taken again, shorter?

    - A fold on it is no turning point of the step: where the parameter rose at ``a``
      the fold is the step's maximum, else its minimum. A fold inside the step's range
      is the sign change of the fold test where the corrector jumped to another sheet
      of the branch (two sheets closer than the step, as by a cusp).
    - With ``guard`` (the stability guard's runs, which look for the first loss of
      stability): stability changes across the step, but not at exactly one located
      fold or Hopf point. None: a jump (or two crossings unseen); more: which came first
      along the branch is not known (a Hopf point past a fold lies at a smaller
      parameter, on the returning unstable sheet, and would pass for the first loss).
    """
    lam_a = float(a.y[-1]) * lam_scale
    tol = TURN_TOL * lam_scale
    folds = [sp.value for sp in new if sp.kind == "fold"]
    if a.t[-1] > 0:
        if any(v < max(lam_a, lam_b) - tol for v in folds):
            return True
    elif any(v > min(lam_a, lam_b) + tol for v in folds):
        return True
    if not guard or bool(a.ev.real.max() < 0) == bool(b.ev.real.max() < 0):
        return False
    return sum(sp.kind in ("fold", "hopf") for sp in new) != 1


#: Smallest step (scaled arclength) that the stability guard still halves: pairs of
#: crossings closer than about this are not resolved.
GUARD_MIN_STEP = 1e-3


def _hides_instability(p0: _Point, s0: float, p1: _Point, p2: _Point, h: float) -> bool:
    """Between the stable points ``p1`` and ``p2`` (``h`` apart in arclength, ``p0`` the
    point ``s0`` before ``p1``), does the largest real part of the eigenvalues, as the
    quadratic through the three points, rise above zero? Then the step may hide two
    crossings (a Hopf pair or two folds) that the test functions cannot see."""
    s1, s2 = float(p1.ev.real.max()), float(p2.ev.real.max())
    if not (s1 < 0 and s2 < 0):
        return False  # a crossing at an end is seen by the test functions
    s_0 = float(p0.ev.real.max())
    # q(t) = s1 + b t + c t^2 through (-s0, s_0), (0, s1), (h, s2)
    d2 = (s2 - s1) / h
    d0 = (s1 - s_0) / s0 if s0 > 0 else d2
    c = (d2 - d0) / (h + s0) if s0 > 0 else 0.0
    b = d2 - c * h
    if c >= 0:
        return False  # convex: its maximum on the step is at an end
    t = -b / (2 * c)
    return 0 < t < h and s1 + b * t + c * t * t > 0


def _detect(tr: _Tracer, a: _Point, b: _Point, h: float, out: list[SpecialPoint],
            index: int, b_at_h: bool = False) -> None:
    """Locate the sign changes of the test functions between ``a`` and ``b`` (searched
    on arclength (0, h) from ``a``; ``b_at_h``: ``b`` is the point at arclength ``h``, so
    the search reuses it)."""
    p = tr.p
    for kind, va in a.tests.items():
        vb = b.tests[kind]
        # a sign change: va nonzero and the two not of one strict sign (as
        # sign(va) != sign(vb): a zero or NaN vb counts as a change)
        if va == 0 or (va > 0 and vb > 0) or (va < 0 and vb < 0):
            continue
        if kind == "branch_point" and np.sign(a.tests.get("fold", 1)) != np.sign(
                b.tests.get("fold", 1)):
            continue  # the bordered determinant does not change sign at folds; guard anyway
        pt, _ = _locate(tr, a, h, lambda q, _k=kind: q.tests[_k], b if b_at_h else None)
        if pt is None:
            continue
        z, lam = tr.unscale(pt.y)
        freq = 0.0
        nv = None
        name = kind
        if kind == "hopf":
            ev = pt.ev
            crit = ev[np.argmin(np.abs(ev.real))]
            if abs(crit.imag) < 1e-8 or abs(crit.real) > 1e-6 * max(1.0, abs(crit)):
                name = "neutral_saddle"
            else:
                freq = float(abs(crit.imag))
        if kind == "fold" and p.eigen_map is None and p.eigen_block == p.n:
            _, _, vt = np.linalg.svd(pt.fz)
            nv = vt[-1] / np.linalg.norm(vt[-1])
            nv = nv if nv[np.argmax(np.abs(nv))] > 0 else -nv
        out.append(SpecialPoint(name, p.param_name, lam, z, pt.ev, index, pt.tests[kind], freq,
                                nv))


def solve_at_fixed(problem: ContinuationProblem, z: np.ndarray, lam: float, tol: float,
                   max_iter: int, engine: str = "auto") -> np.ndarray | None:
    """A point of ``problem`` at fixed ``lam`` by Newton's method from ``z``.

    First full steps through the problem's corrector Function (the bordered system with
    ``t = e_lam`` fixes ``lam``; ``engine`` as in :class:`ContinuationSettings`), then,
    where that fails or ``engine="python"``, damped Newton (``max_iter`` iterations) in
    Python.

    Returns
    -------
    ndarray or None
        The state with ``|F| <= tol``, or None where neither converged.
    """
    if engine != "python":
        zc = problem.fixed_newton(z, lam, tol, engine)
        if zc is not None:
            return zc
    with np.errstate(over="ignore", invalid="ignore"):  # a diverging try is rejected
        return _newton_fixed_impl(problem, z, lam, tol, max_iter)


def _newton_fixed_impl(problem: ContinuationProblem, z: np.ndarray, lam: float, tol: float,
                       max_iter: int) -> np.ndarray | None:
    z = np.asarray(z, float).copy()
    for _ in range(max_iter):
        f, fz, _ = problem.fj(z, lam)
        if np.linalg.norm(f) <= tol:
            return z
        try:
            dz = np.linalg.solve(fz, -f)
        except np.linalg.LinAlgError:
            return None
        lam_s = 1.0
        n0 = np.linalg.norm(f)
        for _ls in range(20):
            zt = z + lam_s * dz
            ft = problem.fj(zt, lam)[0]
            if np.all(np.isfinite(ft)) and np.linalg.norm(ft) < n0:
                break
            lam_s *= 0.5
        else:
            # no decrease down to a 2^-20 step: stalled (the next iterations would start
            # from the same point); on CommonRoad's cars by a cusp, 25 such iterations
            # cost 40 ms a point
            return None
        z = zt
    f = problem.fj(z, lam)[0]
    return z if np.linalg.norm(f) <= tol else None


def solve_fold(problem: ContinuationProblem, z: Any, lam: float, v: Any | None = None,
               tol: float = 1e-11, max_iter: int = 30) -> tuple[np.ndarray, float, np.ndarray]:
    """Locate a fold by Newton on the augmented system ``F = 0, F_z v = 0, c . v = 1``.

    Independent of the continuation's own fold location (used to cross-check it, and by
    fold-curve continuation). ``c`` is the initial null vector.

    Returns
    -------
    (z, lam, v) at the fold.

    Raises
    ------
    RuntimeError
        If Newton does not reach ``tol``.
    """
    z = np.asarray(z, float)
    n = z.size
    if v is None:
        _, fz, _ = problem.fj(z, lam)
        _, _, vt = np.linalg.svd(fz)
        v = vt[-1]
    v = np.asarray(v, float)
    c = v / (v @ v)
    w = np.r_[z, lam, v]
    for _ in range(max_iter):
        G, JG = problem._fold(w, problem.q, c)
        if np.linalg.norm(G) <= tol:
            return w[:n], float(w[n]), w[n + 1:]
        w = w + np.linalg.solve(JG.reshape(2 * n + 1, 2 * n + 1, order="F"), -G)
    G, _ = problem._fold(w, problem.q, c)
    if np.linalg.norm(G) <= tol:
        return w[:n], float(w[n]), w[n + 1:]
    raise RuntimeError(f"fold system did not converge: |G| = {np.linalg.norm(G):.3g}")

