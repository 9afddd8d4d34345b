"""Simulation of the original (or equivalent) system with wheel lock (see
:mod:`vehstab.models.plant` for the hybrid modes and events).

Each wheel is in one of two modes. *Rolling*: the wheel equation acts in full; an
event at ``w = 0`` switches it to *locked*. *Locked*: ``w = 0`` (so ``kappa = -1``),
its derivative is zero, and an event switches it back to rolling when the lock margin
(spin-up torque ``-Re Fx(kappa=-1, alpha)`` minus the wheel's brake torque) exceeds
``lock_band``. Wheel speeds are never negative. The run stops cleanly when the
total speed falls to ``v_stop``. The integrator is SciPy's LSODA (stiff-aware: it
switches to BDF) or the implicit Radau / BDF methods, always with the exact CasADi
Jacobian: the wheel modes are stiff (an eigenvalue near -1136/vx 1/s).
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from vehstab.core.settings import typed
from vehstab.core.status import Status

from .dynamics import OUTPUT_NAMES, ModelForm
from .energy import EnergyBudget, kinetic_energies
from .parameters import Vehicle, paper_vehicle
from .plant import MAX_OUTPUT_POINTS, HybridPlant, PlantState, SimEvent, SimulationSettings

__all__ = [
    "SimulationSettings",
    "InputSignal",
    "Trajectory",
    "SimEvent",
    "simulate",
    "paper_case",
    "PAPER_CASES",
    "HybridPlant",
    "PlantState",
]

_HALF_PI = float(np.pi / 2)  # |delta| must stay below it: the model's steering domain

#: The paper's simulation cases (MODEL.md): (vx [m/s], vy [m/s], r [rad/s], delta [rad], Tb [N m]).
PAPER_CASES: dict[int, tuple[float, float, float, float, float]] = {
    1: (30.0, 0.1, 0.1, 0.010, 300.0),
    2: (30.0, 0.1, 0.1, 0.015, 300.0),
    3: (30.0, 0.1, 0.1, 0.015, 600.0),
}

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
        if np.any(u[:, 1] < 0):
            i = int(np.argmax(u[:, 1] < 0))
            raise ValueError(f"InputSignal.u: Tb = {u[i, 1]:g} N m at t = {t[i]:g} s is outside "
                             "the allowed range [0, inf)")
        if np.any(np.abs(u[:, 0]) >= _HALF_PI):
            i = int(np.argmax(np.abs(u[:, 0]) >= _HALF_PI))
            raise ValueError(f"InputSignal.u: delta = {u[i, 0]:g} rad at t = {t[i]:g} s is "
                             "outside the allowed range (-pi/2, pi/2)")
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
    n_rhs : int
        Right-hand-side evaluations.
    pose : array (N, 3) or None
        Ground position X, Y [m] and heading psi [rad] (``SimulationSettings(pose=True)``).
    work : array (N, 10) or None
        Accumulated work [J] of the energy budget's powers
        (``SimulationSettings(energy=True)``; see :meth:`energy`).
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
    pose: np.ndarray | None = None
    work: np.ndarray | None = None

    @property
    def success(self) -> bool:
        return self.status.ok

    def energy(self) -> EnergyBudget:
        """The energy budget: kinetic energies at every sample and the accumulated work of
        each power (needs ``SimulationSettings(energy=True)``; 5-state forms)."""
        if self.work is None:
            raise ValueError("energy(): simulate with SimulationSettings(energy=True)")
        return EnergyBudget(self.t, kinetic_energies(self.x, self.p), self.work)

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
        if self.pose is not None:
            cols.update(X=self.pose[:, 0], Y=self.pose[:, 1], psi=self.pose[:, 2])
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
        from vehstab.core.io import atomic_write_text

        return atomic_write_text(path, self.to_csv_text())

    def to_dict(self) -> dict[str, Any]:
        return {
            "t": self.t.tolist(), "x": self.x.tolist(), "u": self.u.tolist(),
            "y": self.y.tolist(), "locked": self.locked.tolist(),
            "status": self.status.value, "message": self.message,
            "events": [e.to_dict() for e in self.events], "form": self.form.value,
            "x_names": list(self.x_names), "p": self.p.tolist(), "n_rhs": self.n_rhs,
            "pose": None if self.pose is None else self.pose.tolist(),
            "work": None if self.work is None else self.work.tolist(),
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
            pose=None if d.get("pose") is None else np.asarray(d["pose"], float),
            work=None if d.get("work") is None else np.asarray(d["work"], float),
        )

    def plot(self, fig: Any = None, title: str | None = None) -> Any:
        """Time histories of states, inputs, slips and forces (see
        :func:`vehstab.models.plots.plot_trajectory`); ``title`` names the run."""
        from .plots import plot_trajectory

        return plot_trajectory(self, fig=fig, title=title)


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
    if not abs(uv[0]) < _HALF_PI:
        raise ValueError(f"delta = {uv[0]:g} rad at t = {t:g} s is outside the allowed range "
                         "(-pi/2, pi/2)")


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
        Never raises on a valid input: an integrator failure is ``status = FAILED``
        with its message.

    Notes
    -----
    The run is a loop of :meth:`HybridPlant.advance` calls between the input's
    breakpoints, so a closed loop stepping a :class:`HybridPlant` with a zero-order-hold
    input reproduces it exactly.

    Examples
    --------
    The paper's case 2 settles to a steady turn while braking:

    >>> from vehstab.models import paper_case, simulate
    >>> x0, u = paper_case(2)
    >>> run = simulate(x0, u, t_final=5.0)
    >>> run.status.value, bool(abs(run.x[-1, 1]) < 1.0), bool(run.x[-1, 0] < x0[0])
    ('success', True, True)
    """
    if not isinstance(t_final, (int, float, np.integer, np.floating)) or isinstance(t_final,
                                                                                 bool):
        raise TypeError(f"t_final must be a number [s], got {type(t_final).__name__}")
    if not (np.isfinite(t_final) and t_final > 0):
        raise ValueError(f"t_final = {t_final!r} s is outside the allowed range (0, inf)")
    if not (np.isfinite(dt) and 0 < dt <= t_final):
        raise ValueError(f"dt = {dt!r} s is outside the allowed range (0, t_final]")
    n_out = int(np.floor(t_final / dt + 1e-9)) + 1
    if n_out > MAX_OUTPUT_POINTS:
        raise ValueError(f"dt = {dt!r} s gives {n_out} output points; the allowed maximum is "
                         f"{MAX_OUTPUT_POINTS} (dt >= {t_final / (MAX_OUTPUT_POINTS - 1):.3g} s)")
    plant = HybridPlant(vehicle, form=form, vx=vx, vx0=vx0, settings=settings)
    state = plant.initial_state(x0)
    ufun, breaks = _as_input(u)
    # constant or zero-order-hold inputs are held on each segment; others are evaluated at t
    piecewise_constant = (u.kind == "zoh") if isinstance(u, InputSignal) else not callable(u)
    t_grid = np.arange(n_out) * dt
    if t_grid[-1] < t_final - 1e-12:
        t_grid = np.r_[t_grid, t_final]
    stops = sorted(set(b for b in breaks if 0.0 < b < t_final)) + [t_final]
    ts: list[np.ndarray] = [np.array([0.0])]
    xs: list[np.ndarray] = [state.xa[None, :]]
    events: list[SimEvent] = []
    status, message = Status.SUCCESS, f"reached t_final = {t_final:g} s"
    n_rhs = 0
    for t_end in stops:
        if t_end <= state.t + 1e-12:
            continue
        uv = ufun(state.t)
        _check_u(uv, state.t)
        useg = uv if piecewise_constant else ufun
        sel = (t_grid > state.t + 1e-12) & (t_grid <= t_end + 1e-12)
        res = plant.advance(state, useg, t_end, t_eval=t_grid[sel])
        n_rhs += res.n_rhs
        events.extend(res.events)
        if res.t.size:
            ts.append(res.t)
            xs.append(res.xa)
        state = res.state
        if res.status is not Status.SUCCESS:
            status, message = res.status, res.message
            break
    T = np.concatenate(ts)
    XA = np.vstack(xs)
    keep = np.r_[True, np.diff(T) > 1e-12]  # event points coinciding with grid points
    T, XA = T[keep], XA[keep]
    X = XA[:, :plant.model.n_x].copy()
    iw = list(plant.model.wheel_index)
    X[:, iw] = np.maximum(X[:, iw], 0.0)
    U = np.array([ufun(tt) for tt in T])
    Y = np.asarray(plant.model.outputs(X.T, U.T, plant.p)).T.reshape(len(T), -1)
    L = _lock_flags(T, X, plant.model.wheel_index, events)
    n = plant.model.n_x
    pose = XA[:, n:n + 3].copy() if plant.settings.pose else None
    k = n + (3 if plant.settings.pose else 0)
    work = XA[:, k:k + 10].copy() if plant.settings.energy else None
    return Trajectory(T, X, U, Y, L, status, message, tuple(events), plant.model.form,
                      plant.model.x_names, plant.p, n_rhs, pose, work)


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
    vehicle = typed(vehicle, Vehicle, "vehicle", paper_vehicle)
    vx, vy, r, delta, tb = PAPER_CASES[case]
    w = vx / vehicle.Re
    return np.array([vx, vy, r, w, w]), np.array([delta, tb])
