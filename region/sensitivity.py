"""Sensitivity of the stability boundary to any parameter (implicit function theorem).

On a fold (or Hopf) curve point the minimally augmented system
``G(x; Tb, theta) = (F(z; delta, Tb, theta), test(z; delta, Tb, theta)) = 0`` with
``x = (z, delta)`` holds; its exact derivatives from CasADi give, at fixed Tb,
``dx/dtheta_k = -G_x^{-1} G_theta_k`` and so ``d delta_max / d theta_k`` for every vehicle
parameter and the speed at once. Elasticities ``(theta_k / delta) d delta / d theta_k`` say
which parameter matters most.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import casadi as ca
import numpy as np

from vehstab.models import Vehicle
from vehstab.models.family import family_of, vehicle_arg

from .curves import curve_function, curve_problem
from .stability import RegionSettings, first_loss
from .system import theta_index, theta_names, theta_vector

__all__ = ["BoundarySensitivity", "boundary_sensitivity"]


@lru_cache(maxsize=8)
def _jacobians(kind: str, fam: str = "paper") -> ca.Function:
    k1, k2 = theta_index("delta", fam), theta_index("Tb", fam)
    G = curve_function(kind, k1, k2, fam)
    x = ca.SX.sym("x", 5)
    lam = ca.SX.sym("lam")
    q = ca.SX.sym("q", len(theta_names(fam)) + 1)
    g = G(x, lam, q)
    return ca.Function(f"{kind}_sens", [x, lam, q],
                       [g, ca.densify(ca.jacobian(g, x)), ca.densify(ca.jacobian(g, q))])


@dataclass(frozen=True)
class BoundarySensitivity:
    """Derivatives of the boundary steering angle at one (vx, Tb).

    Attributes
    ----------
    vx, Tb, delta : float
        The boundary point [m/s, N m, rad].
    kind : str
        ``fold``, ``wheel_lock`` or ``hopf``.
    names : tuple of str
        Parameter names (``vx`` and every vehicle parameter).
    derivative : ndarray
        ``d delta / d theta_k`` [rad per unit of the parameter].
    elasticity : ndarray
        ``(theta_k / delta) d delta / d theta_k`` [-].
    """

    vx: float
    Tb: float
    delta: float
    kind: str
    names: tuple[str, ...]
    values: np.ndarray
    derivative: np.ndarray
    elasticity: np.ndarray

    def ranking(self) -> list[tuple[str, float, float]]:
        """``(name, elasticity, derivative)`` by decreasing ``|elasticity|``."""
        order = np.argsort(-np.abs(np.nan_to_num(self.elasticity)))
        return [(self.names[i], float(self.elasticity[i]), float(self.derivative[i]))
                for i in order]

    def table(self, top: int = 10) -> str:
        lines = [f"sensitivity of the {self.kind} boundary at vx = {self.vx:g} m/s, "
                 f"Tb = {self.Tb:g} N m (delta_max = {self.delta:.6g} rad)",
                 f"{'parameter':>12} {'value':>12} {'d delta/d p':>14} {'elasticity':>11}"]
        for name, el, der in self.ranking()[:top]:
            v = self.values[self.names.index(name)]
            lines.append(f"{name:>12} {v:12.6g} {der:14.6g} {el:11.4f}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"vx": self.vx, "Tb": self.Tb, "delta": self.delta, "kind": self.kind,
                "names": list(self.names), "values": self.values.tolist(),
                "derivative": self.derivative.tolist(), "elasticity": self.elasticity.tolist()}


def boundary_sensitivity(vx: float, Tb: float, vehicle: Vehicle | None = None,
                         settings: RegionSettings | None = None) -> BoundarySensitivity:
    """Sensitivities of ``delta_max`` at ``(vx [m/s], Tb [N m])`` to the speed and every
    vehicle parameter (the boundary point is found by a first-loss scan)."""
    vehicle = vehicle_arg(vehicle)
    fl, _ = first_loss(vx, Tb, vehicle, settings)
    if fl.kind not in ("fold", "wheel_lock", "hopf") or not fl.delta > 0:
        raise ValueError(f"no fold or Hopf boundary at vx = {vx:g}, Tb = {Tb:g} "
                         f"(first loss: {fl.kind})")
    kind = "hopf" if fl.kind == "hopf" else "fold"
    th = theta_vector(vx, fl.delta, Tb, vehicle)
    prob = curve_problem(kind, th)  # for the determinant scale used in the system
    q = prob.q
    x = np.r_[fl.z, fl.delta]
    fam = family_of(vehicle)
    names_all = theta_names(fam)
    g, gx, gq = (np.asarray(m) for m in _jacobians(kind, fam)(x, Tb, q))
    dx = -np.linalg.solve(gx, gq[:, :len(names_all)])
    ddelta = dx[4]
    keep = [i for i, n in enumerate(names_all) if n not in ("delta", "Tb")]
    names = tuple(names_all[i] for i in keep)
    vals = th[keep]
    der = ddelta[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        el = vals * der / fl.delta
    return BoundarySensitivity(float(vx), float(Tb), float(fl.delta), fl.kind, names, vals,
                               der, el)
