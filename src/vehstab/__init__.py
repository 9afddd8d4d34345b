"""vehstab: stability of a vehicle that steers and brakes at once.

Subpackages
-----------
vehstab.models
    Parameters, the Magic Formula tyre, the CasADi single-track model with braking,
    simulation with wheel lock, linearisation.
vehstab.region
    Equilibria of the equivalent (D'Alembert) system, their stability, continuation
    and bifurcations.
vehstab.ocp
    Controllers (MPC) that use the stability region as a constraint set.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
