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
from .system import THETA_NAMES, Z_NAMES, theta_index, theta_vector

__all__ = [
    "BifurcationDiagram", "bifurcation_diagram", "vehicle_problem",
    "Branch", "ContinuationProblem", "ContinuationSettings", "SpecialPoint", "continue_branch",
    "hopf_test", "solve_fold",
    "EqType", "Equilibrium", "EquilibriumGrid", "EquilibriumSettings", "NotConvergedError",
    "SearchBox",
    "classify", "find_equilibria", "solve_equilibria", "solve_equilibrium",
    "PhasePortrait", "phase_portrait",
    "THETA_NAMES", "Z_NAMES", "theta_index", "theta_vector",
]
