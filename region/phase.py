"""Phase portraits in the (vy, r) plane.

The wheel modes are fast (eigenvalues near -1136/vx 1/s), so the portrait's field is the
(vy, r) part of the equivalent system with each wheel *relaxed* onto its own equilibrium
(the rolling side of the tyre curve) at every grid point. The trajectories drawn over it
are simulations of the full 4-state system, started with relaxed wheels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vehstab.models import Vehicle, simulate
from vehstab.models.family import vehicle_arg

from .equilibria import Equilibrium, EquilibriumSettings, find_equilibria_at
from .system import front_wheel_speed, system_functions, theta_family, theta_vector, wheel_radius

__all__ = ["PhasePortrait", "phase_portrait", "relaxed_wheels"]


def relaxed_wheels(vy: np.ndarray, r: np.ndarray, theta: np.ndarray, iters: int = 40
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Wheel speeds solving both wheel equations at each (vy, r), on the rolling side.

    Newton on each wheel's own equation (its derivative is the diagonal of the Jacobian),
    from a small braking slip. Where the brake torque exceeds what the tyre can hold the
    wheel has no rolling equilibrium; there the value is NaN.
    """
    FJ = system_functions(theta_family(theta).name)["FJ"]
    vy = np.asarray(vy, float).ravel()
    r = np.asarray(r, float).ravel()
    vx, re = theta[0], wheel_radius(theta)
    vxf = front_wheel_speed(vy, r, theta)
    W = np.vstack([vy, r, np.maximum(vxf, 0.1) * 0.99 / re, np.full_like(vy, vx * 0.99 / re)])
    for _ in range(iters):
        f, fz, _ = FJ(W, theta)
        f = np.asarray(f).reshape(4, -1)
        n = W.shape[1]
        J = np.asarray(fz).reshape(4, 4, n, order="F")  # mapped output: 4 x (4 n)
        step = np.zeros((2, n))
        for k in (2, 3):
            d = J[k, k]
            step[k - 2] = np.where(d < 0, -f[k] / np.where(d == 0, 1, d), 0.0)
        W[2:] = np.maximum(W[2:] + np.clip(step, -20, 20), 0.0)
        if np.all(np.abs(f[2:]) < 1e-9):
            break
    f = np.asarray(FJ(W, theta)[0]).reshape(4, -1)
    bad = np.any(np.abs(f[2:]) > 1e-6, axis=0)
    W[2:, bad] = np.nan
    return W[2], W[3]


@dataclass(frozen=True)
class PhasePortrait:
    """Data of a phase portrait (plot with :meth:`plot`).

    Attributes
    ----------
    vx, delta, Tb : float
    vy, r : ndarray
        Grid axes [m/s], [rad/s].
    dvy, dr : ndarray (len(r), len(vy))
        The relaxed field [m/s^2], [rad/s^2] (NaN where a wheel has no rolling state).
    trajectories : tuple of ndarray (N, 2)
        (vy, r) of simulated runs of the full equivalent system.
    equilibria : tuple of Equilibrium
    """

    vx: float
    delta: float
    Tb: float
    vy: np.ndarray
    r: np.ndarray
    dvy: np.ndarray
    dr: np.ndarray
    trajectories: tuple[np.ndarray, ...]
    equilibria: tuple[Equilibrium, ...]

    def plot(self, ax: Any = None) -> Any:
        from .plots import plot_phase_portrait

        return plot_phase_portrait(self, ax=ax)

    def to_dict(self) -> dict[str, Any]:
        return {"vx": self.vx, "delta": self.delta, "Tb": self.Tb, "vy": self.vy.tolist(),
                "r": self.r.tolist(), "dvy": self.dvy.tolist(), "dr": self.dr.tolist(),
                "trajectories": [t.tolist() for t in self.trajectories],
                "equilibria": [e.to_dict() for e in self.equilibria]}


def phase_portrait(
    vx: float,
    delta: float,
    Tb: float,
    vehicle: Vehicle | None = None,
    *,
    vy_range: tuple[float, float] = (-4.0, 4.0),
    r_range: tuple[float, float] = (-0.3, 0.3),
    n_grid: int = 41,
    starts: Any = None,
    t_final: float = 6.0,
) -> PhasePortrait:
    """Phase portrait of the equivalent system at ``(vx [m/s], delta [rad], Tb [N m])``.

    ``starts``: (vy, r) initial points of the trajectories (default: a ring of 12 around
    the centre of the window).
    """
    vehicle = vehicle_arg(vehicle)
    theta = theta_vector(vx, delta, Tb, vehicle)
    vys = np.linspace(*vy_range, n_grid)
    rs = np.linspace(*r_range, n_grid)
    VY, R = np.meshgrid(vys, rs)
    wf, wr = relaxed_wheels(VY.ravel(), R.ravel(), theta)
    Z = np.vstack([VY.ravel(), R.ravel(), np.nan_to_num(wf), np.nan_to_num(wr)])
    f = np.asarray(system_functions(vehicle)["F"](Z, theta)).reshape(4, -1)
    bad = np.isnan(wf) | np.isnan(wr)
    dvy = np.where(bad, np.nan, f[0]).reshape(VY.shape)
    dr = np.where(bad, np.nan, f[1]).reshape(VY.shape)
    if starts is None:
        c = np.array([np.mean(vy_range), np.mean(r_range)])
        a = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        starts = np.column_stack([c[0] + 0.8 * (vy_range[1] - c[0]) * np.cos(a),
                                  c[1] + 0.8 * (r_range[1] - c[1]) * np.sin(a)])
    starts = np.asarray(starts, float).reshape(-1, 2)
    wfs, wrs = relaxed_wheels(starts[:, 0], starts[:, 1], theta)
    trajs = []
    for (vy0, r0), w1, w2 in zip(starts, wfs, wrs, strict=True):
        if np.isnan(w1) or np.isnan(w2):
            continue
        run = simulate([vy0, r0, w1, w2], [delta, Tb], t_final, vehicle, form="equivalent",
                       vx=vx, dt=0.02)
        trajs.append(run.x[:, :2])
    eqs = tuple(find_equilibria_at(theta, EquilibriumSettings()))
    return PhasePortrait(vx, delta, Tb, vys, rs, dvy, dr, tuple(trajs), eqs)
