"""Pictures of occupancy (Pillow and numpy only): bird's-eye views so far."""

from .bev import bev_classes, bev_image, palette

__all__ = ["bev_classes", "bev_image", "palette"]
