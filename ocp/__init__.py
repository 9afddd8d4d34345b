"""Region-constrained MPC: discretisation, the OCP builder, controllers, scenarios, the
closed loop and its metrics. The region's bound they use is
:class:`vehstab.region.RegionBound`."""

from __future__ import annotations

from vehstab.core.lazy import lazy_package

# public name -> the submodule holding it: submodules are imported on first use, so
# `import vehstab.ocp` costs no more than the package itself (the start-up budget)
_WHERE: dict[str, str] = {
    "collocation_step": "discretize",
    "discrete_step": "discretize",
    "rk4_step": "discretize",
    "substeps": "discretize",
    "STABLE_SIDESLIP": "closed_loop",
    "ClosedLoopResult": "closed_loop",
    "StoppedBy": "closed_loop",
    "DriverController": "closed_loop",
    "is_stable": "closed_loop",
    "run_closed_loop": "closed_loop",
    "LTVMPC": "ltv",
    "QPData": "ltv",
    "NMPC": "nmpc",
    "SCENARIOS": "scenarios",
    "LaneChangeCourse": "scenarios",
    "PathFollower": "scenarios",
    "Scenario": "scenarios",
    "scenario": "scenarios",
    "ESC": "esc",
    "ESCSettings": "esc",
    "envelope_constraints": "envelope",
    "swd_reference_steer": "scenarios",
    "swd_steer": "scenarios",
    "StateConstraint": "transcription",
    "MultipleShootingOCP": "transcription",
    "OCPSolution": "transcription",
    "OCPSolver": "transcription",
    # deprecated: the region's bound lives in vehstab.region (RegionBound, region_bound)
    "RegionTable": "region_table",
    "TableSettings": "region_table",
    "cache_dir": "region_table",
    "half_planes": "region_table",
    "region_table": "region_table",
    "DriverRequest": "task",
    "Fallback": "task",
    "Limits": "task",
    "MPCSettings": "task",
    "SolveOutcome": "task",
    "StepInfo": "task",
    "Weights": "task",
    "max_lateral_acceleration": "task",
    "understeer_gradient": "task",
    "yaw_rate_reference": "task",
}

__all__ = list(_WHERE)
__getattr__, __dir__ = lazy_package(__name__, _WHERE)
