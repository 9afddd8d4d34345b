"""Bifurcation diagrams of the equivalent system in any one parameter.

:func:`vehicle_problem` turns the equivalent system into a
:class:`~vehstab.region.continuation.ContinuationProblem` in any entry of ``theta``
(``Tb``, ``delta``, ``vx``, ``mu``, ``beta``, any vehicle parameter), with the search box
and wheel lock as events that end a branch. :func:`bifurcation_diagram` finds every branch
in a parameter interval: it seeds with :func:`~vehstab.region.equilibria.find_equilibria`
at several parameter values (a branch born in a fold inside the interval is found too) and
follows each new seed both ways.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.core.settings import typed
from vehstab.core.status import Status
from vehstab.models import Vehicle
from vehstab.models.family import function_suffix, vehicle_arg

from .continuation import (
    Branch,
    ContinuationProblem,
    ContinuationSettings,
    SpecialPoint,
    continue_branch,
)
from .equilibria import EquilibriumSettings, SearchBox, find_equilibria_at
from .system import (
    THETA_NAMES,
    Z_NAMES,
    polyline_distance,
    system_functions,
    theta_family,
    theta_index,
    theta_names,
    theta_vector,
)

__all__ = ["vehicle_problem", "BifurcationDiagram", "bifurcation_diagram", "merge_halves",
           "LAM_SCALES"]

#: Typical change of each continuation parameter (arclength scaling).
LAM_SCALES = {"Tb": 100.0, "delta": 0.01, "vx": 5.0, "mu": 0.1, "beta": 0.1, "T_sb": 0.1}
Z_SCALE = np.array([1.0, 0.1, 10.0, 10.0])
_WHEEL_EPS = 1e-6  # rad/s: a wheel slower than this counts as locked


@lru_cache(maxsize=128)
def _param_function(k: int, fam: str = "paper") -> ca.Function:
    F = system_functions(fam)["F"]
    names = theta_names(fam)
    z = ca.SX.sym("z", 4)
    lam = ca.SX.sym("lam")
    q = ca.SX.sym("q", len(names))
    th = ca.vertcat(q[:k], lam, q[k + 1:]) if k + 1 < len(names) else ca.vertcat(q[:k], lam)
    # CasADi names allow [A-Za-z0-9_] only: "front.Dy" -> "F_front_Dy"
    return ca.Function("F_" + names[k].replace(".", "_") + function_suffix(fam), [z, lam, q],
                       [F(z, th)])


_PROBLEMS: dict[tuple[int, int, tuple[float, ...]], ContinuationProblem] = {}


def vehicle_problem(theta: np.ndarray, param: str, box: SearchBox | None = None
                    ) -> ContinuationProblem:
    """Continuation problem of the equivalent system in ``param``, other entries of
    ``theta`` fixed. Events: ``left_box`` (``|vy|``, ``|r|`` beyond the box) and ``wheel_lock``
    (a wheel speed reaching 0, i.e. slip -1)."""
    theta = np.asarray(theta, float)
    fam = theta_family(theta).name
    k = theta_index(param, fam)
    box = typed(box, SearchBox, "box")
    # per thread: a problem owns FastFunction buffers, which threads must not share
    key = (threading.get_ident(), k, tuple(np.round(theta, 15)) + (box.vy_max, box.r_max))
    if key in _PROBLEMS:
        return _PROBLEMS[key]

    vy_max, r_max = float(box.vy_max), float(box.r_max)

    def events(z: np.ndarray, lam: float) -> list[float]:
        vy, r, wf, wr = z.tolist()
        return [vy_max - abs(vy), r_max - abs(r), wf - _WHEEL_EPS, wr - _WHEEL_EPS]

    scale = LAM_SCALES.get(param, max(0.1 * abs(theta[k]), 1e-3))
    prob = ContinuationProblem(_param_function(k, fam), theta, z_scale=Z_SCALE, lam_scale=scale,
                               events=events,
                               event_names=("left_box", "left_box", "wheel_lock", "wheel_lock"),
                               param_name=param, z_names=Z_NAMES)
    if len(_PROBLEMS) > 256:
        _PROBLEMS.clear()
    _PROBLEMS[key] = prob
    return prob


def merge_halves(back: Branch, fwd: Branch) -> Branch:
    """Join two half-branches from one seed (``back`` reversed, then ``fwd``)."""
    nb = back.n_points
    lam = np.r_[back.lam[::-1], fwd.lam[1:]]
    z = np.vstack([back.z[::-1], fwd.z[1:]])
    ev = np.vstack([back.eigenvalues[::-1], fwd.eigenvalues[1:]])
    sp = [_reindex(s, nb - 1 - s.index - 1 if s.index < nb - 1 else 0) for s in back.special_points]
    sp += [_reindex(s, s.index + nb - 1) for s in fwd.special_points]
    reasons = f"{back.stop_reason} | {fwd.stop_reason}"
    ok = back.status.ok and fwd.status.ok
    return Branch(fwd.param, lam, z, ev, np.all(ev.real < 0, axis=1),
                  tuple(sorted(sp, key=lambda s: s.index)), reasons,
                  Status.SUCCESS if ok else Status.NOT_CONVERGED, fwd.z_names,
                  back.n_newton + fwd.n_newton)


def _reindex(s: SpecialPoint, index: int) -> SpecialPoint:
    return SpecialPoint(s.kind, s.param, s.value, s.z, s.eigenvalues, max(index, 0),
                        s.test_value, s.frequency, s.null_vector)


def _on_branch(b: Branch, z: np.ndarray, lam: float, lam_scale: float) -> bool:
    """Is (z, lam) on the polyline of branch b? (Scaled distance < 2e-2: above the chord
    error of the longest steps, far below the spacing of distinct equilibria.)"""
    Y = np.column_stack([b.z / Z_SCALE, b.lam / lam_scale])
    return polyline_distance(Y, np.r_[z / Z_SCALE, lam / lam_scale]) < 2e-2


@dataclass(frozen=True)
class BifurcationDiagram:
    """All branches of equilibria in one parameter over an interval.

    Attributes
    ----------
    param : str
    lam_range : (float, float)
    theta : ndarray
        The fixed parameters (``param``'s own entry is the seed value).
    branches : tuple of Branch
    special_points : tuple of SpecialPoint
        Every located point of every branch (folds, Hopf points, branch points, wheel
        lock, box exits).
    vehicle : dict
    """

    param: str
    lam_range: tuple[float, float]
    theta: np.ndarray
    branches: tuple[Branch, ...]
    special_points: tuple[SpecialPoint, ...]
    vehicle: dict[str, Any] = field(default_factory=dict)

    def count(self, lam: Any) -> np.ndarray:
        """Number of equilibria at each parameter value (crossings of all branches)."""
        lam = np.atleast_1d(np.asarray(lam, float))
        out = np.zeros(lam.size, int)
        for b in self.branches:
            if b.n_points < 2:
                continue
            a0, a1 = b.lam[:-1], b.lam[1:]
            lo, hi = np.minimum(a0, a1), np.maximum(a0, a1)
            for i, v in enumerate(lam):
                out[i] += int(np.sum((lo <= v) & (v < hi)) + np.sum((hi == v) & (v == b.lam[-1])))
        return out

    def to_dict(self) -> dict[str, Any]:
        fixed = {n: float(self.theta[i]) for i, n in enumerate(THETA_NAMES[:3])}
        return {"param": self.param, "range": list(self.lam_range), "fixed": fixed,
                "theta": self.theta.tolist(),
                "branches": [b.to_dict() for b in self.branches],
                "special_points": [s.to_dict() for s in self.special_points],
                "vehicle": self.vehicle}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> BifurcationDiagram:
        return cls(d["param"], tuple(d["range"]), np.asarray(d["theta"], float),
                   tuple(Branch.from_dict(b) for b in d["branches"]),
                   tuple(SpecialPoint.from_dict(s) for s in d["special_points"]),
                   d.get("vehicle", {}))

    def plot(self, state: str = "vy", ax: Any = None) -> Any:
        from .plots import plot_bifurcation

        return plot_bifurcation(self, state=state, ax=ax)


def bifurcation_diagram(
    vx: float,
    delta: float,
    Tb: float,
    param: str,
    lam_range: tuple[float, float],
    vehicle: Vehicle | None = None,
    *,
    n_seeds: int = 5,
    settings: ContinuationSettings | None = None,
    eq_settings: EquilibriumSettings | None = None,
) -> BifurcationDiagram:
    """Every branch of equilibria in ``param`` over ``lam_range``.

    Parameters
    ----------
    vx, delta, Tb : float
        The fixed parameters [m/s, rad, N m] (the one named ``param`` is varied).
    param : str
        ``Tb``, ``delta``, ``vx`` or any vehicle parameter name (``mu``, ``beta``,
        ``front.Dy`` ...).
    lam_range : (float, float)
    vehicle : Vehicle, optional
    n_seeds : int
        Parameter values (evenly spaced, ends included) at which all equilibria are
        sought to seed branches; for ``Tb`` over the range below the torque at which no
        wheel can roll (:attr:`~vehstab.models.Vehicle.rolling_torque_limit`).
    """
    vehicle = vehicle_arg(vehicle)
    eq_settings = typed(eq_settings, EquilibriumSettings, "eq_settings")
    st = typed(settings, ContinuationSettings, "settings")
    lo, hi = sorted(map(float, lam_range))
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"range must be two finite numbers LO < HI, got {lam_range!r}")
    if n_seeds < 1:
        raise ValueError(f"n_seeds = {n_seeds!r} must be >= 1")
    k = theta_index(param, vehicle)
    _check_param_range(param, lo, hi, vehicle)
    theta0 = theta_vector(vx, delta, Tb, vehicle)
    branches: list[Branch] = []
    seed_hi = hi
    if param == "Tb":
        # above the rolling limit no wheel rolls: seeds there find nothing, and a range of
        # 1e7 N m would leave the seeds that matter out (the result may not depend on the
        # range beyond what it covers)
        seed_hi = float(min(hi, max(lo, 1.02 * vehicle.rolling_torque_limit)))
    for lam in np.linspace(lo, seed_hi, n_seeds):
        th = theta0.copy()
        th[k] = lam
        prob = vehicle_problem(th, param, eq_settings.box)
        for eq in find_equilibria_at(th, eq_settings):
            if any(_on_branch(b, eq.z, lam, prob.lam_scale) for b in branches):
                continue
            fwd = continue_branch(prob, eq.z, lam, (lo, hi), +1.0, st)
            back = continue_branch(prob, eq.z, lam, (lo, hi), -1.0, st)
            branches.append(merge_halves(back, fwd))
    sps = _dedupe([s for b in branches for s in b.special_points])
    return BifurcationDiagram(param, (lo, hi), theta0, tuple(branches), tuple(sps),
                              vehicle.to_dict())


def _check_param_range(param: str, lo: float, hi: float, vehicle: Any = None) -> None:
    if param == "Tb" and lo < 0:
        raise ValueError(f"Tb range [{lo:g}, {hi:g}] N m must lie in [0, inf)")
    if param == "vx" and lo <= 0:
        raise ValueError(f"vx range [{lo:g}, {hi:g}] m/s must lie in (0, inf)")
    if param == "delta" and max(abs(lo), abs(hi)) >= np.pi / 2:
        raise ValueError("delta range must lie in (-pi/2, pi/2) rad")
    if param in ("beta", "T_sb") and (lo < 0 or hi > 1):
        raise ValueError(f"beta range [{lo:g}, {hi:g}] must lie in [0, 1]")
    if vehicle is not None and not isinstance(vehicle, Vehicle):
        if param in ("vx", "delta", "Tb") or param.startswith("tyre."):
            return
        for v in (lo, hi):  # the family's own validation names the range
            vehicle.with_values({param: v})
        return
    from vehstab.models.parameters import PARAMETER_RANGES

    name = param.split(".", 1)[1] if param.startswith(("front.", "rear.")) else param
    if name in PARAMETER_RANGES:
        plo, phi, incl, unit, why = PARAMETER_RANGES[name]
        if (lo < plo or (lo == plo and not incl)) or hi > phi:
            u = "" if unit == "-" else f" {unit}"
            raise ValueError(f"{param} range [{lo:g}, {hi:g}]{u} must lie in "
                             f"{'[' if incl else '('}{plo:g}, {phi:g}]{u} ({why})")


def _dedupe(sps: list[SpecialPoint]) -> list[SpecialPoint]:
    out: list[SpecialPoint] = []
    for s in sorted(sps, key=lambda s: (s.kind, s.value)):
        if any(o.kind == s.kind and abs(o.value - s.value) <= 1e-9 * (1 + abs(s.value))
               and np.allclose(o.z, s.z, rtol=1e-6, atol=1e-8) for o in out):
            continue
        out.append(s)
    return sorted(out, key=lambda s: s.value)
