"""Drone positioning for visible light communication with drone-mounted LEDs and one camera.

The pure core: the camera model (:mod:`flight.camera`), no-entry areas and overlap
(:mod:`flight.overlap`), the positioning algorithm (:mod:`flight.planner`), scenarios and the
swarm simulator. The I/O layers live in :mod:`flight.bus` (MQTT), :mod:`flight.vehicle`
(MAVSDK) and :mod:`flight.runner` (one drone's mission).
"""

from flight._state import PLANNER_MODES, DroneState, Mode, Peer, Vec3
from flight.camera import (
    Camera,
    CameraModelError,
    CameraPose,
    Detectability,
    DetectableRange,
    Intrinsics,
)
from flight.errors import UsageError
from flight.overlap import no_entry_areas, overlap_matrix, overlapping_pairs, separation_matrix
from flight.planner import (
    Command,
    PlannerConfigError,
    PlannerMemory,
    PlannerParams,
    Reason,
    Rule,
    plan_step,
    plan_swarm,
)
from flight.scenario import Area, DroneSpec, Scenario, ScenarioError, load_scenario
from flight.sim import RunResult, evaluate, simulate_run

__all__ = [
    "PLANNER_MODES",
    "Area",
    "Camera",
    "CameraModelError",
    "CameraPose",
    "Command",
    "Detectability",
    "DetectableRange",
    "DroneSpec",
    "DroneState",
    "Intrinsics",
    "Mode",
    "Peer",
    "PlannerConfigError",
    "PlannerMemory",
    "PlannerParams",
    "Reason",
    "Rule",
    "RunResult",
    "Scenario",
    "ScenarioError",
    "UsageError",
    "Vec3",
    "evaluate",
    "load_scenario",
    "no_entry_areas",
    "overlap_matrix",
    "overlapping_pairs",
    "plan_step",
    "plan_swarm",
    "separation_matrix",
    "simulate_run",
]
