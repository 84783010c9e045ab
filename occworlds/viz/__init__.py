"""Pictures of occupancy: bird's-eye views in metres with the ego and trajectories, isometric 3D
voxels, side and front cuts, forecast-versus-truth panels with error maps and legends (matplotlib:
PNG at any DPI, SVG, PDF), GIF and MP4 animations, and a self-contained 3D viewer in HTML (three.js).
Everything renders headless."""

from .bev import EGO_SIZE, NUSCENES_LIDAR2EGO, bev_classes, bev_extent, bev_image, error_image, lidar_to_ego
from .colours import ERROR_COLOURS, TRAJECTORY_COLOURS, palette
from .figures import Column, Drawing, figure_pixels, forecast_figure, save_figure, scene_figure, voxels_figure
from .slices import section
from .video import save_animation
from .viewer import ViewerTime, write_viewer
from .voxels import render_voxels

__all__ = [
    "EGO_SIZE",
    "ERROR_COLOURS",
    "NUSCENES_LIDAR2EGO",
    "TRAJECTORY_COLOURS",
    "Column",
    "Drawing",
    "ViewerTime",
    "bev_classes",
    "bev_extent",
    "bev_image",
    "error_image",
    "figure_pixels",
    "forecast_figure",
    "lidar_to_ego",
    "palette",
    "render_voxels",
    "save_animation",
    "save_figure",
    "scene_figure",
    "section",
    "voxels_figure",
    "write_viewer",
]
