"""Equilibria of the equivalent system, their stability, continuation and bifurcations.

Main entry points: :func:`solve_equilibrium`, :func:`find_equilibria`,
:func:`continue_branch` (generic pseudo-arclength continuation), :func:`vehicle_problem`,
:func:`bifurcation_diagram`, :func:`phase_portrait`.
"""

from __future__ import annotations

from vehstab.core.lazy import lazy_package

# public name -> the submodule holding it: submodules are imported on first use, so
# `import vehstab.region` costs no more than the package itself (the start-up budget)
_WHERE: dict[str, str] = {
    "BoundSettings": "bound",
    "RegionBound": "bound",
    "clip_to_bound": "bound",
    "half_planes": "bound",
    "held_bound": "bound",
    "region_bound": "bound",
    "Basin": "basin",
    "BasinSettings": "basin",
    "MarginMap": "basin",
    "NoStableEquilibrium": "basin",
    "basin_grid": "basin",
    "margin_map": "basin",
    "BifurcationDiagram": "bifurcation",
    "bifurcation_diagram": "bifurcation",
    "vehicle_problem": "bifurcation",
    "Branch": "continuation",
    "ContinuationProblem": "continuation",
    "ContinuationSettings": "continuation",
    "SpecialPoint": "continuation",
    "continue_branch": "continuation",
    "hopf_test": "continuation",
    "solve_fold": "continuation",
    "EqType": "equilibria",
    "Equilibrium": "equilibria",
    "EquilibriumGrid": "equilibria",
    "EquilibriumSettings": "equilibria",
    "NotConvergedError": "equilibria",
    "SearchBox": "equilibria",
    "classify": "equilibria",
    "find_equilibria": "equilibria",
    "find_equilibria_at": "equilibria",
    "solve_equilibrium_at": "equilibria",
    "fast_system": "equilibria",
    "solve_at_fixed": "continuation",
    "curve_function": "curves",
    "solve_equilibria": "equilibria",
    "solve_equilibrium": "equilibria",
    "PhasePortrait": "phase",
    "phase_portrait": "phase",
    "bialternate": "continuation",
    "curve_problem": "curves",
    "trace_curve": "curves",
    "Region3D": "speed",
    "RegionFit": "speed",
    "fit_region": "speed",
    "region_over_speed": "speed",
    "BoundaryCurve": "stability",
    "FirstLoss": "stability",
    "RegionSettings": "stability",
    "StabilityRegion": "stability",
    "first_loss": "stability",
    "stability_region": "stability",
    "BoundarySensitivity": "sensitivity",
    "boundary_sensitivity": "sensitivity",
    "SweepResult": "sweep",
    "sweep": "sweep",
    "THETA_NAMES": "system",
    "Z_NAMES": "system",
    "theta_index": "system",
    "theta_names": "system",
    "theta_family": "system",
    "theta_vector": "system",
    "EnergyMap": "verify",
    "Verification": "verify",
    "energy_map": "verify",
    "verify_region": "verify",
}

__all__ = list(_WHERE)
__getattr__, __dir__ = lazy_package(__name__, _WHERE)
