"""Evaluation metrics computed the way OccWorld computes them, reports, and honest timing."""

from .intervals import Bootstrap, Difference
from .occupancy import MOVABLE_CLASSES, OccupancyIoU, OccupancyScores, occupancy_counts, scores_from_counts
from .planning import (
    PLANNING_TARGETS,
    PlanningMetric,
    PlanningScores,
    PlanningTarget,
    agent_occupancy,
    ground_truth_trajectory,
    occupancy_obstacles,
    trajectory_collisions,
)
from .report import EvaluationReport
from .statistics import SceneStatistics
from .timing import ForecastTiming, Timing, device_name, peak_memory_mb, time_call, time_forecast

__all__ = [
    "MOVABLE_CLASSES",
    "PLANNING_TARGETS",
    "Bootstrap",
    "Difference",
    "EvaluationReport",
    "ForecastTiming",
    "OccupancyIoU",
    "OccupancyScores",
    "PlanningMetric",
    "PlanningScores",
    "PlanningTarget",
    "SceneStatistics",
    "Timing",
    "agent_occupancy",
    "device_name",
    "ground_truth_trajectory",
    "occupancy_counts",
    "occupancy_obstacles",
    "peak_memory_mb",
    "scores_from_counts",
    "time_call",
    "time_forecast",
    "trajectory_collisions",
]
