"""The controllers' nominal plant: the car behind its actuators, and their dead time.

Both MPCs predict through the same model (:class:`Prediction`):

* with actuator lags, the state is ``(vx, vy, r, wf, wr, delta, Tb)``: the actual steering
  and brake torque follow the commands through first-order lags
  (:func:`vehstab.ocp.discretize.actuated_rk4_step`); without, the 5-state model and the
  command acts at once;
* with a dead time of ``d`` control steps (``d = round(dead_time / dt)``), a command issued
  now acts only ``d`` steps later, so the OCP starts from the state the car will have then,
  predicted through the ``d`` commands already issued (the controller's own), and its first
  input is the command issued now.

The region, the limits, the rates and the brake cap apply to the commands. The applied
pair can pass the inner bound for a moment while the brake lags the steering (the torque
that widens the region arrives 30 ms after the steering that uses it): up to 1.03 of the
inner bound in brake-in-turn at 40 m/s, never outside the exact region in the suite.
Constraining the predicted actual steering and torque as well was tried: the NMPC took
twice the time with 12-16 % more yaw-rate error, and OSQP ten times the iterations (13
solves of a run at its cap).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import casadi as ca
import numpy as np

from vehstab.models import ModelForm

from .discretize import actuated_rk4_step, rk4_step
from .task import MPCSettings

__all__ = ["Prediction"]


class Prediction:
    """The nominal plant of a controller with ``settings`` (module docstring), of
    ``vehicle``'s model family (default the paper's)."""

    def __init__(self, settings: MPCSettings, vehicle: Any = None) -> None:
        from vehstab.models.family import family

        act = settings.actuators
        self.settings = settings
        self.family = family(vehicle).name if vehicle is not None else "paper"
        self.lagged = act.tau_steer > 0 and act.tau_brake > 0
        self.nx = 7 if self.lagged else 5
        self.delay = int(round(act.dead_time / settings.dt))
        self._buffer: deque[np.ndarray] = deque()
        self._fns: dict[int, ca.Function] = {}

    def step_function(self, n_sub: int) -> ca.Function:
        """``F(x, c, p) -> x_next`` over one control step in ``n_sub`` RK4 sub-steps."""
        if n_sub not in self._fns:
            st = self.settings
            self._fns[n_sub] = (actuated_rk4_step(float(st.dt), n_sub,
                                                  st.actuators.tau_steer,
                                                  st.actuators.tau_brake, self.family)
                                if self.lagged else
                                rk4_step(ModelForm.ORIGINAL, float(st.dt), n_sub,
                                         self.family))
        return self._fns[n_sub]

    def reset(self) -> None:
        self._buffer.clear()

    def state(self, x: np.ndarray, actual: np.ndarray) -> np.ndarray:
        """The prediction's state now: the car's 5 states and, with lags, the actual
        steering and torque."""
        return np.r_[x, actual] if self.lagged else np.asarray(x, float).copy()

    def pending(self, first: np.ndarray) -> list[np.ndarray]:
        """The commands that will act during the dead time, oldest first (at the first
        step of a run: ``first``, what the actuators hold)."""
        while len(self._buffer) < self.delay:
            self._buffer.appendleft(np.asarray(first, float).copy())
        return list(self._buffer)

    def ahead(self, x: np.ndarray, p: np.ndarray, n_sub: int, first: np.ndarray
              ) -> np.ndarray:
        """The state when the command issued now starts to act: ``x`` carried through the
        pending commands."""
        F = self.step_function(n_sub)
        for c in self.pending(first):
            x = np.asarray(F(x, c, p), float).ravel()
        return x

    def issued(self, c: np.ndarray) -> None:
        """Record the command issued now (it acts after the dead time)."""
        if self.delay:
            self._buffer.append(np.asarray(c, float).copy())
            while len(self._buffer) > self.delay:
                self._buffer.popleft()

    def scales(self, x: np.ndarray, vehicle_re: float, limits: Any) -> np.ndarray:
        """Sizes of the prediction's states for scaling: speeds by the current speed, wheel
        speeds by ``vx / Re``, the actual steering and torque by their limits."""
        v = max(abs(float(x[0])), 3.0)
        w = v / vehicle_re
        base = [v, 1.0, 0.5, w, w]
        return np.array(base + ([limits.delta, limits.tb_max] if self.lagged else []))

    @staticmethod
    def preview(values: np.ndarray, delay: int, n: int) -> np.ndarray:
        """A preview of ``n + delay`` steps with the first ``delay`` dropped: what the stage
        ``k`` of an OCP that starts ``delay`` steps ahead sees."""
        return np.asarray(values, float)[delay:delay + n]
