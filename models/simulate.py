"""Simulation of the original (or equivalent) system with wheel lock.

Each wheel is in one of two modes. *Rolling*: the wheel equation acts in full; an
event at ``w = 0`` switches it to *locked*. *Locked*: ``w = 0`` (so ``kappa = -1``),
its derivative is zero, and an event switches it back to rolling when the lock margin
(spin-up torque ``-Re Fx(kappa=-1, alpha)`` minus the wheel's brake torque) exceeds
``lock_band``. Wheel speeds are never negative. The run stops cleanly at
``vx = v_stop``. The integrator is SciPy's LSODA (stiff-aware: it switches to BDF) or the
implicit Radau / BDF methods, always with the exact CasADi Jacobian: the wheel modes are
stiff (an eigenvalue near -1136/vx 1/s).
"""

from __future__ import annotations

import dataclasses
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.integrate import solve_ivp

from vehstab._settings import check_keys
from vehstab.status import Status

from .dynamics import OUTPUT_NAMES, ModelForm, build_model
from .fastcall import FastFunction
from .parameters import Vehicle, paper_vehicle

__all__ = [
    "SimulationSettings",
    "InputSignal",
    "Trajectory",
    "SimEvent",
    "simulate",
    "paper_case",
    "PAPER_CASES",
]

#: The paper's simulation cases (MODEL.md): (vx [m/s], vy [m/s], r [rad/s], delta [rad], Tb [N m]).
PAPER_CASES: dict[int, tuple[float, float, float, float, float]] = {
    1: (30.0, 0.1, 0.1, 0.010, 300.0),
    2: (30.0, 0.1, 0.1, 0.015, 300.0),
    3: (30.0, 0.1, 0.1, 0.015, 600.0),
}

_SOLVER_OPTION_KEYS = frozenset({"first_step", "max_step"})


@dataclass(frozen=True)
class SimulationSettings:
    """Integrator settings.

    Attributes
    ----------
    method : {"LSODA", "Radau", "BDF"}
        SciPy stiff-capable method (the wheel modes are stiff). LSODA (compiled, switches
        to BDF when the problem is stiff) is 3-4x faster than Radau at the same accuracy.
    rtol, atol : float
        Relative and absolute tolerance of the integrator (absolute in the states'
        units). The defaults keep the states within about 1e-6 of a tight reference
        over the paper's 5 s cases (see the tests).
    v_stop : float
        Forward speed [m/s] at which a run of a 5-state form stops (terminal event).
    lock_band : float
        Hysteresis band [N m]: a locked wheel rolls again only once its lock margin
        exceeds this.
    solver_options : dict
        Passed unchanged to :func:`scipy.integrate.solve_ivp`; allowed keys
        ``first_step``, ``max_step``.
    """

    method: Literal["Radau", "BDF", "LSODA"] = "LSODA"
    rtol: float = 1e-9
    atol: float = 1e-10
    v_stop: float = 1.0
    lock_band: float = 1.0
    solver_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in ("Radau", "BDF", "LSODA"):
            raise ValueError(f"method must be 'Radau', 'BDF' or 'LSODA', got {self.method!r}")
        for name, lo in (("rtol", 1e-14), ("atol", 0.0)):
            v = getattr(self, name)
            if not (np.isfinite(v) and lo < v < 1):
                raise ValueError(f"{name} = {v!r} is outside the allowed range ({lo:g}, 1)")
        if not (np.isfinite(self.v_stop) and self.v_stop > 0):
            raise ValueError(f"v_stop = {self.v_stop!r} m/s is outside the allowed range (0, inf)")
        if not (np.isfinite(self.lock_band) and self.lock_band >= 0):
            raise ValueError(f"lock_band = {self.lock_band!r} N m is outside [0, inf)")
        bad = set(self.solver_options) - _SOLVER_OPTION_KEYS
        if bad:
            raise ValueError(f"unknown solver_options key(s) {sorted(bad)}; "
                             f"allowed: {sorted(_SOLVER_OPTION_KEYS)}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimulationSettings:
        return cls(**check_keys(cls, d, "simulation"))


@dataclass(frozen=True)
class InputSignal:
    """A time-varying input ``u(t) = (delta [rad], Tb [N m])`` from samples.

    Attributes
    ----------
    t : array (N,)
        Increasing sample times [s].
    u : array (N, 2)
        Samples of ``(delta, Tb)``.
    kind : {"zoh", "linear"}
        Zero-order hold (piecewise constant, value from each sample on) or linear
        interpolation; held constant after the last sample.
    """

    t: np.ndarray
    u: np.ndarray
    kind: Literal["zoh", "linear"] = "zoh"

    def __post_init__(self) -> None:
        t = np.asarray(self.t, float).ravel()
        u = np.asarray(self.u, float).reshape(len(t), -1) if len(t) else np.zeros((0, 2))
        if len(t) == 0 or u.shape[1] != 2:
            raise ValueError("InputSignal needs t (N,) and u (N, 2) with N >= 1")
        if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)) or not np.all(np.isfinite(u)):
            raise ValueError("InputSignal.t must be finite and strictly increasing, u finite")
        if self.kind not in ("zoh", "linear"):
            raise ValueError(f"InputSignal.kind must be 'zoh' or 'linear', got {self.kind!r}")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "u", u)

    def __call__(self, t: float) -> np.ndarray:
        if self.kind == "linear":
            return np.array([np.interp(t, self.t, self.u[:, j]) for j in range(2)])
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return self.u[max(i, 0)].copy()

    @property
    def breakpoints(self) -> np.ndarray:
        """Times where the input is discontinuous (zoh) or kinks (linear)."""
        return self.t


@dataclass(frozen=True)
class SimEvent:
    """A mode switch or stop during a run: time [s], kind and wheel (``"front"``/``"rear"``)."""

    t: float
    kind: Literal["lock", "release", "low_speed"]
    wheel: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Trajectory:
    """A simulated run, sampled on the output grid.

    Attributes
    ----------
    t : array (N,)
        Time [s].
    x : array (N, nx)
        States, columns :attr:`x_names` (vx, vy [m/s], r [rad/s], wf, wr [rad/s]).
    u : array (N, 2)
        Inputs (delta [rad], Tb [N m]).
    y : array (N, 10)
        Slips and forces, columns :data:`~vehstab.models.OUTPUT_NAMES`
        (kappa [-], alpha [rad], forces [N]).
    locked : array (N, 2) of bool
        Front / rear wheel locked.
    status : Status
        ``SUCCESS`` (reached ``t_final``), ``EVENT_STOP`` (low speed) or ``FAILED``.
    message : str
    events : tuple of SimEvent
    form : ModelForm
    p : array
        The parameter vector used.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    locked: np.ndarray
    status: Status
    message: str
    events: tuple[SimEvent, ...]
    form: ModelForm
    x_names: tuple[str, ...]
    p: np.ndarray
    n_rhs: int = 0

    @property
    def success(self) -> bool:
        return self.status.ok

    def columns(self) -> dict[str, np.ndarray]:
        """Every series by name: t, states, inputs, outputs, ``locked_f``, ``locked_r``."""
        cols = {"t": self.t}
        cols.update({n: self.x[:, i] for i, n in enumerate(self.x_names)})
        if "vx" not in cols:
            cols = {"t": self.t, "vx": np.full_like(self.t, self.p[-1]), **{
                n: self.x[:, i] for i, n in enumerate(self.x_names)}}
        cols["delta"] = self.u[:, 0]
        cols["Tb"] = self.u[:, 1]
        cols.update({n: self.y[:, i] for i, n in enumerate(OUTPUT_NAMES)})
        cols["locked_f"] = self.locked[:, 0].astype(int)
        cols["locked_r"] = self.locked[:, 1].astype(int)
        return cols

    def __getitem__(self, name: str) -> np.ndarray:
        cols = self.columns()
        if name not in cols:
            raise KeyError(f"no series {name!r}; have {', '.join(cols)}")
        return cols[name]

    def to_csv_text(self) -> str:
        cols = self.columns()
        buf = io.StringIO()
        buf.write(",".join(cols) + "\n")
        np.savetxt(buf, np.column_stack(list(cols.values())), delimiter=",", fmt="%.10g")
        return buf.getvalue()

    def to_csv(self, path: str | Path) -> Path:
        """Write the columns of :meth:`columns` as CSV, atomically."""
        from vehstab._io import atomic_write_text

        return atomic_write_text(path, self.to_csv_text())

    def to_dict(self) -> dict[str, Any]:
        return {
            "t": self.t.tolist(), "x": self.x.tolist(), "u": self.u.tolist(),
            "y": self.y.tolist(), "locked": self.locked.tolist(),
            "status": self.status.value, "message": self.message,
            "events": [e.to_dict() for e in self.events], "form": self.form.value,
            "x_names": list(self.x_names), "p": self.p.tolist(), "n_rhs": self.n_rhs,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Trajectory:
        return cls(
            t=np.asarray(d["t"], float), x=np.asarray(d["x"], float),
            u=np.asarray(d["u"], float), y=np.asarray(d["y"], float),
            locked=np.asarray(d["locked"], bool), status=Status(d["status"]),
            message=d["message"], events=tuple(SimEvent(**e) for e in d["events"]),
            form=ModelForm(d["form"]), x_names=tuple(d["x_names"]),
            p=np.asarray(d["p"], float), n_rhs=int(d.get("n_rhs", 0)),
        )

    def plot(self, fig: Any = None) -> Any:
        """Time histories of states, slips and forces (see :func:`vehstab.models.plots`)."""
        from .plots import plot_trajectory

        return plot_trajectory(self, fig=fig)


InputLike = Sequence[float] | np.ndarray | InputSignal | Callable[[float], Sequence[float]]


def _as_input(u: InputLike) -> tuple[Callable[[float], np.ndarray], np.ndarray]:
    if isinstance(u, InputSignal):
        return u, u.breakpoints
    if callable(u):
        def fn(t: float, _u: Any = u) -> np.ndarray:
            return np.asarray(_u(t), float).ravel()

        return fn, np.zeros(0)
    arr = np.asarray(u, float).ravel()
    if arr.size != 2 or not np.all(np.isfinite(arr)):
        raise ValueError(f"u must be (delta [rad], Tb [N m]), finite, got {u!r}")
    return (lambda t, _a=arr: _a), np.zeros(0)


def _check_u(uv: np.ndarray, t: float) -> None:
    if uv.size != 2 or not np.all(np.isfinite(uv)):
        raise ValueError(f"u(t={t:g}) must be two finite numbers (delta, Tb), got {uv!r}")
    if uv[1] < 0:
        raise ValueError(f"Tb = {uv[1]:g} N m at t = {t:g} s is outside the allowed range [0, inf)")


def simulate(
    x0: Sequence[float],
    u: InputLike,
    t_final: float = 5.0,
    vehicle: Vehicle | None = None,
    *,
    form: ModelForm | str = ModelForm.ORIGINAL,
    dt: float = 0.01,
    vx: float | None = None,
    vx0: float | None = None,
    settings: SimulationSettings | None = None,
) -> Trajectory:
    """Simulate the vehicle with wheel lock from ``x0`` under input ``u``.

    Parameters
    ----------
    x0 : sequence
        Initial state in the order of the form's ``x_names``: ``(vx, vy, r, wf, wr)``
        [m/s, m/s, rad/s, rad/s, rad/s] (4 states without vx for the equivalent form).
        A wheel speed of 0 starts that wheel locked if its brake holds it.
    u : (delta, Tb), InputSignal or callable ``u(t)``
        Steering angle [rad] and total braking torque [N m] (``Tb >= 0``).
    t_final : float
        End time [s].
    vehicle : Vehicle, optional
        Default: :func:`paper_vehicle`.
    form : ModelForm
        ``"original"`` (default), ``"paper"`` (needs ``vx0``) or ``"equivalent"``
        (needs ``vx``).
    dt : float
        Output sampling step [s] (the integrator chooses its own steps).
    settings : SimulationSettings, optional

    Returns
    -------
    Trajectory
    """
    vehicle = vehicle or paper_vehicle()
    settings = settings or SimulationSettings()
    model = build_model(form)
    p = model.p(vehicle, vx=vx, vx0=vx0)
    x = np.asarray(x0, float).ravel()
    if x.size != model.n_x:
        raise ValueError(f"x0 must have {model.n_x} entries ({', '.join(model.x_names)}), "
                         f"got {x.size}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be finite, got {x.tolist()}")
    iw = model.wheel_index
    if np.any(x[list(iw)] < 0):
        raise ValueError("x0: wheel speeds wf, wr must be >= 0 rad/s")
    if not (np.isfinite(t_final) and t_final > 0):
        raise ValueError(f"t_final = {t_final!r} s is outside the allowed range (0, inf)")
    if not (np.isfinite(dt) and 0 < dt <= t_final):
        raise ValueError(f"dt = {dt!r} s is outside the allowed range (0, t_final]")
    has_vx = model.form is not ModelForm.EQUIVALENT
    if has_vx and x[0] <= settings.v_stop:
        raise ValueError(f"x0: vx = {x[0]:g} m/s must exceed v_stop = {settings.v_stop:g} m/s")
    ufun, breaks = _as_input(u)
    # constant or zero-order-hold inputs are held on each segment; others are evaluated at t
    piecewise_constant = (u.kind == "zoh") if isinstance(u, InputSignal) else not callable(u)

    f, jac, lockf = FastFunction(model.f), FastFunction(model.jac), FastFunction(model.lock)
    n_out = int(np.floor(t_final / dt + 1e-9)) + 1
    t_grid = np.arange(n_out) * dt
    if t_grid[-1] < t_final - 1e-12:
        t_grid = np.r_[t_grid, t_final]

    locked = [False, False]
    counter = [0]
    ts: list[np.ndarray] = []
    xs: list[np.ndarray] = []
    events: list[SimEvent] = []
    wheels = ("front", "rear")

    def margins(t: float, xx: np.ndarray) -> np.ndarray:
        return lockf(xx, ufun(t), p)[0]

    def settle_modes(t: float, xx: np.ndarray) -> None:
        """Decide the mode of each wheel at a (re)start."""
        mg = margins(t, xx)
        for k in range(2):
            if locked[k]:
                if mg[k] > settings.lock_band:
                    locked[k] = False
                    events.append(SimEvent(float(t), "release", wheels[k]))
            elif xx[iw[k]] <= 0.0 and mg[k] <= 0.0:
                locked[k] = True
                xx[iw[k]] = 0.0
                events.append(SimEvent(float(t), "lock", wheels[k]))

    t = 0.0
    stops = sorted(set(b for b in breaks if 0.0 < b < t_final)) + [t_final]
    status, message = Status.SUCCESS, f"reached t_final = {t_final:g} s"
    guard = 0
    while t < t_final - 1e-12:
        guard += 1
        if guard > 2_000:
            status, message = Status.FAILED, "more than 2000 mode switches (chattering)"
            break
        uv = ufun(t)
        _check_u(uv, t)
        # a held (zoh) input is constant on its segment, also at the segment's right end
        held = uv.copy()
        useg = (lambda tt, _c=held: _c) if piecewise_constant else ufun
        settle_modes(t, x)
        for k in range(2):
            if locked[k]:
                x[iw[k]] = 0.0
        mask = np.ones(model.n_x)
        for k in range(2):
            if locked[k]:
                mask[iw[k]] = 0.0
        t_end = next(s for s in stops if s > t + 1e-12)

        def rhs(tt: float, xx: np.ndarray, _mask: np.ndarray = mask, _u: Any = useg) -> np.ndarray:
            counter[0] += 1
            return f(xx, _u(tt), p)[0] * _mask

        def jacobian(tt: float, xx: np.ndarray, _mask: np.ndarray = mask,
                     _u: Any = useg) -> np.ndarray:
            return jac(xx, _u(tt), p)[0] * _mask[:, None]

        evs: list[Callable[[float, np.ndarray], float]] = []
        kinds: list[tuple[str, int | None]] = []
        for k in range(2):
            if locked[k]:
                def ev_rel(tt: float, xx: np.ndarray, _k: int = k, _u: Any = useg) -> float:
                    return float(lockf(xx, _u(tt), p)[0][_k] - settings.lock_band)

                ev_rel.terminal, ev_rel.direction = True, 1.0
                evs.append(ev_rel)
                kinds.append(("release", k))
            else:
                def ev_lock(tt: float, xx: np.ndarray, _k: int = k) -> float:
                    return float(xx[iw[_k]])

                ev_lock.terminal, ev_lock.direction = True, -1.0
                evs.append(ev_lock)
                kinds.append(("lock", k))
        if has_vx:
            def ev_stop(tt: float, xx: np.ndarray) -> float:
                return float(xx[0] - settings.v_stop)

            ev_stop.terminal, ev_stop.direction = True, -1.0
            evs.append(ev_stop)
            kinds.append(("low_speed", None))

        sel = (t_grid > t + 1e-12) & (t_grid <= t_end + 1e-12)
        t_eval = np.unique(np.r_[t_grid[sel], t_end])
        if not ts:
            ts.append(np.array([t]))
            xs.append(x.copy()[None, :])
        sol = solve_ivp(rhs, (t, t_end), x, method=settings.method, jac=jacobian,
                        t_eval=t_eval, events=evs, rtol=settings.rtol,
                        atol=settings.atol, dense_output=False, **settings.solver_options)
        sol_t = np.asarray(sol.t, float).ravel()
        sol_y = np.asarray(sol.y, float).reshape(model.n_x, -1)
        on_grid = np.isin(sol_t, t_grid[sel])
        if on_grid.any():
            ts.append(sol_t[on_grid])
            xs.append(sol_y[:, on_grid].T)
        if sol.status == -1:
            status, message = Status.FAILED, f"integrator failed after t = {t:g} s: {sol.message}"
            break
        if sol.status == 1:  # an event fired
            hit = [(sol.t_events[i][0], i) for i in range(len(evs)) if sol.t_events[i].size]
            te, i = min(hit)
            xe = sol.y_events[i][0].copy()
            kind, k = kinds[i]
            t = float(te)
            x = xe
            if kind == "lock":
                locked[k] = True
                x[iw[k]] = 0.0
                events.append(SimEvent(t, "lock", wheels[k]))
            elif kind == "release":
                locked[k] = False
                events.append(SimEvent(t, "release", wheels[k]))
            else:
                events.append(SimEvent(t, "low_speed"))
                ts.append(np.array([t]))
                xs.append(x[None, :])
                status = Status.EVENT_STOP
                message = f"stopped at t = {t:.6g} s: vx fell to v_stop = {settings.v_stop:g} m/s"
                break
            x[list(iw)] = np.maximum(x[list(iw)], 0.0)
        else:
            t = t_end
            x = sol_y[:, -1].copy()

    T = np.concatenate(ts)
    X = np.vstack(xs)
    # drop duplicate times (event points coinciding with grid points)
    keep = np.r_[True, np.diff(T) > 1e-12]
    T, X = T[keep], X[keep]
    X[:, list(iw)] = np.maximum(X[:, list(iw)], 0.0)
    U = np.array([ufun(tt) for tt in T])
    Y = np.asarray(model.outputs(X.T, U.T, p)).T.reshape(len(T), -1)
    L = _lock_flags(T, X, iw, events)
    return Trajectory(T, X, U, Y, L, status, message, tuple(events), model.form,
                      model.x_names, p, counter[0])


def _lock_flags(T: np.ndarray, X: np.ndarray, iw: tuple[int, int],
                events: list[SimEvent]) -> np.ndarray:
    L = np.zeros((len(T), 2), bool)
    for k, wheel in enumerate(("front", "rear")):
        state = False
        evs = [e for e in events if e.wheel == wheel]
        j = 0
        for n, tt in enumerate(T):
            while j < len(evs) and evs[j].t <= tt + 1e-12:
                state = evs[j].kind == "lock"
                j += 1
            L[n, k] = state and X[n, iw[k]] == 0.0
    return L


def paper_case(case: int, vehicle: Vehicle | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Initial state and input of the paper's simulation case 1, 2 or 3.

    Wheels roll freely: ``w = vx / Re``. Returns ``(x0, u)``.
    """
    if case not in PAPER_CASES:
        raise ValueError(f"case = {case!r} is outside the allowed set {sorted(PAPER_CASES)}")
    vehicle = vehicle or paper_vehicle()
    vx, vy, r, delta, tb = PAPER_CASES[case]
    w = vx / vehicle.Re
    return np.array([vx, vy, r, w, w]), np.array([delta, tb])
