"""Evaluation metrics computed the way OccWorld computes them, reports, and honest timing."""

from .occupancy import OccupancyIoU, OccupancyScores, iou_from_confusion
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
from .timing import ForecastTiming, Timing, device_name, peak_memory_mb, time_call, time_forecast

__all__ = [
    "PLANNING_TARGETS",
    "EvaluationReport",
    "ForecastTiming",
    "OccupancyIoU",
    "OccupancyScores",
    "PlanningMetric",
    "PlanningScores",
    "PlanningTarget",
    "Timing",
    "agent_occupancy",
    "device_name",
    "ground_truth_trajectory",
    "iou_from_confusion",
    "occupancy_obstacles",
    "peak_memory_mb",
    "time_call",
    "time_forecast",
    "trajectory_collisions",
]
