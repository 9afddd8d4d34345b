"""Vehicle model: parameters, tyre, CasADi dynamics, simulation, linearisation."""

from .dynamics import OUTPUT_NAMES, V_GUARD, ModelForm, VehicleModel, build_model, vehicle_equations
from .energy import ENERGY_NAMES, POWER_NAMES, EnergyBudget, kinetic_energies, power_function
from .linearize import Modes, linearize, modes
from .parameters import (
    PARAMETER_RANGES,
    TyreAxle,
    Vehicle,
    load_vehicle,
    paper_vehicle,
    param_names,
    save_vehicle,
)
from .plant import HybridPlant, PlantState, StepResult, pose_rates
from .simulate import (
    PAPER_CASES,
    InputSignal,
    SimEvent,
    SimulationSettings,
    Trajectory,
    paper_case,
    simulate,
)
from .tyre import TYRE_COEFFS, combined_slip, magic_formula, tyre_forces

__all__ = [
    "OUTPUT_NAMES", "V_GUARD", "ModelForm", "VehicleModel", "build_model", "vehicle_equations",
    "PARAMETER_RANGES", "TyreAxle", "Vehicle", "load_vehicle", "paper_vehicle", "param_names",
    "save_vehicle",
    "Modes", "linearize", "modes",
    "ENERGY_NAMES", "POWER_NAMES", "EnergyBudget", "kinetic_energies", "power_function",
    "PAPER_CASES", "InputSignal", "SimEvent", "SimulationSettings", "Trajectory", "paper_case",
    "simulate", "HybridPlant", "PlantState", "StepResult", "pose_rates",
    "TYRE_COEFFS", "combined_slip", "magic_formula", "tyre_forces",
]
