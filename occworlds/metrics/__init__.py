"""Evaluation metrics, computed the way OccWorld computes them, and honest timing."""

from .occupancy import OccupancyIoU, OccupancyScores, iou_from_confusion
from .timing import Timing, device_name, peak_memory_mb, time_call

__all__ = [
    "OccupancyIoU",
    "OccupancyScores",
    "Timing",
    "device_name",
    "iou_from_confusion",
    "peak_memory_mb",
    "time_call",
]
