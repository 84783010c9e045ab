"""Evaluation metrics computed the way OccWorld computes them, reports, and honest timing."""

from .occupancy import OccupancyIoU, OccupancyScores, iou_from_confusion
from .planning import PlanningMetric, PlanningScores, agent_occupancy, occupancy_obstacles, trajectory_collisions
from .report import EvaluationReport
from .timing import ForecastTiming, Timing, device_name, peak_memory_mb, time_call, time_forecast

__all__ = [
    "EvaluationReport",
    "ForecastTiming",
    "OccupancyIoU",
    "OccupancyScores",
    "PlanningMetric",
    "PlanningScores",
    "Timing",
    "agent_occupancy",
    "device_name",
    "iou_from_confusion",
    "occupancy_obstacles",
    "peak_memory_mb",
    "time_call",
    "time_forecast",
    "trajectory_collisions",
]
