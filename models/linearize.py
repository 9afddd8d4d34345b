"""Linearisation of any model form, exported to python-control, and modal data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import control


from .dynamics import ModelForm
from .parameters import Vehicle, paper_vehicle

__all__ = ["linearize", "Modes", "modes"]

_UNITS = {"vx": "m/s", "vy": "m/s", "r": "rad/s", "wf": "rad/s", "wr": "rad/s",
          "delta": "rad", "Tb": "N m"}


def linearize(
    x: Any,
    u: Any,
    vehicle: Vehicle | None = None,
    *,
    form: ModelForm | str = ModelForm.ORIGINAL,
    vx: float | None = None,
    vx0: float | None = None,
) -> control.StateSpace:
    """Exact linearisation ``dx' = A dx + B du`` at ``(x, u)`` as a ``control.StateSpace``.

    The outputs are the states (``C = I``, ``D = 0``). States and inputs carry their
    names (``vx, vy, r, wf, wr``; ``delta, Tb``) so python-control's interconnection
    functions can use them.

    Parameters
    ----------
    x : array_like
        Operating state in the form's order (units m/s, rad/s).
    u : array_like
        Operating input ``(delta [rad], Tb [N m])``.
    vehicle : Vehicle or CommonRoadVehicle, optional
        Default the paper's car.
    form : ModelForm
        ``"original"``, ``"equivalent"`` (needs ``vx`` [m/s]) or ``"paper"`` (needs ``vx0``;
        the paper's car only).
    """
    from .family import vehicle_model

    vehicle = paper_vehicle() if vehicle is None else vehicle
    model = vehicle_model(vehicle, form)  # TypeError for anything but a vehicle
    p = model.p(vehicle, vx=vx, vx0=vx0)
    x = np.asarray(x, float).ravel()
    u = np.asarray(u, float).ravel()
    if x.size != model.n_x or u.size != 2:
        raise ValueError(f"x must have {model.n_x} entries ({', '.join(model.x_names)}) "
                         f"and u 2 (delta, Tb); got {x.size} and {u.size}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise ValueError(f"x = {x.tolist()} and u = {u.tolist()} must be finite")
    if u[1] < 0:
        raise ValueError(f"u: Tb = {u[1]!r} N m is outside the allowed range [0, inf)")
    if model.x_names[0] == "vx" and not x[0] > 0:
        raise ValueError(f"x: vx = {x[0]!r} m/s is outside the allowed range (0, inf) (the "
                         "slips divide by the speed)")
    A, B = (np.asarray(m) for m in model.jac(x, u, p))
    n = model.n_x
    import control  # here, not at import: python-control (and scipy.signal) cost 2 s
    return control.ss(A, B, np.eye(n), np.zeros((n, 2)), states=list(model.x_names),
                      inputs=list(model.u_names), outputs=list(model.x_names),
                      name=f"vehstab_{model.form.value}")


@dataclass(frozen=True)
class Modes:
    """Eigenvalues of a Jacobian with natural frequency and damping.

    Attributes
    ----------
    eigenvalues : complex array
        Sorted by decreasing real part [1/s].
    wn : array
        Natural frequency ``|lambda|`` [rad/s].
    zeta : array
        Damping ratio ``-Re(lambda)/|lambda|`` [-] (1 for a zero eigenvalue).
    """

    eigenvalues: np.ndarray
    wn: np.ndarray
    zeta: np.ndarray

    @property
    def stable(self) -> bool:
        return bool(np.all(self.eigenvalues.real < 0))

    def to_dict(self) -> dict[str, Any]:
        return {"eigenvalues": [[float(e.real), float(e.imag)] for e in self.eigenvalues],
                "wn": self.wn.tolist(), "zeta": self.zeta.tolist()}


def modes(A: Any) -> Modes:
    """Eigenvalues, natural frequencies and damping ratios of ``A`` (array or StateSpace)."""
    if hasattr(A, "A") and not isinstance(A, np.ndarray):  # a control.StateSpace
        A = A.A
    ev = np.linalg.eigvals(np.asarray(A, float))
    ev = ev[np.lexsort((ev.imag, -ev.real))]
    wn = np.abs(ev)
    with np.errstate(invalid="ignore", divide="ignore"):
        zeta = np.where(wn > 0, -ev.real / np.where(wn > 0, wn, 1.0), 1.0)
    return Modes(ev, wn, zeta)
