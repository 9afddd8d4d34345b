"""The hybrid plant: one interval of the vehicle with wheel lock, as a reusable step.

Each wheel is in one of two modes. *Rolling*: the wheel equation acts in full; an event at
``w = 0`` switches it to *locked*. *Locked*: ``w = 0`` (so ``kappa = -1``), its derivative
is zero, and an event switches it back to rolling when the lock margin (spin-up torque
``-Re Fx(kappa=-1, alpha)`` minus the wheel's brake torque) exceeds ``lock_band``. Wheel
speeds are never negative. A 5-state run stops cleanly when the total speed
``hypot(vx, vy)`` falls to ``v_stop``, and (if ``max_sideslip`` is set) when the body
sideslip ``|atan2(vy, vx)|`` exceeds it: a spin.

:func:`~vehstab.models.simulate` is a loop of :meth:`HybridPlant.advance` calls between the
input's breakpoints; a closed loop calls the same method once per control interval, so the
two agree exactly. The integrator is SciPy's LSODA (or Radau / BDF) with the exact CasADi
Jacobian (the wheel modes are stiff: an eigenvalue near -1136/vx 1/s). LSODA's dense output
does not reproduce the ends of a step exactly, which can make SciPy's event bracketing fail
("f(a) and f(b) must have different signs"); such an interval is integrated again with Radau
(whose dense output interpolates the ends), and a second failure is reported as
``Status.FAILED`` with its message, never raised.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import Any, Literal

import casadi as ca
import numpy as np

from vehstab.core.settings import check_keys, typed
from vehstab.core.status import Status

from .dynamics import ModelForm, VehicleModel
from .fastcall import FastFunction
from .parameters import Vehicle, paper_vehicle

__all__ = ["SimulationSettings", "SimEvent", "PlantState", "StepResult", "HybridPlant",
           "MAX_OUTPUT_POINTS", "pose_rates"]

#: Largest number of output samples one run may ask for (``t_final / dt``).
MAX_OUTPUT_POINTS = 2_000_000

_SOLVER_OPTION_KEYS = frozenset({"first_step", "max_step"})
_WHEELS = ("front", "rear")


@dataclass(frozen=True)
class SimulationSettings:
    """Integrator and hybrid-mode settings.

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
        Total speed ``hypot(vx, vy)`` [m/s] at which a run of a 5-state form stops
        (terminal event).
    lock_band : float
        Hysteresis band [N m]: a locked wheel rolls again only once its lock margin
        exceeds this.
    max_sideslip : float or None
        Body sideslip ``|atan2(vy, vx)|`` [rad] at which a run stops as a spin (``None``:
        no spin stop; the closed loop uses 0.5 rad); in the frozen-speed form ``vx`` is its
        parameter (before, that form ignored the setting).
    pose : bool
        Also integrate the ground pose X, Y [m] and heading psi [rad].
    energy : bool
        Also integrate the work of every power of the energy budget
        (:mod:`vehstab.models.energy`; 5-state forms).
    max_switches : int
        Mode switches allowed in one run or interval before it is declared chattering.
    solver_options : dict
        Passed unchanged to :func:`scipy.integrate.solve_ivp`; allowed keys
        ``first_step``, ``max_step``.
    """

    method: Literal["Radau", "BDF", "LSODA"] = "LSODA"
    rtol: float = 1e-9
    atol: float = 1e-10
    v_stop: float = 1.0
    lock_band: float = 1.0
    max_sideslip: float | None = None
    pose: bool = False
    energy: bool = False
    max_switches: int = 2000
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
        if self.max_sideslip is not None and not (0 < self.max_sideslip <= np.pi / 2):
            raise ValueError(f"max_sideslip = {self.max_sideslip!r} rad is outside the allowed "
                             "range (0, pi/2] (or None)")
        for name in ("pose", "energy"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not (isinstance(self.max_switches, int) and self.max_switches >= 1):
            raise ValueError(f"max_switches = {self.max_switches!r} must be an integer >= 1")
        bad = set(self.solver_options) - _SOLVER_OPTION_KEYS
        if bad:
            raise ValueError(f"unknown solver_options key(s) {sorted(bad)}; "
                             f"allowed: {sorted(_SOLVER_OPTION_KEYS)}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimulationSettings:
        return cls(**check_keys(cls, d, "simulation"))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SimEvent:
    """A mode switch or stop: time [s], kind and wheel (``"front"``/``"rear"``)."""

    t: float
    kind: Literal["lock", "release", "low_speed", "spin"]
    wheel: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class PlantState:
    """The hybrid state between two steps.

    Attributes
    ----------
    t : float
        Time [s].
    xa : ndarray
        Model states (the form's ``x_names``), followed by ``X, Y [m], psi [rad]`` when the
        plant integrates the pose, then the 10 accumulated works [J] with ``energy``.
    locked : (bool, bool)
        Front / rear wheel locked.
    stopped : str
        ``""`` while running; ``"low_speed"``, ``"spin"`` or ``"failed"`` once the run has
        ended (further steps do nothing).
    """

    t: float
    xa: np.ndarray
    locked: tuple[bool, bool] = (False, False)
    stopped: str = ""

    @property
    def running(self) -> bool:
        return not self.stopped


@dataclass(frozen=True)
class StepResult:
    """Outcome of :meth:`HybridPlant.advance`.

    Attributes
    ----------
    state : PlantState
        The state at the end of the interval (or where the run stopped).
    t, xa : ndarray
        Samples at the requested ``t_eval`` times reached (and the stop point, if any).
    events : tuple of SimEvent
    status : Status
        ``SUCCESS`` (reached ``t_end``), ``EVENT_STOP`` (low speed or spin) or ``FAILED``.
    message : str
    n_rhs : int
    """

    state: PlantState
    t: np.ndarray
    xa: np.ndarray
    events: tuple[SimEvent, ...]
    status: Status
    message: str
    n_rhs: int


def pose_rates(x: Any, psi: Any, vx: Any = None) -> Any:
    """Ground-frame rates ``(dX/dt, dY/dt, dpsi/dt)`` [m/s, m/s, rad/s] of a body state.

    ``x`` is ``(vx, vy, r, ...)`` or, with ``vx`` given, ``(vy, r, ...)`` (equivalent form).
    """
    if vx is None:
        vx, vy, r = x[0], x[1], x[2]
    else:
        vy, r = x[0], x[1]
    c, s = ca.cos(psi), ca.sin(psi)
    return ca.vertcat(vx * c - vy * s, vx * s + vy * c, r)


@cache
def _augmented(form: ModelForm, pose: bool, energy: bool, family: str = "paper"
               ) -> tuple[ca.Function, ca.Function]:
    """``(xa, u, p) -> xa_dot`` and its Jacobian, ``xa = (x, [X, Y, psi], [work])``: the
    model of ``family``, the ground pose and the accumulated work of each power of
    :data:`~vehstab.models.energy.POWER_NAMES`."""
    from .energy import POWER_NAMES, power_function
    from .family import family as _family

    model = _family(family).model(form)
    n = model.n_x
    na = n + (3 if pose else 0) + (len(POWER_NAMES) if energy else 0)
    xa = ca.SX.sym("xa", na)
    u = ca.SX.sym("u", 2)
    p = ca.SX.sym("p", model.n_p)
    x = xa[:n]
    parts = [model.f(x, u, p)]
    if pose:
        vx = p[model.n_p - 1] if form is ModelForm.EQUIVALENT else None
        parts.append(pose_rates(x, xa[n + 2], vx))
    if energy:
        parts.append(power_function(form, family)(x, u, p))
    rhs = ca.vertcat(*parts)
    tag = f"{form.value}_{int(pose)}{int(energy)}" + ("" if family == "paper" else "_cr")
    f = ca.Function(f"fa_{tag}", [xa, u, p], [ca.densify(rhs)], ["xa", "u", "p"], ["xadot"])
    jac = ca.Function(f"ja_{tag}", [xa, u, p], [ca.densify(ca.jacobian(rhs, xa))],
                      ["xa", "u", "p"], ["A"])
    return f, jac


class HybridPlant:
    """The vehicle with wheel-lock modes, advanced one interval at a time.

    Parameters
    ----------
    vehicle : Vehicle or CommonRoadVehicle, optional
        Default :func:`paper_vehicle`; a :class:`~vehstab.models.commonroad.CommonRoadVehicle`
        runs CommonRoad's single-track drift model with load transfer.
    form : ModelForm
        ``"original"`` (default), ``"paper"`` (needs ``vx0``) or ``"equivalent"`` (needs
        ``vx``).
    vx, vx0 : float, optional
        Frozen speed / nominal initial speed [m/s] of the equivalent / paper form.
    settings : SimulationSettings, optional

    Examples
    --------
    >>> from vehstab.models import HybridPlant, SimulationSettings
    >>> plant = HybridPlant(settings=SimulationSettings(max_sideslip=0.5, pose=True))
    >>> s = plant.initial_state([30.0, 0.0, 0.0, 30 / 0.224, 30 / 0.224])
    >>> for k in range(5):
    ...     s = plant.advance(s, [0.01, 200.0], 0.02 * (k + 1)).state
    >>> round(s.t, 2), s.running
    (0.1, True)
    """

    def __init__(self, vehicle: Vehicle | None = None, *, form: ModelForm | str =
                 ModelForm.ORIGINAL, vx: float | None = None, vx0: float | None = None,
                 settings: SimulationSettings | None = None) -> None:
        from .family import family_of, vehicle_model

        if settings is not None and not isinstance(settings, SimulationSettings):
            raise TypeError(f"settings must be SimulationSettings, got {type(settings).__name__}")
        self.vehicle = paper_vehicle() if vehicle is None else vehicle
        self.family = family_of(self.vehicle)  # TypeError for anything but a vehicle
        self.settings = typed(settings, SimulationSettings, "settings")
        self.model: VehicleModel = vehicle_model(self.vehicle, form)
        self.p = self.model.p(self.vehicle, vx=vx, vx0=vx0)
        self.has_vx = self.model.form is not ModelForm.EQUIVALENT
        self._lock = FastFunction(self.model.lock)
        st = self.settings
        if st.energy and not self.has_vx:
            raise ValueError("settings.energy: the energy budget needs a 5-state form "
                             "(original or paper)")
        if st.pose or st.energy:
            fa, ja = _augmented(self.model.form, st.pose, st.energy, self.family)
            self._f, self._jac = FastFunction(fa), FastFunction(ja)
        else:
            self._f, self._jac = FastFunction(self.model.f), FastFunction(self.model.jac)
        self._n = self.model.n_x
        self._na = self._n + (3 if st.pose else 0) + (10 if st.energy else 0)

    # ----------------------------------------------------------------- state
    def initial_state(self, x0: Any, t0: float = 0.0, pose0: Any = (0.0, 0.0, 0.0)
                      ) -> PlantState:
        """Validated start: ``x0`` in the form's order; ``pose0 = (X [m], Y [m], psi [rad])``
        is used when the plant integrates the pose. Wheel modes are decided at the first
        step (a wheel at 0 rad/s held by its brake starts locked)."""
        x = np.asarray(x0, float).ravel()
        m = self.model
        if x.size != m.n_x:
            raise ValueError(f"x0 must have {m.n_x} entries ({', '.join(m.x_names)}), "
                             f"got {x.size}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"x0 must be finite, got {x.tolist()}")
        if np.any(x[list(m.wheel_index)] < 0):
            raise ValueError("x0: wheel speeds wf, wr must be >= 0 rad/s")
        if self.has_vx and np.hypot(x[0], x[1]) <= self.settings.v_stop:
            raise ValueError(f"x0: speed hypot(vx, vy) = {np.hypot(x[0], x[1]):g} m/s must "
                             f"exceed v_stop = {self.settings.v_stop:g} m/s")
        if self.has_vx and x[0] <= 0:
            raise ValueError(f"x0: vx = {x[0]:g} m/s is outside the allowed range (0, inf)")
        if self.settings.pose:
            pz = np.asarray(pose0, float).ravel()
            if pz.size != 3 or not np.all(np.isfinite(pz)):
                raise ValueError(f"pose0 must be (X, Y, psi), finite, got {pose0!r}")
            x = np.r_[x, pz]
        if self.settings.energy:
            x = np.r_[x, np.zeros(10)]
        return PlantState(float(t0), x, (False, False), "")

    # ----------------------------------------------------------------- one interval
    def advance(self, state: PlantState, u: Any, t_end: float, *,
                t_eval: np.ndarray | None = None) -> StepResult:
        """Integrate from ``state`` to ``t_end`` [s] under ``u``, through every mode switch.

        Parameters
        ----------
        state : PlantState
        u : (delta [rad], Tb [N m]) or callable ``u(t)``
            Held constant over the interval (zero-order hold), or evaluated at each time.
        t_end : float
            End of the interval [s].
        t_eval : array, optional
            Times in ``(state.t, t_end]`` at which to return samples (default: ``t_end``).

        Returns
        -------
        StepResult
            Never raises for a valid input: failures are ``Status.FAILED``.
        """
        st = self.settings
        if not state.running:
            return StepResult(state, np.zeros(0), np.zeros((0, self._na)), (), Status.EVENT_STOP
                              if state.stopped != "failed" else Status.FAILED,
                              f"the run had already stopped ({state.stopped})", 0)
        if callable(u):
            ufun: Callable[[float], np.ndarray] = lambda tt: np.asarray(u(tt), float).ravel()  # noqa: E731
        else:
            uc = np.asarray(u, float).ravel()
            if uc.size != 2 or not np.all(np.isfinite(uc)):
                raise ValueError(f"u must be (delta [rad], Tb [N m]), finite, got {u!r}")
            if uc[1] < 0:
                raise ValueError(f"u: Tb = {uc[1]:g} N m is outside the allowed range [0, inf)")
            if not abs(uc[0]) < np.pi / 2:
                raise ValueError(f"u: delta = {uc[0]:g} rad is outside the allowed range "
                                 "(-pi/2, pi/2)")
            ufun = lambda tt, _c=uc: _c  # noqa: E731
        if not (np.isfinite(t_end) and t_end > state.t):
            raise ValueError(f"t_end = {t_end!r} s must be finite and after t = {state.t:g} s")
        t_eval = np.array([t_end]) if t_eval is None else np.asarray(t_eval, float).ravel()
        n, iw, p = self._n, self.model.wheel_index, self.p
        t, x = state.t, state.xa.copy()
        locked = list(state.locked)
        events: list[SimEvent] = []
        ts: list[np.ndarray] = []
        xs: list[np.ndarray] = []
        counter = [0]
        f, jac, lockf = self._f, self._jac, self._lock

        def margins(tt: float, xx: np.ndarray) -> np.ndarray:
            return lockf(xx[:n], ufun(tt), p)[0]

        def finish(status: Status, message: str, stopped: str = "") -> StepResult:
            T = np.concatenate(ts) if ts else np.zeros(0)
            X = np.vstack(xs) if xs else np.zeros((0, self._na))
            x[list(iw)] = np.maximum(x[list(iw)], 0.0)
            return StepResult(PlantState(float(t), x, (locked[0], locked[1]), stopped), T, X,
                              tuple(events), status, message, counter[0])

        switches = 0
        while t < t_end - 1e-12:
            switches += 1
            if switches > st.max_switches:
                return finish(Status.FAILED, f"more than {st.max_switches} mode switches "
                              f"(chattering) at t = {t:.6g} s", "failed")
            # the mode of each wheel at a (re)start
            mg = margins(t, x)
            for k in range(2):
                if locked[k]:
                    if mg[k] > st.lock_band:
                        locked[k] = False
                        events.append(SimEvent(float(t), "release", _WHEELS[k]))
                elif x[iw[k]] <= 0.0 and mg[k] <= 0.0:
                    locked[k] = True
                    events.append(SimEvent(float(t), "lock", _WHEELS[k]))
            mask = np.ones(self._na)
            for k in range(2):
                if locked[k]:
                    x[iw[k]] = 0.0
                    mask[iw[k]] = 0.0

            def rhs(tt: float, xx: np.ndarray, _m: np.ndarray = mask) -> np.ndarray:
                counter[0] += 1
                return f(xx, ufun(tt), p)[0] * _m

            def jacobian(tt: float, xx: np.ndarray, _m: np.ndarray = mask) -> np.ndarray:
                J = jac(xx, ufun(tt), p)[0]
                return J * _m[:, None]

            evs, kinds = self._events(locked, ufun)
            sel = (t_eval > t + 1e-12) & (t_eval <= t_end + 1e-12)
            te_grid = np.unique(np.r_[t_eval[sel], t_end])
            sol, err = None, ""
            for method in dict.fromkeys((st.method, "Radau")):
                try:
                    sol = _solve_ivp()(rhs, (t, t_end), x, method=method, jac=jacobian,
                                    t_eval=te_grid, events=evs, rtol=st.rtol, atol=st.atol,
                                    **st.solver_options)
                    break
                except ValueError as exc:  # SciPy's event bracketing (see module docstring)
                    err = f"{method}: {exc}"
                    sol = None
            if sol is None:
                return finish(Status.FAILED, f"integrator failed after t = {t:g} s ({err})",
                              "failed")
            sol_t = np.asarray(sol.t, float).ravel()
            sol_y = np.asarray(sol.y, float).reshape(self._na, -1)
            on = np.isin(sol_t, t_eval[sel])
            if on.any():
                ts.append(sol_t[on])
                Y = sol_y[:, on].T.copy()
                Y[:, list(iw)] = np.maximum(Y[:, list(iw)], 0.0)
                xs.append(Y)
            if sol.status == -1:
                return finish(Status.FAILED, f"integrator failed after t = {t:g} s: "
                              f"{sol.message}", "failed")
            if sol.status != 1:
                t, x = t_end, sol_y[:, -1].copy()
                break
            hit = [(sol.t_events[i][0], i) for i in range(len(evs)) if sol.t_events[i].size]
            te, i = min(hit)
            t, x = float(te), sol.y_events[i][0].copy()
            kind, k = kinds[i]
            if kind == "lock":
                locked[k] = True
                x[iw[k]] = 0.0
                events.append(SimEvent(t, "lock", _WHEELS[k]))
            elif kind == "release":
                locked[k] = False
                events.append(SimEvent(t, "release", _WHEELS[k]))
            else:
                events.append(SimEvent(t, kind))
                x[list(iw)] = np.maximum(x[list(iw)], 0.0)
                ts.append(np.array([t]))
                xs.append(x[None, :].copy())
                if kind == "low_speed":
                    msg = (f"stopped at t = {t:.6g} s: speed fell to v_stop = "
                           f"{st.v_stop:g} m/s")
                else:
                    msg = (f"spin at t = {t:.6g} s: |sideslip| reached "
                           f"{st.max_sideslip:g} rad")
                return finish(Status.EVENT_STOP, msg, kind)
            x[list(iw)] = np.maximum(x[list(iw)], 0.0)
        return finish(Status.SUCCESS, f"reached t = {t_end:g} s")

    def _events(self, locked: list[bool], ufun: Callable[[float], np.ndarray]
                ) -> tuple[list[Callable[[float, np.ndarray], float]],
                           list[tuple[str, int | None]]]:
        st, n, iw, p, lockf = self.settings, self._n, self.model.wheel_index, self.p, self._lock
        evs: list[Callable[[float, np.ndarray], float]] = []
        kinds: list[tuple[str, int | None]] = []
        for k in range(2):
            if locked[k]:
                def ev_rel(tt: float, xx: np.ndarray, _k: int = k) -> float:
                    return float(lockf(xx[:n], ufun(tt), p)[0][_k] - st.lock_band)

                ev_rel.terminal, ev_rel.direction = True, 1.0  # type: ignore[attr-defined]
                evs.append(ev_rel)
                kinds.append(("release", k))
            else:
                def ev_lock(tt: float, xx: np.ndarray, _k: int = k) -> float:
                    return float(xx[iw[_k]])

                ev_lock.terminal, ev_lock.direction = True, -1.0  # type: ignore[attr-defined]
                evs.append(ev_lock)
                kinds.append(("lock", k))
        if self.has_vx:
            def ev_stop(tt: float, xx: np.ndarray) -> float:
                return float(np.hypot(xx[0], xx[1]) - st.v_stop)

            ev_stop.terminal, ev_stop.direction = True, -1.0  # type: ignore[attr-defined]
            evs.append(ev_stop)
            kinds.append(("low_speed", None))
        if st.max_sideslip is not None:
            if self.has_vx:
                def ev_spin(tt: float, xx: np.ndarray) -> float:
                    return float(st.max_sideslip - abs(np.arctan2(xx[1], xx[0])))
            else:  # the frozen-speed form: vx is the last parameter
                vx_frozen = float(p[-1])

                def ev_spin(tt: float, xx: np.ndarray) -> float:
                    return float(st.max_sideslip - abs(np.arctan2(xx[0], vx_frozen)))

            ev_spin.terminal, ev_spin.direction = True, -1.0  # type: ignore[attr-defined]
            evs.append(ev_spin)
            kinds.append(("spin", None))
        return evs, kinds


def _solve_ivp() -> Any:
    """scipy's solve_ivp, imported on first use (scipy.integrate costs about 1 s to import;
    ``import vehstab.models`` should not pay it)."""
    from scipy.integrate import solve_ivp

    return solve_ivp
