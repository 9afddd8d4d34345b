"""Equilibria of the equivalent system: exact solves, all solutions in a box, stability.

An equilibrium of the frozen-speed system ``f(z; vx, delta, Tb) = 0`` with
``z = (vy, r, wf, wr)`` is found by Newton on the exact Jacobian (CasADi rootfinder); an
Ipopt formulation with bounds on the physical ranges takes over from hard starts. Every
result carries its residual and the eigenvalues of its exact 4 x 4 Jacobian. A solve that
fails raises :class:`NotConvergedError` (status, residual); no unconverged point is ever
returned as an equilibrium.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field
from functools import cache, lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.linalg import eigvals, eigvals_finite
from vehstab.core.settings import check_keys, typed
from vehstab.core.status import Status
from vehstab.models import Vehicle
from vehstab.models.family import function_suffix as _tag
from vehstab.models.family import vehicle_arg
from vehstab.models.fastcall import FastFunction, per_thread_cache

from ._newton import PRUNE_WINDOW, batch_newton, mapped
from .system import (
    FastSystem,
    front_wheel_speed,
    system_functions,
    theta_family,
    theta_names,
    theta_vector,
    wheel_radius,
)

__all__ = [
    "EqType",
    "Equilibrium",
    "EquilibriumSettings",
    "SearchBox",
    "NotConvergedError",
    "classify",
    "equilibrium_from_state",
    "solve_equilibrium",
    "find_equilibria",
    "find_equilibria_at",
    "solve_equilibrium_at",
    "fast_system",
    "EquilibriumGrid",
    "solve_equilibria",
]


class EqType(str, enum.Enum):
    """Type of an equilibrium by its eigenvalues (node/focus: is the eigenvalue with the
    largest real part real?)."""

    STABLE_NODE = "stable_node"
    STABLE_FOCUS = "stable_focus"
    SADDLE = "saddle"
    SADDLE_FOCUS = "saddle_focus"
    UNSTABLE_NODE = "unstable_node"
    UNSTABLE_FOCUS = "unstable_focus"


def classify(eigenvalues: np.ndarray, imag_tol: float = 1e-9) -> EqType:
    """Type of an equilibrium from the eigenvalues of its Jacobian."""
    return _classify_sorted(sorted(np.asarray(eigenvalues, complex).ravel().tolist(),
                                   key=_ev_key), imag_tol)


def _ev_key(e: complex) -> tuple[float, float]:
    return (-e.real, e.imag)


def _classify_sorted(ev: list[complex], imag_tol: float = 1e-9) -> EqType:
    """:func:`classify` on Python complex numbers sorted by decreasing real part (the one
    formula)."""
    lead = ev[0]
    focus = abs(lead.imag) > imag_tol * max(1.0, abs(lead))
    n_pos = 0
    for e in ev:
        if e.real > 0:
            n_pos += 1
    if n_pos == 0:
        return EqType.STABLE_FOCUS if focus else EqType.STABLE_NODE
    if n_pos == len(ev):
        return EqType.UNSTABLE_FOCUS if focus else EqType.UNSTABLE_NODE
    return EqType.SADDLE_FOCUS if focus else EqType.SADDLE


@dataclass(frozen=True)
class SearchBox:
    """The physical box in which equilibria are sought.

    Attributes
    ----------
    vy_max : float
        ``|vy| <= vy_max`` [m/s].
    r_max : float
        ``|r| <= r_max`` [rad/s].
    slip_min, slip_max : float
        Longitudinal slips ``kappa_f, kappa_r`` in ``[slip_min, slip_max]`` [-]; wheel
        speeds are always >= 0.
    """

    vy_max: float = 10.0
    r_max: float = 1.0
    slip_min: float = -1.0
    slip_max: float = 0.0

    def __post_init__(self) -> None:
        for name in ("vy_max", "r_max"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is outside the allowed range (0, inf)")
        if not (-1.0 <= self.slip_min < self.slip_max <= 1.0):
            raise ValueError("slip_min, slip_max must satisfy -1 <= slip_min < slip_max <= 1")

    def contains(self, z: np.ndarray, slips: np.ndarray, tol: float = 1e-9,
                 rolling_slip: float = 0.0) -> bool:
        """Is the state ``z`` with longitudinal slips ``slips`` in the box? ``slip_max``
        is counted from the slip of a wheel rolling free (``rolling_slip``, the model
        family's :attr:`~vehstab.models.family.ModelFamily.rolling_slip`)."""
        in_slip = np.all(slips >= self.slip_min - tol) and np.all(
            slips <= self.slip_max + rolling_slip + tol)
        return bool(abs(z[0]) <= self.vy_max + tol and abs(z[1]) <= self.r_max + tol
                    and z[2] >= -tol and z[3] >= -tol and in_slip)


@dataclass(frozen=True)
class EquilibriumSettings:
    """How equilibria are solved and searched for.

    Attributes
    ----------
    tol : float
        Accept an equilibrium when the 2-norm of the right-hand side (physical units:
        m/s^2 and rad/s^2) is at most this.
    max_iter : int
        Newton iterations.
    method : {"auto", "newton", "ipopt"}
        ``auto``: Newton, and Ipopt from the same start if Newton fails.
    box : SearchBox
        Where equilibria are sought (and where Ipopt's bounds lie).
    n_vy, n_r : int
        Grid of starts in (vy, r) for :func:`find_equilibria`; each is combined with
        rolling (small slip) and sliding (large slip) wheel guesses. The default 11 x 11
        reaches every equilibrium of the box from 8 or more starts at the points checked
        against a dense independent search (tests/test_equilibria.py).
    prune_after : int or None
        In :func:`find_equilibria`, from this Newton iteration on a start whose residual
        did not halve over its last 4 iterations is given up (converging starts quarter
        it per step even at a fold); ``None`` runs every start for ``max_iter``.
    compiled : {"auto", True, False}
        Batched and single solves evaluate generated C of the model (about 4x faster per
        evaluation; compiled once, cached on disk, see
        :func:`vehstab.models.codegen.compile_function`), and :func:`find_equilibria` runs
        each start's whole damped Newton as one C Function (about 3x faster than the
        vectorised solver; the first use on a machine compiles it, about 1 s). ``auto``:
        where a C compiler exists.
    solver_options : dict
        Passed to Ipopt unchanged (e.g. ``{"ipopt.max_iter": 500}``).
    """

    tol: float = 1e-10
    max_iter: int = 60
    method: str = "auto"
    box: SearchBox = field(default_factory=SearchBox)
    n_vy: int = 11
    n_r: int = 11
    prune_after: int | None = 6
    compiled: bool | str = "auto"
    solver_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in ("auto", "newton", "ipopt"):
            raise ValueError(f"method must be 'auto', 'newton' or 'ipopt', got {self.method!r}")
        if not (np.isfinite(self.tol) and 0 < self.tol < 1):
            raise ValueError(f"tol = {self.tol!r} is outside the allowed range (0, 1)")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ValueError(f"max_iter = {self.max_iter!r} must be an integer >= 1")
        for name in ("n_vy", "n_r"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 2):
                raise ValueError(f"{name} = {v!r} must be an integer >= 2")
        for k in self.solver_options:
            if not isinstance(k, str):
                raise ValueError(f"solver_options keys must be strings, got {k!r}")
        if self.compiled not in ("auto", True, False):
            raise ValueError(f"compiled = {self.compiled!r} must be 'auto', True or False")
        if self.prune_after is not None and not (isinstance(self.prune_after, int)
                                                 and self.prune_after >= 1):
            raise ValueError(f"prune_after = {self.prune_after!r} must be an integer >= 1 "
                             "or None")

    @property
    def use_compiled(self) -> bool:
        """Whether solves evaluate compiled C (``compiled``, with ``auto`` resolved)."""
        if self.compiled == "auto":
            return _have_compiler()
        return bool(self.compiled)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EquilibriumSettings:
        d = check_keys(cls, d, "equilibrium")
        if isinstance(d.get("box"), dict):
            d["box"] = SearchBox(**d["box"])
        return cls(**d)


_HAVE_COMPILER: list[Any] = []


def _have_compiler() -> bool:
    if not _HAVE_COMPILER:  # imported on first use (start-up budget), then called directly
        from vehstab.models.codegen import have_compiler

        _HAVE_COMPILER.append(have_compiler)
    return _HAVE_COMPILER[0]()


_DEFAULT_SETTINGS = EquilibriumSettings()


class NotConvergedError(RuntimeError):
    """An equilibrium solve that did not converge: carries ``status``, ``residual``, ``z``."""

    def __init__(self, message: str, status: Status, residual: float, z: np.ndarray) -> None:
        super().__init__(message)
        self.status = status
        self.residual = residual
        self.z = z


@dataclass(frozen=True)
class Equilibrium:
    """A converged equilibrium of the equivalent system.

    Attributes
    ----------
    vx, delta, Tb : float
        Its parameters: frozen speed [m/s], steering angle [rad], braking torque [N m].
    x : ndarray (5,)
        ``(vx, vy, r, wf, wr)`` [m/s, m/s, rad/s, rad/s, rad/s].
    residual : float
        2-norm of the equivalent system's right-hand side [m/s^2, rad/s^2].
    eigenvalues : ndarray (4,) complex
        Of the exact 4 x 4 Jacobian, sorted by decreasing real part [1/s].
    stable : bool
        All real parts < 0.
    type : EqType
    slips : ndarray (4,)
        ``kappa_f, kappa_r`` [-], ``alpha_f, alpha_r`` [rad].
    iterations : int
    method : str
        Which solver produced it (``newton``, ``ipopt``, ``batch-newton``).
    """

    vx: float
    delta: float
    Tb: float
    x: np.ndarray
    residual: float
    eigenvalues: np.ndarray
    stable: bool
    type: EqType
    slips: np.ndarray = field(default_factory=lambda: np.zeros(4))
    iterations: int = 0
    method: str = "newton"

    @property
    def z(self) -> np.ndarray:
        """The 4 states of the equivalent system ``(vy, r, wf, wr)``."""
        return self.x[1:]

    @property
    def status(self) -> Status:
        """Deprecated: an ``Equilibrium`` is always a converged solve (a solve that did not
        converge raises :class:`NotConvergedError`, with its status and residual), so this
        field could only ever be ``SUCCESS``; it goes in the next release."""
        import warnings

        warnings.warn("Equilibrium.status is deprecated: an Equilibrium is always converged "
                      "(a failed solve raises NotConvergedError with its status)",
                      DeprecationWarning, stacklevel=2)
        return Status.SUCCESS

    @property
    def vy(self) -> float:
        return float(self.x[1])

    @property
    def r(self) -> float:
        return float(self.x[2])

    @property
    def wf(self) -> float:
        return float(self.x[3])

    @property
    def wr(self) -> float:
        return float(self.x[4])

    def to_dict(self) -> dict[str, Any]:
        return {
            "vx": float(self.x[0]), "vy": self.vy, "r": self.r, "wf": self.wf, "wr": self.wr,
            "delta": self.delta, "Tb": self.Tb, "residual": self.residual,
            "stable": self.stable, "type": self.type.value,
            "eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
            "kappa_f": float(self.slips[0]), "kappa_r": float(self.slips[1]),
            "alpha_f": float(self.slips[2]), "alpha_r": float(self.slips[3]),
            "iterations": self.iterations, "method": self.method,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Equilibrium:
        ev = np.array([complex(a, b) for a, b in d["eigenvalues"]])
        return cls(
            vx=d["vx"], delta=d["delta"], Tb=d["Tb"],
            x=np.array([d["vx"], d["vy"], d["r"], d["wf"], d["wr"]], float),
            residual=d["residual"], eigenvalues=ev, stable=bool(d["stable"]),
            type=EqType(d["type"]),
            slips=np.array([d.get(k, np.nan)
                            for k in ("kappa_f", "kappa_r", "alpha_f", "alpha_r")]),
            iterations=int(d.get("iterations", 0)), method=d.get("method", "newton"),
        )


# --------------------------------------------------------------------------- helpers
@per_thread_cache
def fast_system(fam: str = "paper") -> FastSystem:
    """This thread's :class:`~vehstab.region.system.FastSystem` of the family ``fam``
    (the equivalent system's ``f`` and Jacobians at microsecond call cost; one per thread
    and family, built once)."""
    return FastSystem(fam)


def fast_system_of(theta: np.ndarray) -> FastSystem:
    """This thread's :class:`~vehstab.region.system.FastSystem` of ``theta``'s family."""
    return fast_system(theta_family(theta).name)


@cache
def _certificate_function(fam: str = "paper") -> ca.Function:
    """``(z, theta) -> (f, f_z, slips)``: everything an Equilibrium records, in one call."""
    fns = system_functions(fam)
    z = ca.SX.sym("z", 4)
    th = ca.SX.sym("theta", len(theta_names(fam)))
    f, fz, _ = fns["FJ"](z, th)
    y = fns["Y"](z, th)
    return ca.Function("eq_cert" + _tag(fam), [z, th], [f, fz, y[:4]])


@per_thread_cache
def _certificate_fast(fam: str = "paper") -> FastFunction:
    return FastFunction(_certificate_function(fam))


def _certificate(z: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    f, fz, sl = _certificate_fast(theta_family(theta).name)(z, theta)
    return f, fz.reshape(4, 4, order="F") if fz.ndim == 1 else fz, sl


def equilibrium_from_state(z: np.ndarray, theta: np.ndarray, *, iterations: int = 0,
                           method: str = "newton") -> Equilibrium:
    """Wrap a converged state ``z`` at parameters ``theta`` (residual and eigenvalues are
    evaluated here, from the exact Jacobian)."""
    return _from_certificate(z, theta, _certificate(z, theta), iterations, method)


def _from_certificate(z: np.ndarray, theta: np.ndarray, cert: tuple, iterations: int,
                      method: str) -> Equilibrium:
    f, fz, sl = cert
    x = np.empty(5)
    x[0] = theta[0]
    x[1:] = z
    return _equilibrium(x, theta, math.sqrt(float(f @ f)), fz, sl, iterations, method)


def _equilibrium(x: np.ndarray, theta: np.ndarray, residual: float, fz: np.ndarray,
                 slips: np.ndarray, iterations: int, method: str,
                 fz_finite: bool = False) -> Equilibrium:
    """The result at the state ``x = (vx, z)`` with Jacobian ``fz`` (4 x 4, or its 16
    entries column by column; ``fz_finite``: known to be finite)."""
    # 16 entries column by column read row by row are f_z^T: the same eigenvalues
    fzt = fz.reshape(4, 4)
    ev = eigvals_finite(fzt) if fz_finite else eigvals(fzt)
    # sorted, classified and checked as Python numbers: a 4-vector costs more in numpy's
    # per-call overhead than in arithmetic (this is most of a single solve's time)
    evl = sorted(ev.tolist(), key=_ev_key)
    # the dataclass's own __init__ sets 12 frozen fields one object.__setattr__ at a time;
    # Equilibrium has no __post_init__, so filling __dict__ is the same object
    eq = object.__new__(Equilibrium)
    eq.__dict__.update(
        vx=float(theta[0]), delta=float(theta[1]), Tb=float(theta[2]), x=x,
        residual=residual, eigenvalues=np.array(evl, complex), stable=evl[0].real < 0,
        type=_classify_sorted(evl), slips=slips,
        iterations=iterations, method=method)
    return eq


#: Newton steps of the single-solve Function (more are taken by the damped
#: Newton fallback).
SINGLE_SOLVE_STEPS = 20


#: Trial step lengths of the compiled line search: ``lam_max * 2**-j``, j < this.
LINE_SEARCH_TRIALS = 8


@lru_cache(maxsize=16)
def _newton_step(tol: float, trials: int = LINE_SEARCH_TRIALS, fam: str = "paper"
                 ) -> ca.Function:
    """``(z, theta, done, r) -> (z_next, moved, done, r_next)`` (packed): one damped
    Newton step on the exact Jacobian, the same rule as
    :func:`~vehstab.region._newton.batch_newton`: the step is cut so the wheel speeds stay
    >= 0, then the longest of ``trials`` halvings that lowers ``|f|`` by the Armijo factor
    ``1 - 1e-4 lam`` is taken; no move once ``|f| <= tol / 100`` (one step past the
    acceptance, to the floating-point floor) or when no trial is accepted (then ``done``).
    ``r`` is carried as the residual ``|f|`` at ``z``; ``r_next`` is the residual at
    ``z_next``. The halvings are evaluated only where the first trial fails, and nothing
    once ``done`` (short-circuit conditionals). ``fam``: the model family."""
    fns = system_functions(fam)
    n_th = len(theta_names(fam))
    z = ca.SX.sym("z", 4)
    th = ca.SX.sym("theta", n_th)
    f, fz, _ = fns["FJ"](z, th)
    nf = ca.norm_2(f)
    dz = -ca.solve(fz, f)
    lam_max = ca.SX(1.0)
    for k in (2, 3):
        lam_max = ca.if_else(z[k] + dz[k] < 0, ca.fmin(lam_max, 0.99 * z[k] / -dz[k]), lam_max)
    z1 = z + lam_max * dz
    nf1 = ca.norm_2(fns["F"](z1, th))
    ok1 = nf1 <= (1 - 1e-4 * lam_max) * nf
    first = ca.Function("eq_step_first" + _tag(fam), [z, th], [z1, ok1, dz, lam_max, nf, nf1])
    # the halvings: lam_max / 2 ... / 2^(K-1)
    dzs, lms, nfs = ca.SX.sym("dz", 4), ca.SX.sym("lam"), ca.SX.sym("nf")
    nxt, moved, rn = z, ca.SX(0), nfs
    for j in reversed(range(1, trials)):
        lam = lms * 0.5**j
        zt = z + lam * dzs
        rt = ca.norm_2(fns["F"](zt, th))
        ok = rt <= (1 - 1e-4 * lam) * nfs
        nxt = ca.if_else(ok, zt, nxt)
        moved = ca.if_else(ok, 1, moved)
        rn = ca.if_else(ok, rt, rn)
    halve = ca.Function("eq_step_halve", [z, th, dzs, lms, nfs],
                        [ca.vertcat(nxt, moved, rn)])
    # the decisions on packed (z, moved, done, r), as conditionals over explicit branch
    # Functions: ``first`` is evaluated once per step and handed to the branch (a
    # short-circuit ``if_else`` on expressions turns each branch into a Function of the
    # free symbols, which re-evaluated ``first`` inside three of them); a converged or
    # stuck point is marked done, and later steps evaluate nothing
    zm = ca.MX.sym("z", 4)
    tm = ca.MX.sym("theta", n_th)
    z1m, dzm, lmm, nfm, nf1m = (ca.MX.sym(n, k) for n, k in (
        ("z1", 4), ("dz", 4), ("lam", 1), ("nf", 1), ("nf1", 1)))
    args = [zm, tm, z1m, dzm, lmm, nfm, nf1m]
    h = halve(zm, tm, dzm, lmm, nfm)
    branch = ca.Function.conditional("eq_step_branch", [
        ca.Function("eq_step_stop", args, [ca.vertcat(zm, 0, 1, nfm)]),
        ca.Function("eq_step_full", args, [ca.vertcat(z1m, 1, 0, nf1m)]),
    ], ca.Function("eq_step_search", args, [ca.vertcat(h[:4], h[4], 1 - h[4], h[5])]))
    inner = 1e-2 * tol  # past tol to the floating-point floor, as batch_newton does
    f1, ok1m, f3, f4, f5, f6 = first(zm, tm)
    which = ca.if_else(f5 <= inner, 0, ca.if_else(ok1m, 1, 2))  # stop, full step, search
    rm = ca.MX.sym("r")  # (the idle branch passes it on; a live step computes its own)
    live = ca.Function("eq_step_live", [zm, tm, rm],
                       [branch(which, zm, tm, f1, f3, f4, f5, f6)])
    idle = ca.Function("eq_step_idle", [zm, tm, rm], [ca.vertcat(zm, 0, 1, rm)])
    dn = ca.MX.sym("done")
    return ca.Function("eq_newton_step_sc" + _tag(fam), [zm, tm, dn, rm],
                       [ca.Function.if_else("eq_step_done", idle, live)(dn, zm, tm, rm)])


#: Layout of the single solve's packed output (:func:`_newton_function`): ``x`` first, so
#: that the state of the result is a slice.
_P_X, _P_ITS, _P_RES, _P_OK = slice(0, 5), 5, 6, 7
_P_F, _P_FZ, _P_SL = slice(8, 12), slice(12, 28), slice(28, 32)


@lru_cache(maxsize=16)
def _newton_function(tol: float, steps: int = SINGLE_SOLVE_STEPS, prune_after: int | None = None,
                     trials: int = LINE_SEARCH_TRIALS, fam: str = "paper") -> ca.Function:
    """``(z0, theta) -> packed``: up to ``steps`` damped Newton steps
    (:func:`_newton_step`) in one Function, then the certificate at the end point (as
    :func:`_certificate_function`), packed in one vector (one copy per call; layout
    ``_P_*``): ``x = (vx, z)``, the steps that moved (CasADi's rootfinder, called
    through its buffers, reports none), the residual ``|f|``, an acceptance flag
    (``|f| <= tol``, both wheel speeds >= 0, ``f_z`` finite), ``f``, ``vec f_z`` and the
    slips. ``prune_after``: the stall rule of
    :func:`~vehstab.region._newton.batch_newton` (from that step on, a start whose
    residual did not halve over the last :data:`~vehstab.region._newton.PRUNE_WINDOW`
    steps is given up). Built in MX around the step Function, so its generated C holds the
    step once."""
    step = _newton_step(tol, trials, fam)
    z0 = ca.MX.sym("z0", 4)
    th = ca.MX.sym("theta", len(theta_names(fam)))
    # one iteration on the state (z, steps moved, done, r, the last four residuals, k),
    # folded ``steps`` times: the C holds one loop, not ``steps`` copies (a graph and a
    # source that take milliseconds to build and hash at every start-up)
    st = ca.MX.sym("state", 12)
    z, its, done, r, hist, k = st[:4], st[4], st[5], st[6], st[7:11], st[11]
    out = step(z, th, done, r)
    rn = out[6]
    done_n = out[5]
    if prune_after is not None:  # stalled: not halved over the last PRUNE_WINDOW steps
        start = max(prune_after, PRUNE_WINDOW)
        done_n = ca.logic_or(done_n, ca.logic_and(k + 1 >= start, rn > 0.5 * hist[0]))
    it_fn = ca.Function("eq_newton_iter", [st, th], [ca.vertcat(
        out[:4], its + out[4], done_n, rn, hist[1:], rn, k + 1)])
    r0 = ca.norm_2(system_functions(fam)["F"](z0, th)) if prune_after is not None else ca.MX(0)
    s0 = ca.vertcat(z0, 0, 0, r0, ca.repmat(r0, 4, 1), 0)
    s_end = it_fn.fold(steps)(s0, ca.repmat(th, 1, steps))
    z, its = s_end[:4], s_end[4]
    f, fz, sl = _certificate_function(fam)(z, th)
    res = ca.norm_2(f)
    # accepted: |f| <= tol, wheels >= 0, and f_z finite (s - s == 0 fails for inf and NaN)
    s = ca.sum1(ca.vec(fz))
    ok = ca.logic_and(ca.logic_and(res <= tol, s - s == 0),
                      ca.logic_and(z[2] >= 0, z[3] >= 0))
    return ca.Function("eq_newton_solve" + _tag(fam), [z0, th],
                       [ca.densify(ca.vertcat(th[0], z, its, res, ok, f, ca.vec(fz), sl))])


class _SingleSolve:
    """One thread's single-solve Function with its buffers (:func:`_single_solve`)."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn = FastFunction(fn)
        self.z0, self.theta = self.fn.input_buffers
        self.out = self.fn.output_buffers[0]
        self.evaluate = self.fn.evaluate


def _each_start(S: _SingleSolve, Z0: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The packed outputs (``_P_*`` rows) of ``S`` from every column of ``Z0``, at one
    ``theta`` (its vector) or one per column (its columns)."""
    n = Z0.shape[1]
    out = np.empty((_P_SL.stop, n))
    shared = theta.ndim == 1
    if shared:
        S.theta[:] = theta
    for j in range(n):
        S.z0[:] = Z0[:, j]
        if not shared:
            S.theta[:] = theta[:, j]
        S.evaluate()
        out[:, j] = S.out
    return out


@per_thread_cache
def _single_solve(tol: float, compiled: bool = False, steps: int = SINGLE_SOLVE_STEPS,
                  prune_after: int | None = None, trials: int = LINE_SEARCH_TRIALS,
                  fam: str = "paper") -> _SingleSolve:
    fn = _newton_function(tol, steps, prune_after, trials, fam)
    if compiled:
        from vehstab.models.codegen import compile_function

        fn = compile_function(fn, "-O2")
    return _SingleSolve(fn)


#: Largest ``max_iter`` whose search runs as one compiled Function per start (its Newton
#: step folded ``max_iter`` times, each evaluated even when idle); larger budgets use the
#: vectorised solver.
SEARCH_MAX_FOLDED = 100

#: Line-search trials of the all-equilibria search: those of
#: :func:`~vehstab.region._newton.batch_newton` (12 halvings).
_SEARCH_TRIALS = 12


def _search(Z0: np.ndarray, theta: np.ndarray, settings: EquilibriumSettings
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Damped Newton from every start (columns of ``Z0``) at one ``theta``, by the rule of
    :func:`~vehstab.region._newton.batch_newton` with ``settings.max_iter`` and
    ``settings.prune_after``: each start through one compiled Function (the step folded;
    a start that has converged, stalled or is stuck evaluates nothing more), or
    the vectorised solver where the model is not compiled (in CasADi's virtual machine
    the vectorised solver is faster: 45 against 78 ms for the default start set) or
    ``max_iter`` exceeds :data:`SEARCH_MAX_FOLDED`. Returns ``(Z, res, its, packed)``
    with the packed certificates (``_P_*`` rows, one column per start) where the compiled
    path ran, else None. Both paths found the same equilibria at 300 random
    ``(vx, delta, Tb)``."""
    compiled = settings.use_compiled
    if settings.max_iter > SEARCH_MAX_FOLDED or not compiled:
        Z, res, its = batch_newton(Z0, theta, settings.tol, settings.max_iter,
                                   compiled=compiled, prune_after=settings.prune_after)
        return Z, res, its, None
    out = _each_start(_single_solve(settings.tol, True, settings.max_iter,
                                    settings.prune_after, _SEARCH_TRIALS,
                                    theta_family(theta).name), Z0, theta)
    res = np.where(out[_P_OK] == 1.0, out[_P_RES], np.inf)
    return out[1:5], res, out[_P_ITS].astype(int), out


_ZSCALE = np.array([1.0, 0.1, 10.0, 10.0])  # variable scaling for Ipopt: m/s, rad/s, rad/s
_RSCALE = np.array([1.0, 1.0, 100.0, 100.0])  # residual scaling: wheel rows are ~100x larger


@lru_cache(maxsize=16)
def _ipopt(options: tuple[tuple[str, Any], ...], fam: str = "paper") -> ca.Function:
    """Bounded least squares ``min |f(z)/s|^2`` on the scaled state, for hard starts."""
    F = system_functions(fam)["F"]
    zs = ca.SX.sym("zs", 4)
    th = ca.SX.sym("theta", len(theta_names(fam)))
    g = F(zs * ca.DM(_ZSCALE), th) / ca.DM(_RSCALE)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-14,
            "ipopt.max_iter": 300, "ipopt.sb": "yes"}
    opts.update(dict(options))
    return ca.nlpsol("eq_ipopt" + _tag(fam), "ipopt", {"x": zs, "p": th, "f": ca.sumsqr(g)}, opts)


def _ipopt_bounds(theta: np.ndarray, box: SearchBox) -> tuple[np.ndarray, np.ndarray]:
    vx, re = theta[0], wheel_radius(theta)
    wmax = vx * (1 + box.slip_max) / re * 1.5 + 1.0
    lo = np.array([-box.vy_max, -box.r_max, 0.0, 0.0])
    hi = np.array([box.vy_max, box.r_max, wmax, wmax])
    return lo / _ZSCALE, hi / _ZSCALE


def _rolling_wheels(z: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The start with its wheels reset to a small braking slip at its own (vy, r)."""
    vx, re = theta[0], wheel_radius(theta)
    vxf = front_wheel_speed(z[0], z[1], theta)
    return np.array([z[0], z[1], max(vxf, 0.1) * 0.98 / re, vx * 0.98 / re])


def default_guess(vehicle: Vehicle, vx: float, delta: float, Tb: float) -> np.ndarray:
    """A cold start: the linear single-track steady state (yaw gain vx / (L (1 + K vx^2)))
    with the wheels at their free-rolling speed."""
    K = vehicle.understeer_gradient
    r = delta * vx / (vehicle.L * (1 + K * vx**2))
    cr = vehicle.cornering_stiffnesses[1]
    # rear slip angle carries m vx r lf / L: alpha_r = -(vy - lr r)/vx
    alpha_r = vehicle.m * vx * r * vehicle.lf / (vehicle.L * cr)
    vy = vehicle.lr * r - alpha_r * vx
    w = vx / vehicle.Re
    return np.array([vy, r, w, w])


# --------------------------------------------------------------------------- solvers
def solve_equilibrium(
    vx: float,
    delta: float,
    Tb: float,
    vehicle: Vehicle | None = None,
    guess: Any = None,
    settings: EquilibriumSettings | None = None,
) -> Equilibrium:
    """Solve for one equilibrium of the equivalent system near ``guess``.

    Parameters
    ----------
    vx : float
        Frozen forward speed [m/s].
    delta : float
        Steering angle [rad].
    Tb : float
        Total braking torque [N m].
    vehicle : Vehicle, optional
        Default :func:`~vehstab.models.paper_vehicle`.
    guess : array_like, optional
        Start ``(vy, r, wf, wr)``; default: the linear single-track steady state.
    settings : EquilibriumSettings, optional

    Returns
    -------
    Equilibrium

    Raises
    ------
    NotConvergedError
        If no solver reached ``settings.tol`` (the error carries status and residual).
    """
    vehicle = vehicle_arg(vehicle)
    settings = settings or _DEFAULT_SETTINGS
    theta = theta_vector(vx, delta, Tb, vehicle)
    z0 = default_guess(vehicle, vx, delta, Tb) if guess is None else np.asarray(guess, float)
    if z0.shape != (4,) or not math.isfinite(sum(z0.tolist())):
        raise ValueError(f"guess must be 4 finite numbers (vy, r, wf, wr), got {guess!r}")
    return solve_equilibrium_at(theta, z0, settings)


def solve_equilibrium_at(theta: np.ndarray, z0: np.ndarray, settings: EquilibriumSettings
                         ) -> Equilibrium:
    """:func:`solve_equilibrium` at a full parameter vector ``theta`` (layout
    :data:`~vehstab.region.THETA_NAMES`, see :func:`~vehstab.region.theta_vector`) from
    the start ``z0`` = (vy, r, wf, wr): the engine under every solve with vehicle
    parameters changed (continuation in ``mu``, sweeps, sensitivities).

    Raises
    ------
    NotConvergedError
        If no solver reached ``settings.tol``.
    """
    if settings.method != "ipopt":
        # (CasADi evaluates: a diverging start gives inf/nan silently, rejected in C)
        S = _single_solve(settings.tol, settings.use_compiled, SINGLE_SOLVE_STEPS, None,
                          LINE_SEARCH_TRIALS, theta_family(theta).name)
        S.z0[:] = z0
        S.theta[:] = theta
        S.evaluate()
        out = S.out.copy()
        if out[_P_OK]:
            return _equilibrium(out[_P_X], theta, float(out[_P_RES]), out[_P_FZ],
                                out[_P_SL], int(out[_P_ITS]), "newton", fz_finite=True)
        z, r = out[1:5], float(out[_P_RES])
    best_z, best_r = z0, float(np.linalg.norm(fast_system_of(theta).f(z0, theta)))
    if settings.method in ("auto", "newton"):
        if np.isfinite(r) and r < best_r:
            best_z, best_r = z, r
        # damped Newton (line search) from the same start
        Z, res, its = batch_newton(z0[:, None], theta, settings.tol, settings.max_iter)
        if res[0] <= settings.tol:
            return equilibrium_from_state(Z[:, 0], theta, iterations=int(its[0]),
                                          method="damped-newton")
        if res[0] < best_r:
            best_z, best_r = Z[:, 0], float(res[0])
    if settings.method in ("auto", "ipopt"):
        solver = _ipopt(tuple(sorted(settings.solver_options.items())),
                        theta_family(theta).name)
        lbx, ubx = _ipopt_bounds(theta, settings.box)
        for start in (z0, _rolling_wheels(z0, theta)):
            sol = solver(x0=np.clip(start / _ZSCALE, lbx, ubx), p=theta, lbx=lbx, ubx=ubx)
            z = np.asarray(sol["x"]).ravel() * _ZSCALE
            # polish with Newton on the exact Jacobian
            Z, res, _ = batch_newton(z[:, None], theta, settings.tol, 20)
            z, r = Z[:, 0], float(res[0])
            if np.isfinite(r) and r <= settings.tol:
                return equilibrium_from_state(
                    z, theta, iterations=int(solver.stats()["iter_count"]), method="ipopt")
            if np.isfinite(r) and r < best_r:
                best_z, best_r = z, r
    raise NotConvergedError(
        f"no equilibrium found from the start (best residual {best_r:.3g} > tol "
        f"{settings.tol:g}) at vx={theta[0]:g}, delta={theta[1]:g}, Tb={theta[2]:g}",
        Status.NOT_CONVERGED, best_r, best_z)


def _starts(theta: np.ndarray, settings: EquilibriumSettings) -> np.ndarray:
    """The designed start set: a (vy, r) grid over the box times wheel guesses on both
    sides of each tyre's force peak (rolling: small slip; sliding: large slip)."""
    box = settings.box
    vx, re = theta[0], wheel_radius(theta)
    vys = np.linspace(-box.vy_max, box.vy_max, settings.n_vy)
    rs = np.linspace(-box.r_max, box.r_max, settings.n_r)
    kap = [k for k in (-0.02, -0.6) if box.slip_min <= k <= box.slip_max] or [
        0.5 * (box.slip_min + box.slip_max)]
    VY, R, KF, KR = (a.ravel() for a in np.meshgrid(vys, rs, kap, kap, indexing="ij"))
    vxf = np.maximum(front_wheel_speed(VY, R, theta), 0.1)
    return np.vstack([VY, R, vxf * (1 + KF) / re, vx * (1 + KR) / re])


def find_equilibria(
    vx: float,
    delta: float,
    Tb: float,
    vehicle: Vehicle | None = None,
    settings: EquilibriumSettings | None = None,
) -> list[Equilibrium]:
    """All equilibria of the equivalent system inside the search box, sorted by vy.

    Method: damped Newton (exact Jacobian) from a designed start set that covers the
    (vy, r) box with wheel guesses on both sides of the tyre peak; converged points are
    kept if inside the box and de-duplicated, with their residuals and eigenvalues at the
    converged state. With the compiled model each start runs through one generated C
    Function (``max_iter`` steps folded, the stall rule of ``prune_after``); otherwise
    all starts advance together in the vectorised solver. Both follow one rule and find
    the same equilibria.

    Parameters
    ----------
    vx, delta, Tb : float
        Frozen speed [m/s], steering angle [rad], braking torque [N m].
    vehicle : Vehicle, optional
    settings : EquilibriumSettings, optional

    Examples
    --------
    Above the fold at 267.08 N m the paper's configuration has three equilibria, one of
    them stable:

    >>> from vehstab.region import find_equilibria
    >>> eqs = find_equilibria(30.0, 0.015, 400.0)
    >>> len(eqs), sum(e.stable for e in eqs), max(e.residual for e in eqs) < 1e-10
    (3, 1, True)
    """
    vehicle = vehicle_arg(vehicle)
    settings = typed(settings, EquilibriumSettings, "settings")
    theta = theta_vector(vx, delta, Tb, vehicle)
    return find_equilibria_at(theta, settings)


def find_equilibria_at(theta: np.ndarray, settings: EquilibriumSettings) -> list[Equilibrium]:
    """:func:`find_equilibria` at a full parameter vector ``theta`` (layout
    :data:`~vehstab.region.THETA_NAMES`): every equilibrium in ``settings.box``, sorted by
    ``vy``."""
    Z0 = _starts(theta, settings)
    Z, res, its, packed = _search(Z0, theta, settings)
    ok = np.flatnonzero(np.isfinite(res) & (res <= settings.tol))
    found: list[int] = []
    while ok.size:  # one representative per cluster of converged starts
        k = ok[0]
        found.append(int(k))
        s = Z[:, k]
        same = np.all(np.abs(Z[:, ok] - s[:, None]) <= 1e-6 * (1 + np.abs(s[:, None])), axis=0)
        ok = ok[~same]
    eqs = []
    roll = theta_family(theta).rolling_slip
    for k in found:
        if packed is not None:  # the certificate at the start's end point, from C
            col = packed[:, k].copy()
            if settings.box.contains(col[1:5], col[_P_SL][:2], rolling_slip=roll):
                eqs.append(_equilibrium(col[_P_X], theta, float(col[_P_RES]), col[_P_FZ],
                                        col[_P_SL], int(its[k]), "batch-newton",
                                        fz_finite=True))
            continue
        cert = _certificate(Z[:, k], theta)
        if settings.box.contains(Z[:, k], cert[2][:2], rolling_slip=roll):
            eqs.append(_from_certificate(Z[:, k], theta, cert, int(its[k]), "batch-newton"))
    return sorted(eqs, key=lambda e: (e.vy, e.r))


@dataclass(frozen=True)
class EquilibriumGrid:
    """Equilibria solved together over arrays of parameters (:func:`solve_equilibria`).

    Attributes
    ----------
    vx, delta, Tb : ndarray (N,)
    x : ndarray (N, 5)
        ``(vx, vy, r, wf, wr)``; NaN rows where not converged.
    residual : ndarray (N,)
    converged : ndarray (N,) bool
    eigenvalues : ndarray (N, 4) complex (NaN where not converged)
    stable : ndarray (N,) bool
    iterations : ndarray (N,) int
    """

    vx: np.ndarray
    delta: np.ndarray
    Tb: np.ndarray
    x: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    eigenvalues: np.ndarray
    stable: np.ndarray
    iterations: np.ndarray

    @property
    def status(self) -> Status:
        """``SUCCESS`` when every point converged, ``NOT_CONVERGED`` when none did, else
        ``PARTIAL`` (the points that did not are :attr:`point_status` ``NOT_CONVERGED``, NaN
        in ``x`` and never stable)."""
        if bool(np.all(self.converged)):
            return Status.SUCCESS
        return Status.PARTIAL if bool(np.any(self.converged)) else Status.NOT_CONVERGED

    @property
    def point_status(self) -> tuple[Status, ...]:
        """Each point's outcome: ``SUCCESS`` or ``NOT_CONVERGED`` (the same vocabulary as
        every solver's)."""
        return tuple(Status.SUCCESS if c else Status.NOT_CONVERGED for c in self.converged)

    def to_dict(self) -> dict[str, Any]:
        return {k: (v.tolist() if not np.iscomplexobj(v) else [[[float(c.real), float(c.imag)]
                                                                for c in row] for row in v])
                for k, v in dataclasses.asdict(self).items()} | {"status": self.status.value}


def solve_equilibria(
    vx: Any,
    delta: Any,
    Tb: Any,
    vehicle: Vehicle | None = None,
    guess: Any = None,
    settings: EquilibriumSettings | None = None,
) -> EquilibriumGrid:
    """Solve many equilibria at once (a grid of parameters), vectorised.

    ``vx, delta, Tb`` broadcast to a common shape (flattened to N); ``guess`` is one start
    (4,) for all or one per point (N, 4); default: the linear single-track guess at each
    point. Points that do not converge are flagged (``converged`` False, NaN state), never
    returned as equilibria.
    """
    vehicle = vehicle_arg(vehicle)
    settings = typed(settings, EquilibriumSettings, "settings")
    V, D, T = (a.ravel() for a in np.broadcast_arrays(np.asarray(vx, float),
                                                      np.asarray(delta, float),
                                                      np.asarray(Tb, float)))
    n = V.size
    base = vehicle.to_vector()
    for name, arr, ok in (("vx", V, V > 0), ("Tb", T, T >= 0),
                          ("delta", D, np.abs(D) < np.pi / 2)):
        if not np.all(np.isfinite(arr) & ok):
            raise ValueError(f"{name} has values outside its allowed range")
    thetas = np.vstack([V, D, T, np.repeat(base[:, None], n, axis=1)])
    if guess is None:
        Z0 = np.column_stack([default_guess(vehicle, v, d, t) for v, d, t in zip(V, D, T,
                                                                                 strict=True)])
        per_point = True
    else:
        g = np.asarray(guess, float)
        per_point = g.size != 4
        Z0 = np.repeat(g.reshape(4, 1), n, axis=1) if g.size == 4 else g.reshape(n, 4).T
    if n > 64 and not per_point:
        Z, res, its, jac = _solve_warm(Z0, thetas, settings)
    else:
        Z, res, its, jac = _solve_each(Z0, thetas, settings)
    conv = np.isfinite(res) & (res <= settings.tol)
    ev = np.full((n, 4), np.nan + 0j)
    if conv.any():
        idx = np.flatnonzero(conv)
        fz = jac[:, idx]
        need = np.flatnonzero(np.isnan(fz[0]))  # not ended on by full Newton steps
        if need.size:
            fz[:, need] = mapped(1, Z[:, idx[need]], thetas[:3, idx[need]], base,
                                 settings.use_compiled)[1]
        E = np.linalg.eigvals(fz.reshape(4, 4, idx.size, order="F").transpose(2, 0, 1))
        order = np.lexsort((E.imag, -E.real), axis=-1)
        ev[idx] = np.take_along_axis(E, order, axis=-1)
    X = np.vstack([V, Z]).T
    X[~conv, 1:] = np.nan
    stable = conv & np.all(ev.real < 0, axis=1)
    return EquilibriumGrid(V, D, T, X, res, conv, ev, stable, its)


def _solve_each(Z0: np.ndarray, thetas: np.ndarray, settings: EquilibriumSettings
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each column from its own start through the single solve's compiled damped Newton
    (:func:`_newton_function`, one call per point); the columns it does not accept go to
    the vectorised damped Newton (:func:`~vehstab.region._newton.batch_newton`, up to
    ``max_iter`` iterations) from the same starts. Returns ``(Z, res, its, vec f_z)``,
    ``f_z`` NaN where not known."""
    n = Z0.shape[1]
    if settings.method == "ipopt":  # (the vectorised damped Newton only, as before)
        out = np.full((_P_SL.stop, n), np.nan)
        out[_P_OK] = 0.0
    else:
        out = _each_start(_single_solve(settings.tol, settings.use_compiled), Z0, thetas)
    ok = out[_P_OK] == 1.0
    Z, res, its = out[1:5].copy(), out[_P_RES].copy(), np.zeros(n, int)
    its[ok] = out[_P_ITS, ok]
    jac = np.where(ok, out[_P_FZ], np.nan)
    bad = np.flatnonzero(~ok)
    if bad.size:
        Zb, rb, ib = batch_newton(Z0[:, bad], thetas[:, bad] if bad.size > 1 else
                                  thetas[:, bad[0]], settings.tol, settings.max_iter,
                                  compiled=settings.use_compiled)
        Z[:, bad], res[bad], its[bad] = Zb, rb, ib
    return Z, res, its, jac


_PARAM_SCALE = np.array([5.0, 0.01, 100.0])  # m/s, rad, N m: "nearby" in (vx, delta, Tb)


def _predict(Z: np.ndarray, thetas: np.ndarray, src: np.ndarray, dst: np.ndarray,
             compiled: bool = False) -> np.ndarray:
    """Starts for ``dst`` from the solutions at ``src`` (one each), with the first-order
    predictor of the implicit function theorem (exact derivatives):
    ``dz = -f_z^-1 f_theta dtheta``, so Newton starts O(dtheta^2) away."""
    uniq, inv = np.unique(src, return_inverse=True)
    _, fz, ft = mapped(2, Z[:, uniq], thetas[:3, uniq], thetas[3:, 0], compiled)
    A = fz.reshape(4, 4, uniq.size, order="F").transpose(2, 0, 1)
    Bt = ft.reshape(4, 3, uniq.size, order="F").transpose(2, 0, 1)
    S = -np.linalg.solve(A, Bt)  # (u, 4, 3): dz / d(vx, delta, Tb)
    dth = thetas[:3, dst] - thetas[:3, src]
    Zp = Z[:, src] + np.einsum("kij,jk->ik", S[inv], dth)
    Zp[2:] = np.maximum(Zp[2:], 0.0)
    return Zp


def _nearest(thetas: np.ndarray, pool: np.ndarray, targets: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    P = thetas[:3].T / _PARAM_SCALE
    _, k = cKDTree(P[pool]).query(P[targets])
    return pool[np.asarray(k, int)]


def _solve_warm(Z0: np.ndarray, thetas: np.ndarray, settings: EquilibriumSettings
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Many points from one cold start, hierarchically: every 64th point is solved cold
    (damped Newton), every 8th from its nearest solved neighbour (scaled (vx, delta, Tb))
    through the exact first-order predictor with full Newton steps, then all others the same
    way; points still failing are warm-started again from the nearest converged point, and
    finally solved from the cold start with the full iteration budget."""
    n = Z0.shape[1]
    tol = settings.tol
    cc = settings.use_compiled
    Z, res, its = Z0.copy(), np.full(n, np.inf), np.zeros(n, int)
    jac = np.full((16, n), np.nan)  # f_z at the returned points, where Newton ended on them
    done = np.zeros(n, bool)
    levels = [np.arange(0, n, 64), np.arange(0, n, 8), np.arange(n)]
    for level, pts in enumerate(levels):
        todo = pts[~done[pts]]
        if todo.size == 0:
            continue
        pool = np.flatnonzero(done & (res <= tol))
        if level == 0 or pool.size == 0:
            Zt, rt, it = batch_newton(Z0[:, todo], thetas[:, todo], tol, settings.max_iter,
                                      compiled=cc)
        else:
            src = _nearest(thetas, pool, todo)
            Zt, rt, it, jt = batch_newton(_predict(Z, thetas, src, todo, cc), thetas[:, todo],
                                          tol, 8, line_search=False, return_jacobian=True,
                                          compiled=cc)
            jac[:, todo] = jt
        Z[:, todo], res[todo], its[todo] = Zt, rt, its[todo] + it
        done[todo] = True
    rest = np.flatnonzero(~(res <= tol))
    pool = np.flatnonzero(res <= tol)
    if rest.size and pool.size:
        src = _nearest(thetas, pool, rest)
        Zr, rr, ir = batch_newton(_predict(Z, thetas, src, rest), thetas[:, rest], tol, 30)
        Z[:, rest], res[rest], its[rest] = Zr, rr, its[rest] + ir
        jac[:, rest] = np.nan
        rest = np.flatnonzero(~(res <= tol))
    if rest.size:
        Zb, rb, ib = batch_newton(Z0[:, rest], thetas[:, rest] if rest.size > 1 else
                                  thetas[:, rest[0]], tol, settings.max_iter)
        Z[:, rest], res[rest], its[rest] = Zb, rb, its[rest] + ib
        jac[:, rest] = np.nan
    return Z, res, its, jac
