"""Scenes (TOML files, built-in "window" and "rings") and collision checking of the robot box."""

from sensiplan.scenes.collision import (
    BACKENDS,
    CYLINDER_PRISM_SIDES,
    LIBRARY_BACKEND,
    CollisionChecker,
    SceneArrays,
    make_inside_workspace_fn,
    make_obstacle_free_fn,
)
from sensiplan.scenes.geometry import desired_attitude, grown_half_extents, rotation_z
from sensiplan.scenes.scene import (
    BUILTIN_SCENES,
    Box,
    Cylinder,
    Mesh,
    ParameterEvent,
    Ring,
    RobotShape,
    Scene,
    SceneError,
    Sphere,
    Waypoint,
    load_scene,
    scene_from_dict,
)

__all__ = [
    "BACKENDS",
    "BUILTIN_SCENES",
    "CYLINDER_PRISM_SIDES",
    "Box",
    "CollisionChecker",
    "LIBRARY_BACKEND",
    "Cylinder",
    "Mesh",
    "ParameterEvent",
    "Ring",
    "RobotShape",
    "Scene",
    "SceneArrays",
    "SceneError",
    "Sphere",
    "Waypoint",
    "desired_attitude",
    "grown_half_extents",
    "load_scene",
    "make_inside_workspace_fn",
    "make_obstacle_free_fn",
    "rotation_z",
    "scene_from_dict",
]
