"""Closed-loop scenarios: the driver's requests and the start state, scaled to the car's grip.

The paper vehicle has about 0.29 g of grip (its tyre peaks do not scale with load), so the
manoeuvres are scaled to it:

Torques are the paper car's; another family's car scales them by its
:attr:`~vehstab.models.family.ModelFamily.torque_scale` (its dry-road rolling-torque limit
over the paper car's: 300 N m is 36 % of the way to wheel lock on either).

``brake-in-turn``
    From the stable steady turn at ``0.7 delta_max(vx0, 0)`` without braking, a brake ramp
    to 300 N m over 1 s from t = 1 s; from t = 2 s the driver steers (in 0.2 s) to
    ``1.5 delta_max(vx0, 300)`` and holds. Open loop, the car spins at 30, 40 and 50 m/s.
``step-steer-brake``
    Straight running; 300 N m braking from t = 0.5 s (a step); a steering step (ISO 7401
    style, 0.1 s ramp) to ``1.5 delta_max(vx0, 300)`` at t = 1 s.
``mu-step``
    Brake-in-turn on a road whose adhesion falls from 1.0 to 0.4 at t = 2 s (a wet patch,
    packed snow): the estimator has to find the new road while the car brakes in the turn.
``lane-change-brake``
    A double lane change shaped like ISO 3888-1 (entry lane, offset lane, exit lane)
    stretched so that a cosine transition asks for at most 0.2 g at vx0 (transition length
    ``pi vx0 sqrt(h / (2 a))``, offset h = 3.5 m), braking at 200 N m from the start; the
    driver is a preview (pure-pursuit) path follower on the pose.

``sine-with-dwell``
    The FMVSS 126 / UN R140 steering shape from straight running: a 0.7 Hz sine of
    amplitude ``A`` starting at t = 1 s (the beginning of steer, BOS), held for 0.5 s at its
    second peak, then back to zero (end of steer, COS, 1.93 s after BOS). The standard
    scales ``A`` from the steering that gives 0.3 g in a slowly increasing steer, on cars
    with 0.8-0.9 g of grip; this car tops out at 0.294 g, so ``A`` is scaled from a third
    of its own grip, ``a_max / 3`` (0.098 g, the same share of the grip as 0.3 g of a
    0.9 g car), as the steady-state steering for that lateral acceleration at ``vx0``
    (:func:`swd_reference_steer`). The suite runs the standard's last step, ``6.5 A``
    (:data:`SWD_AMPLITUDE`); :data:`SWD_STEPS` lists the standard's series 1.5 A, 2 A ...
    6.5 A (``scenario(..., amplitude=k)``).
``sine-with-dwell-brake``
    The same steering with the driver braking 300 N m from 0.5 s (a step).

Every scenario runs until the car stops or 8 s. ``delta_max`` here is the exact first loss
of stability (:func:`vehstab.region.first_loss`) of the nominal car: the scenario's
vehicle on the dry road ``mu = 1``. The driver does not know the road, so a scenario is the
same on every road (``--plant-set mu=0.3`` runs it on ice-like snow); brake-in-turn starts
from the road's own steady turn.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from vehstab.models import Vehicle
from vehstab.models.family import vehicle_arg, vehicle_from_dict

from .task import DriverRequest

__all__ = ["Scenario", "scenario", "SCENARIOS", "LaneChangeCourse", "exact_delta_max",
           "PathFollower", "nominal_car", "NOMINAL_MU", "swd_steer", "swd_reference_steer",
           "SWD_STEPS", "SWD_AMPLITUDE"]

SCENARIOS: dict[str, str] = {
    "brake-in-turn": "steady turn at 0.7 delta_max(vx0, 0), brake ramp to 300 N m from 1 s, "
                     "steer to 1.5 delta_max(vx0, 300) from 2 s",
    "step-steer-brake": "straight, 300 N m from 0.5 s, steering step to "
                        "1.5 delta_max(vx0, 300) at 1 s (ISO 7401 style)",
    "lane-change-brake": "ISO 3888-1-shaped double lane change stretched to 0.2 g, 200 N m "
                         "braking from the start, preview path-following driver",
    "mu-step": "brake-in-turn with the road going from mu 1.0 to 0.4 at t = 2 s",
    "sine-with-dwell": "FMVSS 126 steering: 0.7 Hz sine with a 0.5 s dwell at its second "
                       "peak, amplitude 6.5 A (A: steady steer for a_max / 3), no braking",
    "sine-with-dwell-brake": "sine with dwell as above, the driver braking 300 N m from "
                             "0.5 s",
}

#: The sine with dwell (FMVSS 126 S7.9): frequency [Hz], dwell [s], beginning of steer [s].
SWD_FREQUENCY, SWD_DWELL, SWD_BOS = 0.7, 0.5, 1.0
#: Amplitude of the suite's runs, in multiples of the reference steer ``A``.
SWD_AMPLITUDE = 6.5
#: The standard's series of amplitudes [A]: 1.5 A, then steps of 0.5 A up to 6.5 A.
SWD_STEPS = tuple(1.5 + 0.5 * i for i in range(11))
#: Share of the car's grip ``a_max`` the reference steer ``A`` gives in steady state.
SWD_REFERENCE_SHARE = 1.0 / 3.0

#: Road changes of the scenarios that have them: ``(time [s], mu [-])``.
ROAD_CHANGES: dict[str, tuple[tuple[float, float], ...]] = {"mu-step": ((2.0, 0.4),)}


#: Road adhesion [-] of the nominal dry road the driver's requests are scaled on.
NOMINAL_MU = 1.0

#: Allowed scenario length [s]: at least one control step at the slowest allowed rate,
#: at most a minute.
T_FINAL_RANGE = (0.05, 60.0)


@lru_cache(maxsize=256)
def _exact_dmax(vdict_key: str, vx: float, Tb: float) -> float:
    import json

    from vehstab.region import RegionSettings, first_loss

    v = vehicle_from_dict(json.loads(vdict_key))
    fl, _ = first_loss(vx, Tb, v, RegionSettings(tb_range=(0.0, max(Tb, 1.0)),
                                                 delta_limit=0.2))
    if np.isnan(fl.delta) or fl.delta <= 0:
        raise ValueError(f"no finite steering bound at vx = {vx:g} m/s, Tb = {Tb:g} N m "
                         f"({fl.kind}): the scenario is not defined there")
    return float(fl.delta)


def exact_delta_max(vehicle: Vehicle, vx: float, Tb: float) -> float:
    """Exact first loss of stability [rad] at ``vx`` [m/s], ``Tb`` [N m] (cached)."""
    import json

    return _exact_dmax(json.dumps(vehicle.to_dict(), sort_keys=True), float(vx), float(Tb))


def _ramp(t: Any, t0: float, t1: float, a: float, b: float) -> np.ndarray:
    s = np.clip((np.asarray(t, float) - t0) / max(t1 - t0, 1e-12), 0.0, 1.0)
    return a + (b - a) * s


def swd_steer(t: Any, amplitude: float, bos: float = SWD_BOS,
              frequency: float = SWD_FREQUENCY, dwell: float = SWD_DWELL) -> np.ndarray:
    """The sine-with-dwell steering [rad] at times ``t`` [s]: ``amplitude sin(2 pi f
    (t - bos))`` up to its second peak (``-amplitude`` at ``bos + 0.75 / f``), held for
    ``dwell`` s, then the last quarter of the sine back to zero at the end of steer
    ``bos + 1 / f + dwell``; zero before ``bos`` and after the end."""
    tau = np.asarray(t, float) - bos
    t_peak = 0.75 / frequency
    t_end = 1.0 / frequency + dwell
    w = 2.0 * np.pi * frequency
    out = np.where(tau < t_peak, amplitude * np.sin(w * tau), -amplitude)
    out = np.where(tau >= t_peak + dwell, amplitude * np.sin(w * (tau - dwell)), out)
    return np.where((tau < 0) | (tau >= t_end), 0.0, out)


def swd_end_of_steer(bos: float = SWD_BOS, frequency: float = SWD_FREQUENCY,
                     dwell: float = SWD_DWELL) -> float:
    """The end of steer (COS) [s] of :func:`swd_steer`."""
    return bos + 1.0 / frequency + dwell


@lru_cache(maxsize=64)
def _swd_reference(vdict_key: str, vx: float, share: float) -> float:
    import json

    from vehstab.region import solve_equilibrium

    from .task import max_lateral_acceleration

    v = vehicle_from_dict(json.loads(vdict_key))
    a_ref = share * max_lateral_acceleration(v)
    L = v.lf + v.lr

    def lateral(delta: float) -> float:
        e = solve_equilibrium(vx, delta, 0.0, v)  # from the linear single-track state
        if not e.stable:
            raise RuntimeError(f"sine with dwell: the steady turn at {delta:.5g} rad and "
                               f"{vx:g} m/s is not stable: no reference steer there")
        return float(vx * e.x[2]) - a_ref  # steady state: a_y = vx r

    d0 = a_ref / vx**2 * L * (1.0 + v.understeer_gradient * vx**2)  # linear single track
    d1 = 1.05 * d0
    f0, f1 = lateral(d0), lateral(d1)
    for _ in range(30):  # secant on the steady lateral acceleration
        if abs(f1) < 1e-9 * a_ref:
            break
        d0, d1, f0 = d1, d1 - f1 * (d1 - d0) / (f1 - f0), f1
        f1 = lateral(d1)
    else:
        raise RuntimeError(f"sine with dwell: no steady turn gives {a_ref:.4g} m/s^2 at "
                           f"{vx:g} m/s (residual {f1:.2g} m/s^2)")
    return float(d1)


def swd_reference_steer(vehicle: Vehicle, vx: float,
                        share: float = SWD_REFERENCE_SHARE) -> float:
    """The sine with dwell's reference steer ``A`` [rad]: the steady-state steering that
    gives ``share * a_max`` of lateral acceleration at ``vx`` [m/s] without braking (exact
    equilibria of the model, a secant on ``vx r``; cached)."""
    import json

    return _swd_reference(json.dumps(vehicle.to_dict(), sort_keys=True), float(vx),
                          float(share))


@dataclass(frozen=True)
class LaneChangeCourse:
    """Centre line of the stretched double lane change.

    Attributes
    ----------
    x0 : float
        Start of the first transition [m].
    length : float
        Length of each transition [m].
    hold : float
        Length of the offset lane [m].
    offset : float
        Lateral offset h [m].
    """

    x0: float
    length: float
    hold: float
    offset: float = 3.5

    @classmethod
    def for_speed(cls, vx: float, a_lat: float = 0.2 * 9.81, offset: float = 3.5
                  ) -> LaneChangeCourse:
        L = np.pi * vx * np.sqrt(offset / (2 * a_lat))
        return cls(x0=15.0, length=float(L), hold=max(25.0, 0.5 * vx), offset=offset)

    @property
    def total_length(self) -> float:
        return self.x0 + 2 * self.length + self.hold + 15.0

    def y(self, X: Any) -> np.ndarray:
        """Centre line Y [m] at ground position X [m]."""
        X = np.asarray(X, float)
        a, L, H, h = self.x0, self.length, self.hold, self.offset
        up = h * 0.5 * (1 - np.cos(np.pi * np.clip((X - a) / L, 0, 1)))
        down = h * 0.5 * (1 - np.cos(np.pi * np.clip((X - a - L - H) / L, 0, 1)))
        return up - down

    def gates(self) -> list[tuple[float, float, float]]:
        """Gates ``(X [m], Y_low [m], Y_high [m])``: entry, offset and exit lanes (1.5 m
        either side of the centre line)."""
        a, L, H, h = self.x0, self.length, self.hold, self.offset
        w = 1.5
        return [(0.0, -w, w), (a, -w, w), (a + L, h - w, h + w), (a + L + H, h - w, h + w),
                (a + 2 * L + H, -w, w), (a + 2 * L + H + 15.0, -w, w)]

    def max_lateral_acceleration(self, vx: float) -> float:
        """Peak lateral acceleration [m/s^2] of following the centre line at ``vx``."""
        return 0.5 * self.offset * (np.pi * vx / self.length) ** 2


@dataclass
class PathFollower:
    """Preview (pure-pursuit) driver on the pose: steers toward the centre line's point a
    look-ahead distance ahead.

    Attributes
    ----------
    course : LaneChangeCourse
    wheelbase : float [m]
    preview_time : float [s]
        Look-ahead distance = max(preview_time * speed, 8 m).
    gain : float
        Multiplies the geometric pure-pursuit angle (>1 makes up for understeer).
    """

    course: LaneChangeCourse
    wheelbase: float
    preview_time: float = 0.9
    gain: float = 1.15

    def steer(self, xa: np.ndarray) -> float:
        vx, vy = xa[0], xa[1]
        X, Y, psi = xa[5], xa[6], xa[7]
        V = np.hypot(vx, vy)
        Ld = max(self.preview_time * V, 8.0)
        Xp = X + Ld * np.cos(psi)
        Yp = float(self.course.y(Xp))
        ang = np.arctan2(Yp - Y, Xp - X) - psi
        return float(self.gain * np.arctan2(2 * self.wheelbase * np.sin(ang), Ld))


@dataclass(frozen=True)
class Scenario:
    """A closed-loop scenario.

    Attributes
    ----------
    name : str
    vx0 : float
        Initial speed [m/s].
    x0 : ndarray (5,)
        Initial state (vx, vy, r, wf, wr).
    t_final : float
        End time [s].
    params : dict
        The scenario's defining numbers (delta levels [rad], torques [N m], times [s]).
    course : LaneChangeCourse or None
    wheelbase : float [m]
    roads : tuple of (float, float)
        Changes of the road during the run: ``(time [s], mu [-])`` (``mu-step``: the road
        goes to 0.4 at 2 s); none by default.
    """

    name: str
    vx0: float
    x0: np.ndarray
    t_final: float
    params: dict[str, float] = field(default_factory=dict)
    course: LaneChangeCourse | None = None
    wheelbase: float = 2.5
    roads: tuple[tuple[float, float], ...] = ()

    def open_loop(self, t: Any) -> tuple[np.ndarray, np.ndarray]:
        """The driver's open-loop ``(delta [rad], Tb [N m])`` at times ``t`` (not for the
        lane change, whose steering closes the loop on the pose)."""
        P = self.params
        t = np.asarray(t, float)
        if self.name in ("brake-in-turn", "mu-step"):
            tb = _ramp(t, 1.0, 2.0, 0.0, P["tb"])
            d = _ramp(t, 2.0, 2.2, P["delta0"], P["delta1"])
            return d, tb
        if self.name == "step-steer-brake":
            tb = np.where(t >= 0.5, P["tb"], 0.0)
            d = _ramp(t, 1.0, 1.1, 0.0, P["delta1"])
            return d, tb
        if self.name == "lane-change-brake":
            return np.zeros_like(t), np.full_like(t, P["tb"])
        if self.name in ("sine-with-dwell", "sine-with-dwell-brake"):
            d = swd_steer(t, P["amplitude"], P["bos"])
            tb = np.where(t >= 0.5, P["tb"], 0.0)
            return d, tb
        raise ValueError(f"unknown scenario {self.name!r}")

    def request(self, t: float, xa: np.ndarray, dt: float, n: int,
                follower: PathFollower | None = None) -> DriverRequest:
        """The driver's request at time ``t`` [s] from the plant state ``xa`` (with pose),
        with its preview over ``n`` steps of ``dt`` [s]."""
        tt = t + dt * np.arange(n)
        d, tb = self.open_loop(tt)
        if self.name == "lane-change-brake":
            fol = follower or PathFollower(self.course, self.wheelbase)  # type: ignore[arg-type]
            d = np.full(n, fol.steer(xa))
        return DriverRequest(float(d[0]), float(tb[0]), d, tb)


def nominal_car(vehicle: Vehicle | None = None) -> Vehicle:
    """The car a scenario's requests are scaled on: ``vehicle`` on the nominal dry road
    (``mu =`` :data:`NOMINAL_MU`). The driver does not know the road."""
    vehicle = vehicle_arg(vehicle)
    return vehicle if vehicle.mu == NOMINAL_MU else vehicle.with_values({"mu": NOMINAL_MU})


def scenario(name: str, vx0: float, vehicle: Vehicle | None = None, t_final: float = 8.0,
             road: Vehicle | None = None, *, amplitude: float | None = None) -> Scenario:
    """Build scenario ``name`` at initial speed ``vx0`` [m/s] for ``vehicle``.

    The driver's requests are scaled on the nominal car (``vehicle`` on the dry road
    ``mu =`` :data:`NOMINAL_MU`; its exact region defines the steering levels): the
    driver does not know the road, so the same scenario runs on any road. ``road`` is the
    car the run starts on (default the nominal car): brake-in-turn starts from that car's
    steady turn, at the nominal turn's steering or, on a road too slippery to hold it, at
    ``0.7 delta_max`` of the road's own region (``params["delta0"]``). ``amplitude``: the
    sine with dwell's amplitude in multiples of its reference steer ``A`` (default
    :data:`SWD_AMPLITUDE`; the standard's series is :data:`SWD_STEPS`)."""
    vehicle = nominal_car(vehicle)
    road = vehicle_arg(road, "road") if road is not None else vehicle
    if name not in SCENARIOS:
        raise ValueError(f"scenario = {name!r} is not one of {', '.join(SCENARIOS)}")
    if isinstance(vx0, bool) or not isinstance(vx0, (int, float, np.integer, np.floating)):
        raise TypeError(f"vx0 must be a number [m/s], got {type(vx0).__name__}")
    if not (np.isfinite(vx0) and 3.0 <= vx0 <= 60.0):
        raise ValueError(f"vx0 = {vx0!r} m/s is outside the allowed range [3, 60]")
    if isinstance(t_final, bool) or not isinstance(t_final, (int, float, np.integer,
                                                             np.floating)):
        raise TypeError(f"t_final must be a number [s], got {type(t_final).__name__}")
    if not (np.isfinite(t_final) and T_FINAL_RANGE[0] <= t_final <= T_FINAL_RANGE[1]):
        raise ValueError(f"t_final = {t_final!r} s is outside the allowed range "
                         f"[{T_FINAL_RANGE[0]:g}, {T_FINAL_RANGE[1]:g}] s")
    if amplitude is not None and not name.startswith("sine-with-dwell"):
        raise ValueError(f"amplitude is a parameter of the sine with dwell, not of {name!r}")
    w = vx0 / vehicle.Re
    L = vehicle.lf + vehicle.lr
    from vehstab.models.family import family

    k_tb = family(vehicle).torque_scale(vehicle)  # 1 for the paper's car
    tb_brake, tb_lane = 300.0 * k_tb, 200.0 * k_tb
    if name in ("brake-in-turn", "mu-step"):
        from vehstab.region import solve_equilibrium

        d0 = 0.7 * _turn_dmax(vehicle, vx0, 0.01 * tb_brake)
        if road.mu < vehicle.mu:  # a road that cannot hold the nominal turn
            d0 = min(d0, 0.7 * _turn_dmax(road, vx0, 0.01 * tb_brake))
        d1 = 1.5 * exact_delta_max(vehicle, vx0, tb_brake)
        e = solve_equilibrium(vx0, d0, 0.0, road, guess=[0.0, 0.3 * vx0 * d0 / L, w, w])
        if not e.stable:
            raise RuntimeError(f"brake-in-turn: the steady turn at {d0:.5f} rad is not stable")
        return Scenario(name, float(vx0), np.asarray(e.x, float), t_final,
                        {"delta0": d0, "delta1": d1, "tb": tb_brake}, None, L,
                        ROAD_CHANGES.get(name, ()))
    x0 = np.array([vx0, 0.0, 0.0, w, w])
    if name in ("sine-with-dwell", "sine-with-dwell-brake"):
        k = SWD_AMPLITUDE if amplitude is None else amplitude
        if isinstance(k, bool) or not isinstance(k, (int, float, np.integer, np.floating)) \
                or not (np.isfinite(k) and 0.0 < k <= 20.0):
            raise ValueError(f"amplitude = {k!r} is outside the allowed range (0, 20] "
                             "(multiples of the reference steer A)")
        a_ref = swd_reference_steer(vehicle, vx0)
        return Scenario(name, float(vx0), x0, t_final,
                        {"amplitude": float(k) * a_ref, "amplitude_A": float(k),
                         "reference_steer": a_ref, "bos": SWD_BOS,
                         "cos": swd_end_of_steer(),
                         "tb": tb_brake if name == "sine-with-dwell-brake" else 0.0}, None, L)
    if name == "step-steer-brake":
        d1 = 1.5 * exact_delta_max(vehicle, vx0, tb_brake)
        return Scenario(name, float(vx0), x0, t_final, {"delta1": d1, "tb": tb_brake}, None, L)
    course = LaneChangeCourse.for_speed(vx0)
    return Scenario(name, float(vx0), x0, t_final, {"tb": tb_lane}, course, L)


def _turn_dmax(vehicle: Any, vx: float, tb_small: float) -> float:
    """The bound [rad] the brake-in-turn's steady turn is scaled on: the exact first loss
    without braking, or, where the region has no bound there (CommonRoad's car: at
    ``Tb = 0`` both axles saturate at once and the turn stays stable to the delta limit;
    docs/VEHICLES.md), at the small torque ``tb_small`` [N m], where its fold begins."""
    try:
        return exact_delta_max(vehicle, vx, 0.0)
    except ValueError:
        return exact_delta_max(vehicle, vx, tb_small)
