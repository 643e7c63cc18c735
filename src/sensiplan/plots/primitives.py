"""Scene to drawing primitives: triangle meshes, markers and polylines in world coordinates.

A pure step (numpy in, numpy out, no plotting library) between a loaded ``Scene`` and a 3-D
view (``plots/html.py``), so that it can be tested on its own. Units: m. Every closed mesh has
its triangles wound counter-clockwise seen from outside (outward normals), so the divergence
theorem gives its volume (``mesh_volume``).

- ``box_mesh``: 8 corners, 12 triangles (an oriented box: centre, rotation body->world, half
  extents);
- ``sphere_mesh``: a latitude-longitude sphere (poles as single vertices);
- ``cylinder_mesh``: a prism of ``sides`` faces about the rotation's z column, with both caps;
- ``obstacle_mesh``: any scene obstacle (box, sphere, cylinder, mesh; a mesh keeps its own
  vertices and faces);
- ``boxes_mesh``: many axis-aligned boxes merged into one mesh (the tube boxes along a path);
- ``ring_polyline``: a closed circle about an axis (rings to catch);
- ``scene_primitives``: all of a scene (obstacles, workspace edges, start, goal, waypoints,
  rings).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Corner k of a box has the sign pattern of the bits of k: x from bit 2, y from bit 1, z from
#: bit 0 (corner 0 = (-,-,-), corner 7 = (+,+,+)).
BOX_SIGNS = np.array(
    [[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)]
)
#: The 12 triangles of a box over BOX_SIGNS's corners, counter-clockwise seen from outside.
BOX_TRIANGLES = np.array(
    [
        [0, 1, 3], [0, 3, 2],  # x = -
        [4, 6, 7], [4, 7, 5],  # x = +
        [0, 4, 5], [0, 5, 1],  # y = -
        [2, 3, 7], [2, 7, 6],  # y = +
        [0, 2, 6], [0, 6, 4],  # z = -
        [1, 5, 7], [1, 7, 3],  # z = +
    ],
    dtype=np.int64,
)  # fmt: skip
#: The 12 edges of a box over BOX_SIGNS's corners (pairs differing in one sign).
BOX_EDGES = np.array(
    [[a, b] for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1],
    dtype=np.int64,
)


@dataclass(frozen=True)
class TriangleMesh:
    """A named triangle surface: vertices (V, 3) [m], triangles (F, 3) vertex indices."""

    name: str
    kind: str
    vertices: np.ndarray
    triangles: np.ndarray


@dataclass(frozen=True)
class ScenePrimitives:
    """What a 3-D view draws of a scene.

    obstacles: one TriangleMesh per obstacle, in scene order; workspace_edges (12, 2, 3) the
    workspace box's edges; start, goal (3,) positions; waypoints (W, 3) and waypoint_accuracy
    (W,) bool; rings: one closed polyline (K, 3) per ring.
    """

    obstacles: tuple[TriangleMesh, ...]
    workspace_edges: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    waypoints: np.ndarray
    waypoint_accuracy: np.ndarray
    rings: tuple[np.ndarray, ...]


def box_mesh(
    center: Sequence[float], rotation: np.ndarray | None, half_extents: Sequence[float]
) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (8, 3), triangles (12, 3)) of an oriented box: corner k = center + R (s_k *
    half_extents) with s_k = BOX_SIGNS[k]; rotation (3, 3) body->world (None: identity)."""
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, float)
    local = BOX_SIGNS * np.asarray(half_extents, float)
    return np.asarray(center, float) + local @ rotation.T, BOX_TRIANGLES.copy()


def boxes_mesh(centers: np.ndarray, half_extents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned boxes (centers (N, 3), half_extents (N, 3)) merged: (8N, 3), (12N, 3)."""
    centers = np.asarray(centers, float).reshape(-1, 3)
    half = np.asarray(half_extents, float).reshape(-1, 3)
    vertices = (centers[:, None, :] + BOX_SIGNS[None] * half[:, None, :]).reshape(-1, 3)
    offsets = 8 * np.arange(len(centers))[:, None, None]
    return vertices, (BOX_TRIANGLES[None] + offsets).reshape(-1, 3)


def sphere_mesh(
    center: Sequence[float], radius: float, rings: int = 12, segments: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, triangles) of a latitude-longitude sphere: two poles and ``rings - 1``
    parallels of ``segments`` vertices, all at distance ``radius`` from ``center``."""
    if rings < 2 or segments < 3:
        raise ValueError("sphere_mesh needs rings >= 2 and segments >= 3")
    polar = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    azimuth = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring_points = np.stack(
        [
            np.outer(np.sin(polar), np.cos(azimuth)),
            np.outer(np.sin(polar), np.sin(azimuth)),
            np.outer(np.cos(polar), np.ones(segments)),
        ],
        axis=-1,
    ).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 0.0, 1.0]], ring_points, [[0.0, 0.0, -1.0]]])
    top, bottom = 0, len(unit) - 1

    def at(i: int, j: int) -> int:  # parallel i (0 = nearest the top), meridian j
        return 1 + i * segments + j % segments

    triangles = []
    for j in range(segments):
        triangles.append([top, at(0, j), at(0, j + 1)])
        triangles.append([bottom, at(rings - 2, j + 1), at(rings - 2, j)])
        for i in range(rings - 2):
            triangles.append([at(i, j), at(i + 1, j), at(i + 1, j + 1)])
            triangles.append([at(i, j), at(i + 1, j + 1), at(i, j + 1)])
    return np.asarray(center, float) + radius * unit, np.asarray(triangles, dtype=np.int64)


def cylinder_mesh(
    center: Sequence[float],
    rotation: np.ndarray | None,
    radius: float,
    half_length: float,
    sides: int = 24,
) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (2 sides + 2, 3), triangles (4 sides, 3)) of a solid cylinder whose axis is
    the z column of ``rotation`` (body->world; None: world z): the two rims, then the two cap
    centres (bottom, top)."""
    if sides < 3:
        raise ValueError("cylinder_mesh needs sides >= 3")
    rotation = np.eye(3) if rotation is None else np.asarray(rotation, float)
    angle = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    rim = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(sides)], axis=1)
    local = np.concatenate(
        [
            rim - [0.0, 0.0, half_length],
            rim + [0.0, 0.0, half_length],
            [[0.0, 0.0, -half_length], [0.0, 0.0, half_length]],
        ]
    )
    bottom_center, top_center = 2 * sides, 2 * sides + 1
    triangles = []
    for j in range(sides):
        k = (j + 1) % sides
        triangles.append([j, k, sides + k])  # side, outward
        triangles.append([j, sides + k, sides + j])
        triangles.append([bottom_center, k, j])  # bottom cap, facing -z
        triangles.append([top_center, sides + j, sides + k])  # top cap, facing +z
    return np.asarray(center, float) + local @ rotation.T, np.asarray(triangles, dtype=np.int64)


def obstacle_mesh(obstacle: Any, name: str = "") -> TriangleMesh:
    """The triangle surface of a scene obstacle (``kind`` box, sphere, cylinder or mesh)."""
    kind = obstacle.kind
    name = name or obstacle.name or kind
    if kind == "box":
        vertices, triangles = box_mesh(obstacle.center, obstacle.rotation, obstacle.half_extents)
    elif kind == "sphere":
        vertices, triangles = sphere_mesh(obstacle.center, float(obstacle.radius))
    elif kind == "cylinder":
        vertices, triangles = cylinder_mesh(
            obstacle.center, obstacle.rotation, float(obstacle.radius),
            float(obstacle.half_length),
        )  # fmt: skip
    elif kind == "mesh":
        vertices = np.asarray(obstacle.vertices, float)
        triangles = np.asarray(obstacle.faces, dtype=np.int64)
    else:
        raise ValueError(f"obstacle {name!r}: unknown kind {kind!r}")
    return TriangleMesh(name=name, kind=kind, vertices=vertices, triangles=triangles)


def ring_polyline(
    center: Sequence[float], axis: Sequence[float], radius: float, points: int = 48
) -> np.ndarray:
    """A closed circle (points + 1, 3) of ``radius`` about the unit ``axis`` through
    ``center`` (the first point repeated at the end)."""
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    angle = np.linspace(0.0, 2.0 * np.pi, points + 1)
    angle[-1] = 0.0  # exactly closed
    return np.asarray(center, float) + radius * (
        np.outer(np.cos(angle), u) + np.outer(np.sin(angle), v)
    )


def workspace_edges(workspace_min: Sequence[float], workspace_max: Sequence[float]) -> np.ndarray:
    """The 12 edges (12, 2, 3) of the axis-aligned workspace box."""
    lo, hi = np.asarray(workspace_min, float), np.asarray(workspace_max, float)
    corners, _ = box_mesh((lo + hi) / 2.0, None, (hi - lo) / 2.0)
    return corners[BOX_EDGES]


def scene_primitives(scene: Any) -> ScenePrimitives:
    """Everything of ``scene`` a 3-D view draws (see ScenePrimitives)."""
    labels = scene.obstacle_labels
    obstacles = tuple(
        obstacle_mesh(obstacle, obstacle.name or (labels[i] if i < len(labels)
                                                  else f"obstacles[{i}]"))
        for i, obstacle in enumerate(scene.obstacles)
    )
    waypoints = np.asarray([w.position for w in scene.waypoints], float).reshape(-1, 3)
    accuracy = np.asarray([bool(w.accuracy) for w in scene.waypoints], bool)
    rings = tuple(
        ring_polyline(ring.center, ring.axis, float(ring.inner_radius)) for ring in scene.rings
    )
    return ScenePrimitives(
        obstacles=obstacles,
        workspace_edges=workspace_edges(scene.workspace_min, scene.workspace_max),
        start=np.asarray(scene.start.position, float),
        goal=np.asarray(scene.goal.position, float),
        waypoints=waypoints,
        waypoint_accuracy=accuracy,
        rings=rings,
    )


def mesh_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume [m^3] enclosed by a closed triangle surface (positive when the triangles
    are wound counter-clockwise seen from outside): sum of det(a, b, c) / 6."""
    tri = np.asarray(vertices, float)[np.asarray(triangles)]
    return float(np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6.0)


def quaternion_rotation(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4), scalar first (w, x, y, z)."""
    q = np.asarray(quaternion, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )
