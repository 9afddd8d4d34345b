"""Closed-loop runs on the nonlinear hybrid plant, and their metrics.

The plant is the original 5-state system with wheel lock (speed falling), stepped by
:class:`~vehstab.models.HybridPlant` with the controller's input held over each control
step (zero-order hold), with the pose and a spin stop at ``|sideslip| = 0.5`` rad. The
controller sees the plant's state; its model may use other parameters (``--set`` is the
controller's belief, ``--plant-set`` the road).

**Stability criterion** (one definition, used everywhere): a run is *stable* when it is
not spun (``max |sideslip| <= 0.15 rad`` over the run, no spin stop), no braked wheel stays
locked, or slides past its peak (slip below -0.3), longer than 0.5 s in one stretch (a
plough-out: the car no longer steers), and it ends by
stopping or by reaching its end time, not by a failure. Each part is reported beside the
verdict (``stable_parts``). Sideslip is ``atan2(vy, vx)``.

The time outside the region is measured against the **plant's** exact region: first-loss
scans at the plant's parameters at the step's speed and applied torque
(:func:`plant_inside`), never against the controller's own bound.
"""

from __future__ import annotations

import dataclasses
import enum
import gc
import io
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from vehstab.core.proc import check_parent
from vehstab.core.settings import check_keys, typed
from vehstab.models import HybridPlant, SimulationSettings, Vehicle
from vehstab.models.actuators import Actuators, ActuatorSettings
from vehstab.models.family import vehicle_arg
from vehstab.models.sensors import Sensors, SensorSettings
from vehstab.region.bound import RegionBound, held_bound

from .estimator import EKF, EKFSettings
from .metrics import (
    basin_metrics,
    integral_of_shortfall,
    lock_times,
    longest_stretch,
    min_margin,
    percentiles,
    rms,
    swd_metrics,
    time_outside,
    time_where,
)
from .safety import KAPPA_LOCK, as_bound, band_for, wheel_slips
from .scenarios import PathFollower, Scenario
from .task import Belief, DriverRequest, Fallback, StepInfo, yaw_rate_reference

__all__ = ["Controller", "DriverController", "ClosedLoopResult", "run_closed_loop",
           "is_stable", "STABLE_SIDESLIP", "SPIN_SIDESLIP", "RUN_COLUMNS", "StoppedBy",
           "RunSettings"]


class StoppedBy(str, enum.Enum):
    """How a closed-loop run ended."""

    END_TIME = "end_time"
    LOW_SPEED = "low_speed"
    SPIN = "spin"
    FAILED = "failed"

    @classmethod
    def of_plant(cls, stopped: str) -> StoppedBy:
        """From a plant state's ``stopped`` (``""`` while running: the end time)."""
        return cls.END_TIME if not stopped else cls(stopped)

#: Largest number of control steps of one run (60 s at 200 Hz).
MAX_STEPS = 12_000
#: Control steps between the closed loop's collections of young garbage (its automatic
#: collector is paused for the loop: :func:`_pause_gc`).
GC_EVERY = 25

#: Largest ``|sideslip|`` [rad] of a stable run.
STABLE_SIDESLIP = 0.15
#: ``|sideslip|`` [rad] at which the plant stops the run as a spin.
SPIN_SIDESLIP = 0.5
#: Longest single wheel lock [s] of a stable run.
MAX_LOCK_S = 0.5

#: Columns of ``run.csv``: the trajectory's columns first, as in ``vehstab simulate``
#: (``region_bound`` is the column of ``delta_max``, docs/NAMING.md).
RUN_COLUMNS = ("t", "vx", "vy", "r", "wf", "wr", "delta", "Tb", "X", "Y", "psi",
               "delta_driver", "Tb_driver", "r_ref", "sideslip", "region_bound", "slack",
               "solve_time_ms", "delta_cmd", "Tb_cmd", "vx_est", "vy_est", "r_est",
               "mu_est", "road_mu", "deadline_missed", "status", "fallback")


class Controller(Protocol):
    """What the closed loop needs of a controller."""

    name: str
    n_fallbacks: int
    n_nonconverged: int

    def step(self, t: float, x: Any, request: DriverRequest, belief: Belief | None = None
             ) -> tuple[np.ndarray, StepInfo]:
        """``x`` is the controller's state (the estimate, or the true state with
        ``estimator="none"``); ``belief`` what it knows beside it (the road's mu and its band,
        the measured actuator positions) or None. A controller whose ``step`` takes three
        arguments is called without the belief."""
        ...

    def reset(self) -> None:
        ...


class DriverController:
    """The driver's own inputs, open loop (for comparison)."""

    name = "driver"

    def __init__(self, vehicle: Vehicle | None = None, bound: RegionBound | None = None
                 ) -> None:
        self.vehicle = vehicle_arg(vehicle)
        self.bound = as_bound(bound)
        self.n_fallbacks = 0
        self.n_nonconverged = 0

    def reset(self) -> None:
        pass

    def step(self, t: float, x: Any, request: DriverRequest, belief: Any = None
             ) -> tuple[np.ndarray, StepInfo]:
        import time

        t0 = time.perf_counter()
        x = np.asarray(x, float)
        u = np.array([request.delta, max(request.Tb, 0.0)])
        dmax = float("nan")
        if self.bound is not None:
            band = band_for(self.bound, (self.vehicle.mu,) * 2)
            dmax = float(held_bound(self.bound, x[0], u[1], band))
        r_ref = float(yaw_rate_reference(request.delta, x[0], self.vehicle))
        return u, StepInfo(None, Fallback.NONE, dmax, np.zeros(1), r_ref, np.zeros(1),
                           time.perf_counter() - t0, u[None, :])


def is_stable(max_sideslip: float, stopped_by: str, longest_lock_s: float = 0.0) -> bool:
    """The stability criterion of the closed loop (module docstring)."""
    return bool(max_sideslip <= STABLE_SIDESLIP and longest_lock_s <= MAX_LOCK_S and
                StoppedBy.of_plant(stopped_by) in (StoppedBy.END_TIME, StoppedBy.LOW_SPEED))


@dataclass(frozen=True)
class ClosedLoopResult:
    """One closed-loop run: per control step, and its metrics.

    Attributes
    ----------
    scenario, controller : str
    vx0 : float [m/s]
    t : ndarray (K,)
        Start of each control step [s] (and one row at the end).
    x : ndarray (K, 5)
        Plant state at ``t`` (vx, vy [m/s], r [rad/s], wf, wr [rad/s]).
    pose : ndarray (K, 3)
        X, Y [m], psi [rad].
    u : ndarray (K, 2)
        Applied input over the step from ``t`` (the last row repeats).
    driver : ndarray (K, 2)
        The driver's request.
    r_ref, delta_max, slack, solve_time_s : ndarray (K,)
        ``delta_max``: the controller's region bound at the step [rad] (column
        ``region_bound`` of ``run.csv``).
    step_status : tuple of str
    fallback : tuple of Fallback
    stopped_by : StoppedBy
    message : str
    events : tuple of dict
        Wheel lock / release and stop events of the plant.
    metrics : dict
    u_cmd : ndarray (K, 2) or None
        The controller's commands (``u`` is what the actuators applied at each step's
        start); None where they are the same (ideal actuators).
    estimate : ndarray (K, 7) or None
        The estimator's ``(vx, vy, r, wf, wr, gyro_bias, mu)`` at each step (None: perfect
        information).
    road_mu : ndarray (K,) or None
        The road's true adhesion at each step (None: the plant's own throughout).
    deadline_missed : ndarray (K,) of bool or None
        Did the step miss its deadline (:attr:`StepInfo.deadline_missed`; None: all
        in time)?
    """

    scenario: str
    controller: str
    vx0: float
    t: np.ndarray
    x: np.ndarray
    pose: np.ndarray
    u: np.ndarray
    driver: np.ndarray
    r_ref: np.ndarray
    delta_max: np.ndarray
    slack: np.ndarray
    solve_time_s: np.ndarray
    step_status: tuple[str, ...]
    fallback: tuple[Fallback, ...]
    stopped_by: StoppedBy
    message: str
    events: tuple[dict[str, Any], ...]
    metrics: dict[str, Any] = field(default_factory=dict)
    u_cmd: np.ndarray | None = None
    estimate: np.ndarray | None = None
    road_mu: np.ndarray | None = None
    deadline_missed: np.ndarray | None = None

    @property
    def missed(self) -> np.ndarray:
        """Per step, did it miss its deadline (all False when none did)?"""
        return (np.zeros(self.t.size, bool) if self.deadline_missed is None
                else np.asarray(self.deadline_missed, bool))

    @property
    def sideslip(self) -> np.ndarray:
        return np.arctan2(self.x[:, 1], self.x[:, 0])

    def columns(self) -> dict[str, np.ndarray]:
        return {"t": self.t, "vx": self.x[:, 0], "vy": self.x[:, 1], "r": self.x[:, 2],
                "wf": self.x[:, 3], "wr": self.x[:, 4], "delta": self.u[:, 0],
                "Tb": self.u[:, 1], "X": self.pose[:, 0], "Y": self.pose[:, 1],
                "psi": self.pose[:, 2], "delta_driver": self.driver[:, 0],
                "Tb_driver": self.driver[:, 1], "r_ref": self.r_ref, "sideslip": self.sideslip,
                "region_bound": self.delta_max, "slack": self.slack,
                "solve_time_ms": 1e3 * self.solve_time_s,
                "delta_cmd": self._cmd[:, 0], "Tb_cmd": self._cmd[:, 1],
                "vx_est": self._est[:, 0], "vy_est": self._est[:, 1], "r_est": self._est[:, 2],
                "mu_est": self._est[:, 6],
                "road_mu": (self.road_mu if self.road_mu is not None
                            else np.full(self.t.size, np.nan)),
                "deadline_missed": self.missed.astype(float)}

    @property
    def _cmd(self) -> np.ndarray:
        return self.u if self.u_cmd is None else self.u_cmd

    @property
    def _est(self) -> np.ndarray:
        return np.full((self.t.size, 7), np.nan) if self.estimate is None else self.estimate

    def to_csv_text(self) -> str:
        cols = self.columns()
        buf = io.StringIO()
        buf.write(",".join(RUN_COLUMNS) + "\n")
        arr = np.column_stack(list(cols.values()))
        for i in range(arr.shape[0]):
            vals = ["" if np.isnan(v) else f"{v:.10g}" for v in arr[i]]
            buf.write(",".join(vals + [self.step_status[i], self.fallback[i].value]) + "\n")
        return buf.getvalue()

    def to_dict(self) -> dict[str, Any]:
        def enc(a: np.ndarray) -> Any:
            return np.where(np.isnan(a), None, a).tolist() if a.dtype.kind == "f" else a.tolist()

        return {"scenario": self.scenario, "controller": self.controller, "vx0": self.vx0,
                "t": self.t.tolist(), "x": self.x.tolist(), "pose": self.pose.tolist(),
                "u": self.u.tolist(), "driver": self.driver.tolist(), "r_ref": enc(self.r_ref),
                "delta_max": enc(self.delta_max), "slack": enc(self.slack),
                "solve_time_s": self.solve_time_s.tolist(),
                "step_status": list(self.step_status),
                "fallback": [f.value for f in self.fallback],
                "stopped_by": self.stopped_by.value, "message": self.message,
                "events": list(self.events), "metrics": self.metrics,
                "u_cmd": None if self.u_cmd is None else self.u_cmd.tolist(),
                "estimate": None if self.estimate is None else self.estimate.tolist(),
                "road_mu": None if self.road_mu is None else self.road_mu.tolist(),
                "deadline_missed": (None if self.deadline_missed is None
                                    else [bool(v) for v in self.deadline_missed])}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClosedLoopResult:
        def dec(a: Any) -> np.ndarray:
            return np.array([np.nan if v is None else v for v in a], float)

        return cls(d["scenario"], d["controller"], float(d["vx0"]), np.asarray(d["t"], float),
                   np.asarray(d["x"], float), np.asarray(d["pose"], float),
                   np.asarray(d["u"], float), np.asarray(d["driver"], float), dec(d["r_ref"]),
                   dec(d["delta_max"]), dec(d["slack"]),
                   np.asarray(d["solve_time_s"], float), tuple(d["step_status"]),
                   tuple(Fallback(f) for f in d["fallback"]), StoppedBy(d["stopped_by"]),
                   d["message"], tuple(d["events"]),
                   dict(d["metrics"]),
                   *(None if d.get(k) is None else np.asarray(d[k], float)
                     for k in ("u_cmd", "estimate", "road_mu")),
                   None if d.get("deadline_missed") is None
                   else np.asarray(d["deadline_missed"], bool))


@dataclass(frozen=True)
class RunSettings:
    """What a run is made of beside the controller and the plant.

    Attributes
    ----------
    estimator : {"ekf", "none"}
        ``ekf`` (default): the controller acts on the estimate of an EKF fed by the
        sensors, and on the estimated road (:mod:`vehstab.ocp.estimator`); ``none``:
        perfect information (the plant's true state and actuator positions; the road its
        own model's), today's ideal runs.
    sensors : SensorSettings
        The sensors' noise and seed (``SensorSettings.none()``: exact measurements).
    actuators : ActuatorSettings
        The plant's steering and brake actuators (``ActuatorSettings.none()``: the command
        acts at once).
    ekf : EKFSettings or None
        The filter's tuning (default: :class:`~vehstab.ocp.estimator.EKFSettings` assuming
        these sensors).
    """

    estimator: str = "ekf"
    sensors: SensorSettings = field(default_factory=SensorSettings)
    actuators: ActuatorSettings = field(default_factory=ActuatorSettings)
    ekf: EKFSettings | None = None

    def __post_init__(self) -> None:
        if self.estimator not in ("ekf", "none"):
            raise ValueError(f"RunSettings.estimator = {self.estimator!r} must be 'ekf' or "
                             "'none'")
        for name, cls in (("sensors", SensorSettings), ("actuators", ActuatorSettings)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"RunSettings.{name} must be a {cls.__name__}")
        if self.ekf is not None and not isinstance(self.ekf, EKFSettings):
            raise ValueError("RunSettings.ekf must be an EKFSettings or None")

    @classmethod
    def ideal(cls) -> RunSettings:
        """Perfect information and ideal actuators."""
        return cls("none", SensorSettings.none(), ActuatorSettings.none())

    def ekf_settings(self, mu0: float = 1.0) -> EKFSettings:
        """The filter's tuning: ``ekf``, or the default one assuming these sensors and
        starting from the road ``mu0`` (the controller's own model's)."""
        if self.ekf is not None:
            return self.ekf
        lo, hi = EKFSettings().mu_range
        return EKFSettings(sensors=self.sensors, mu0=min(max(float(mu0), lo), hi))

    def to_dict(self) -> dict[str, Any]:
        return {"estimator": self.estimator, "sensors": self.sensors.to_dict(),
                "actuators": self.actuators.to_dict(),
                "ekf": None if self.ekf is None else self.ekf.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RunSettings:
        d = check_keys(cls, d, "run")
        if isinstance(d.get("sensors"), dict):
            d["sensors"] = SensorSettings.from_dict(d["sensors"])
        if isinstance(d.get("actuators"), dict):
            d["actuators"] = ActuatorSettings.from_dict(d["actuators"])
        if isinstance(d.get("ekf"), dict):
            d["ekf"] = EKFSettings.from_dict(d["ekf"])
        return cls(**d)


def run_closed_loop(sc: Scenario, controller: Controller, plant_vehicle: Vehicle | None = None,
                    *, dt: float | None = None, horizon: int | None = None,
                    bound: RegionBound | None = None, plant_bound: RegionBound | None = None,
                    settings: SimulationSettings | None = None, run: RunSettings | None = None,
                    table: Any = None, plant_table: Any = None) -> ClosedLoopResult:
    """Run scenario ``sc`` with ``controller`` on the plant ``plant_vehicle``.

    Parameters
    ----------
    sc : Scenario
        Its ``roads`` change the plant's road during the run (``mu-step``).
    controller : Controller
        ``step(t, x, request, belief) -> (u, info)``.
    plant_vehicle : Vehicle, optional
        The road and car the plant simulates (default the paper vehicle).
    dt : float, optional
        Control step [s] (default: the controller's ``settings.dt``, else 0.02).
    horizon : int, optional
        Steps of the driver's preview (default: the controller's horizon, else 30).
    bound : RegionBound, optional
        The controller's region bound, for the metrics (its own excess, margin).
    plant_bound : RegionBound, optional
        The plant's region bound: only a prefilter of the exact membership test.
    settings : SimulationSettings, optional
        Plant integrator settings (the pose and the spin stop are always on).
    run : RunSettings, optional
        Sensors, estimator and actuators (default: the realistic run, an EKF on the default
        sensors and the default actuators; ``RunSettings.ideal()``: perfect information).
    table, plant_table : RegionBound, optional
        Deprecated names of ``bound`` and ``plant_bound``.
    """
    if not isinstance(sc, Scenario):
        raise TypeError(f"sc must be a Scenario (vehstab.ocp.scenario(name, vx)), got "
                        f"{type(sc).__name__}")
    if not (callable(getattr(controller, "step", None)) and
            callable(getattr(controller, "reset", None))):
        raise TypeError(f"controller must have step(t, x, request) and reset() (an LTVMPC, "
                        f"NMPC or DriverController), got {type(controller).__name__}")
    if table is not None or plant_table is not None:
        import warnings

        warnings.warn("run_closed_loop(table=, plant_table=) are deprecated: pass bound=, "
                      "plant_bound=; the old names go in the next release",
                      DeprecationWarning, stacklevel=2)
        bound = bound if table is None else table
        plant_bound = plant_bound if plant_table is None else plant_table
    bound, plant_bound = as_bound(bound, "bound"), as_bound(plant_bound, "plant_bound")
    plant_vehicle = vehicle_arg(plant_vehicle, "plant_vehicle")
    run = typed(run, RunSettings, "run")
    cs = getattr(controller, "settings", None)
    dt = dt or (cs.dt if cs is not None else 0.02)
    n = horizon or (cs.horizon if cs is not None else 30)
    base = typed(settings, SimulationSettings, "settings")
    st = dataclasses.replace(base, pose=True, max_sideslip=SPIN_SIDESLIP)
    roads = _road_plants(sc, plant_vehicle, st)
    plant, road = roads[0][1], roads[0][2]
    s = plant.initial_state(sc.x0)
    controller.reset()
    takes_belief = _takes_belief(controller)
    follower = PathFollower(sc.course, sc.wheelbase) if sc.course is not None else None
    K = int(round(sc.t_final / dt))
    if K < 1:
        raise ValueError(f"t_final = {sc.t_final:g} s is shorter than one control step "
                         f"(dt = {dt:g} s)")
    if K > MAX_STEPS:
        raise ValueError(f"t_final / dt = {sc.t_final:g} / {dt:g} = {K} control steps; the "
                         f"allowed maximum is {MAX_STEPS}")
    req0 = sc.request(0.0, s.xa, dt, n, follower)
    act = Actuators(run.actuators, [req0.delta, max(req0.Tb, 0.0)])
    ideal_act = run.actuators.ideal
    sensors = Sensors(run.sensors) if run.estimator == "ekf" else None
    cvehicle = getattr(controller, "vehicle", plant_vehicle)
    ekf = EKF(cvehicle, dt, run.ekf_settings(cvehicle.mu)) if sensors is not None else None
    rows_t, rows_x, rows_u, rows_c, rows_d, rows_e, rows_m = [], [], [], [], [], [], []
    r_ref, dmax, slack, times, sstat, fb, est_ms = [], [], [], [], [], [], []
    missed: list[bool] = []
    events: list[dict[str, Any]] = []
    message = f"reached t = {sc.t_final:g} s"
    # the cyclic garbage collector paused for the loop (a full collection took 12.5 ms,
    # inside some controller step: a spike in its time that is not the controller's)
    paused = _pause_gc()
    try:
        for k in range(K):
            t = k * dt
            if k % GC_EVERY == 0:
                check_parent()  # a pool worker whose run was ended stops here
                gc.collect(1)  # the young objects' cycles, between steps (not in a step's time)
            while len(roads) > 1 and t >= roads[1][0] - 1e-12:  # the road changes
                roads.pop(0)
                plant, road = roads[0][1], roads[0][2]
            if ekf is not None and sensors is not None:
                y = sensors.measure(s.xa[:5], act.a, plant.p)
                est = ekf.start(y) if k == 0 else ekf.step(y)
                est_ms.append(1e3 * ekf.last_step_s)
                lo, hi = est.mu_band(2.0)
                belief = Belief(est.mu, (lo, hi), y[5:7].copy())
                x_c = est.x
                rows_e.append(np.r_[est.x, est.gyro_bias, est.mu])
            else:
                belief = None if ideal_act else Belief(float(cvehicle.mu), (float(cvehicle.mu),
                                                       float(cvehicle.mu)), act.a.copy())
                x_c = s.xa[:5]
            req = sc.request(t, s.xa, dt, n, follower)
            u, info = (controller.step(t, x_c, req, belief) if takes_belief
                       else controller.step(t, x_c, req))
            u = np.asarray(u, float).copy()
            rows_t.append(t)
            rows_x.append(s.xa.copy())
            rows_c.append(u)
            rows_d.append([req.delta, req.Tb])
            rows_m.append(road.mu)
            r_ref.append(info.r_ref)
            dmax.append(info.delta_max)
            slack.append(float(np.max(info.slack)) if info.slack.size else 0.0)
            times.append(info.step_time_s)
            sstat.append(info.outcome.status.value if info.outcome is not None else "")
            fb.append(info.fallback)
            missed.append(bool(getattr(info, "deadline_missed", False)))
            act.command(t, u)
            if ideal_act:
                applied = u
                res = plant.advance(s, u, (k + 1) * dt)
            else:
                applied = act.value_at(t, t)
                res = plant.advance(s, act.input_function(t, (k + 1) * dt), (k + 1) * dt)
                act.advance(res.state.t)
            rows_u.append(np.asarray(applied, float).copy())
            events.extend(e.to_dict() for e in res.events)
            s = res.state
            if not s.running:
                message = res.message
                break
    finally:
        _resume_gc(paused)
    # the final state
    rows_t.append(s.t)
    rows_x.append(s.xa.copy())
    rows_u.append(rows_u[-1])
    rows_c.append(rows_c[-1])
    rows_d.append(rows_d[-1])
    rows_m.append(rows_m[-1])
    if rows_e:
        rows_e.append(rows_e[-1])
    for lst in (r_ref, dmax, slack):
        lst.append(lst[-1])
    times.append(float("nan"))
    sstat.append("")
    fb.append(Fallback.NONE)
    missed.append(False)
    X = np.array(rows_x)
    res_obj = ClosedLoopResult(
        sc.name, getattr(controller, "name", type(controller).__name__), sc.vx0,
        np.array(rows_t), X[:, :5], X[:, 5:8], np.array(rows_u), np.array(rows_d),
        np.array(r_ref, float), np.array(dmax, float), np.array(slack, float),
        np.array(times, float), tuple(sstat), tuple(Fallback(f) for f in fb),
        StoppedBy.of_plant(s.stopped), message, tuple(events), {},
        None if ideal_act else np.array(rows_c),
        np.array(rows_e) if rows_e else None,
        np.array(rows_m, float) if len(sc.roads) else None,
        np.array(missed, bool) if any(missed) else None)
    m = metrics(res_obj, controller, sc, bound, plant_bound, plant_vehicle)
    if est_ms:
        m["estimator_step_ms"] = {"median": float(np.median(est_ms[1:] or est_ms)),
                                  "max": float(np.max(est_ms[1:] or est_ms))}
    return dataclasses.replace(res_obj, metrics=m)


def _pause_gc() -> bool:
    """Collect all garbage, freeze what survives (moved out of the collector's
    generations: a later full collection no longer scans the plant, the controller and
    their compiled Functions) and disable the automatic collector; returns whether it
    was enabled. The closed loop collects the young generations itself every
    :data:`GC_EVERY` steps, between steps, so no collection lands inside a controller's
    timed step."""
    was = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    return was


def _resume_gc(was_enabled: bool) -> None:
    """Undo :func:`_pause_gc`: the frozen objects back in the oldest generation, the
    automatic collector as it was."""
    gc.unfreeze()
    if was_enabled:
        gc.enable()


def _takes_belief(controller: Any) -> bool:
    """Whether ``controller.step`` takes the fourth argument (the belief)."""
    import inspect

    try:
        sig = inspect.signature(controller.step)
    except (TypeError, ValueError):
        return True
    ps = list(sig.parameters.values())
    if any(p.kind is p.VAR_POSITIONAL for p in ps):
        return True
    return sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) for p in ps) >= 4


def _road_plants(sc: Scenario, vehicle: Vehicle, st: SimulationSettings
                 ) -> list[tuple[float, HybridPlant, Vehicle]]:
    """``(from time [s], plant, its vehicle)`` for each road of the run, in time order."""
    out = [(0.0, HybridPlant(vehicle, settings=st), vehicle)]
    for t, mu in sc.roads:
        v = vehicle.with_values({"mu": float(mu)})
        out.append((float(t), HybridPlant(v, settings=st), v))
    return out


def _controller_excess(res: ClosedLoopResult, bound: RegionBound | None) -> float | None:
    """Time [s] the commanded steering spent beyond the controller's own bound, as the
    controller read it at each step (its ``delta_max``: on the roads it believed in)."""
    if bound is None or not np.any(np.isfinite(res.delta_max)):
        return None
    cmd = res.u if res.u_cmd is None else res.u_cmd
    return time_outside(res.t, cmd[:-1, 0], res.delta_max[:-1])


#: Share of the plant's validated inner bound below which a step counts as inside the
#: plant's region without an exact scan (the inner bound lies below the exact one at every
#: point checked; halving it leaves a wide margin for points between them).
PREFILTER_SHARE = 0.5


def plant_inside(res: ClosedLoopResult, plant_vehicle: Vehicle,
                 plant_bound: RegionBound | None = None) -> np.ndarray:
    """Is each control step's applied ``(delta, Tb)`` inside the plant's **exact** region at
    the step's speed? Decided by first-loss scans at the plant's parameters
    (:func:`vehstab.region.first_loss`, continued up to the step's ``|delta|``: inside when
    no loss of stability is met before it). Steps whose steering is below
    :data:`PREFILTER_SHARE` of the plant's validated inner bound (when given) are inside
    for sure and need no scan. Past wheel lock (no rolling state) every steering is
    outside."""
    from vehstab.region import RegionSettings, first_loss

    vx, tb = res.x[:-1, 0], res.u[:-1, 1]
    d = np.abs(res.u[:-1, 0])
    mus = (np.full(d.shape, plant_vehicle.mu) if res.road_mu is None
           else np.asarray(res.road_mu[:-1], float))
    inside = np.ones(d.shape, bool)
    need = np.ones(d.shape, bool)
    if plant_bound is not None:
        lo, hi = plant_bound.vx_range
        ok = (vx >= lo) & (vx <= hi)
        inner = np.zeros(d.shape)
        for mu in np.unique(mus):
            if plant_bound.mu.size == 1 and abs(mu - plant_bound.mu[0]) > 1e-12:
                continue  # a road the prefilter does not know: scanned
            if plant_bound.mu.size > 1 and not (plant_bound.mu[0] <= mu <= plant_bound.mu[-1]):
                continue
            sel = ok & (mus == mu)
            inner[sel] = plant_bound(vx[sel], tb[sel], None if plant_bound.mu.size == 1
                                     else float(mu))
        need = ~(ok & (d <= PREFILTER_SHARE * inner))
    top = max(float(np.max(tb)), 1.0) if tb.size else 1.0
    cars = {float(m): plant_vehicle.with_values({"mu": float(m)}) for m in np.unique(mus)}
    for k in np.flatnonzero(need):
        lim = min(max(float(d[k]) * (1 + 1e-9) + 1e-9, 1e-6), 1.5)
        fl = first_loss(float(vx[k]), float(tb[k]), cars[float(mus[k])],
                        RegionSettings(tb_range=(0.0, top), delta_limit=lim))[0]
        # NaN: no loss up to |delta|; a loss at delta_max <= |delta| (0: no stable state)
        inside[k] = bool(np.isnan(fl.delta)) or (fl.delta > d[k] and fl.delta > 0)
    return inside


def metrics(res: ClosedLoopResult, controller: Any, sc: Scenario,
            bound: RegionBound | None = None, plant_bound: RegionBound | None = None,
            plant_vehicle: Vehicle | None = None) -> dict[str, Any]:
    """The run's metrics (docs/MPC.md lists them); NaN-free JSON (null where undefined).

    Judged by what the run did, never by the controller's own bound: the time outside the
    region is measured against the plant's exact region (first-loss scans at the plant's
    parameters), the wheel locks come from the plant's events."""
    beta = np.abs(res.sideslip)
    dts = np.diff(res.t)
    max_beta = float(np.max(beta))
    # the yaw-rate error against the driver's intent on the true road, not the controller's
    # own reference (a controller that lowered its reference would judge itself)
    truth = plant_vehicle if plant_vehicle is not None else getattr(controller, "vehicle",
                                                                     None)
    if truth is not None:
        mus = None if res.road_mu is None else res.road_mu[:-1]
        ref = yaw_rate_reference(res.driver[:-1, 0], res.x[:-1, 0], truth, mu=mus)
    else:
        ref = res.r_ref[:-1]
    err = res.x[:-1, 2] - ref
    st = res.solve_time_s[1:-1] * 1e3  # first call excluded
    st = st[np.isfinite(st)]
    speed = np.hypot(res.x[:, 0], res.x[:, 1])
    seg = np.hypot(np.diff(res.pose[:, 0]), np.diff(res.pose[:, 1]))
    braking = np.flatnonzero(res.driver[:-1, 1] > 0)
    i0 = int(braking[0]) if braking.size else 0
    stop_dist = float(np.sum(seg[i0:]))
    lim = getattr(getattr(controller, "settings", None), "limits", None)
    sat = 0.0
    if lim is not None:
        du = np.abs(np.diff(res.u[:, 0])) / np.maximum(dts, 1e-12)
        dT = np.abs(np.diff(res.u[:, 1])) / np.maximum(dts, 1e-12)
        at = ((np.abs(res.u[:-1, 0]) >= 0.999 * lim.delta) | (res.u[:-1, 1] >= 0.999 *
              lim.tb_max) | (du >= 0.999 * lim.delta_rate) | (dT >= 0.999 * lim.tb_rate))
        sat = float(np.sum(dts[at]))
    margin = None
    if bound is not None and np.any(np.isfinite(res.delta_max)):
        cmd = res.u if res.u_cmd is None else res.u_cmd
        margin = min_margin(cmd[:-1, 0], res.delta_max[:-1])
    path_dev = None
    if sc.course is not None:
        path_dev = float(np.max(np.abs(res.pose[:, 1] - sc.course.y(res.pose[:, 0]))))
    locks = lock_times(res.events, float(res.t[-1]))
    slide = {"front": 0.0, "rear": 0.0}
    longest_slide = 0.0
    if plant_vehicle is not None and res.t.size > 1:
        # a braked wheel sliding past its peak (slip below KAPPA_LOCK): locked in all but
        # the wheel speed, which on a slippery road runs down to 0 for seconds
        k = wheel_slips(res.x[:-1], res.u[:-1, 0], plant_vehicle)
        share = plant_vehicle.front_brake_share
        braked = (share > 0, share < 1)
        for j, w in enumerate(("front", "rear")):
            mask = (k[:, j] < KAPPA_LOCK) & braked[j] & (res.u[:-1, 1] > 0)
            slide[w] = time_where(res.t, mask)
            longest_slide = max(longest_slide, longest_stretch(res.t, mask))
    fb = np.array([bool(f) for f in res.fallback[:-1]])
    # the controller's shortfall is its command's (the actuators' lag behind it is their
    # own, and the driver's braking has it as well)
    req, app = res.driver[:-1, 1], res.u[:-1, 1]
    cmd_tb = app if res.u_cmd is None else res.u_cmd[:-1, 1]
    short_fault = integral_of_shortfall(res.t, np.where(fb, req, 0.0),
                                        np.where(fb, cmd_tb, 0.0))
    short_prot = integral_of_shortfall(res.t, np.where(fb, 0.0, req),
                                       np.where(fb, 0.0, cmd_tb))
    short_act = integral_of_shortfall(res.t, cmd_tb, app)
    outside_plant = None
    basin_m: dict[str, Any] = {"time_outside_basin_s": None,
                               "time_outside_basin_estimate_s": None, "min_basin_margin": None,
                               "basin_failed_checks": None}
    if plant_vehicle is not None:
        outside_plant = time_where(res.t, ~plant_inside(res, plant_vehicle, plant_bound))
        basin_m = basin_metrics(res.t, res.x, res.u, plant_vehicle, road_mu=res.road_mu)
    parts = {"not_spun": bool(max_beta <= STABLE_SIDESLIP and
                              res.stopped_by is not StoppedBy.SPIN),
             "no_long_wheel_lock": bool(max(locks["longest"], longest_slide) <= MAX_LOCK_S),
             "ended_normally": res.stopped_by in (StoppedBy.END_TIME, StoppedBy.LOW_SPEED)}

    m: dict[str, Any] = {
        "stable": all(parts.values()),
        "stable_parts": parts,
        "stopped_by": res.stopped_by.value,
        "max_sideslip_rad": max_beta,
        "yaw_rate_rms_error": rms(err),
        "time_outside_plant_region_s": outside_plant,
        "time_outside_controller_bound_s": _controller_excess(res, bound),
        **basin_m,
        "braking_distance_m": stop_dist,
        "stopping_distance_m": stop_dist if res.stopped_by is StoppedBy.LOW_SPEED else None,
        "final_speed_mps": float(speed[-1]),
        "duration_s": float(res.t[-1]),
        "solve_time_ms": percentiles(st),
        "failed_steps": int(np.sum(fb)),
        "control_steps": int(res.t.size - 1),
        "deadline_misses": int(np.sum(res.missed[:-1])),
        "deadline_miss_share": (float(np.mean(res.missed[:-1])) if res.t.size > 1 else 0.0),
        "iterate_steps": int(sum(f is Fallback.ITERATE for f in res.fallback[:-1])),
        "nonconverged_solves": int(getattr(controller, "n_nonconverged", 0)),
        "path_deviation_m": path_dev,
        "saturation_time_s": sat,
        "min_controller_bound_margin_rad": margin,
        "wheel_lock": any(e.get("kind") == "lock" for e in res.events),
        "wheel_lock_time_s": {"front": locks["front"], "rear": locks["rear"]},
        "longest_wheel_lock_s": locks["longest"],
        "wheel_slide_time_s": slide,
        "longest_wheel_slide_s": longest_slide,
        "brake_shortfall_Nms": short_fault + short_prot,
        "brake_shortfall_protection_Nms": short_prot,
        "brake_shortfall_fault_Nms": short_fault,
        "brake_shortfall_actuators_Nms": short_act,
        "max_slack": float(np.nanmax(res.slack)) if res.slack.size else 0.0,
        "stage_cost": stage_cost(res, _weights(controller), ref),
    }
    m.update(estimation_metrics(res, plant_vehicle))
    m.update(manoeuvre_metrics(res, sc))
    return m


def manoeuvre_metrics(res: ClosedLoopResult, sc: Scenario) -> dict[str, Any]:
    """The standard's metrics of the scenario's manoeuvre: for the sine with dwell, FMVSS
    126's yaw-rate ratios and lateral displacement (:func:`~vehstab.ocp.metrics.swd_metrics`,
    on the plant's yaw rate and ground path); empty for the other scenarios."""
    if not sc.name.startswith("sine-with-dwell"):
        return {}
    from .scenarios import SWD_FREQUENCY

    P = sc.params
    out = swd_metrics(res.t, res.x[:, 2], res.pose[:, 1], P["bos"],
                      P["bos"] + 0.5 / SWD_FREQUENCY, P["cos"], -np.sign(P["amplitude"]))
    out["swd_amplitude_A"] = P["amplitude_A"]
    out["swd_amplitude_rad"] = P["amplitude"]
    return out


#: A mu estimate counts as found once within this of the road's [-] ...
MU_FOUND = 0.05
#: ... for this long [s].
MU_HOLD = 0.5


def estimation_metrics(res: ClosedLoopResult, plant_vehicle: Vehicle | None
                       ) -> dict[str, Any]:
    """How well the estimator knew the car: sideslip estimate error rms and max [rad] over
    the run, the mu estimate's error at the end, and after each change of road the time
    [s] until the estimate came within :data:`MU_FOUND` of the new road for at least
    :data:`MU_HOLD` s (or to the end of the run) (None without an estimator; the time None
    if it never did)."""
    if res.estimate is None:
        return {"sideslip_estimate_error_rms_rad": None,
                "sideslip_estimate_error_max_rad": None,
                "mu_estimate_error_end": None, "mu_found_after_s": None}
    est = res.estimate[:-1]
    e = np.arctan2(est[:, 1], est[:, 0]) - np.arctan2(res.x[:-1, 1], res.x[:-1, 0])
    true_mu = (np.full(len(est), plant_vehicle.mu if plant_vehicle is not None else np.nan)
               if res.road_mu is None else res.road_mu[:-1])
    found = None
    if res.road_mu is not None:
        changes = np.flatnonzero(np.diff(res.road_mu[:-1]) != 0) + 1
        found = []
        for c in changes:
            close = np.abs(est[c:, 6] - true_mu[c:]) <= MU_FOUND
            tt = res.t[c:c + close.size]
            hit = None
            for i in np.flatnonzero(close):
                # close from step i on for MU_HOLD seconds (or to the end)
                j = np.searchsorted(tt, tt[i] + MU_HOLD - 1e-9)
                if np.all(close[i:j]):
                    hit = float(tt[i] - tt[0])
                    break
            found.append(hit)
    return {"sideslip_estimate_error_rms_rad": rms(e),
            "sideslip_estimate_error_max_rad": float(np.max(np.abs(e))) if e.size else None,
            "mu_estimate_error_end": float(est[-1, 6] - true_mu[-1]),
            "mu_found_after_s": found}


def _weights(controller: Any) -> Any:
    """The task's weights: the controller's settings', else the default ones."""
    cs = getattr(controller, "settings", None)
    if cs is None:
        from .task import MPCSettings

        cs = MPCSettings()
    return cs.weights


def stage_cost(res: ClosedLoopResult, weights: Any, r_ref: Any) -> float | None:
    """The task's stage cost with ``weights`` (:class:`~vehstab.ocp.task.Weights`) summed
    over the plant's trajectory (per control step), the yaw-rate term against ``r_ref``
    [rad/s] per step: the driver's intent on the true road (:func:`metrics`), not the
    reference the controller computed for itself."""
    W = weights
    x, u, d = res.x[:-1], res.u[:-1], res.driver[:-1]
    if x.shape[0] < 2:
        return None
    beta = x[:, 1] / np.maximum(np.abs(x[:, 0]), 1.0)
    du = np.diff(np.vstack([u[:1], u]), axis=0)
    c = (((x[:, 2] - np.asarray(r_ref, float)) / W.yaw_rate) ** 2 + (beta / W.sideslip) ** 2
         + ((u[:, 0] - d[:, 0]) / W.delta) ** 2 + ((u[:, 1] - d[:, 1]) / W.tb) ** 2
         + (du[:, 0] / W.delta_rate) ** 2 + (du[:, 1] / W.tb_rate) ** 2)
    return float(np.sum(c))
