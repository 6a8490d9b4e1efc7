"""The 2-D sonar simulator with ground truth.

``simulate(scenario, seed=0, ring=None, duration_scale=1.0, **overrides) -> Recording`` runs a built-in
scenario (``SCENARIOS``); ``World`` is the wall-segment world (YAML files, ray casting, truth raster).
See ``scenarios.py`` for the scenarios, ``robot.py`` for motion and odometry, ``sonar.py`` for the
sonar physics.
"""
from .robot import OdometryModel, RobotError, Trajectory, plan_waypoints, simulate_odometry
from .scenarios import SCENARIOS, ScenarioError, SimParams, get_scenario, scenario_world, sim_params, simulate
from .sonar import SonarError, SonarModel, reading_schedule, simulate_ranges
from .world import World, WorldError

__all__ = [
    "SCENARIOS", "OdometryModel", "RobotError", "ScenarioError", "SimParams", "SonarError", "SonarModel",
    "Trajectory", "World", "WorldError", "get_scenario", "plan_waypoints", "reading_schedule",
    "scenario_world", "sim_params", "simulate", "simulate_odometry", "simulate_ranges",
]
