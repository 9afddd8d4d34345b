"""The basin of attraction of a stable steady turn: how large a disturbance it survives.

The region says whether a stable steady turn exists at ``(vx, delta, Tb)``; the basin says
which states return to it. Everything here is on the **frozen-speed (equivalent) system**,
the system the region is defined on: 4 states ``z = (vy, r, wf, wr)``, ``vx`` a parameter.

Which equilibrium
    The one on the region's branch connected to straight running (continued in ``delta``
    from the straight equilibrium at ``Tb``, as :func:`~vehstab.region.first_loss` does);
    the other equilibria in the search box are listed. No stable connected equilibrium is a
    :class:`NoStableEquilibrium` error that lists what exists.
The slice and its scaling
    ``vy`` and ``r`` vary, the wheel speeds start at the equilibrium's values. The plane is
    (sideslip ``beta = atan(vy / vx)`` [rad], yaw rate ``r`` [rad/s]), scaled as
    ``s = ((beta - beta*) / beta_scale, (r - r*) / r_scale)`` with ``beta_scale = 0.1 rad``
    and ``r_scale = a_max / vx``, the yaw rate of a steady turn at the car's largest lateral
    acceleration ``a_max = mu (Dy_f + Dy_r) / m`` (0.096 rad/s at 30 m/s on the paper's
    car): a unit step in either direction is a disturbance of the same order.
"Returns to this equilibrium"
    A start is integrated (RK4, fixed step ``dt``, sub-stepped against the wheels' stiff
    modes, a wheel speed never below 0: a locked wheel stays at 0 until its tyre spins it
    up) until one of: it enters a quarter of the level of the sampled Lyapunov estimate
    (half its radius; see below): **returned**; its sideslip exceeds ``spin_sideslip``
    (0.5 rad, the energy verification's spin stop) or it stops being finite: **spun**; it
    stands still (moves less than ``1e-6`` scaled units in 0.1 s) away from the
    equilibrium: **other** attractor; ``t_final`` passes: **undecided**. Only *returned*
    counts as in the basin.
The boundary
    Along ``n_rays`` rays from the equilibrium in the scaled plane: a ladder of
    ``n_bracket`` radii up to the physical box (``|beta| <= sideslip_box``,
    ``|r - r*| <= yaw_box r_scale``) brackets the first start that does not return, then
    bisection narrows the bracket to ``rtol`` of the radius (plus ``atol``). A ray whose
    every start returns up to the box is **open**. All starts of one pass are integrated
    together by one compiled CasADi Function, with early stops.
The second construction
    :func:`basin_grid`: a dense grid of starts in the slice, each classified the same way;
    :meth:`Basin.contains` (inside the rays' boundary) is compared with it in the tests.
The Lyapunov estimate
    ``V(z) = y^T P y`` with ``y = D (z - z*)`` (``D`` the scaling above and wheel speeds in
    units of a 0.05 change of slip, ``vx 0.05 / Re``), ``P`` from the Lyapunov equation of
    the exact Jacobian (``A_s^T P + P A_s = -I``); its level ``c`` is the largest of a
    48-level ladder whose decrease condition ``dV/dt < 0`` holds at every sample below it:
    ``lyapunov_samples`` in all, along directions a quarter of which lie in the slice's
    plane (where a disturbance starts), the rest seeded on the 4-D sphere. An estimate, not
    a proof (proofs are the certified region's): with random 4-D samples alone (8000 of
    them) it held points on its own slice that spin.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cache, lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.settings import check_fields, check_keys, typed
from vehstab.core.status import Status
from vehstab.models import Vehicle
from vehstab.models.family import function_suffix, vehicle_arg

from .equilibria import (
    Equilibrium,
    EquilibriumSettings,
    NotConvergedError,
    find_equilibria_at,
    solve_equilibrium_at,
)
from .system import system_functions, theta_family, theta_names, theta_vector, wheel_radius

__all__ = ["BasinSettings", "Basin", "BasinGrid", "Lyapunov", "NoStableEquilibrium",
           "basin", "basin_grid", "classify_starts", "connected_equilibrium",
           "lyapunov_estimate", "Outcome", "yaw_scale", "MarginMap", "margin_map",
           "sample_trajectories", "StartOutcomes", "start_outcomes", "basin_margins",
           "RUN_SAMPLES"]


class Outcome:
    """Codes of :func:`classify_starts`."""

    RETURNED = 0
    SPUN = 1
    OTHER = 2
    UNDECIDED = 3
    NAMES = ("returned", "spun", "other", "undecided")


class NoStableEquilibrium(ValueError):
    """No stable equilibrium connected to straight running at the operating point; the
    message lists the equilibria there, ``equilibria`` holds them."""

    def __init__(self, message: str, equilibria: tuple[Equilibrium, ...] = ()) -> None:
        super().__init__(message)
        self.equilibria = equilibria


#: Scale of the wheel-speed deviations in the Lyapunov estimate: a change of slip of 0.05.
_SLIP_SCALE = 0.05
#: A start that moves less than this (scaled units) between two checks stands still.
_STILL = 1e-6
#: Integration steps of ``dt`` between two early-stop checks (0.1 s at the default dt).
_STEPS = 10
#: Starts integrated by one call of the compiled chunk Function (and of its small form).
_BATCH = 64
_SMALL = 8


@dataclass(frozen=True)
class BasinSettings:
    """Settings of :func:`basin` and :func:`basin_grid`.

    Attributes
    ----------
    n_rays : int
        Rays in the scaled slice (>= 8).
    n_bracket : int
        Radii of the first ladder along each ray (>= 2).
    rtol, atol : float
        Bisection stops when a ray's bracket is below ``rtol * radius + atol`` (scaled
        units).
    sideslip_scale : float
        ``beta_scale`` [rad] of the slice.
    sideslip_box : float
        Largest ``|beta|`` [rad] of a start (the physical box).
    yaw_box : float
        Largest ``|r - r*|`` of a start, in units of ``r_scale``.
    spin_sideslip : float
        Sideslip [rad] past which a start has spun (must exceed ``sideslip_box``).
    t_final : float or None
        Longest integration of a start [s]; None (default): :func:`horizon`, 8 time
        constants of the slowest of the turn's decay and the saddles' growth, within
        [8, 60] s.
    dt : float
        Integration step [s] (sub-stepped so that ``|lambda| h <= 2/3`` for the Jacobian's
        fastest eigenvalue at the equilibrium, with a 1.5 margin).
    lyapunov_samples : int
        Samples of the Lyapunov decrease condition.
    seed : int
        Seed of those samples.
    equilibrium : EquilibriumSettings
        How equilibria are solved and searched.
    """

    n_rays: int = 64
    n_bracket: int = 8
    rtol: float = 0.01
    atol: float = 1e-3
    sideslip_scale: float = 0.1
    sideslip_box: float = 0.3
    yaw_box: float = 4.0
    spin_sideslip: float = 0.5
    t_final: float | None = None
    dt: float = 0.02
    lyapunov_samples: int = 24000
    seed: int = 0
    equilibrium: EquilibriumSettings = field(default_factory=EquilibriumSettings)

    def __post_init__(self) -> None:
        def need(name: str, ok: bool, rng: str) -> None:
            if not ok:
                raise ValueError(f"basin settings: {name} = {getattr(self, name)!r} is "
                                 f"outside the allowed range {rng}")

        def integer(name: str) -> bool:
            v = getattr(self, name)
            return isinstance(v, int) and not isinstance(v, bool)

        need("n_rays", integer("n_rays") and 8 <= self.n_rays <= 4096, "[8, 4096]")
        need("n_bracket", integer("n_bracket") and 2 <= self.n_bracket <= 64, "[2, 64]")
        need("rtol", 0 < self.rtol < 0.5, "(0, 0.5)")
        need("atol", 0 < self.atol < 1, "(0, 1)")
        need("sideslip_scale", 0 < self.sideslip_scale <= 1, "(0, 1] rad")
        need("sideslip_box", 0 < self.sideslip_box < 1.2, "(0, 1.2) rad")
        need("yaw_box", 0 < self.yaw_box <= 100, "(0, 100] (units of r_scale)")
        need("spin_sideslip", self.sideslip_box < self.spin_sideslip < math.pi / 2,
             "(sideslip_box, pi/2) rad")
        need("t_final", self.t_final is None or 0 < self.t_final <= 600, "(0, 600] s")
        need("dt", 1e-4 <= self.dt <= 0.05, "[1e-4, 0.05] s")
        need("lyapunov_samples", integer("lyapunov_samples")
             and 200 <= self.lyapunov_samples <= 10**7, "[200, 1e7]")
        need("seed", integer("seed") and self.seed >= 0, "[0, inf)")
        if not isinstance(self.equilibrium, EquilibriumSettings):
            raise ValueError("basin settings: equilibrium must be an EquilibriumSettings")

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["equilibrium"] = dataclasses.asdict(self.equilibrium)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BasinSettings:
        d = check_keys(cls, d, "basin")
        if isinstance(d.get("equilibrium"), dict):
            d["equilibrium"] = EquilibriumSettings.from_dict(d["equilibrium"])
        return cls(**d)


def yaw_scale(vx: float, vehicle: Vehicle) -> float:
    """``r_scale = a_max / vx`` [rad/s] with ``a_max`` =
    :attr:`~vehstab.models.Vehicle.max_lateral_acceleration` [m/s^2]."""
    return vehicle.max_lateral_acceleration / float(vx)


def _theta_yaw_scale(theta: np.ndarray) -> float:
    return yaw_scale(float(theta[0]), theta_family(theta).from_vector(theta[3:]))


# ----------------------------------------------------------------------------- integration
@lru_cache(maxsize=32)
def _chunk_function(n_sub: int, batch: int = 64, fam: str = "paper") -> Any:
    """Compiled ``(Z (5 x batch), (theta, dt)) -> Z`` over ``_STEPS`` steps of ``dt``:
    ``Z`` = (vy, r, wf, wr, max |vy| so far); RK4 steps of ``dt / n_sub`` with the wheel
    speeds held >= 0 after each sub-step."""
    from vehstab.models.codegen import compile_function, have_compiler

    F = system_functions(fam)["F"]
    z = ca.SX.sym("z", 5)
    th = ca.SX.sym("theta", len(theta_names(fam)))
    dt = ca.SX.sym("dt")
    n_steps = _STEPS
    hs = dt / n_sub
    x, m = z[:4], z[4]
    for _ in range(n_steps * n_sub):
        k1 = F(x, th)
        k2 = F(x + 0.5 * hs * k1, th)
        k3 = F(x + 0.5 * hs * k2, th)
        k4 = F(x + hs * k3, th)
        x = x + hs / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        x = ca.vertcat(x[0], x[1], ca.fmax(x[2], 0), ca.fmax(x[3], 0))
        m = ca.fmax(m, ca.fabs(x[0]))
    one = ca.Function(f"basin_chunk_{n_sub}{function_suffix(fam)}", [z, ca.vertcat(th, dt)],
                      [ca.vertcat(x, m)])
    fn = one.map(batch)
    return compile_function(fn) if have_compiler() else fn


def horizon(eq: Equilibrium, st: BasinSettings, others: Any = ()) -> float:
    """Longest integration of a start [s]: ``st.t_final``, or (when None) 8 time constants
    of the slowest of the equilibrium's decay and the other equilibria's (saddles')
    slowest growth, within [8, 60] s: near a fold the turn's slowest mode slows down, and a
    start near a saddle's stable manifold lingers there for a time set by the saddle's
    unstable eigenvalue."""
    if st.t_final is not None:
        return float(st.t_final)
    rates = [float(-np.max(np.real(eq.eigenvalues)))]
    for e in others:
        re_ = np.real(np.asarray(e.eigenvalues))
        if np.any(re_ > 0):
            rates.append(float(np.min(re_[re_ > 0])))
    slow = max(min(rates), 1e-9)
    return float(min(max(8.0 / slow, 8.0), 60.0))


def _n_sub(eq: Equilibrium, dt: float) -> int:
    lam = float(np.max(np.abs(eq.eigenvalues)))
    n = 1
    while dt / n * lam > 1.0:
        n *= 2
    return n


@dataclass(frozen=True)
class _Frame:
    """The slice's geometry and the return test at one equilibrium."""

    theta: np.ndarray
    z_eq: np.ndarray
    D: np.ndarray            # scaling of z - z* (4,)
    P: np.ndarray            # Lyapunov matrix in scaled coordinates (4, 4)
    c_return: float          # V below this: returned
    beta_scale: float
    r_scale: float
    n_sub: int
    horizon: float           # longest integration [s]

    @property
    def vx(self) -> float:
        return float(self.theta[0])

    @property
    def beta_eq(self) -> float:
        return math.atan2(self.z_eq[0], self.vx)

    def V(self, Z: np.ndarray) -> np.ndarray:
        """``V`` of states ``Z`` (4, N)."""
        Y = self.D[:, None] * (Z - self.z_eq[:, None])
        return np.einsum("in,ij,jn->n", Y, self.P, Y)

    def states(self, s: np.ndarray) -> np.ndarray:
        """Full states (4, N) of scaled slice points ``s`` (N, 2)."""
        s = np.atleast_2d(s)
        beta = self.beta_eq + s[:, 0] * self.beta_scale
        r = self.z_eq[1] + s[:, 1] * self.r_scale
        Z = np.empty((4, s.shape[0]))
        Z[0] = self.vx * np.tan(beta)
        Z[1] = r
        Z[2] = self.z_eq[2]
        Z[3] = self.z_eq[3]
        return Z

    def scaled(self, vy: Any, r: Any) -> np.ndarray:
        """Scaled slice coordinates (N, 2) of ``(vy [m/s], r [rad/s])``."""
        beta = np.arctan2(np.asarray(vy, float), self.vx)
        return np.column_stack([np.ravel((beta - self.beta_eq) / self.beta_scale),
                                np.ravel((np.asarray(r, float) - self.z_eq[1]) / self.r_scale)])


def _integrate(frame: _Frame, Z0: np.ndarray, st: BasinSettings) -> tuple[np.ndarray, np.ndarray]:
    """Outcome codes and decision times [s] of the starts ``Z0`` (4, N) at one frame."""
    return _integrate_frames([frame], np.zeros(Z0.shape[1], int), Z0, st)


def _integrate_frames(frames: list[_Frame], which: np.ndarray, Z0: np.ndarray,
                      st: BasinSettings) -> tuple[np.ndarray, np.ndarray]:
    """Outcome codes and decision times [s] of the starts ``Z0`` (4, N), start ``i`` judged
    at ``frames[which[i]]`` (its own parameters, equilibrium and return set): starts of
    many operating points integrated in the same batches."""
    n = Z0.shape[1]
    code = np.full(n, Outcome.UNDECIDED, dtype=np.int8)
    when = np.full(n, np.nan)
    if n == 0:
        return code, when
    n_sub = max(f.n_sub for f in frames)
    fams = {theta_family(f.theta).name for f in frames}
    if len(fams) != 1:
        raise ValueError(f"the starts' frames are of several model families {sorted(fams)}")
    fam = fams.pop()
    big, small = _chunk_function(n_sub, _BATCH, fam), _chunk_function(n_sub, _SMALL, fam)
    TH = np.column_stack([np.r_[f.theta, st.dt] for f in frames])[:, which]
    ZE = np.column_stack([f.z_eq for f in frames])[:, which]
    DD = np.column_stack([f.D for f in frames])[:, which]
    PP = np.stack([f.P for f in frames])[which]
    CR = np.array([f.c_return for f in frames])[which]
    VYS = np.array([f.vx for f in frames])[which] * math.tan(st.spin_sideslip)

    def V(Zc: np.ndarray, idx: np.ndarray) -> np.ndarray:
        Y = DD[:, idx] * (Zc - ZE[:, idx])
        return np.einsum("in,nij,jn->n", Y, PP[idx], Y)

    t_chunk = _STEPS * st.dt
    HZ = np.array([f.horizon for f in frames])[which]
    Z = np.vstack([Z0, np.abs(Z0[0])])
    active = np.arange(n)
    v0 = V(Z0, active)  # starts already in the return set
    code[v0 <= CR] = Outcome.RETURNED
    when[v0 <= CR] = 0.0
    active = active[code[active] == Outcome.UNDECIDED]
    single = len(frames) == 1
    n_chunks = int(math.ceil(float(HZ.max()) / t_chunk - 1e-9))
    for k in range(n_chunks):
        active = active[HZ[active] > k * t_chunk + 1e-9]
        if active.size == 0:
            break
        m = active.size
        pad = (-m) % _SMALL
        cols = np.r_[active, np.repeat(active[-1:], pad)]
        Za = Z[:, cols]
        out = np.empty_like(Za)
        j = 0
        while j < Za.shape[1]:  # whole batches, then the rest in small ones
            fn, w = (big, _BATCH) if Za.shape[1] - j >= _BATCH else (small, _SMALL)
            p = TH[:, :1] if single else TH[:, cols[j:j + w]]
            out[:, j:j + w] = np.asarray(fn(Za[:, j:j + w], p))
            j += w
        out = out[:, :m]
        prev = Z[:4, active]
        Z[:, active] = out
        t = (k + 1) * t_chunk
        bad = ~np.all(np.isfinite(out), axis=0) | (out[4] > VYS[active])
        ret = ~bad & (V(np.nan_to_num(out[:4]), active) <= CR[active])
        moved = np.linalg.norm(DD[:, active] * (out[:4] - prev), axis=0)
        still = ~bad & ~ret & (moved < _STILL)
        for mask, c in ((bad, Outcome.SPUN), (ret, Outcome.RETURNED), (still, Outcome.OTHER)):
            idx = active[mask]
            code[idx] = c
            when[idx] = t
        active = active[~(bad | ret | still)]
    return code, when


# ----------------------------------------------------------------------------- Lyapunov
@dataclass(frozen=True)
class Lyapunov:
    """A sampled quadratic Lyapunov estimate of the basin (not a proof).

    ``V(z) = y^T P y``, ``y = scale * (z - z_eq)``; the set ``V <= level`` is the estimate.

    Attributes
    ----------
    z_eq : ndarray (4,)
        The equilibrium (vy [m/s], r [rad/s], wf, wr [rad/s]).
    scale : ndarray (4,)
        ``D``: 1 / (vx beta_scale) [s/m], 1 / r_scale [s/rad], Re / (0.05 vx) twice [s/rad].
    P : ndarray (4, 4)
        Solution of ``A_s^T P + P A_s = -I`` for the scaled Jacobian ``A_s = D A D^-1``.
    level : float
        Largest level whose decrease condition held on every sample below it.
    capped : bool
        No sample violated the condition: ``level`` is the largest level sampled (the box).
    n_samples : int
    seed : int
    """

    z_eq: np.ndarray
    scale: np.ndarray
    P: np.ndarray
    level: float
    capped: bool
    n_samples: int
    seed: int

    def V(self, z: Any) -> np.ndarray:
        """``V`` of states ``z`` ((4,) or (4, N))."""
        Z = np.asarray(z, float)
        Z = Z.reshape(4, -1) if Z.ndim == 1 else Z
        Y = self.scale[:, None] * (Z - self.z_eq[:, None])
        return np.einsum("in,ij,jn->n", Y, self.P, Y)

    def margin(self, z: Any) -> np.ndarray:
        """``1 - sqrt(V / level)``: 1 at the equilibrium, 0 on the estimate's edge, < 0
        outside (dimensionless)."""
        return 1.0 - np.sqrt(self.V(z) / self.level)

    def slice_ellipse(self, n: int = 181) -> np.ndarray:
        """(n, 2) points (vy [m/s], r [rad/s]) of ``V = level`` with the wheels at ``z_eq``."""
        P2 = self.P[:2, :2]
        w, U = np.linalg.eigh(P2)
        a = np.linspace(0, 2 * np.pi, n)
        Y = U @ (np.sqrt(self.level / w)[:, None] * np.vstack([np.cos(a), np.sin(a)]))
        return np.column_stack([self.z_eq[0] + Y[0] / self.scale[0],
                                self.z_eq[1] + Y[1] / self.scale[1]])

    def to_dict(self) -> dict[str, Any]:
        return {"z_eq": self.z_eq.tolist(), "scale": self.scale.tolist(), "P": self.P.tolist(),
                "level": self.level, "capped": self.capped, "n_samples": self.n_samples,
                "seed": self.seed}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Lyapunov:
        d = check_fields(cls, d, "lyapunov")
        return cls(np.asarray(d["z_eq"], float), np.asarray(d["scale"], float),
                   np.asarray(d["P"], float), float(d["level"]), bool(d["capped"]),
                   int(d["n_samples"]), int(d["seed"]))


@cache
def _mapped_F(fam: str = "paper") -> Any:
    from vehstab.models.codegen import compile_function, have_compiler

    # theta is one column for every start (reduce_in): 2.7x faster than mapping it
    fn = system_functions(fam)["F"].map(1024, [False, True], [False])
    return compile_function(fn) if have_compiler() else fn


def _rhs(Z: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """``f`` at the columns of ``Z`` (4, N)."""
    from vehstab.models.fastcall import shared_fast_function

    n = Z.shape[1]
    pad = (-n) % 1024
    Zp = np.hstack([Z, np.repeat(Z[:, -1:], pad, axis=1)]) if pad else Z
    F = shared_fast_function(_mapped_F(theta_family(theta).name))  # buffers, no DM conversions
    out = np.hstack([F(Zp[:, j:j + 1024], theta)[0].reshape(4, 1024, order="F")
                     for j in range(0, Zp.shape[1], 1024)])
    return out[:, :n]


def _scaling(theta: np.ndarray, beta_scale: float, r_scale: float) -> np.ndarray:
    vx, re = theta[0], wheel_radius(theta)
    w = vx * _SLIP_SCALE / re
    return np.array([1.0 / (vx * beta_scale), 1.0 / r_scale, 1.0 / w, 1.0 / w])


#: Levels of the Lyapunov estimate's ladder along each sampled direction.
_N_LEVELS = 48


def lyapunov_estimate(eq: Equilibrium, theta: np.ndarray, *, beta_scale: float = 0.1,
                      r_scale: float | None = None, n_samples: int = 24000, seed: int = 0,
                      top: float | None = None) -> Lyapunov:
    """The sampled quadratic Lyapunov estimate of a stable equilibrium ``eq`` at ``theta``.

    Samples: directions (a quarter of them in the slice's plane, the wheels at ``z_eq``,
    evenly spread; the rest seeded on the unit 3-sphere), each at 48 geometric levels
    from ``1e-6 top`` to ``top`` (default: the level at which the ellipsoid first reaches a
    sideslip of 0.5 rad or a wheel speed of 0); ``n_samples`` in all. The level is the
    largest ladder level below every sample where ``dV/dt >= 0`` (``top`` when none is).
    """
    if not eq.stable:
        raise ValueError("lyapunov_estimate: the equilibrium is not stable (its "
                         f"eigenvalues: {np.round(eq.eigenvalues, 4).tolist()})")
    from scipy.linalg import solve_continuous_lyapunov

    from .equilibria import fast_system_of

    D = _scaling(theta, beta_scale, _theta_yaw_scale(theta) if r_scale is None else r_scale)
    z0 = np.asarray(eq.z, float)
    A = fast_system_of(theta).fj(z0, theta)[1]
    As = (D[:, None] * A) / D[None, :]
    P = solve_continuous_lyapunov(As.T, -np.eye(4))
    P = 0.5 * (P + P.T)
    L = np.linalg.cholesky(P)
    if top is None:
        # the ellipsoid's extent along each coordinate at level 1: sqrt((P^-1)_ii)
        ext = np.sqrt(np.diag(np.linalg.inv(P)))
        lim_vy = theta[0] * math.tan(0.5) - abs(z0[0])
        lims = np.array([lim_vy * D[0], np.inf, z0[2] * D[2], z0[3] * D[3]])
        top = float(np.min(lims / ext) ** 2)
    n_dir = max(8, n_samples // _N_LEVELS)
    n_slice = max(4, n_dir // 4)
    rng = np.random.default_rng(seed)
    Y4 = rng.standard_normal((4, n_dir - n_slice))
    Y4 = np.linalg.solve(L.T, Y4 / np.linalg.norm(Y4, axis=0))      # y^T P y = 1
    a = 2 * np.pi * (np.arange(n_slice) + 0.5) / n_slice
    Y2 = np.zeros((4, n_slice))
    Y2[0], Y2[1] = np.cos(a), np.sin(a)
    Y2 /= np.sqrt(np.einsum("in,ij,jn->n", Y2, P, Y2))
    Y1 = np.hstack([Y2, Y4])                                          # (4, n_dir), V = 1
    levels = top * np.geomspace(1e-6, 1.0, _N_LEVELS)
    Y = (Y1[:, :, None] * np.sqrt(levels)[None, None, :]).reshape(4, -1)
    f = _rhs(z0[:, None] + Y / D[:, None], theta)
    Vdot = 2.0 * np.einsum("in,ij,jn->n", Y, P, D[:, None] * f).reshape(n_dir, _N_LEVELS)
    bad = ~(Vdot < 0)
    if not bad.any():
        return Lyapunov(z0, D, P, top, True, int(n_dir * _N_LEVELS), int(seed))
    first = int(np.min(np.argmax(bad, axis=1)[bad.any(axis=1)]))
    level = float(levels[first - 1]) if first > 0 else 0.0
    return Lyapunov(z0, D, P, level, False, int(n_dir * _N_LEVELS), int(seed))


# ----------------------------------------------------------------------------- equilibrium
def connected_equilibrium(vx: float, delta: float, Tb: float, vehicle: Vehicle | None = None,
                          settings: EquilibriumSettings | None = None, *,
                          branch: Any = None) -> tuple[Equilibrium | None, tuple[Equilibrium, ...]]:
    """The equilibrium at ``(vx [m/s], delta [rad], Tb [N m])`` on the branch connected to
    straight running (continued in ``delta`` from 0 up to its first fold, as the region
    does), or None where that branch does not reach ``delta``; and every equilibrium in
    the search box. A solve that fails raises :class:`~vehstab.region.NotConvergedError`
    (never a silent None). ``branch``: the continued branch of :func:`~vehstab.region.first_loss`
    at this ``(vx, Tb)`` when the caller has it (a margin map reuses one per column)."""
    from .stability import first_loss

    vehicle = vehicle_arg(vehicle)
    es = typed(settings, EquilibriumSettings, "settings")
    theta = theta_vector(vx, delta, Tb, vehicle)
    others = tuple(find_equilibria_at(theta, es))
    if branch is None:
        _, branch = first_loss(vx, Tb, vehicle)
    if branch is None:
        return None, others
    a = abs(float(delta))
    lam = np.asarray(branch.lam, float)
    hit = np.flatnonzero((lam[:-1] <= a) & (lam[1:] >= a))
    if a == 0.0 and lam.size:
        hit = np.array([0]) if lam.size > 1 else np.array([], int)
        z = branch.z[0]
    elif hit.size == 0:
        return None, others
    else:
        i = int(hit[0])
        w = (a - lam[i]) / max(lam[i + 1] - lam[i], 1e-300)
        z = (1 - w) * branch.z[i] + w * branch.z[i + 1]
    z = np.asarray(z, float).copy()
    if delta < 0:  # the model is symmetric: (vy, r) change sign with delta
        z[:2] = -z[:2]
    e = solve_equilibrium_at(theta, z, es)  # NotConvergedError says so, with its residual
    if np.max(np.abs(e.z - z) / (1 + np.abs(z))) > 0.05:
        raise NotConvergedError(
            f"connected_equilibrium: Newton from the branch's point at delta = {delta:g} rad "
            f"went to another equilibrium (vy {z[0]:.4g} -> {e.vy:.4g} m/s)", Status.FAILED,
            e.residual, e.z)
    return e, others


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Basin:
    """The basin of attraction of a stable equilibrium in the (sideslip, yaw-rate) slice.

    Attributes
    ----------
    vx, delta, Tb : float
        Operating point [m/s], [rad], [N m].
    equilibrium : Equilibrium
        The equilibrium whose basin this is.
    others : tuple of Equilibrium
        Every equilibrium found in the search box (this one included).
    angles : ndarray (n,)
        Ray directions [rad] in the scaled slice.
    radius : ndarray (n,)
        Boundary distance along each ray (scaled units): the middle of its bracket.
    radius_in, radius_out : ndarray (n,)
        The bracket: the start at ``radius_in`` returned, the one at ``radius_out`` did not
        (``radius_out`` is the box's edge on an open ray).
    open : ndarray (n,) bool
        Rays whose every start returned up to the box's edge.
    outcome_out : ndarray (n,) int
        What the start at ``radius_out`` did (:class:`Outcome`; -1 on an open ray).
    boundary : ndarray (n, 4)
        The boundary points as full states (vy [m/s], r [rad/s], wf, wr [rad/s]).
    scale : (float, float)
        ``(beta_scale [rad], r_scale [rad/s])``.
    margin : float
        Smallest distance (scaled units) from the equilibrium to the boundary polygon.
    margin_direction : ndarray (2,)
        Unit vector of that direction in the scaled slice.
    area : float
        Area inside the boundary in the (sideslip [rad], r [rad/s]) plane [rad^2/s] (open
        rays counted to the box's edge: a lower bound there).
    lyapunov : Lyapunov
    n_starts : int
        Starts integrated.
    status : Status
        SUCCESS (a failure raises; rays whose outer start was still moving at ``t_final``
        are counted in ``message`` and marked in ``outcome_out``).
    message : str
    settings : BasinSettings
    """

    vx: float
    delta: float
    Tb: float
    equilibrium: Equilibrium
    others: tuple[Equilibrium, ...]
    angles: np.ndarray
    radius: np.ndarray
    radius_in: np.ndarray
    radius_out: np.ndarray
    open: np.ndarray
    outcome_out: np.ndarray
    boundary: np.ndarray
    scale: tuple[float, float]
    margin: float
    margin_direction: np.ndarray
    area: float
    lyapunov: Lyapunov
    n_starts: int
    status: Status
    message: str
    settings: BasinSettings

    @property
    def open_rays(self) -> list[int]:
        """Indices of the open rays."""
        return np.flatnonzero(self.open).tolist()

    def _frame(self) -> tuple[float, float]:
        return math.atan2(self.equilibrium.vy, self.vx), self.equilibrium.r

    def to_scaled(self, vy: Any, r: Any) -> np.ndarray:
        """Scaled slice coordinates (N, 2) of ``(vy [m/s], r [rad/s])``."""
        b0, r0 = self._frame()
        beta = np.arctan2(np.asarray(vy, float), self.vx)
        return np.column_stack([np.ravel((beta - b0) / self.scale[0]),
                                np.ravel((np.asarray(r, float) - r0) / self.scale[1])])

    def distance(self, direction: Any) -> float:
        """Boundary distance (scaled units) along ``direction``: an angle [rad] in the
        scaled slice, or a 2-vector there; linear in the angle between the two nearest
        rays."""
        d = np.asarray(direction, float).ravel()
        ang = float(d[0]) if d.size == 1 else math.atan2(d[1], d[0])
        a = np.r_[self.angles, self.angles[0] + 2 * np.pi]
        rr = np.r_[self.radius, self.radius[0]]
        return float(np.interp(ang % (2 * np.pi), a, rr))

    def distance_to(self, vy: float, r: float) -> tuple[float, float]:
        """``(distance of the start (vy [m/s], r [rad/s]), boundary distance along its
        direction)``, both scaled: the start is inside when the first is smaller."""
        s = self.to_scaled(vy, r)[0]
        return float(np.hypot(*s)), self.distance(s)

    def contains(self, vy: Any, r: Any) -> np.ndarray:
        """Whether slice points ``(vy [m/s], r [rad/s])`` lie inside the rays' boundary."""
        s = self.to_scaled(vy, r)
        rad = np.hypot(s[:, 0], s[:, 1])
        ang = np.arctan2(s[:, 1], s[:, 0]) % (2 * np.pi)
        a = np.r_[self.angles, self.angles[0] + 2 * np.pi]
        rr = np.r_[self.radius, self.radius[0]]
        return rad < np.interp(ang, a, rr)

    def boundary_beta_r(self) -> np.ndarray:
        """The boundary as (n, 2) points (sideslip [rad], r [rad/s])."""
        return np.column_stack([np.arctan2(self.boundary[:, 0], self.vx), self.boundary[:, 1]])

    def plot(self, ax: Any = None, **kw: Any) -> Any:
        from .plots import plot_basin

        return plot_basin(self, ax=ax, **kw)

    def to_dict(self) -> dict[str, Any]:
        return {
            "vx": self.vx, "delta": self.delta, "Tb": self.Tb,
            "equilibrium": self.equilibrium.to_dict(),
            "others": [e.to_dict() for e in self.others],
            "angles": self.angles.tolist(), "radius": self.radius.tolist(),
            "radius_in": self.radius_in.tolist(), "radius_out": self.radius_out.tolist(),
            "open": self.open.tolist(), "outcome_out": self.outcome_out.tolist(),
            "boundary": self.boundary.tolist(), "scale": list(self.scale),
            "margin": self.margin, "margin_direction": self.margin_direction.tolist(),
            "area": self.area, "lyapunov": self.lyapunov.to_dict(), "n_starts": self.n_starts,
            "status": self.status.value, "message": self.message,
            "settings": self.settings.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Basin:
        d = check_fields(cls, d, "basin")
        arr = {k: np.asarray(d[k], float) for k in ("angles", "radius", "radius_in",
                                                     "radius_out", "margin_direction")}
        return cls(float(d["vx"]), float(d["delta"]), float(d["Tb"]),
                   Equilibrium.from_dict(d["equilibrium"]),
                   tuple(Equilibrium.from_dict(e) for e in d["others"]),
                   arr["angles"], arr["radius"], arr["radius_in"], arr["radius_out"],
                   np.asarray(d["open"], bool), np.asarray(d["outcome_out"], int),
                   np.asarray(d["boundary"], float).reshape(-1, 4),
                   (float(d["scale"][0]), float(d["scale"][1])), float(d["margin"]),
                   arr["margin_direction"], float(d["area"]), Lyapunov.from_dict(d["lyapunov"]),
                   int(d["n_starts"]), Status(d["status"]), str(d["message"]),
                   BasinSettings.from_dict(d["settings"]))


def _frame_for(eq: Equilibrium, theta: np.ndarray, st: BasinSettings, others: Any = (),
               ly: Lyapunov | None = None) -> tuple[_Frame, Lyapunov]:
    """The slice's geometry and return test at ``eq``; ``ly``: its Lyapunov estimate when
    the caller has it (else sampled here). An empty estimate (its decrease condition fails
    at the smallest level sampled) is a :class:`~vehstab.region.NotConvergedError`: no
    return test, no basin."""
    r_scale = _theta_yaw_scale(theta)
    if ly is None:
        ly = lyapunov_estimate(eq, theta, beta_scale=st.sideslip_scale, r_scale=r_scale,
                               n_samples=st.lyapunov_samples, seed=st.seed)
    if not ly.level > 0:
        raise NotConvergedError("the Lyapunov estimate is empty: its decrease condition "
                                "fails at the smallest level sampled", Status.FAILED,
                                float("nan"), np.asarray(eq.z, float))
    frame = _Frame(theta, np.asarray(eq.z, float), ly.scale, ly.P, 0.25 * ly.level,
                   st.sideslip_scale, float(r_scale), _n_sub(eq, st.dt),
                   horizon(eq, st, others))
    return frame, ly


def _box_radius(frame: _Frame, angles: np.ndarray, st: BasinSettings) -> np.ndarray:
    """Distance (scaled) along each ray to the physical box's edge."""
    c, s = np.cos(angles), np.sin(angles)
    b0 = frame.beta_eq
    with np.errstate(divide="ignore"):
        rb = np.where(c > 0, (st.sideslip_box - b0) / frame.beta_scale / np.where(c > 0, c, 1),
                      np.where(c < 0, (-st.sideslip_box - b0) / frame.beta_scale
                               / np.where(c < 0, c, 1), np.inf))
        ry = np.where(s != 0, st.yaw_box / np.abs(np.where(s != 0, s, 1)), np.inf)
    return np.minimum(rb, ry)


def classify_starts(z0: Any, vx: float, delta: float, Tb: float,
                    vehicle: Vehicle | None = None, settings: BasinSettings | None = None, *,
                    equilibrium: Equilibrium | None = None) -> tuple[np.ndarray, np.ndarray]:
    """What starts ``z0`` ((4,) or (N, 4): vy [m/s], r [rad/s], wf, wr [rad/s]) of the
    frozen-speed system do with respect to its connected stable equilibrium (or
    ``equilibrium``): :class:`Outcome` codes and the times [s] they were decided."""
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, BasinSettings, "settings")
    theta = theta_vector(vx, delta, Tb, vehicle)
    if equilibrium is not None:
        eq, others = equilibrium, tuple(find_equilibria_at(theta, st.equilibrium))
    else:
        eq, others = _stable_connected(vx, delta, Tb, vehicle, st)
    frame, _ = _frame_for(eq, theta, st, others)
    Z0 = np.atleast_2d(np.asarray(z0, float))
    if Z0.shape[1] != 4:
        raise ValueError(f"z0 must have 4 columns (vy, r, wf, wr), got shape {Z0.shape}")
    return _integrate(frame, Z0.T.copy(), st)


def _stable_connected(vx: float, delta: float, Tb: float, vehicle: Vehicle, st: BasinSettings,
                      branch: Any = None) -> tuple[Equilibrium, tuple[Equilibrium, ...]]:
    eq, others = connected_equilibrium(vx, delta, Tb, vehicle, st.equilibrium, branch=branch)
    if eq is None or not eq.stable:
        listed = "; ".join(f"{e.type.value} at vy = {e.vy:.4g} m/s, r = {e.r:.4g} rad/s"
                           for e in others) or "none in the search box"
        why = ("the branch connected to straight running does not reach this steering angle"
               if eq is None else f"its equilibrium there is a {eq.type.value}")
        raise NoStableEquilibrium(
            f"no stable equilibrium connected to straight running at vx = {vx:g} m/s, "
            f"delta = {delta:g} rad, Tb = {Tb:g} N m ({why}); equilibria there: {listed}. "
            "Pass equilibrium=... to take the basin of another stable one.", others)
    return eq, others


def basin(vx: float, delta: float, Tb: float, vehicle: Vehicle | None = None,
          settings: BasinSettings | None = None, *, equilibrium: Equilibrium | None = None,
          branch: Any = None) -> Basin:
    """The basin of attraction of the stable steady turn at ``(vx [m/s], delta [rad],
    Tb [N m])`` in the (sideslip, yaw-rate) slice of the frozen-speed system.

    Parameters
    ----------
    vx, delta, Tb : float
        Frozen speed [m/s], steering angle [rad], total braking torque [N m].
    vehicle : Vehicle, optional
        Default the paper's.
    settings : BasinSettings, optional
    equilibrium : Equilibrium, optional
        A stable equilibrium at this point to take instead of the connected one.
    branch : Branch, optional
        :func:`~vehstab.region.first_loss`'s branch at ``(vx, Tb)`` (reused by maps).

    Raises
    ------
    NoStableEquilibrium
        No stable equilibrium on the branch connected to straight running (the message
        lists the equilibria that exist).

    Examples
    --------
    >>> from vehstab.region.basin import basin
    >>> b = basin(30.0, 0.012, 250.0)
    >>> b.status.value, b.equilibrium.type.value, 0.2 < b.margin < 1.0
    ('success', 'stable_focus', True)
    """
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, BasinSettings, "settings")
    theta = theta_vector(vx, delta, Tb, vehicle)
    if equilibrium is not None:
        if not isinstance(equilibrium, Equilibrium):
            raise TypeError("equilibrium must be an Equilibrium")
        if not equilibrium.stable:
            raise NoStableEquilibrium(f"the equilibrium given is a {equilibrium.type.value}, "
                                      "not stable")
        eq = equilibrium
        others = tuple(find_equilibria_at(theta, st.equilibrium))
    else:
        eq, others = _stable_connected(vx, delta, Tb, vehicle, st, branch)
    frame, ly = _frame_for(eq, theta, st, others)
    n = st.n_rays
    angles = 2 * np.pi * np.arange(n) / n
    u = np.column_stack([np.cos(angles), np.sin(angles)])
    rmax = _box_radius(frame, angles, st)
    n_starts = 0
    # 1. the ladder, inside out: a ray leaves it at its first start that does not return
    fr = np.arange(1, st.n_bracket + 1) / st.n_bracket
    lo = np.zeros(n)
    hi = rmax.copy()
    out_code = np.full(n, -1)
    going = np.ones(n, bool)
    for f in fr:
        todo = np.flatnonzero(going)
        if todo.size == 0:
            break
        rad = rmax[todo] * f
        c, _ = _integrate(frame, frame.states(u[todo] * rad[:, None]), st)
        n_starts += todo.size
        ok = c == Outcome.RETURNED
        lo[todo[ok]] = rad[ok]
        hi[todo[~ok]] = rad[~ok]
        out_code[todo[~ok]] = c[~ok]
        going[todo[~ok]] = False
    is_open = going
    # 2. bisection
    for _ in range(60):
        todo = np.flatnonzero(~is_open & (hi - lo > st.rtol * lo + st.atol))
        if todo.size == 0:
            break
        mid = 0.5 * (lo[todo] + hi[todo])
        c, _ = _integrate(frame, frame.states(u[todo] * mid[:, None]), st)
        n_starts += todo.size
        ok = c == Outcome.RETURNED
        lo[todo[ok]] = mid[ok]
        hi[todo[~ok]] = mid[~ok]
        out_code[todo[~ok]] = c[~ok]
    radius = np.where(is_open, rmax, 0.5 * (lo + hi))
    pts = u * radius[:, None]
    boundary = frame.states(pts).T.copy()
    # margin: distance from the equilibrium to the closed boundary polygon
    margin, direction = _polygon_margin(pts)
    area = _shoelace(np.column_stack([np.arctan2(boundary[:, 0], vx), boundary[:, 1]]))
    undecided = int(np.sum(out_code == Outcome.UNDECIDED))
    msg = (f"{n} rays, {int(is_open.sum())} open, {n_starts} starts integrated"
           + (f"; on {undecided} rays the outer start was still moving at the horizon "
              f"{frame.horizon:g} s (near a saddle's stable manifold: counted as not "
              "returning)" if undecided else ""))
    return Basin(float(vx), float(delta), float(Tb), eq, others, angles, radius, lo, hi,
                 is_open, out_code, boundary, (frame.beta_scale, frame.r_scale), margin,
                 direction, area, ly, n_starts, Status.SUCCESS, msg, st)


def _shoelace(pts: np.ndarray) -> float:
    """Area of the closed polygon through the rows of ``pts`` (n, 2)."""
    x, y = pts[:, 0], pts[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _polygon_margin(pts: np.ndarray) -> tuple[float, np.ndarray]:
    """Smallest distance from the origin to the closed polygon through ``pts`` (n, 2), and
    the unit vector towards its nearest point."""
    a = pts
    d = np.roll(pts, -1, axis=0) - a
    t = np.clip(-np.einsum("ij,ij->i", a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300),
                0, 1)
    q = a + t[:, None] * d
    dist = np.hypot(q[:, 0], q[:, 1])
    k = int(np.argmin(dist))
    m = float(dist[k])
    return m, (q[k] / m if m > 0 else np.array([1.0, 0.0]))


# ----------------------------------------------------------------------------- grid check
@dataclass(frozen=True)
class BasinGrid:
    """Starts on a grid of the scaled slice, each classified (the basin's second
    construction).

    Attributes
    ----------
    s1, s2 : ndarray
        Scaled sideslip and yaw-rate offsets of the grid's axes.
    vy, r : ndarray (len(s2), len(s1))
        The starts [m/s], [rad/s] (wheels at the equilibrium's speeds).
    outcome : ndarray (len(s2), len(s1)) int
        :class:`Outcome` codes.
    """

    s1: np.ndarray
    s2: np.ndarray
    vy: np.ndarray
    r: np.ndarray
    outcome: np.ndarray

    @property
    def returned(self) -> np.ndarray:
        return self.outcome == Outcome.RETURNED

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k).tolist() for k in ("s1", "s2", "vy", "r", "outcome")}


def basin_grid(b: Basin, n: int = 41, vehicle: Vehicle | None = None) -> BasinGrid:
    """Classify an ``n x n`` grid of starts covering ``b``'s physical box in the slice
    (``|beta| <= sideslip_box``, ``|r - r*| <= yaw_box r_scale``), wheels at the
    equilibrium's speeds: the second construction of the basin, to compare with
    :meth:`Basin.contains`."""
    if not (isinstance(n, int) and 3 <= n <= 1001):
        raise ValueError(f"n = {n!r} must be an integer in [3, 1001]")
    vehicle = vehicle_arg(vehicle)
    st = b.settings
    theta = theta_vector(b.vx, b.delta, b.Tb, vehicle)
    frame, _ = _frame_for(b.equilibrium, theta, st, b.others, b.lyapunov)
    b0 = frame.beta_eq
    s1 = np.linspace(-st.sideslip_box - b0, st.sideslip_box - b0, n) / frame.beta_scale
    s2 = np.linspace(-st.yaw_box, st.yaw_box, n)
    S1, S2 = np.meshgrid(s1, s2)
    Z = frame.states(np.column_stack([S1.ravel(), S2.ravel()]))
    code, _ = _integrate(frame, Z, st)
    return BasinGrid(s1, s2, Z[0].reshape(S1.shape), Z[1].reshape(S1.shape),
                     code.reshape(S1.shape).astype(int))


# ----------------------------------------------------------------------------- margin map
@dataclass(frozen=True)
class MarginMap:
    """The basin margin over a (delta, Tb) grid at one speed.

    Attributes
    ----------
    vx : float
        [m/s].
    delta, Tb : ndarray
        Grid axes [rad], [N m].
    margin : ndarray (len(delta), len(Tb))
        Basin margin (scaled units); 0 where no stable connected equilibrium exists (outside
        the region), NaN where the computation failed.
    area : ndarray (len(delta), len(Tb))
        Basin area [rad^2/s] (0 outside the region).
    open_rays : ndarray (len(delta), len(Tb)) int
    status : Status
        SUCCESS; PARTIAL when some cell's equilibrium solve failed (its margin NaN).
    settings : BasinSettings
    """

    vx: float
    delta: np.ndarray
    Tb: np.ndarray
    margin: np.ndarray
    area: np.ndarray
    open_rays: np.ndarray
    status: Status
    settings: BasinSettings

    def to_csv_text(self) -> str:
        rows = ["delta,Tb,margin,area,open_rays"]
        for i, d in enumerate(self.delta):
            for j, t in enumerate(self.Tb):
                rows.append(f"{d:.10g},{t:.10g},{self.margin[i, j]:.6g},{self.area[i, j]:.6g},"
                            f"{int(self.open_rays[i, j])}")
        return "\n".join(rows) + "\n"

    def to_dict(self) -> dict[str, Any]:
        return {"vx": self.vx, "delta": self.delta.tolist(), "Tb": self.Tb.tolist(),
                "margin": np.where(np.isnan(self.margin), None, self.margin).tolist(),
                "area": self.area.tolist(), "open_rays": self.open_rays.tolist(),
                "status": self.status.value, "settings": self.settings.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MarginMap:
        d = check_fields(cls, {k: v for k, v in d.items() if k != "metadata"}, "margin map")
        delta, tb = np.asarray(d["delta"], float), np.asarray(d["Tb"], float)
        M = np.array([[np.nan if v is None else v for v in row] for row in d["margin"]], float)
        if M.shape != (delta.size, tb.size):
            raise ValueError(f"margin map: margin has shape {M.shape}, the grid is "
                             f"({delta.size}, {tb.size})")
        return cls(float(d["vx"]), delta, tb, M, np.asarray(d["area"], float),
                   np.asarray(d["open_rays"], int), Status(d["status"]),
                   BasinSettings.from_dict(d["settings"]))

    def plot(self, ax: Any = None, region: Any = None) -> Any:
        from .plots import plot_margin_map

        return plot_margin_map(self, ax=ax, region=region)


def _margin_column(job: tuple[Any, ...]) -> list[tuple[float, float, int]]:
    vx, deltas, tb, vehicle, st = job
    from .stability import first_loss

    _, branch = first_loss(vx, tb, vehicle)
    out = []
    for d in deltas:
        try:
            b = basin(vx, float(d), tb, vehicle, st, branch=branch)
            out.append((b.margin, b.area, len(b.open_rays)))
        except NoStableEquilibrium:
            out.append((0.0, 0.0, 0))
        except NotConvergedError:
            out.append((float("nan"), float("nan"), 0))
    return out


def margin_map(vx: float, delta: Any, Tb: Any, vehicle: Vehicle | None = None,
               settings: BasinSettings | None = None, executor: Any = None,
               progress: bool = False) -> MarginMap:
    """The basin margin at every ``(delta [rad], Tb [N m])`` of a grid at ``vx`` [m/s]: one
    work item per ``Tb`` column (its connected branch continued once), on ``executor`` (a
    process pool or a Dask client; None: here)."""
    from vehstab.core.executor import parallel_map

    vehicle = vehicle_arg(vehicle)
    st = typed(settings, BasinSettings, "settings")
    d = np.asarray(delta, float).ravel()
    t = np.asarray(Tb, float).ravel()
    if d.size == 0 or t.size == 0 or not (np.all(np.isfinite(d)) and np.all(np.isfinite(t))):
        raise ValueError("delta and Tb must be non-empty grids of finite numbers")
    if np.any(t < 0):
        raise ValueError("Tb: braking torques must be >= 0 N m")
    jobs = [(float(vx), d, float(tb), vehicle, st) for tb in t]
    cols = parallel_map(_margin_column, jobs, executor, progress, desc=f"margin map ({vx:g} m/s)")
    M = np.array([[c[i][0] for c in cols] for i in range(d.size)])
    A = np.array([[c[i][1] for c in cols] for i in range(d.size)])
    O = np.array([[c[i][2] for c in cols] for i in range(d.size)], int)
    return MarginMap(float(vx), d, t, M, A, O,
                     Status.PARTIAL if np.isnan(M).any() else Status.SUCCESS, st)


def sample_trajectories(b: Basin, vehicle: Vehicle | None = None, n: int = 4,
                        factors: tuple[float, float] = (0.85, 1.15), t_final: float = 8.0
                        ) -> list[tuple[np.ndarray, bool]]:
    """Trajectories from inside and outside ``b``'s boundary, simulated by
    :func:`vehstab.models.simulate` (the equivalent form on SciPy's LSODA with the wheel-lock
    events: an integrator independent of the basin's own), for figures and checks.

    Along ``n`` closed rays spread over the circle, one start at ``factors[0]`` and one at
    ``factors[1]`` times the boundary's distance. Returns ``[(x (N, 4), inside), ...]``.
    """
    from vehstab.models import SimulationSettings, simulate

    vehicle = vehicle_arg(vehicle)
    closed = np.flatnonzero(~b.open)
    if closed.size == 0:
        return []
    pick = closed[np.linspace(0, closed.size - 1, min(n, closed.size)).round().astype(int)]
    b0, r0 = math.atan2(b.equilibrium.vy, b.vx), b.equilibrium.r
    sim = SimulationSettings(max_sideslip=b.settings.spin_sideslip)
    out = []
    for k in pick:
        for fac, inside in ((factors[0], True), (factors[1], False)):
            s = fac * b.radius[k] * np.array([math.cos(b.angles[k]), math.sin(b.angles[k])])
            z0 = [b.vx * math.tan(b0 + s[0] * b.scale[0]), r0 + s[1] * b.scale[1],
                  b.equilibrium.wf, b.equilibrium.wr]
            run = simulate(z0, [b.delta, b.Tb], t_final, vehicle, form="equivalent", vx=b.vx,
                           dt=0.02, settings=sim)
            out.append((run.x, inside))
    return out


# ------------------------------------------------------------------- one start, many cells
@dataclass(frozen=True)
class StartOutcomes:
    """Where one start goes, cell by cell of a (delta, Tb) grid of the frozen-speed system.

    Attributes
    ----------
    connected_stable : ndarray (nd, nt) bool
        A stable equilibrium connected to straight running exists.
    outcome : ndarray (nd, nt) int
        What the start does with respect to it (:class:`Outcome`; -1 where none exists).
    other : ndarray (nd, nt) bool
        The start returns to another stable equilibrium (one not on that branch, or where
        that branch has none).
    time : ndarray (nd, nt)
        When the outcome was decided [s] (NaN: undecided).
    sideslip : ndarray (nd, nt)
        Sideslip ``atan(vy / vx)`` [rad] of the connected stable equilibrium (NaN: none).
    failed : ndarray (nd, nt) bool
        The connected equilibrium's solve failed there: nothing is known of the cell.
    """

    connected_stable: np.ndarray
    outcome: np.ndarray
    other: np.ndarray
    time: np.ndarray
    sideslip: np.ndarray
    failed: np.ndarray

    @property
    def in_basin(self) -> np.ndarray:
        """A stable connected equilibrium exists **and** the start lies in its basin."""
        return self.connected_stable & (self.outcome == Outcome.RETURNED)


def _start_column(job: tuple[Any, ...]) -> list[tuple[bool, int, bool, float, float, bool]]:
    vx, deltas, tb, z0, vehicle, st = job
    from .stability import first_loss

    _, branch = first_loss(vx, tb, vehicle)
    frames: list[_Frame] = []
    rows: list[tuple[int, bool]] = []          # (frame index, is it the connected one)
    info = []
    for i, d in enumerate(deltas):
        theta = theta_vector(vx, float(d), tb, vehicle)
        try:
            eq, others = connected_equilibrium(vx, float(d), tb, vehicle, st.equilibrium,
                                               branch=branch)
            failed = False
        except NotConvergedError:  # said so in `failed`, never taken for "no turn"
            eq, others, failed = None, (), True
        conn = eq is not None and eq.stable
        info.append((conn, math.atan2(eq.vy, vx) if conn else float("nan"), failed))
        cands = [eq] if conn else []
        cands += [e for e in others if e.stable and not (
            conn and np.allclose(e.z, eq.z, rtol=1e-6, atol=1e-9))]
        for k, e in enumerate(cands):
            frames.append(_frame_for(e, theta, st, others)[0])
            rows.append((i, conn and k == 0))
    out = [[info[i][0], -1, False, float("nan"), info[i][1], info[i][2]]
           for i in range(len(deltas))]
    if frames:
        Z0 = np.repeat(np.asarray(z0, float)[:, None], len(frames), axis=1)
        code, when = _integrate_frames(frames, np.arange(len(frames)), Z0, st)
        for (i, is_conn), c, t in zip(rows, code, when, strict=True):
            if is_conn:
                out[i][1], out[i][3] = int(c), float(t)
            elif c == Outcome.RETURNED:
                out[i][2] = True
    return [tuple(o) for o in out]  # type: ignore[misc]


def start_outcomes(z0: Any, vx: float, delta: Any, Tb: Any, vehicle: Vehicle | None = None,
                   settings: BasinSettings | None = None, executor: Any = None,
                   progress: bool = False) -> StartOutcomes:
    """Whether the start ``z0`` = (vy [m/s], r [rad/s], wf, wr [rad/s]) of the frozen-speed
    system at ``vx`` [m/s] lies in the basin of the connected stable equilibrium at every
    ``(delta [rad], Tb [N m])`` of a grid (and whether it returns to another stable one):
    every cell's start integrated in shared batches, one work item per ``Tb`` column on
    ``executor``."""
    from vehstab.core.executor import parallel_map

    vehicle = vehicle_arg(vehicle)
    st = typed(settings, BasinSettings, "settings")
    z = np.asarray(z0, float).ravel()
    if z.size != 4 or not np.all(np.isfinite(z)):
        raise ValueError(f"z0 must be 4 finite numbers (vy, r, wf, wr), got {z.tolist()}")
    d = np.asarray(delta, float).ravel()
    t = np.asarray(Tb, float).ravel()
    jobs = [(float(vx), d, float(tb), z, vehicle, st) for tb in t]
    cols = parallel_map(_start_column, jobs, executor, progress, desc="basin of the start")
    a = np.array(cols, dtype=object).transpose(1, 0, 2)  # (nd, nt, 6)
    return StartOutcomes(a[:, :, 0].astype(bool), a[:, :, 1].astype(int),
                         a[:, :, 2].astype(bool), a[:, :, 3].astype(float),
                         a[:, :, 4].astype(float), a[:, :, 5].astype(bool))


# ----------------------------------------------------------------------------- along a run
#: Samples of the Lyapunov estimate per closed-loop check (fewer than a basin's own: the
#: check runs every few control steps).
RUN_SAMPLES = 2400


def basin_margins(t: Any, x: Any, u: Any, vehicle: Vehicle | None = None, *, every: int = 5,
                  v_min: float = 5.0, n_samples: int = RUN_SAMPLES, road_mu: Any = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Along a run of the original system: at every ``every``-th step, whether the state
    lies in the basin of the equilibrium of the input being applied, and its Lyapunov
    margin there.

    At step ``k`` the frozen-speed system at ``vx = x[k, 0]`` and ``u[k]`` = (delta [rad],
    Tb [N m]) has a stable equilibrium followed from the previous check (Newton from its
    state), else the one connected to straight running; the state ``x[k, 1:5]`` is judged
    by that equilibrium's sampled Lyapunov estimate: margin ``1 - sqrt(V / level)``
    (:meth:`Lyapunov.margin`; >= 0 inside the estimate, which lies inside the basin). A
    state beyond the estimate is integrated (the basin's own test, the input held at the
    frozen speed): in the basin when it returns. ``road_mu`` (N,): the road's friction at
    each step where it changes during the run (default the vehicle's ``mu``).

    Returns
    -------
    t_check : ndarray
        Times [s] of the checks; each stands for the ``every`` steps from it.
    margin : ndarray
        The margins (NaN where no stable equilibrium exists, or below ``v_min`` [m/s], where
        the car is nearly stopped and nothing is judged).
    stable_eq : ndarray bool
        A stable equilibrium existed.
    in_basin : ndarray bool
        The state lay in its basin (inside the estimate, or returning when integrated).
    failed : ndarray bool
        The equilibrium's solve failed at that check (neither inside nor outside).
    """
    vehicle = vehicle_arg(vehicle)
    t = np.asarray(t, float).ravel()
    X = np.asarray(x, float)
    U = np.asarray(u, float)
    if X.ndim != 2 or X.shape[1] < 5 or X.shape[0] != t.size or U.shape[0] != t.size:
        raise ValueError("basin_margins: x must be (N, 5+) and u (N, 2) with N = len(t)")
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every = {every!r} must be an integer >= 1")
    es = EquilibriumSettings()
    st = BasinSettings(lyapunov_samples=n_samples)
    idx = np.arange(0, max(t.size - 1, 1), every)
    margin = np.full(idx.size, np.nan)
    has = np.zeros(idx.size, bool)
    inside = np.zeros(idx.size, bool)
    failed = np.zeros(idx.size, bool)
    mus = None if road_mu is None else np.asarray(road_mu, float).ravel()
    if mus is not None and mus.size != t.size:
        raise ValueError(f"basin_margins: road_mu must hold len(t) = {t.size} values")
    cars: dict[float, Vehicle] = {}
    prev: Equilibrium | None = None
    prev_mu = None
    for n, k in enumerate(idx):
        vx, d, tb = float(X[k, 0]), float(U[k, 0]), float(max(U[k, 1], 0.0))
        mu = vehicle.mu if mus is None else float(mus[k])
        car = cars.setdefault(mu, vehicle if mu == vehicle.mu else
                              vehicle.with_values({"mu": mu}))
        if vx < v_min or mu != prev_mu:
            prev = None  # a new road: start from the connected branch again
        prev_mu = mu
        if vx < v_min:
            continue
        theta = theta_vector(vx, d, tb, car)
        eq = None
        if prev is not None:
            try:
                e = solve_equilibrium_at(theta, prev.z, es)
                eq = e if e.stable else None
            except NotConvergedError:
                eq = None
        if eq is None:
            try:
                e, _ = connected_equilibrium(vx, d, tb, car, es)
            except NotConvergedError:  # said so in `failed`, not taken for "no turn"
                failed[n] = True
                prev = None
                continue
            eq = e if e is not None and e.stable else None
        prev = eq
        if eq is None:
            continue
        has[n] = True
        ly = lyapunov_estimate(eq, theta, n_samples=n_samples)
        margin[n] = float(ly.margin(X[k, 1:5])[0])
        if margin[n] >= 0:
            inside[n] = True
        else:  # beyond the estimate: does the state return with the input held?
            frame, _ = _frame_for(eq, theta, st, ly=ly)
            code, _ = _integrate(frame, X[k, 1:5].reshape(4, 1).copy(), st)
            inside[n] = bool(code[0] == Outcome.RETURNED)
    return t[idx], margin, has, inside, failed
