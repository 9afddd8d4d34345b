"""The control task shared by every controller: reference, weights, limits, settings,
the driver's request, and the result records of a step.

Task
----
The driver asks for a steering angle ``delta_d`` [rad] and a braking torque ``Tb_d`` [N m].
The yaw-rate reference is the single-track steady-state response to ``delta_d``,

    r_ref = vx delta_d / (L (1 + K vx^2)),   K = m (lr / Cf - lf / Cr) / L^2

(``Cf, Cr = B C D`` of the lateral tyres, scaled by mu), limited to
``|r_ref| <= 0.85 a_max / vx`` with ``a_max = mu (Dy_front + Dy_rear) / m`` (about 0.29 g
for the paper vehicle, whose tyre peaks do not scale with load). The stage cost is

    (r - r_ref)^2 / s_r^2 + sideslip^2 / s_b^2 + (delta - delta_d)^2 / s_d^2
      + (Tb - Tb_d)^2 / s_T^2 + (d delta)^2 / s_dd^2 + (d Tb)^2 / s_dT^2

with ``sideslip = vy / vx`` and ``d`` the change over one control step; the ``s_*`` are
:class:`Weights` (scales: an error of one scale costs 1). The controller may brake harder
(or less) than asked, at the cost of the ``Tb`` term, as ESC does.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vehstab.core.outcome import SolveOutcome
from vehstab.core.settings import check_keys
from vehstab.models import Vehicle
from vehstab.models.actuators import ActuatorSettings

__all__ = ["Limits", "Weights", "MPCSettings", "DriverRequest", "SolveOutcome", "StepInfo",
           "Fallback", "Belief",
           "yaw_rate_reference", "understeer_gradient", "max_lateral_acceleration",
           "DT_RANGE"]


#: Controller names, one line each (the CLI's choices; here, away from the solvers, so that
#: building the command line imports none of them).
CONTROLLERS: dict[str, str] = {
    "driver": "the driver's own inputs, open loop",
    "ltv-noregion": "LTV-MPC without the region constraint",
    "ltv": "region-constrained LTV-MPC (OSQP by default)",
    "nmpc": "region-constrained NMPC (Ipopt, Gauss-Newton Hessian, compiled stages)",
    "envelope": "baseline: envelope NMPC after Beal & Gerdes (yaw-rate and rear slip-angle "
                "bounds, no region; the same solver)",
    "esc": "baseline: ESC-like yaw-rate PI law on steering and brake release, ABS-like "
           "lock limit (no model, no region)",
}


#: Allowed control step [s]: 20 to 200 Hz. At 0.05 s and 1 m/s the RK4 map of the stiff
#: wheel modes takes 64 sub-steps (:func:`vehstab.ocp.discretize.substeps`); a 1 s step
#: would take 1024, a stage Function that gcc compiles for many minutes.
DT_RANGE = (0.005, 0.05)


def _positive(owner: str, name: str, v: Any, allow_zero: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(f"{owner}.{name} must be a number, got {v!r}")
    ok = np.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        rng = "[0, inf)" if allow_zero else "(0, inf)"
        raise ValueError(f"{owner}.{name} = {v!r} is outside the allowed range {rng}")
    return float(v)


@dataclass(frozen=True)
class Limits:
    """Actuator limits.

    Attributes
    ----------
    delta : float
        Largest ``|steering angle|`` [rad] (default 0.1).
    delta_rate : float
        Largest ``|d delta / dt|`` [rad/s] (default 0.5).
    tb_max : float
        Largest braking torque [N m] (default 1000; the smallest is 0).
    tb_rate : float
        Largest ``|d Tb / dt|`` [N m/s] (default 5000).
    """

    delta: float = 0.1
    delta_rate: float = 0.5
    tb_max: float = 1000.0
    tb_rate: float = 5000.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _positive("Limits", f.name, getattr(self, f.name))
        if self.delta >= np.pi / 2:
            raise ValueError(f"Limits.delta = {self.delta!r} rad is outside (0, pi/2)")


@dataclass(frozen=True)
class Weights:
    """Scales of the stage cost (an error of one scale costs 1 per stage).

    Attributes
    ----------
    yaw_rate : float
        [rad/s] (default 0.02).
    sideslip : float
        [rad] (default 0.03).
    delta : float
        Deviation from the driver's steering [rad] (default 0.02).
    tb : float
        Deviation from the driver's braking [N m] (default 150).
    delta_rate : float
        Steering change per control step [rad] (default 0.004).
    tb_rate : float
        Torque change per control step [N m] (default 60).
    slack : float
        Exact-penalty weight [1/rad] on the region slack, per stage: the cost of leaving
        the region by ``s`` rad is ``slack * s``. It must exceed the multiplier of the hard
        constraint for the penalty to be exact (the default 2e4 is about 20x the largest
        multiplier seen on the scenarios; the tests check exactness).
    """

    yaw_rate: float = 0.02
    sideslip: float = 0.03
    delta: float = 0.02
    tb: float = 150.0
    delta_rate: float = 0.004
    tb_rate: float = 60.0
    slack: float = 2e4

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            _positive("Weights", f.name, getattr(self, f.name))


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the MPC controllers.

    Attributes
    ----------
    horizon : int
        Stages N (default 30).
    dt : float
        Control step [s] (default 0.02, 50 Hz), in :data:`DT_RANGE`.
    limits : Limits
    weights : Weights
    region : bool
        Constrain ``|delta| <= delta_max(Tb, vx)`` (the stability region; ``False`` gives
        the ``ltv-noregion`` controller).
    tb_window : float
        LTV-MPC: half-width [N m] of the trust window of Tb around the linearisation plan,
        over which each stage's region half-planes are made valid.
    qp : {"osqp", "piqp"}
        LTV-MPC QP back-end (OSQP directly; piqp through CasADi's ``conic``). hpipm is not
        offered: CasADi's interface needs stage-interleaved variables, and this QP's rate
        rows couple neighbouring inputs; superscs never (success on wrong answers).
    max_iter : int
        Iteration cap of the QP solver (budgets are iterations, never wall-clock).
    nlp_max_iter : int
        Iteration cap of the NMPC's NLP solver (Ipopt iterations or SQP steps), default 200.
    eps : float
        QP tolerance (OSQP ``eps_abs`` and ``eps_rel``, piqp's), default 1e-5 (the region's
        half-planes are tightened by 1e-5 rad, so applied inputs stay inside).
    nlp_tol : float
        NMPC tolerance (Ipopt ``tol``, sqpmethod's), default 1e-4: the closed-loop cost is
        the same to 5 digits as at 1e-5 on the scenarios, at 20 % less time.
    nlp_acceptable_tol : float or None
        Ipopt stops at the first iterate whose scaled optimality error is within this
        (default 1e-2) and whose scaled constraint violation is within 1e-5
        (``acceptable_iter = 1``): warm-started from the shifted plan, the NMPC's iterates
        get there in 1-3 iterations. Measured on the sine with dwell at 35 m/s: the step's
        p99 12 ms against 16 ms converging to ``nlp_tol``, 1 deadline miss against 104,
        the yaw-rate error 0.0122 against 0.0128 rad/s; on brake-in-turn and the lane change
        the closed-loop cost within 0.35 %. None: Ipopt's own acceptable test (15
        iterations in a row), i.e. converge to ``nlp_tol``.
    nlp : {"ipopt", "sqp"}
        NMPC solver: Ipopt (warm-started) or CasADi's ``sqpmethod`` with piqp as its QP
        back-end (OSQP inside ``sqpmethod`` does not converge on these QPs, measured at 20
        SQP iterations and 1.3 s per step).
    discretization : {"rk4", "collocation"}
        NMPC transcription of a step (the LTV-MPC linearises the RK4 map and refuses
        ``collocation``).
    hessian : {"gauss-newton", "exact"}
        NMPC Hessian of the Lagrangian: Gauss-Newton of the least-squares cost (first
        derivatives only; default) or exact (second derivatives of the dynamics too).
    nlp_functions : {"auto", "compiled", "interpreted", "expanded"}
        How the NMPC evaluates its NLP. ``auto`` (default): ``compiled`` with the
        Gauss-Newton Hessian and RK4, ``expanded`` otherwise. ``compiled``: one stage Function
        (dynamics, rate and region rows, residuals) generated as C with its Jacobian,
        compiled once (cached on disk by content) and mapped over the horizon; its
        Gauss-Newton Hessian leaves out the region rows' curvature too (the same KKT
        points). ``interpreted``: the same stage Function in CasADi's virtual machine (no
        compiler needed). ``expanded``: the whole NLP as one SX graph (required by
        ``hessian="exact"`` and ``discretization="collocation"``).
    actuators : ActuatorSettings
        The controller's nominal model of the steering and brake actuators (default: a 20 ms
        dead time, 50 ms and 80 ms lags; ``ActuatorSettings.none()``: commands act at once).
        With lags, the prediction carries the actual steering and torque as states
        (:func:`vehstab.ocp.discretize.actuated_rk4_step`); with a dead time, it starts from
        the state the car will have when the first command acts, predicted through the
        commands already issued.
    lock_margin : float
        Share of the road's rolling-torque limit the brake torque keeps free (default
        0.1): the controllers brake at most ``(1 - lock_margin)`` times the torque above
        which a wheel cannot roll in steady state on the road they assume
        (:attr:`vehstab.models.Vehicle.rolling_torque_limit`). At 90 % of it, every steady
        turn up to the 0.1 rad steering limit keeps both wheels rolling (the region's
        wheel-lock boundary lies at 0.11-0.13 rad there, at 10-50 m/s on mu 0.3 to 1), so
        the cap keeps wheel lock out of the actuator's reach at a cost of 10 % of the
        deceleration the road allows; a wheel that locks anyway (a transient, a wrong mu)
        is released as an ABS would (:func:`vehstab.ocp.safety.brake_cap`).
    faults : tuple of str
        Injected faults, ``KIND@T0-T1`` (:mod:`vehstab.ocp.faults`; default none).
    deadline_ms : float or None
        The step's deadline [ms] (default None: 0.75 of the control period, 15 ms at
        50 Hz; ``inf``: none, iteration caps only). Enforced by the solver's own time limit
        where it has one (Ipopt ``max_wall_time``, OSQP ``time_limit``, set from the time
        the step has left), and checked around the whole step where it has not
        (sqpmethod, piqp: a late answer is counted as a miss and still applied). At the
        deadline the controller applies the solver's current iterate where its first input
        meets the limits, the rates and the region (:attr:`Fallback.ITERATE`), else its
        fallback (:mod:`vehstab.ocp.safety`).
    region_rounding : float
        NMPC: the share in [0, 1] of half a Tb step of the region's bound over which each
        of its kinks along Tb is rounded below it, C1
        (:meth:`~vehstab.region.RegionBound.function`), with the rounded rows' curvature in
        the Gauss-Newton Hessian (its positive part); default 1, the whole half step; 0 is
        the bilinear bound itself. The rounded bound is never above the validated one, and
        the NLP no longer cycles over its kinks (the sine with dwell at 30 m/s without a
        deadline: at most 7 iterations a solve instead of 200, the closed-loop cost 8.6 %
        lower). With the default 15 ms deadline, on the suite's 18 NMPC runs: 0-0.06 % of
        the steps missed where the bilinear bound missed 0.19-1.06 % (2026-12-18, evening,
        after the stagewise NLP's cheaper solves; docs/MPC.md). The LTV-MPC's half-planes
        are built on the bilinear bound either way.
    solver_options : dict
        Passed unchanged to the back-end (OSQP settings, CasADi conic / nlpsol options).
    """

    @classmethod
    def default_for(cls, vehicle: Any) -> MPCSettings:
        """The default settings for ``vehicle``: those of ``MPCSettings()`` with the
        torques (``limits.tb_max``, ``limits.tb_rate``, ``weights.tb``,
        ``weights.tb_rate``, ``tb_window``) scaled by its family's
        :attr:`~vehstab.models.family.ModelFamily.torque_scale` (1 for the paper's car:
        the defaults themselves)."""
        from vehstab.models.family import family

        st = cls()
        k = float(family(vehicle).torque_scale(vehicle))
        if k == 1.0:
            return st
        lim = dataclasses.replace(st.limits, tb_max=st.limits.tb_max * k,
                                  tb_rate=st.limits.tb_rate * k)
        w = dataclasses.replace(st.weights, tb=st.weights.tb * k,
                                tb_rate=st.weights.tb_rate * k)
        return dataclasses.replace(st, limits=lim, weights=w, tb_window=st.tb_window * k)

    horizon: int = 30
    dt: float = 0.02
    limits: Limits = field(default_factory=Limits)
    weights: Weights = field(default_factory=Weights)
    region: bool = True
    tb_window: float = 150.0
    qp: str = "osqp"
    max_iter: int = 4000
    nlp_max_iter: int = 200
    eps: float = 1e-5
    nlp_tol: float = 1e-4
    nlp_acceptable_tol: float | None = 1e-2
    nlp: str = "ipopt"
    discretization: str = "rk4"
    hessian: str = "gauss-newton"
    nlp_functions: str = "auto"
    actuators: ActuatorSettings = field(default_factory=ActuatorSettings)
    lock_margin: float = 0.1
    faults: tuple[str, ...] = ()
    deadline_ms: float | None = None
    region_rounding: float = 1.0
    solver_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) \
                or not 1 <= self.horizon <= 500:
            raise ValueError(f"MPCSettings.horizon = {self.horizon!r} must be an integer in "
                             "[1, 500]")
        _positive("MPCSettings", "dt", self.dt)
        if not DT_RANGE[0] <= self.dt <= DT_RANGE[1]:
            raise ValueError(f"MPCSettings.dt = {self.dt!r} s is outside the allowed range "
                             f"[{DT_RANGE[0]:g}, {DT_RANGE[1]:g}] s (20 to 200 Hz; a longer "
                             "step needs more RK4 sub-steps for the stiff wheel modes than a "
                             "compiled stage can hold)")
        _positive("MPCSettings", "tb_window", self.tb_window)
        if self.qp not in ("osqp", "piqp"):
            raise ValueError(f"MPCSettings.qp = {self.qp!r} must be 'osqp' or 'piqp' (hpipm "
                             "needs stage-interleaved variables this QP does not have; "
                             "superscs reports success on wrong answers)")
        if self.nlp not in ("ipopt", "sqp"):
            raise ValueError(f"MPCSettings.nlp = {self.nlp!r} must be 'ipopt' or 'sqp'")
        if self.discretization not in ("rk4", "collocation"):
            raise ValueError(f"MPCSettings.discretization = {self.discretization!r} must be "
                             "'rk4' or 'collocation'")
        if self.hessian not in ("gauss-newton", "exact"):
            raise ValueError(f"MPCSettings.hessian = {self.hessian!r} must be 'gauss-newton' "
                             "or 'exact'")
        if self.nlp_functions not in ("auto", "compiled", "interpreted", "expanded"):
            raise ValueError(f"MPCSettings.nlp_functions = {self.nlp_functions!r} must be "
                             "'auto', 'compiled', 'interpreted' or 'expanded'")
        if self.nlp_functions in ("compiled", "interpreted") and (self.hessian == "exact" or
                                                 self.discretization == "collocation"):
            raise ValueError(f"MPCSettings.nlp_functions = {self.nlp_functions!r} serves the "
                             "Gauss-Newton Hessian with RK4 only; hessian='exact' and "
                             "discretization='collocation' need nlp_functions='expanded'")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, (int, np.integer)) \
                or self.max_iter < 1:
            raise ValueError(f"MPCSettings.max_iter = {self.max_iter!r} must be an integer >= 1")
        if isinstance(self.nlp_max_iter, bool) or not isinstance(self.nlp_max_iter,
                                                                 (int, np.integer)) \
                or self.nlp_max_iter < 1:
            raise ValueError(f"MPCSettings.nlp_max_iter = {self.nlp_max_iter!r} must be an "
                             "integer >= 1")
        _positive("MPCSettings", "eps", self.eps)
        if isinstance(self.region_rounding, bool) or not isinstance(
                self.region_rounding, (int, float, np.floating, np.integer)) or \
                not 0.0 <= float(self.region_rounding) <= 1.0:
            raise ValueError(f"MPCSettings.region_rounding = {self.region_rounding!r} is "
                             "outside the allowed range [0, 1]")
        _positive("MPCSettings", "nlp_tol", self.nlp_tol)
        if self.nlp_acceptable_tol is not None:
            _positive("MPCSettings", "nlp_acceptable_tol", self.nlp_acceptable_tol)
        if not isinstance(self.limits, Limits):
            raise ValueError("MPCSettings.limits must be a Limits")
        if not isinstance(self.weights, Weights):
            raise ValueError("MPCSettings.weights must be a Weights")
        if not isinstance(self.solver_options, dict):
            raise ValueError("MPCSettings.solver_options must be a dict")
        if isinstance(self.lock_margin, bool) or not isinstance(self.lock_margin, (int, float)) \
                or not 0.0 <= self.lock_margin < 0.5:
            raise ValueError(f"MPCSettings.lock_margin = {self.lock_margin!r} is outside the "
                             "allowed range [0, 0.5)")
        if not isinstance(self.actuators, ActuatorSettings):
            raise ValueError("MPCSettings.actuators must be an ActuatorSettings")
        taus = (self.actuators.tau_steer, self.actuators.tau_brake)
        if not (taus == (0.0, 0.0) or min(taus) >= 0.01):
            raise ValueError(f"MPCSettings.actuators: the lags {taus} s must both be 0 (no "
                             "lag) or both at least 0.01 s (the prediction's RK4 resolves them)")
        if self.deadline_ms is not None:
            v = self.deadline_ms
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not (v > 0 and not np.isnan(v)):
                raise ValueError(f"MPCSettings.deadline_ms = {v!r} is outside the allowed "
                                 "range (0, inf] ms (None: 0.75 of the control period)")
            object.__setattr__(self, "deadline_ms", float(v))
        if isinstance(self.faults, str):
            raise ValueError("MPCSettings.faults must be a tuple of KIND@T0-T1 strings")
        from .faults import parse_faults

        object.__setattr__(self, "faults", tuple(str(f) for f in parse_faults(self.faults)))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MPCSettings:
        d = check_keys(cls, d, "MPC")
        if isinstance(d.get("limits"), dict):
            d["limits"] = Limits(**check_keys(Limits, d["limits"], "limits"))
        if isinstance(d.get("weights"), dict):
            d["weights"] = Weights(**check_keys(Weights, d["weights"], "weights"))
        if "faults" in d:
            d["faults"] = tuple(d["faults"])
        if isinstance(d.get("actuators"), dict):
            d["actuators"] = ActuatorSettings.from_dict(d["actuators"])
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["faults"] = list(self.faults)
        return d

    @property
    def deadline_s(self) -> float:
        """The step's deadline [s] (``inf``: none)."""
        return 0.75 * self.dt if self.deadline_ms is None else self.deadline_ms / 1e3

    @property
    def fault_list(self) -> tuple[Any, ...]:
        """The injected faults as :class:`~vehstab.ocp.faults.Fault` objects."""
        from .faults import parse_faults

        return parse_faults(self.faults)


@dataclass(frozen=True)
class DriverRequest:
    """What the driver asks for now and over the horizon.

    Attributes
    ----------
    delta, Tb : float
        Current steering angle [rad] and braking torque [N m].
    delta_preview, Tb_preview : ndarray (N,), optional
        The request at the next N control steps (default: held constant).
    """

    delta: float
    Tb: float
    delta_preview: np.ndarray | None = None
    Tb_preview: np.ndarray | None = None

    def preview(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(delta, Tb)`` request for stages 0..n-1."""
        d = np.full(n, float(self.delta)) if self.delta_preview is None else \
            np.resize(np.asarray(self.delta_preview, float), n)
        t = np.full(n, float(self.Tb)) if self.Tb_preview is None else \
            np.resize(np.asarray(self.Tb_preview, float), n)
        d[0], t[0] = self.delta, self.Tb
        return d, np.maximum(t, 0.0)


class Fallback(str, enum.Enum):
    """Which input a controller applied when it did not use its solution: ``NONE`` (the
    solution was used), ``SHIFTED_PLAN`` (the previous plan, shifted by one step) or
    ``SAFE_INPUT`` (the driver's request, the steering clipped to the region's bound, both
    rate-limited) or ``ITERATE`` (the solver's current iterate when the deadline stopped
    it, its first input checked against the limits, the rates and the region)."""

    NONE = ""
    SHIFTED_PLAN = "shifted_plan"
    SAFE_INPUT = "safe_input"
    ITERATE = "iterate"

    def __bool__(self) -> bool:  # "was a fallback used?"
        return self is not Fallback.NONE


@dataclass(frozen=True)
class StepInfo:
    """What a controller's ``step`` did.

    Attributes
    ----------
    outcome : SolveOutcome or None
        ``None`` for controllers without a solver (the driver).
    fallback : Fallback
        Which input was applied instead of the solution (``Fallback.NONE``: the solution).
    delta_max : float
        The region's bound ``delta_max`` [rad] at the current speed and the applied Tb (NaN
        without the region).
    slack : ndarray (N,)
        Region slack [rad] per stage (0 without the region).
    r_ref : float
        Yaw-rate reference at stage 0 [rad/s].
    area_given_up : ndarray (N,)
        LTV-MPC: area [rad N m] between the region's bound and a stage's half-plane over
        its Tb window.
    step_time_s : float
        Wall time of the whole ``step`` [s] (linearisation included).
    plan_u : ndarray (N, 2)
    deadline_missed : bool
        The step missed its deadline: the solver was stopped by it, or the whole step took
        longer (:attr:`MPCSettings.deadline_ms`).
    """

    outcome: SolveOutcome | None
    fallback: Fallback
    delta_max: float
    slack: np.ndarray
    r_ref: float
    area_given_up: np.ndarray
    step_time_s: float
    plan_u: np.ndarray
    deadline_missed: bool = False


@dataclass(frozen=True)
class Belief:
    """What a controller is told beside the state at a step.

    Attributes
    ----------
    mu : float
        The road adhesion its model uses [-] (an estimate).
    mu_band : (float, float)
        The roads [-] it must stay safe on (the estimate's two-sigma band): the region's
        bound is the smallest over them, the brake cap the lowest's.
    actuators : ndarray (2,) or None
        The actual steering [rad] and brake torque [N m] now (measured); None: what it
        commanded last (ideal actuators).
    """

    mu: float
    mu_band: tuple[float, float]
    actuators: np.ndarray | None = None


def understeer_gradient(vehicle: Vehicle) -> float:
    """Deprecated: :attr:`vehstab.models.Vehicle.understeer_gradient` (the one formula)."""
    import warnings

    warnings.warn("vehstab.ocp.understeer_gradient(v) is deprecated: use "
                  "v.understeer_gradient", DeprecationWarning, stacklevel=2)
    return vehicle.understeer_gradient


def max_lateral_acceleration(vehicle: Vehicle) -> float:
    """``a_max = mu (Dy_front + Dy_rear) / m`` [m/s^2] (about 0.29 g for the paper car):
    :attr:`vehstab.models.Vehicle.max_lateral_acceleration`, the one formula."""
    return vehicle.max_lateral_acceleration


def yaw_rate_reference(delta: Any, vx: Any, vehicle: Vehicle, share: float = 0.85,
                       mu: Any = None) -> np.ndarray:
    """Steady-state yaw rate [rad/s] for steering ``delta`` [rad] at ``vx`` [m/s], limited to
    ``share * a_max / vx``; on the road ``mu`` (default the vehicle's own: the cornering
    stiffnesses and the grip scale with it; broadcast with ``delta`` and ``vx``)."""
    delta, vx = np.broadcast_arrays(np.asarray(delta, float), np.asarray(vx, float))
    v = np.maximum(vx, 0.5)
    L = vehicle.lf + vehicle.lr
    s = 1.0 if mu is None else np.asarray(mu, float) / vehicle.mu
    r = v * delta / (L * (1.0 + vehicle.understeer_gradient / s * v**2))
    lim = share * max_lateral_acceleration(vehicle) * s / v
    return np.clip(r, -lim, lim)
