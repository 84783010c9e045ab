"""Pictures of occupancy with Pillow and numpy only: bird's-eye views with the ego and trajectories,
isometric 3D voxels, side and front cuts, forecast-versus-truth panels with error maps, legends, GIFs.
Everything renders headless."""

from .animation import forecast_animation, save_gif
from .bev import NUSCENES_LIDAR2EGO, bev_classes, bev_image, draw_bev, lidar_to_pixels, palette
from .panels import ERROR_COLOURS, error_image, forecast_panel, legend, scene_sheet, stack, tile, titled
from .slices import section
from .voxels import render_voxels

__all__ = [
    "ERROR_COLOURS",
    "NUSCENES_LIDAR2EGO",
    "bev_classes",
    "bev_image",
    "draw_bev",
    "error_image",
    "forecast_animation",
    "forecast_panel",
    "legend",
    "lidar_to_pixels",
    "palette",
    "render_voxels",
    "save_gif",
    "scene_sheet",
    "section",
    "stack",
    "tile",
    "titled",
]
