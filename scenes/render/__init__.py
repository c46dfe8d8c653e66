"""Camera rig and OpenCV renderer of the synthetic NAVSIM-format world."""
from scenes.render.cameras import CAMERA_NAMES, CameraModel, camera_to_ego_rotation, default_rig, make_camera
from scenes.render.renderer import (
    DEFAULT_SETTINGS,
    PreparedWorld,
    RenderSettings,
    global_to_camera,
    prepare_world,
    render_camera,
    render_rig,
)
from scenes.render.types import (
    LIGHT_STATES,
    MARKING_STYLES,
    SURFACE_KINDS,
    Box,
    Marking,
    RenderWorld,
    Surface,
    TrafficLight,
)

__all__ = [
    "CAMERA_NAMES", "CameraModel", "camera_to_ego_rotation", "default_rig", "make_camera",
    "DEFAULT_SETTINGS", "PreparedWorld", "RenderSettings", "global_to_camera", "prepare_world", "render_camera",
    "render_rig",
    "LIGHT_STATES", "MARKING_STYLES", "SURFACE_KINDS", "Box", "Marking", "RenderWorld", "Surface", "TrafficLight",
]
