"""The simulator: photographs on a plane, a pinhole camera, an exact planar renderer,
and the robots that carry the camera (DESIGN.md §4).

Importing this package is cheap: Pinocchio and pybullet load only when a
:class:`~vismem.sim.robot.UR5Robot` is built.
"""

from vismem.sim.camera import (
    CameraConfig,
    look_down_pose,
    plane_footprint,
    plane_homography,
    project,
    view_overlap,
)
from vismem.sim.photos import available_photos, load_photo
from vismem.sim.render import Renderer
from vismem.sim.robot import FreeCamera, RobotConfig, RobotStatus, UR5Robot, make_robot
from vismem.sim.scene import PhotoPlacement, Scene, SceneConfig, default_scene_config

__all__ = [
    "CameraConfig",
    "FreeCamera",
    "PhotoPlacement",
    "Renderer",
    "RobotConfig",
    "RobotStatus",
    "Scene",
    "SceneConfig",
    "UR5Robot",
    "available_photos",
    "default_scene_config",
    "load_photo",
    "look_down_pose",
    "make_robot",
    "plane_footprint",
    "plane_homography",
    "project",
    "view_overlap",
]
