"""Region-constrained MPC: discretisation, the region as a constraint set, controllers."""

from .discretize import collocation_step, discrete_step, rk4_step, substeps
from .ltv import LTVMPC, QPData
from .region_table import RegionTable, TableSettings, cache_dir, half_planes, region_table
from .task import (
    DriverRequest,
    Limits,
    MPCSettings,
    SolveOutcome,
    StepInfo,
    Weights,
    max_lateral_acceleration,
    understeer_gradient,
    yaw_rate_reference,
)

__all__ = [
    "collocation_step", "discrete_step", "rk4_step", "substeps",
    "LTVMPC", "QPData",
    "RegionTable", "TableSettings", "cache_dir", "half_planes", "region_table",
    "DriverRequest", "Limits", "MPCSettings", "SolveOutcome", "StepInfo", "Weights",
    "max_lateral_acceleration", "understeer_gradient", "yaw_rate_reference",
]
