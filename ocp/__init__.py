"""Region-constrained MPC: discretisation, the region as a constraint set, controllers."""

from .closed_loop import (
    STABLE_SIDESLIP,
    ClosedLoopResult,
    DriverController,
    is_stable,
    run_closed_loop,
)
from .discretize import collocation_step, discrete_step, rk4_step, substeps
from .ltv import LTVMPC, QPData
from .nmpc import NMPC
from .region_table import RegionTable, TableSettings, cache_dir, half_planes, region_table
from .scenarios import SCENARIOS, LaneChangeCourse, PathFollower, Scenario, scenario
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
from .transcription import MultipleShootingOCP, OCPSolution, OCPSolver

__all__ = [
    "collocation_step", "discrete_step", "rk4_step", "substeps",
    "STABLE_SIDESLIP", "ClosedLoopResult", "DriverController", "is_stable", "run_closed_loop",
    "LTVMPC", "QPData", "NMPC",
    "SCENARIOS", "LaneChangeCourse", "PathFollower", "Scenario", "scenario",
    "MultipleShootingOCP", "OCPSolution", "OCPSolver",
    "RegionTable", "TableSettings", "cache_dir", "half_planes", "region_table",
    "DriverRequest", "Limits", "MPCSettings", "SolveOutcome", "StepInfo", "Weights",
    "max_lateral_acceleration", "understeer_gradient", "yaw_rate_reference",
]
