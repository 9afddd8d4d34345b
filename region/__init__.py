"""Equilibria of the equivalent system, their stability, continuation and bifurcations.

Main entry points: :func:`solve_equilibrium`, :func:`find_equilibria`,
:func:`continue_branch` (generic pseudo-arclength continuation), :func:`vehicle_problem`,
:func:`bifurcation_diagram`, :func:`phase_portrait`.
"""

from .bifurcation import BifurcationDiagram, bifurcation_diagram, vehicle_problem
from .continuation import (
    Branch,
    ContinuationProblem,
    ContinuationSettings,
    SpecialPoint,
    continue_branch,
    hopf_test,
    solve_fold,
)
from .curves import bialternate, curve_problem, trace_curve
from .equilibria import (
    EqType,
    Equilibrium,
    EquilibriumGrid,
    EquilibriumSettings,
    NotConvergedError,
    SearchBox,
    classify,
    find_equilibria,
    solve_equilibria,
    solve_equilibrium,
)
from .phase import PhasePortrait, phase_portrait
from .sensitivity import BoundarySensitivity, boundary_sensitivity
from .speed import Region3D, RegionFit, fit_region, region_over_speed
from .stability import (
    BoundaryCurve,
    FirstLoss,
    RegionSettings,
    StabilityRegion,
    first_loss,
    stability_region,
)
from .sweep import SweepResult, sweep
from .system import THETA_NAMES, Z_NAMES, theta_index, theta_vector
from .verify import EnergyMap, Verification, energy_map, verify_region

__all__ = [
    "BifurcationDiagram", "bifurcation_diagram", "vehicle_problem",
    "Branch", "ContinuationProblem", "ContinuationSettings", "SpecialPoint", "continue_branch",
    "hopf_test", "solve_fold",
    "EqType", "Equilibrium", "EquilibriumGrid", "EquilibriumSettings", "NotConvergedError",
    "SearchBox",
    "classify", "find_equilibria", "solve_equilibria", "solve_equilibrium",
    "PhasePortrait", "phase_portrait",
    "bialternate", "curve_problem", "trace_curve",
    "Region3D", "RegionFit", "fit_region", "region_over_speed",
    "BoundaryCurve", "FirstLoss", "RegionSettings", "StabilityRegion", "first_loss",
    "stability_region",
    "BoundarySensitivity", "boundary_sensitivity", "SweepResult", "sweep",
    "THETA_NAMES", "Z_NAMES", "theta_index", "theta_vector",
    "EnergyMap", "Verification", "energy_map", "verify_region",
]
