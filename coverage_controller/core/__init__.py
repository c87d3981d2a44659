"""The numerical core of the coverage controller: numpy, scipy, shapely and osqp only, never rclpy.

Both the headless runner and the ROS nodes call this one implementation.
"""

from .cbf import CBFFilter, CBFResult
from .config import (
    AgentsConfig,
    AllocationConfig,
    CBFConfig,
    ControllerConfig,
    DensityConfig,
    ExplorationConfig,
    ScenarioConfig,
    SimulationConfig,
    controller_from_mapping,
    scenario_from_mapping,
)
from .controller import MODES, CoverageController, StepDiagnostics
from .density import density
from .detected import DetectedMap, SensorReport
from .errors import ConfigError, CoverageError, ScenarioError, StateError

__all__ = [
    "AgentsConfig", "AllocationConfig", "CBFConfig", "CBFFilter", "CBFResult", "ConfigError", "ControllerConfig",
    "CoverageController", "CoverageError", "DensityConfig", "DetectedMap", "ExplorationConfig", "MODES",
    "ScenarioConfig", "ScenarioError", "SensorReport", "SimulationConfig", "StateError", "StepDiagnostics",
    "controller_from_mapping", "density", "scenario_from_mapping",
]
