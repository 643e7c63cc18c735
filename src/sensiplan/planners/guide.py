"""A geometric guide path for the robot box: Dijkstra (A*) on a voxel grid of the free space.

The guided sampler (``planners/sampling.py``) draws tree states near this path. It is a sampling
hint only: every edge the planners add is still checked by their own estimators.

Free space (``free_space_grid``): voxel centres p = workspace_min + (i + 1/2) h (h the resolution,
0.04 m by default) where the robot box at rest attitude R = Rz(yaw), grown by ``margin_m`` per
world axis (``e + |R|^T m``, as the robust check grows it), touches no obstacle and stays inside
the workspace; with several yaws a voxel is free only when it is free at every one (the ``goal``
yaw mode turns the robot between the start and goal yaw). The test is the separating-axis test of
two convex polytopes with the robot rotation fixed, so every axis and both support radii are
computed once per obstacle and a voxel costs one projection of its centre: boxes (15 axes) and
mesh triangles (13) exactly, spheres exactly (closest point), upright cylinders (axis along z,
the columns and pillars of most scenes) exactly too: the robot box at Rz(yaw) is a rectangle
times a z interval, so it touches the cylinder when the disk touches the rectangle (closest
point in the body frame) and the z intervals overlap. Other cylinders are tested as the
circumscribed ``CYLINDER_PRISM_SIDES``-prism (conservative by 0.12 % of the radius; the jax
backend's cylinder test is exact, so the guide is the more cautious of the two there). A mesh is
tested by its triangles, so a box wholly inside a closed mesh (which the collision checkers
count as a hit) is free on the grid; a path from outside cannot reach such voxels without
crossing the surface.

With the margin m = h / 2 a point whose nearest voxel centre is free is itself free (it lies
within h / 2 of that centre on every axis, and the box grown by h / 2 covers every such shift),
so the straight segment between two 26-neighbouring free centres is free, and so is the guide.

Search: Dijkstra with the Euclidean A* heuristic over the 26-neighbourhood, the cost of a step its
length times the mean of ``1 + clearance_weight * max(0, 1 - d / clearance_ref_m)`` at its two
voxels, d the voxel's clearance (chamfer distance to the nearest blocked voxel): the path keeps to
the middle of openings where it can. On large grids the search runs first in a band about the path
of a grid of 0.08 m blocks (``_banded_search``): the band's least cost, the whole grid's where its
best path lies in the band, and no flooding of a room before its tight door. It is then smoothed
(kept only if every point, checked every h / 4, still has a free nearest voxel), resampled every
``spacing_m`` with unit tangents (central differences over +-0.15 m) and the clearance at each
point; where the clearance is below 0.3 m each point is moved across the tangent to the middle of
the free interval on both perpendicular axes (a voxel path is otherwise up to h / 2 off the middle
of a narrow opening). Each straight passage is then entered and left along its own axis over the
robot's reach (``_align_passages``): a robot box whose front is in an opening must already fly
along its axis, at its middle.

Wider arcs (``guide_path(widen_arcs=True)``, ``SamplingOptions.guide_arcs``, on by default):
the centred path is then bent onto wider arcs where the free space has room (``_widen_arcs``: a
smoothing spline of the points over ARC_LENGTH_SCALE_M, each point held where its clearance,
trilinear in the grid, would fall below min(its clearance before, ARC_CLEARANCE_FLOOR_M)), so
that a 90 deg turn behind a wall end is spread over the room beside it instead of being taken
on the voxel path's tight corner; the centred points of a narrow opening are held along the
axes where it is narrow (ARC_PIN_CLEARANCE_M). The guide's speed profile follows its
curvature, so the waypoints and the chained guide connections fly such turns faster.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from sensiplan.scenes.collision import CYLINDER_PRISM_SIDES
from sensiplan.scenes.geometry import grown_half_extents, rotation_z
from sensiplan.scenes.scene import Box, Cylinder, Scene, Sphere
from sensiplan.steering.snap_profile import njit

GUIDE_RESOLUTION_M = 0.04
#: Finer grid tried when the default one has no path (skipped above this many voxels).
FALLBACK_RESOLUTION_M = 0.02
MAX_FALLBACK_VOXELS = 20_000_000
#: A workspace of more voxels than this at the requested resolution is searched first on the
#: coarser grid of this many voxels (more cautious: its margin is half its larger voxel, so its
#: path is free for the robot box too), and at the requested one if that finds none or a path
#: longer than COARSE_DETOUR_FACTOR x the start-goal distance (the coarse grid's larger margin
#: can close an opening that the finer one keeps, leaving a detour). The A* search is most of the
#: guide's time in a big hall (5.8 of 6.3 s for 15 million voxels).
MAX_FIRST_VOXELS = 4_000_000
COARSE_DETOUR_FACTOR = 1.5
#: ... and that second search is made at the requested resolution only where its grid has at
#: most this many voxels, else at the finest resolution whose grid has that many (a grid costs
#: about 50 bytes per voxel with its search: a 40 x 30 x 12 m site at 0.04 m took 8 GB and 173 s).
MAX_GRID_VOXELS = 12_000_000
#: Path spacing after resampling [m] and the half window of the tangent differences [m].
GUIDE_SPACING_M = 0.05
TANGENT_HALF_WINDOW_M = 0.15

_NEIGHBOURS = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
     if (i, j, k) != (0, 0, 0)],
    dtype=np.int64,
)


# ----------------------------------------------------------------------------- free space
@dataclass(frozen=True)
class FreeSpaceGrid:
    """Voxels of the workspace where the (grown) robot box is free.

    origin (3,) [m] = workspace_min; voxel (i, j, k) has its centre at origin + (idx + 1/2) h.
    free (nx, ny, nz) bool; clearance_m (nx, ny, nz) [m]: chamfer distance from the voxel centre to
    the nearest blocked centre minus h / 2, plus the margin (about how far the box could move
    before touching something), 0 where blocked. yaws: the robot yaws tested [rad].
    """

    origin: np.ndarray
    resolution_m: float
    free: np.ndarray
    clearance_m: np.ndarray
    yaws: tuple[float, ...]
    margin_m: float
    build_time_s: float = 0.0

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.free.shape)  # type: ignore[return-value]

    def centres(self, indices: np.ndarray) -> np.ndarray:
        """Voxel centres (N, 3) [m] of integer indices (N, 3)."""
        return self.origin + (np.asarray(indices, float) + 0.5) * self.resolution_m

    def nearest_index(self, positions: np.ndarray) -> np.ndarray:
        """Index (N, 3) of the voxel whose centre is nearest (clipped into the grid)."""
        positions = np.asarray(positions, float).reshape(-1, 3)
        index = np.floor((positions - self.origin) / self.resolution_m).astype(np.int64)
        return np.clip(index, 0, np.array(self.shape) - 1)

    def is_free(self, positions: np.ndarray) -> np.ndarray:
        """bool (N,): the nearest voxel centre is free (then the robot box is free there, see the
        module docstring) and the point lies inside the grid."""
        positions = np.asarray(positions, float).reshape(-1, 3)
        index = self.nearest_index(positions)
        inside = np.all(
            (positions >= self.origin)
            & (positions <= self.origin + np.array(self.shape) * self.resolution_m),
            axis=1,
        )
        return inside & self.free[index[:, 0], index[:, 1], index[:, 2]]

    def clearance_at(self, positions: np.ndarray) -> np.ndarray:
        index = self.nearest_index(positions)
        return self.clearance_m[index[:, 0], index[:, 1], index[:, 2]]


def _sat_intervals(
    rotation: np.ndarray,
    half: np.ndarray,
    vertices: np.ndarray,
    normals: np.ndarray,
    edges: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Separating-axis test of a box (fixed rotation, half extents) against the convex polytope
    with these vertices, face normals and edge directions, as (axes (K, 3), low (K,), high (K,)):
    the box centred at c touches the polytope iff low <= axes @ c <= high on every axis."""
    body = rotation.T  # rows = body axes in world coordinates
    crosses = np.cross(body[:, None, :], edges[None, :, :]).reshape(-1, 3)
    axes = np.concatenate([body, normals, crosses])
    norms = np.linalg.norm(axes, axis=1)
    axes = axes[norms > 1e-9] / norms[norms > 1e-9, None]
    robot_radius = np.abs(axes @ body.T) @ half  # (K,)
    projected = vertices @ axes.T  # (V, K)
    return axes, projected.min(axis=0) - robot_radius, projected.max(axis=0) + robot_radius


#: Projections within this of an interval's end count as touching [m], so that the grid and the
#: pointwise test, which round differently, agree on the many exact contacts of boxes whose faces
#: lie on voxel centres (conservative by 1 pm).
SAT_TOLERANCE_M = 1e-12


def _sat_blocked(centres: np.ndarray, axes: np.ndarray, low: np.ndarray, high: np.ndarray):
    """bool (N,): the box centred at centres (N, 3) touches the polytope (``_sat_intervals``)."""
    centre = centres @ axes.T  # (N, K)
    tol = SAT_TOLERANCE_M
    return np.all((centre >= low - tol) & (centre <= high + tol), axis=1)


@njit(cache=True)
def _mark_sat_grid(blocked, first, last, base, h, axes, low, high):
    """Mark the voxels (i, j, k) in [first, last] whose box, centred at base + (i, j, k) h,
    touches the polytope (``_sat_intervals``): the same test as ``_sat_blocked``, one voxel at a
    time with an early exit at the first separating axis and no (N, K) temporaries."""
    n_axes = axes.shape[0]
    tol = SAT_TOLERANCE_M
    for i in range(first[0], last[0] + 1):
        x = base[0] + i * h
        for j in range(first[1], last[1] + 1):
            y = base[1] + j * h
            for k in range(first[2], last[2] + 1):
                if blocked[i, j, k]:
                    continue
                z = base[2] + k * h
                touches = True
                for a in range(n_axes):
                    c = x * axes[a, 0] + y * axes[a, 1] + z * axes[a, 2]
                    if c < low[a] - tol or c > high[a] + tol:
                        touches = False
                        break
                if touches:
                    blocked[i, j, k] = True


def _box_polytope(box: Box):
    signs = np.array([(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    vertices = box.center + (signs * box.half_extents) @ box.rotation.T
    axes = box.rotation.T
    return vertices, axes, axes


def _cylinder_polytope(cylinder: Cylinder, sides: int = CYLINDER_PRISM_SIDES):
    u, v, a = cylinder.rotation[:, 0], cylinder.rotation[:, 1], cylinder.rotation[:, 2]
    theta = 2.0 * np.pi * np.arange(sides) / sides
    radius = cylinder.radius / np.cos(np.pi / sides)
    ring = np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v
    vertices = np.concatenate(
        [
            cylinder.center + cylinder.half_length * a + radius * ring,
            cylinder.center - cylinder.half_length * a + radius * ring,
        ]
    )
    half = sides // 2 if sides % 2 == 0 else sides
    phi = theta[:half] + np.pi / sides
    side_normals = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    normals = np.concatenate([a[None], side_normals])
    edges = np.concatenate([a[None], np.cross(a[None], side_normals)])
    return vertices, normals, edges


def _is_upright(cylinder: Cylinder) -> bool:
    """The cylinder's axis is the world z axis (either sign)."""
    return abs(float(cylinder.rotation[2, 2])) >= 1.0 - 1e-12


def _upright_cylinder_blocked(
    centres: np.ndarray, rotation: np.ndarray, half: np.ndarray, cylinder: Cylinder
) -> np.ndarray:
    """bool (N,): the box (centres (N, 3), rotation Rz(yaw), half extents) touches the upright
    cylinder, exactly (module docstring); one closest-point test per centre instead of the
    prism's separating axes (about 4 + 2 x CYLINDER_PRISM_SIDES of them)."""
    local = (cylinder.center - centres) @ rotation  # cylinder centre in the body frame
    closest = np.clip(local[:, :2], -half[:2], half[:2])
    disk = np.sum((local[:, :2] - closest) ** 2, axis=1) <= cylinder.radius**2
    return disk & (np.abs(local[:, 2]) <= half[2] + cylinder.half_length)


def _triangle_polytope(triangle: np.ndarray):
    edges = triangle[[1, 2, 0]] - triangle
    normal = np.cross(edges[0], edges[1])[None]
    return triangle, normal, edges


def _index_range(grid_origin, h, shape, low, high):
    """Voxel index slices whose centres may lie within [low, high] (3,)."""
    first = np.maximum(np.floor((low - grid_origin) / h - 0.5).astype(int), 0)
    last = np.minimum(np.ceil((high - grid_origin) / h - 0.5).astype(int), np.array(shape) - 1)
    return first, last


def _blocked_at_yaw(scene: Scene, origin, h, shape, yaw: float, margin: float) -> np.ndarray:
    """bool grid: robot box at Rz(yaw) grown by margin touches an obstacle or leaves the room."""
    rotation = rotation_z(yaw)
    half = grown_half_extents(
        np.asarray(scene.robot.half_extents, float), rotation[None], np.full((1, 3), margin)
    )[0]
    offset = rotation @ np.asarray(scene.robot.center, float)
    extent = np.abs(rotation) @ half  # world half extents of the box
    blocked = np.zeros(shape, dtype=bool)
    # workspace: box centre +- extent inside [min, max]
    axes_centres = [origin[d] + (np.arange(shape[d]) + 0.5) * h + offset[d] for d in range(3)]
    for d in range(3):
        outside = (axes_centres[d] - extent[d] < scene.workspace_min[d]) | (
            axes_centres[d] + extent[d] > scene.workspace_max[d]
        )
        view = [None, None, None]
        view[d] = slice(None)
        blocked |= outside[tuple(view)]
    reach = extent  # box centre within reach of an obstacle's bounding box
    base = origin + 0.5 * h + offset  # the box centre of voxel (0, 0, 0)
    for number, obstacle in enumerate(scene.obstacles):
        upright = isinstance(obstacle, Cylinder) and _is_upright(obstacle)
        if not (isinstance(obstacle, Sphere) or upright):
            # Boxes, tilted cylinders, mesh triangles: the separating-axis kernel per polytope,
            # on the voxels whose box centre lies in its bounding box (centres, hence - offset).
            for low, high, axes, sat_low, sat_high in _polytope_tests(
                scene, number, obstacle, float(yaw), float(margin), rotation, half, extent
            ):
                first, last = _index_range(origin, h, shape, low - offset, high - offset)
                if not np.any(last < first):
                    _mark_sat_grid(blocked, first, last, base, h, axes, sat_low, sat_high)
            continue
        size = (
            obstacle.radius if isinstance(obstacle, Sphere)
            else np.array([obstacle.radius, obstacle.radius, obstacle.half_length])
        )
        first, last = _index_range(
            origin, h, shape, obstacle.center - size - reach - offset,
            obstacle.center + size + reach - offset,
        )
        if np.any(last < first):
            continue
        index = np.stack(
            np.meshgrid(*[np.arange(first[d], last[d] + 1) for d in range(3)], indexing="ij"),
            axis=-1,
        ).reshape(-1, 3)
        centres = origin + (index + 0.5) * h + offset
        if upright:
            hit = _upright_cylinder_blocked(centres, rotation, half, obstacle)
        else:
            local = (obstacle.center - centres) @ rotation  # sphere centre in the body frame
            closest = np.clip(local, -half, half)
            hit = np.sum((local - closest) ** 2, axis=1) <= obstacle.radius**2
        hit_index = index[hit]
        blocked[hit_index[:, 0], hit_index[:, 1], hit_index[:, 2]] = True
    return blocked


def robot_blocked(
    scene: Scene, positions: np.ndarray, yaw: float = 0.0, margin_m: float = 0.0
) -> np.ndarray:
    """bool (N,): the robot box at body-origin positions (N, 3), attitude Rz(yaw), grown by
    margin_m per world axis, touches an obstacle or leaves the workspace (the grid's test at
    arbitrary points).

    Every obstacle of a kind is tested at once (``_robot_tests``: spheres, upright cylinders,
    and the polytopes of boxes, tilted cylinders and mesh triangles stacked by their number of
    separating axes), one by one for many positions, else in blocks of (position, obstacle)
    pairs of at most ROBOT_TEST_BLOCK_ELEMENTS numbers:
    the yaw plans of free mode call it thousands of times on a few hundred points, where one
    Python-level test per obstacle cost most of the guide search."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    rotation = rotation_z(yaw)
    half = grown_half_extents(
        np.asarray(scene.robot.half_extents, float), rotation[None], np.full((1, 3), margin_m)
    )[0]
    centres = positions + rotation @ np.asarray(scene.robot.center, float)
    extent = np.abs(rotation) @ half
    blocked = np.any(
        (centres - extent < scene.workspace_min) | (centres + extent > scene.workspace_max), axis=1
    )
    spheres, uprights, polytopes = _robot_tests(scene, float(yaw), rotation)

    def pairs(size: int, width: int, near_fn, hit_fn) -> None:
        """Mark the positions not yet blocked that ``hit_fn`` finds touching one of ``size``
        obstacles (``width`` numbers per pair), among the (position, obstacle) pairs
        ``near_fn`` lets through: obstacle by obstacle for many positions, else in blocks of
        obstacles of at most ROBOT_TEST_BLOCK_ELEMENTS pair numbers."""
        todo = np.flatnonzero(~blocked)
        if not size or not len(todo):
            return
        if len(todo) > ROBOT_TEST_MANY_POINTS:
            for obstacle in range(size):
                near = near_fn(centres[todo], slice(obstacle, obstacle + 1))[:, 0]
                if np.any(near):
                    hit = hit_fn(centres[todo[near]], obstacle)
                    blocked[todo[near][hit]] = True
                    todo = todo[~blocked[todo]]
            return
        step = max(1, ROBOT_TEST_BLOCK_ELEMENTS // (len(todo) * width))
        for first in range(0, size, step):
            part = slice(first, min(first + step, size))
            rows, kept = np.nonzero(near_fn(centres[todo], part))
            if len(rows):
                hit = hit_fn(centres[todo[rows]], kept + first)
                blocked[todo[rows[hit]]] = True

    if spheres is not None:
        sphere_centre, sphere_radius = spheres

        def sphere_hit(at, which):
            local = np.einsum("pd,de->pe", sphere_centre[which] - at, rotation)
            closest = np.clip(local, -half, half)
            return np.sum((local - closest) ** 2, axis=1) <= sphere_radius[which] ** 2

        pairs(len(sphere_radius), 3, lambda at, part: np.all(
            np.abs(at[:, None] - sphere_centre[part]) <= sphere_radius[part, None] + extent,
            axis=2), sphere_hit)  # fmt: skip
    if uprights is not None:
        cylinder_centre, cylinder_size = uprights

        def upright_hit(at, which):
            local = np.einsum("pd,de->pe", cylinder_centre[which] - at, rotation)
            closest = np.clip(local[:, :2], -half[:2], half[:2])
            disk = np.sum((local[:, :2] - closest) ** 2, axis=1) <= cylinder_size[which, 0] ** 2
            return disk & (np.abs(local[:, 2]) <= half[2] + cylinder_size[which, 2])

        pairs(len(cylinder_size), 3, lambda at, part: np.all(
            np.abs(at[:, None] - cylinder_centre[part]) <= cylinder_size[part] + extent,
            axis=2), upright_hit)  # fmt: skip
    tol = SAT_TOLERANCE_M
    for axes, abs_body, low0, high0, corner_low, corner_high in polytopes:
        radius = abs_body @ half  # (P, K) the robot box's support radius on each axis
        low, high = low0 - radius - tol, high0 + radius + tol
        # The bounding box only culls: widened so that it never drops a touching pose.
        box_low, box_high = corner_low - extent - 1e-9, corner_high + extent + 1e-9

        def polytope_hit(at, which, axes=axes, low=low, high=high):
            """which: one obstacle (int) for all of ``at``, or one per row (int array)."""
            along = (at @ axes[which].T if np.ndim(which) == 0
                     else np.einsum("pd,pkd->pk", at, axes[which]))  # fmt: skip
            return np.all((along >= low[which]) & (along <= high[which]), axis=1)

        def polytope_near(at, part, box_low=box_low, box_high=box_high):
            return np.all((at[:, None] >= box_low[part]) & (at[:, None] <= box_high[part]),
                          axis=2)  # fmt: skip

        pairs(len(axes), 3 * axes.shape[1], polytope_near, polytope_hit)
    return blocked


#: (id(scene), yaw) -> (scene, tests, bytes) of ``_robot_tests``, cleared when its arrays pass
#: ROBOT_TEST_CACHE_BYTES (a mesh of 10,000 triangles keeps about 8 MB per yaw) or its entries
#: ROBOT_TEST_CACHE_ENTRIES; ``_ROBOT_TEST_BYTES`` holds their running total.
_ROBOT_TESTS: dict[tuple, tuple[Scene, tuple, int]] = {}
_ROBOT_TEST_BYTES = [0]
ROBOT_TEST_CACHE_BYTES = 256 * 2**20
ROBOT_TEST_CACHE_ENTRIES = 4096
#: Numbers per block of ``robot_blocked``'s (position, obstacle) pairs (a pair of a polytope
#: with K axes holds 3 K), which bounds its temporary arrays for a large scene or mesh ...
ROBOT_TEST_BLOCK_ELEMENTS = 1 << 21
#: ... and above this many positions the obstacles are tested one by one (one product of the
#: positions with an obstacle's axes, without per-pair copies: 3,000 points near 16 tilted
#: cylinders took 43 ms in blocks against 6 ms so).
ROBOT_TEST_MANY_POINTS = 256


def _robot_tests(scene: Scene, yaw: float, rotation: np.ndarray) -> tuple:
    """(spheres, upright cylinders, polytopes) of the scene for the robot box at Rz(yaw), the
    margin left out (``robot_blocked`` adds the grown box's support radii): spheres as (centres
    (S, 3), radii (S,)), upright cylinders as (centres (C, 3), [radius, radius, half length]
    (C, 3)), None where there are none; polytopes (boxes, tilted cylinders as the circumscribed
    prism, mesh triangles) as a list, one entry per number K of separating axes, of (axes (P,
    K, 3), |axes . body axes| (P, K, 3), lowest and highest projection of the polytope (P, K),
    its bounding box's corners (P, 3) x 2): the separating-axis test of ``_sat_intervals``
    with the box's 3 axes, the polytope's face normals and their 3 x edges crosses, a
    degenerate axis (norm <= 1e-9) never separating. Cached per scene and yaw."""
    key = (id(scene), yaw)
    kept = _ROBOT_TESTS.get(key)
    if kept is not None and kept[0] is scene:
        return kept[1]
    if kept is not None:  # a scene since collected whose id was reused
        _ROBOT_TEST_BYTES[0] -= _ROBOT_TESTS.pop(key)[2]
    body = rotation.T  # rows = body axes in world coordinates
    sphere_list, upright_list, pieces = [], [], {}
    for obstacle in scene.obstacles:
        if isinstance(obstacle, Sphere):
            sphere_list.append((obstacle.center, obstacle.radius))
            continue
        if isinstance(obstacle, Cylinder) and _is_upright(obstacle):
            upright_list.append((obstacle.center, [obstacle.radius, obstacle.radius,
                                                   obstacle.half_length]))  # fmt: skip
            continue
        if isinstance(obstacle, Box):
            polytopes = [_box_polytope(obstacle)]
        elif isinstance(obstacle, Cylinder):
            polytopes = [_cylinder_polytope(obstacle)]
        else:
            triangles = np.asarray(obstacle.triangles, float)  # (T, 3, 3), stacked below
            edges = triangles[:, [1, 2, 0]] - triangles
            normals = np.cross(edges[:, 0], edges[:, 1])[:, None]
            pieces.setdefault((13, 3), []).append((triangles, normals, edges))
            continue
        for vertices, normals, edges in polytopes:
            count = 3 + len(normals) + 3 * len(edges)
            pieces.setdefault((count, len(vertices)), []).append(
                (vertices[None], normals[None], edges[None]))
    polytope_tests = []
    for _, group in sorted(pieces.items()):
        vertices = np.concatenate([g[0] for g in group])  # (P, V, 3)
        normals = np.concatenate([g[1] for g in group])
        edges = np.concatenate([g[2] for g in group])
        crosses = np.cross(body[None, :, None, :], edges[:, None, :, :]).reshape(
            len(vertices), -1, 3)
        axes = np.concatenate([np.broadcast_to(body, (len(vertices), 3, 3)), normals, crosses],
                              axis=1)  # fmt: skip
        norms = np.linalg.norm(axes, axis=2)
        usable = norms > 1e-9
        axes = np.where(usable[..., None], axes / np.maximum(norms, 1e-300)[..., None], 0.0)
        projected = np.einsum("pvd,pkd->pvk", vertices, axes)
        polytope_tests.append((
            axes, np.abs(axes @ body.T),
            np.where(usable, projected.min(axis=1), -np.inf),
            np.where(usable, projected.max(axis=1), np.inf),
            vertices.min(axis=1), vertices.max(axis=1),
        ))
    stack = lambda rows: None if not rows else (  # noqa: E731
        np.array([r[0] for r in rows], float), np.array([r[1] for r in rows], float))
    tests = (stack(sphere_list), stack(upright_list), polytope_tests)
    size = 1024 + sum(a.nbytes for group in (tests[0], tests[1], *polytope_tests)
                      if group is not None for a in group)  # fmt: skip
    if (_ROBOT_TEST_BYTES[0] + size > ROBOT_TEST_CACHE_BYTES
            or len(_ROBOT_TESTS) >= ROBOT_TEST_CACHE_ENTRIES):
        _ROBOT_TESTS.clear()
        _ROBOT_TEST_BYTES[0] = 0
    _ROBOT_TESTS[key] = (scene, tests, size)
    _ROBOT_TEST_BYTES[0] += size
    return tests


#: (id(scene), obstacle index, yaw, margin) -> (scene, tests): the separating-axis data of an
#: obstacle's polytopes for one robot attitude, kept because the guide's centring calls
#: ``robot_blocked`` hundreds of times with a few points each.
_POLYTOPE_TESTS: dict[tuple, tuple[Scene, list[tuple]]] = {}
#: Entries kept before the caches are cleared: free mode's yaw plans measure the room at ~25
#: yaws x 19 margins per obstacle (4,096 were cleared within one guide search of 12 boxes).
POLYTOPE_CACHE_SIZE = 1 << 16


def _polytope_tests(scene, index, obstacle, yaw, margin, rotation, half, extent) -> list[tuple]:
    """[(bounding-box low (3,), high (3,) of the box centres that may touch, axes, low, high)]
    for each polytope of a box, tilted cylinder or mesh obstacle (``_sat_intervals``)."""
    key = (id(scene), index, yaw, margin)
    kept = _POLYTOPE_TESTS.get(key)
    if kept is not None and kept[0] is scene:
        return kept[1]
    if isinstance(obstacle, Box):
        pieces = [_box_polytope(obstacle)]
    elif isinstance(obstacle, Cylinder):
        pieces = [_cylinder_polytope(obstacle)]
    else:
        pieces = [_triangle_polytope(t) for t in obstacle.triangles]
    tests = [
        # The bounding box only culls: widened so that it never drops a touching pose.
        (p[0].min(0) - extent - 1e-9, p[0].max(0) + extent + 1e-9,
         *_sat_intervals(rotation, half, *p))
        for p in pieces
    ]
    if len(_POLYTOPE_TESTS) > POLYTOPE_CACHE_SIZE:
        _POLYTOPE_TESTS.clear()
    _POLYTOPE_TESTS[key] = (scene, tests)
    return tests


@njit(cache=True)
def _chamfer(blocked: np.ndarray) -> np.ndarray:
    """Distance in voxels from each voxel to the nearest blocked one (two-pass 3x3x3 chamfer
    with weights 1, sqrt 2, sqrt 3; within a few per cent of the Euclidean distance)."""
    nx, ny, nz = blocked.shape
    big = 1e9
    d = np.empty((nx, ny, nz))
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                d[i, j, k] = 0.0 if blocked[i, j, k] else big
    for sweep in range(2):
        step = 1 if sweep == 0 else -1
        for ii in range(nx):
            i = ii if step == 1 else nx - 1 - ii
            for jj in range(ny):
                j = jj if step == 1 else ny - 1 - jj
                for kk in range(nz):
                    k = kk if step == 1 else nz - 1 - kk
                    best = d[i, j, k]
                    if best == 0.0:
                        continue
                    for di in range(-1, 2):
                        for dj in range(-1, 2):
                            for dk in range(-1, 2):
                                # the neighbours already visited in this sweep's order
                                order = (di * 9 + dj * 3 + dk) * step
                                if order >= 0:
                                    continue
                                a, b, c = i + di, j + dj, k + dk
                                if a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz:
                                    continue
                                w = math.sqrt(di * di + dj * dj + dk * dk)
                                if d[a, b, c] + w < best:
                                    best = d[a, b, c] + w
                    d[i, j, k] = best
    return d


def free_space_grid(
    scene: Scene,
    yaws: tuple[float, ...] = (0.0,),
    resolution_m: float = GUIDE_RESOLUTION_M,
    margin_m: float | None = None,
) -> FreeSpaceGrid:
    """The free-space voxel grid of the scene for the robot box at the given yaws [rad]
    (margin default resolution / 2, see the module docstring)."""
    started = time.perf_counter()
    h = float(resolution_m)
    margin = h / 2.0 if margin_m is None else float(margin_m)
    origin = np.asarray(scene.workspace_min, float)
    shape = tuple(
        int(n) for n in np.maximum(np.floor((scene.workspace_max - origin) / h + 1e-9), 1)
    )
    blocked = np.zeros(shape, dtype=bool)
    for yaw in yaws:
        blocked |= _blocked_at_yaw(scene, origin, h, shape, float(yaw), margin)
    distance = _chamfer(blocked) * h
    clearance = np.where(blocked, 0.0, np.maximum(distance - h / 2.0, 0.0) + margin)
    return FreeSpaceGrid(
        origin=origin,
        resolution_m=h,
        free=~blocked,
        clearance_m=clearance,
        yaws=tuple(float(y) for y in yaws),
        margin_m=margin,
        build_time_s=time.perf_counter() - started,
    )


# ----------------------------------------------------------------------------- search
@njit(cache=True)
def _search(free, weight, start, goal, neighbours):
    """A* (Euclidean heuristic, admissible since every weight >= 1) over the 26-neighbourhood of
    the flattened grid; returns the voxel path start..goal as flat indices (empty if none)."""
    nx, ny, nz = free.shape
    n = nx * ny * nz
    cost = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    gi, gj, gk = goal // (ny * nz), (goal // nz) % ny, goal % nz
    cost[start] = 0.0
    heap = [(0.0, start)]
    steps = np.empty(len(neighbours))
    for m in range(len(neighbours)):
        di, dj, dk = neighbours[m]
        steps[m] = math.sqrt(di * di + dj * dj + dk * dk)
    while len(heap) > 0:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if u == goal:
            break
        ui, uj, uk = u // (ny * nz), (u // nz) % ny, u % nz
        for m in range(len(neighbours)):
            a = ui + neighbours[m, 0]
            b = uj + neighbours[m, 1]
            c = uk + neighbours[m, 2]
            if a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz:
                continue
            if not free[a, b, c]:
                continue
            v = (a * ny + b) * nz + c
            if closed[v]:
                continue
            candidate = cost[u] + steps[m] * 0.5 * (weight[ui, uj, uk] + weight[a, b, c])
            if candidate < cost[v]:
                cost[v] = candidate
                parent[v] = u
                h = math.sqrt((a - gi) ** 2 + (b - gj) ** 2 + (c - gk) ** 2)
                heapq.heappush(heap, (candidate + h, v))
    if not closed[goal]:
        return np.empty(0, dtype=np.int64)
    length = 1
    v = goal
    while v != start:
        v = parent[v]
        length += 1
    path = np.empty(length, dtype=np.int64)
    v = goal
    for m in range(length - 1, -1, -1):
        path[m] = v
        v = parent[v]
    return path


#: The search's coarse pass (``_banded_search``): blocks of SEARCH_BLOCK_M [m] (2 voxels of the
#: default grid, 4 of the fallback one), a block free where any of its voxels is, each with the
#: least weight of its free voxels, so the blocks connect wherever the voxels do; the voxel search
#: then runs in the blocks within SEARCH_BAND_BLOCKS (per axis) of the block path and, where it
#: finds none there, over the whole grid (three blocks: +-0.24 m where 0.08 m is a whole number
#: of voxels). Grids of fewer than SEARCH_BAND_MIN_VOXELS voxels are
#: searched in one pass. Two rooms joined by a tight door (10 million voxels at 0.02 m) took
#: 6.2 s in one pass, which floods the first room: the door's weight is far above the heuristic.
#: The default grids of the hard test scenes (about a million voxels at 0.04 m) take 0.2-0.4 s
#: in one pass; banded, they got paths of the same cost but other ties, and three_openings
#: planned in 0.12 s against 0.10 s (10 seeds), so they keep the one pass.
SEARCH_BLOCK_M = 0.08
SEARCH_BAND_BLOCKS = 3
SEARCH_BAND_MIN_VOXELS = 2_000_000


def _blocks(free: np.ndarray, weight: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of block^3 voxels: (free where any voxel is, least weight of the free voxels)."""
    pad = [(0, (-n) % block) for n in free.shape]
    padded = np.pad(free, pad)
    least = np.pad(np.where(free, weight, np.inf), pad, constant_values=np.inf)
    shape = [n // block for n in padded.shape]
    split = (shape[0], block, shape[1], block, shape[2], block)
    any_free = padded.reshape(split).any(axis=(1, 3, 5))
    least = least.reshape(split).min(axis=(1, 3, 5))
    return any_free, np.where(any_free, least, 1.0)


def _banded_search(free, weight, start: int, goal: int, resolution_m: float) -> np.ndarray:
    """``_search`` from the flat voxel ``start`` to ``goal``, first in a band about the path of a
    coarse block grid (see SEARCH_BLOCK_M): the path of the least cost inside the band (the
    grid's least cost where its best path lies in the band; not always elsewhere: a review's
    random grids of walls with holes of different widths had 6 of 300 paths costlier, up to
    1.35x), and the whole grid's where the band holds none."""
    block = int(round(SEARCH_BLOCK_M / resolution_m))
    if block >= 2 and free.size >= SEARCH_BAND_MIN_VOXELS:
        any_free, least = _blocks(free, weight, block)
        ny, nz = free.shape[1], free.shape[2]
        ends = [np.array([v // (ny * nz), (v // nz) % ny, v % nz]) // block for v in (start, goal)]
        by, bz = any_free.shape[1], any_free.shape[2]
        coarse = _search(any_free, least, int((ends[0][0] * by + ends[0][1]) * bz + ends[0][2]),
                         int((ends[1][0] * by + ends[1][1]) * bz + ends[1][2]), _NEIGHBOURS)
        if len(coarse) > 0:
            band = np.zeros(any_free.shape, dtype=bool)
            for index in np.stack([coarse // (by * bz), (coarse // bz) % by, coarse % bz], 1):
                low = np.maximum(index - SEARCH_BAND_BLOCKS, 0)
                band[tuple(slice(a, b) for a, b in zip(low, index + SEARCH_BAND_BLOCKS + 1,
                                                       strict=True))] = True
            inside = band[np.ix_(*[np.arange(n) // block for n in free.shape])]
            path = _search(free & inside, weight, start, goal, _NEIGHBOURS)
            if len(path) > 0:
                return path
    return _search(free, weight, start, goal, _NEIGHBOURS)


@njit(cache=True)
def _connected(free, start, goal, neighbours):
    """Whether the flat voxel ``goal`` is reachable from ``start`` over free voxels of the
    26-neighbourhood: a breadth-first flood with an array queue, about 15x cheaper than an A*
    that fails (which pops every reachable voxel through its heap), so a grid that connects
    nothing costs little to refuse. The neighbour arithmetic is written out as in ``_search``:
    a shared numba helper taking the offset row ran the flood 6x slower (1.00 against 0.15 s)."""
    nx, ny, nz = free.shape
    seen = np.zeros(nx * ny * nz, dtype=np.bool_)
    queue = np.empty(nx * ny * nz, dtype=np.int64)
    queue[0] = start
    seen[start] = True
    head, tail = 0, 1
    while head < tail:
        u = queue[head]
        head += 1
        if u == goal:
            return True
        ui, uj, uk = u // (ny * nz), (u // nz) % ny, u % nz
        for m in range(len(neighbours)):
            a = ui + neighbours[m, 0]
            b = uj + neighbours[m, 1]
            c = uk + neighbours[m, 2]
            if a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz:
                continue
            v = (a * ny + b) * nz + c
            if seen[v] or not free[a, b, c]:
                continue
            seen[v] = True
            queue[tail] = v
            tail += 1
    return False


def _nearest_free_voxel(grid: FreeSpaceGrid, position: np.ndarray, reach: int = 4) -> int:
    """Flat index of the free voxel nearest to position within ``reach`` voxels, else -1."""
    centre = grid.nearest_index(position[None])[0]
    low = np.maximum(centre - reach, 0)
    high = np.minimum(centre + reach + 1, np.array(grid.shape))
    index = np.stack(
        np.meshgrid(*[np.arange(low[d], high[d]) for d in range(3)], indexing="ij"), -1
    ).reshape(-1, 3)
    index = index[grid.free[index[:, 0], index[:, 1], index[:, 2]]]
    if len(index) == 0:
        return -1
    best = index[np.argmin(np.linalg.norm(grid.centres(index) - position, axis=1))]
    ny, nz = grid.shape[1], grid.shape[2]
    return int((best[0] * ny + best[1]) * nz + best[2])


@dataclass(frozen=True)
class GuidePath:
    """The guide: points (K, 3) [m] every ``spacing`` of arc length from start to goal,
    arc_length_m (K,), unit tangents (K, 3), clearance_m (K,) (the grid's, see FreeSpaceGrid),
    the grid it was found on and the time it took [s]."""

    points: np.ndarray
    arc_length_m: np.ndarray
    tangents: np.ndarray
    clearance_m: np.ndarray
    grid: FreeSpaceGrid = field(repr=False)
    smoothed: bool = True
    search_time_s: float = 0.0

    @property
    def length_m(self) -> float:
        return float(self.arc_length_m[-1])

    def at(self, arc_length: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point (N, 3), tangent (N, 3) and clearance (N,) at arc lengths (N,) [m] (linear
        interpolation between the resampled points, tangents renormalised)."""
        s = np.clip(np.asarray(arc_length, float), 0.0, self.length_m)
        points = np.stack([np.interp(s, self.arc_length_m, self.points[:, d]) for d in range(3)], 1)
        tangents = np.stack(
            [np.interp(s, self.arc_length_m, self.tangents[:, d]) for d in range(3)], 1
        )
        tangents /= np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-12)
        clearance = np.interp(s, self.arc_length_m, self.clearance_m)
        return points, tangents, clearance

    def progress(self, positions: np.ndarray) -> np.ndarray:
        """Fraction of the length (N,) in [0, 1] at the guide point nearest to each position."""
        return self.locate(positions)[0] / max(self.length_m, 1e-12)

    def locate(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(arc length [m], distance [m], clearance [m]) of the guide point nearest to each
        position (N, 3)."""
        positions = np.asarray(positions, float).reshape(-1, 3)
        distance = np.linalg.norm(positions[:, None, :] - self.points[None], axis=2)
        nearest = np.argmin(distance, axis=1)
        return (self.arc_length_m[nearest], distance[np.arange(len(positions)), nearest],
                self.clearance_m[nearest])


def _resample(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    count = max(int(math.ceil(arc[-1] / spacing)), 1)
    s = np.linspace(0.0, arc[-1], count + 1)
    resampled = np.stack([np.interp(s, arc, points[:, d]) for d in range(3)], 1)
    return resampled, s


def _smooth(points: np.ndarray, grid: FreeSpaceGrid, rounds: int = 30) -> np.ndarray | None:
    """Laplacian smoothing with fixed ends; None when the result leaves the free voxels."""
    smooth = points.copy()
    for _ in range(rounds):
        smooth[1:-1] = 0.5 * smooth[1:-1] + 0.25 * (smooth[:-2] + smooth[2:])
    dense, _ = _resample(smooth, grid.resolution_m / 4.0)
    # the ends are the start and goal states themselves (free at rest, maybe not with the margin)
    near_end = (np.linalg.norm(dense - points[0], axis=1) <= grid.resolution_m) | (
        np.linalg.norm(dense - points[-1], axis=1) <= grid.resolution_m
    )
    return smooth if bool(np.all(grid.is_free(dense) | near_end)) else None


def _perpendicular_axes(tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to a unit tangent, the first from the world axis least
    aligned with it (so a passage along x is centred in y and z)."""
    axis = np.eye(3)[int(np.argmin(np.abs(tangent)))]
    first = axis - (axis @ tangent) * tangent
    first /= np.linalg.norm(first)
    return first, np.cross(tangent, first)


def _blocked_at_any_yaw(
    scene: Scene, positions: np.ndarray, yaws: tuple[float, ...], margin: float
) -> np.ndarray:
    """(N,) whether the robot box at positions (N, 3), grown by margin [m], is blocked at some
    yaw of ``yaws`` [rad] (``robot_blocked``)."""
    out = np.zeros(len(positions), dtype=bool)
    for yaw in yaws:
        out |= robot_blocked(scene, positions, yaw, margin)
    return out


def interval_middle(point: np.ndarray, axes: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """The middle (3,) [m] of the free interval ``free_interval_across`` returned at ``point``:
    the point moved along each axis by half the difference of its two ends."""
    return point + 0.5 * ((ends[:, 0] - ends[:, 1])[:, None] * axes).sum(axis=0)


def _closed(ends: np.ndarray, reach_m: float) -> bool:
    """Both axes' intervals end on an obstacle on both sides within reach_m (a passage)."""
    return bool(np.all(ends > 0.0) and np.all(ends < reach_m - 1e-9))


def free_interval_across(
    scene: Scene, point: np.ndarray, tangent: np.ndarray, yaws: tuple[float, ...],
    reach_m: float = 0.4, step_m: float = 0.0025, resolution_m: float | None = None,
    spin_rad: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The robot box's free interval across a path at ``point`` (3,) [m] with unit ``tangent``:
    (axes (2, 3), ends (2, 2) [m]), for each of the two perpendicular axes
    (``_perpendicular_axes``) how far the body origin moves along +axis and -axis, every step_m,
    before ``robot_blocked`` at some yaw of ``yaws`` [rad] (reach_m when nothing blocks it within
    reach_m; 0 when the first step is blocked). The interval of the second axis is taken from
    the first axis's middle, as the guide centring moves the point there. resolution_m: each
    blocked end is then bisected between its last free step and the first blocked one down to
    this [m] (the steps alone read up to step_m short). spin_rad: both axes turned about the
    tangent by this [rad] (an opening turned about the path's axis, a hole turned 45 deg in a
    slab, reads sqrt(2) x its room along axes that are not square to it)."""
    steps = np.arange(1, int(reach_m / step_m) + 1) * step_m
    blocked = lambda positions: _blocked_at_any_yaw(scene, positions, yaws, 0.0)  # noqa: E731
    point = np.asarray(point, float).copy()
    first, second = _perpendicular_axes(np.asarray(tangent, float))
    c, s_ = math.cos(spin_rad), math.sin(spin_rad)
    axes = np.stack([c * first + s_ * second, c * second - s_ * first])
    ends = np.zeros((2, 2))
    for k, axis in enumerate(axes):
        for j, sign in enumerate((1.0, -1.0)):
            hit = np.flatnonzero(blocked(point + sign * steps[:, None] * axis))
            ends[k, j] = (steps[hit[0] - 1] if len(hit) and hit[0] > 0 else
                          (0.0 if len(hit) else steps[-1]))  # fmt: skip
            if resolution_m is not None and len(hit):
                free, stop = ends[k, j], steps[hit[0]]
                while stop - free > resolution_m:
                    middle = 0.5 * (free + stop)
                    if blocked((point + sign * middle * axis)[None])[0]:
                        stop = middle
                    else:
                        free = middle
                ends[k, j] = free
        point = point + 0.5 * (ends[k, 0] - ends[k, 1]) * axis
    return axes, ends


#: How often ``_centre`` drops the shifts beside a blocked stretch and checks again.
CENTRE_REPAIR_ROUNDS = 4


def _centre(
    scene: Scene, points: np.ndarray, tangents: np.ndarray, grid: FreeSpaceGrid,
    narrow_m: float = 0.3, reach_m: float = 0.4, step_m: float = 0.0025,
) -> np.ndarray | None:
    """Points where the grid clearance is below narrow_m moved, across the tangent, to the middle
    of the robot box's free interval on either perpendicular axis (``robot_blocked`` at every
    grid yaw, every step_m up to reach_m; an interval open on one side ends at reach_m), the
    shifts blended along the path. The result is checked every 2 step_m with a step_m margin
    (so the points between checks are covered too); where it is not free, the shifts of the
    points beside the blocked stretch whose interval is open on one side are dropped, or where
    there are none those of all points beside it, and the rest kept (the latter up to
    CENTRE_REPAIR_ROUNDS times: an entrance point moved into a wall corner used to cost every
    opening of the path its centring). None when nothing moved or no free result was found."""
    narrow = grid.clearance_at(points) < narrow_m
    narrow[[0, -1]] = False
    if not np.any(narrow):
        return None

    blocked = lambda positions, margin: _blocked_at_any_yaw(  # noqa: E731
        scene, positions, grid.yaws, margin)
    shift = np.zeros_like(points)
    one_sided = np.zeros(len(points), dtype=bool)
    for i in np.flatnonzero(narrow):
        if blocked(points[i][None], 0.0)[0]:
            continue
        axes, ends = free_interval_across(scene, points[i], tangents[i], grid.yaws, reach_m,
                                          step_m)  # fmt: skip
        shift[i] = 0.5 * ((ends[:, 0] - ends[:, 1])[:, None] * axes).sum(axis=0)
        # an interval open on one side within reach_m: its "middle" may be no middle (a hole's
        # entrance, where the path is tilted to the hole's axis)
        one_sided[i] = bool(np.any((ends >= reach_m - 1e-9).sum(axis=1) == 1))
    kernel = np.ones(5) / 5.0
    keep = np.ones(len(points), dtype=bool)
    rounds = 0
    while rounds < CENTRE_REPAIR_ROUNDS:
        kept = np.where(keep[:, None], shift, 0.0)
        if not np.any(kept):
            return None
        smooth = np.stack([np.convolve(kept[:, d], kernel, mode="same") for d in range(3)], 1)
        inside = narrow & keep
        smooth[inside] = kept[inside]  # the full shift inside the passage, blended at its ends
        smooth[[0, -1]] = 0.0  # the path still starts at the start and ends at the goal
        centred = points + smooth
        dense, dense_arc = _resample(centred, 2.0 * step_m)
        near_end = (np.linalg.norm(dense - points[0], axis=1) <= grid.resolution_m) | (
            np.linalg.norm(dense - points[-1], axis=1) <= grid.resolution_m
        )
        bad = blocked(dense, step_m) & ~near_end
        if not np.any(bad):
            return centred
        # drop the shifts of the points around the blocked stretch (the blend reaches 2 points):
        # first only those of one-sided intervals there (a rotated hole's entrance point moved
        # 10 cm aside had cost the whole hole its centring), then all
        worst = np.unique(np.searchsorted(_arc_lengths(centred), dense_arc[bad]))
        around = np.zeros(len(points), dtype=bool)
        for j in worst:
            around[max(0, j - 3) : j + 3] = True
        weak = around & keep & one_sided & np.any(shift != 0.0, axis=1)
        if np.any(weak):
            keep &= ~weak
        else:
            keep &= ~around
            rounds += 1
    return None


#: Passage alignment (``_align_passages``): a passage's middle third must lie within this of a
#: straight line [m] to be aligned, and the aligned line runs this much [m] beyond the robot
#: box's reach along the passage's axis at both ends.
ALIGN_STRAIGHT_M = 0.005
ALIGN_MARGIN_M = 0.05
#: ... and for a steep passage (its axis within 45 deg of the vertical: a hole in a slab) the
#: line runs this much beyond the reach: a quadrotor turns by tilting, a hole with little room
#: asks for no tilt inside it, and the box's reach along z is only its half height (a 0.60 m
#: hole with 5 cm per side timed out with 0.05 m and planned at once with 0.3 m).
ALIGN_STEEP_MARGIN_M = 0.3
STEEP_AXIS_COS = math.cos(math.radians(45.0))
#: ... and where that line makes the path blocked (a beam over the hatch), the margins tried
#: after it, down to the level openings' [m].
ALIGN_STEEP_FALLBACK_M = (ALIGN_STEEP_MARGIN_M, 0.2, 0.1, ALIGN_MARGIN_M)
#: The ends of the free intervals that centre a passage's line are bisected to this [m] (the
#: 2.5 mm steps alone, over probes 1 cm apart in a thin wall, tilt the line by up to 0.1 rad).
ALIGN_RESOLUTION_M = 1e-4


def _align_passages(
    scene: Scene, points: np.ndarray, tangents: np.ndarray, grid: FreeSpaceGrid,
    narrow_m: float = 0.15, reach_m: float = 0.4, step_m: float = 0.0025,
    probe_step_m: float = 0.01, point_yaws: np.ndarray | None = None,
    narrow: np.ndarray | None = None,
) -> np.ndarray | None:
    """The path with every straight passage entered and left along its own axis, or None
    when no passage was aligned. ``point_yaws`` (K,) [rad]: the robot box is at that yaw at
    each point (a passage at its middle point's) instead of at every grid yaw; ``narrow``
    (K,) bool: the points that may belong to a passage instead of those whose grid clearance
    is below narrow_m.

    A passage is a run of points where the robot box is held on both sides across the path on
    both perpendicular axes (``free_interval_across`` every probe_step_m: all four ends within
    reach_m; only where the grid clearance is below narrow_m). Its axis is the principal
    direction of the middle third of the run (those points inside the opening; near its ends
    the box is only partly in it and the axes across a skewed tangent read skewed intervals),
    its centre the middle of the free interval across that axis. Where the middle third is
    straight (ALIGN_STRAIGHT_M), the points from the run's start less the robot box's reach
    along the axis (at the grid's yaws, plus ALIGN_MARGIN_M, ALIGN_STEEP_MARGIN_M for a steep
    axis, or the next of ALIGN_STEEP_FALLBACK_M where that line is blocked) to its end plus as
    much are
    replaced by that line, joined straight to the path before and after it over as much again:
    the robot is aligned before any part of it enters (a diagonal approach had left the
    entrance of a 6 cm opening 1.2-3.3 cm off its middle). Two passages closer than their
    extensions share the distance between them along their axes (walls 0.8 m apart face to
    face), so the path never turns back; near the start or the goal a line stops a sample short
    of it. Not aligned: curved passages (a bent corridor), a passage whose interval across its
    axis is open, and a line that makes the path blocked (checked every 2 step_m with a step_m
    margin, the start and goal voxels excepted); the other passages are kept."""
    narrow = (grid.clearance_at(points) < narrow_m if narrow is None
              else np.asarray(narrow, bool).copy())  # fmt: skip
    narrow[[0, -1]] = False
    if not np.any(narrow):
        return None
    yaws_at = (lambda i: grid.yaws) if point_yaws is None else (
        lambda i: (float(point_yaws[i]),))  # fmt: skip
    held = np.zeros(len(points), dtype=bool)
    for i in np.flatnonzero(narrow):
        _, ends = free_interval_across(scene, points[i], tangents[i], yaws_at(i), reach_m,
                                       probe_step_m)
        held[i] = _closed(ends, reach_m)
    half = np.asarray(scene.robot.half_extents, float)
    offset = np.asarray(scene.robot.center, float)
    arc = _arc_lengths(points)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], held.astype(int), [0]])))
    passages = []  # [centre, axis, t of the run's first point, t of its last, reach, run]
    for first, stop in zip(edges[0::2], edges[1::2], strict=True):
        run = np.arange(first, stop)
        middle = run[len(run) // 3 : len(run) - len(run) // 3]
        if len(middle) < 2:
            continue
        yaws = yaws_at(int(middle[len(middle) // 2]))
        centre = points[middle].mean(axis=0)
        offsets = points[middle] - centre
        axis = np.linalg.svd(offsets, full_matrices=False)[2][0]
        axis = axis if axis @ (points[middle[-1]] - points[middle[0]]) > 0 else -axis
        off_line = offsets - (offsets @ axis)[:, None] * axis
        if np.max(np.linalg.norm(off_line, axis=1)) > ALIGN_STRAIGHT_M:
            continue
        # the centred points were centred across their own tangents: centre across the axis
        axes, ends = free_interval_across(scene, centre, axis, yaws, reach_m, step_m,
                                          resolution_m=ALIGN_RESOLUTION_M)
        if not _closed(ends, reach_m):
            continue
        centre = interval_middle(centre, axes, ends)
        # and the axis through two points centred the same way at both ends of the middle third
        # (the principal direction of the centred points keeps their skew: up to 7 mm off the
        # middle of a 6 cm opening in a 0.1 m wall), three times: the intervals across a
        # tilted axis are measured tilted, so each round takes out most of the tilt left
        for _ in range(3):
            ends_points = []
            for span in max(float(np.ptp(offsets @ axis)) / 2.0, 0.01) * 0.5 ** np.arange(4):
                ends_points = []  # both probes inside the passage (a thin wall: a shorter span)
                for sign in (-1.0, 1.0):
                    probe = centre + sign * span * axis
                    axes_k, ends_k = free_interval_across(scene, probe, axis, yaws,
                                                          reach_m, step_m,
                                                          resolution_m=ALIGN_RESOLUTION_M)
                    if _closed(ends_k, reach_m):
                        ends_points.append(interval_middle(probe, axes_k, ends_k))
                if len(ends_points) == 2:
                    break
            if len(ends_points) < 2:
                break
            axis = (ends_points[1] - ends_points[0]) / np.linalg.norm(
                ends_points[1] - ends_points[0])
            centre = 0.5 * (ends_points[0] + ends_points[1])
        # how far the robot box reaches along the axis from its body origin, at every grid yaw
        box_reach = max(
            float(np.abs(axis @ rotation_z(yaw)) @ half + abs(axis @ rotation_z(yaw) @ offset))
            for yaw in yaws)
        steep = abs(float(axis[2])) >= STEEP_AXIS_COS
        t_first = float((points[run[0]] - centre) @ axis)
        t_last = float((points[run[-1]] - centre) @ axis)
        passages.append([centre, axis, t_first, t_last, box_reach, run, steep])
    if not passages:
        return None

    def passage_lines(steep_margin: float) -> list:
        """(arc before which the path is kept, arc after which it is kept, line points) or
        None per passage, steep ones extended by ``steep_margin`` [m]."""
        # extensions before (lo) and after (hi) each run, shared with a neighbour closer than
        # both
        lo = [p[4] + (steep_margin if p[6] else ALIGN_MARGIN_M) for p in passages]
        hi = list(lo)
        for k in range(len(passages) - 1):
            (c_a, a_a, _, t_a, *_), (c_b, a_b, t_b, *_) = passages[k], passages[k + 1]
            end_a, start_b = c_a + t_a * a_a, c_b + t_b * a_b
            gap = max(0.0, min(float((start_b - end_a) @ a_a), float((start_b - end_a) @ a_b)))
            if hi[k] + lo[k + 1] > gap:
                hi[k] = lo[k + 1] = min(hi[k], lo[k + 1], 0.5 * gap)
        out = []
        for k, (centre, axis, t_first, t_last, _, run, _) in enumerate(passages):
            t_lo = max(t_first - lo[k], float((points[0] - centre) @ axis) + GUIDE_SPACING_M)
            t_hi = min(t_last + hi[k], float((points[-1] - centre) @ axis) - GUIDE_SPACING_M)
            if t_hi <= t_lo:
                out.append(None)
                continue
            count = max(int(math.ceil((t_hi - t_lo) / GUIDE_SPACING_M)), 1)
            line = centre + np.linspace(t_lo, t_hi, count + 1)[:, None] * axis
            out.append((arc[run[0]] - 2.0 * lo[k], arc[run[-1]] + 2.0 * hi[k], line))
        return out

    # a steep passage's long line that makes the path blocked falls back to shorter ones
    variants = [passage_lines(m) for m in ALIGN_STEEP_FALLBACK_M]
    fallback = {}
    for k, passage in enumerate(passages):
        chain = [v[k] for v in variants if v[k] is not None] if passage[6] else []
        fallback.update({id(a): b for a, b in zip(chain[:-1], chain[1:], strict=True)})
    lines = [line for line in variants[0] if line is not None]

    def joined(active: list) -> np.ndarray:
        inner = (arc > 0.0) & (arc < arc[-1])
        pieces, last = [points[:1]], 0.0
        for keep_before, keep_after, line in active:
            pieces += [points[inner & (arc > last) & (arc < keep_before)], line]
            last = keep_after
        return np.concatenate(pieces + [points[inner & (arc > last)], points[-1:]])

    active = list(lines)
    while active:
        path = joined(active)
        dense, _ = _resample(path, 2.0 * step_m)
        near_end = (np.linalg.norm(dense - points[0], axis=1) <= grid.resolution_m) | (
            np.linalg.norm(dense - points[-1], axis=1) <= grid.resolution_m)
        if point_yaws is None:
            bad = _blocked_at_any_yaw(scene, dense, grid.yaws, step_m)
        else:  # each dense point at the yaw of the original point nearest to it (in blocks)
            nearest = np.concatenate([
                np.argmin(np.linalg.norm(block[:, None] - points[None], axis=2), axis=1)
                for block in np.array_split(dense, max(1, len(dense) // 256))])  # fmt: skip
            bad = np.zeros(len(dense), dtype=bool)
            for yaw in np.unique(point_yaws[nearest]):
                at = point_yaws[nearest] == yaw
                bad[at] = robot_blocked(scene, dense[at], float(yaw), step_m)
        bad &= ~near_end
        if not np.any(bad):
            return path
        # drop the line nearest the first blocked point (its arc along the original path), or
        # shorten it if it is a steep passage's long one
        where = np.linalg.norm(points - dense[bad][0], axis=1).argmin()
        middles = [0.5 * (entry[0] + entry[1]) for entry in active]
        nearest = int(np.argmin(np.abs(np.asarray(middles) - arc[where])))
        short = fallback.pop(id(active[nearest]), None)
        if short is not None:
            active[nearest] = short
        else:
            active.pop(nearest)
    return None


def align_guide_passages(
    scene: Scene, guide: GuidePath, point_yaws: np.ndarray, narrow: np.ndarray
) -> GuidePath | None:
    """``guide`` with its straight passages entered and left along their axes for the robot
    box at ``point_yaws`` (K,) [rad], one per guide point (``_align_passages``, the passages
    sought among the ``narrow`` (K,) points), resampled, with the clearance of its grid; None
    when no passage was aligned. For a guide whose yaw changes along it (``free`` mode's yaw
    per passage)."""
    aligned = _align_passages(scene, guide.points, guide.tangents, guide.grid,
                              point_yaws=np.asarray(point_yaws, float), narrow=narrow)
    if aligned is None:
        return None
    points, arc = _resample(aligned, GUIDE_SPACING_M)
    return dataclasses.replace(
        guide, points=points, arc_length_m=arc,
        tangents=_tangents(points, arc, TANGENT_HALF_WINDOW_M),
        clearance_m=guide.grid.clearance_at(points),
    )


def _arc_lengths(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (K,) [m] of a polyline (K, 3), 0 at the first point."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _clearance_field(grid: FreeSpaceGrid, positions: np.ndarray) -> np.ndarray:
    """The grid clearance (N,) [m] at positions (N, 3), trilinear between voxel centres (0 in
    blocked voxels, so a point between a free and a blocked centre gets a small value): the
    smooth version of ``FreeSpaceGrid.clearance_at`` that ``_widen_arcs`` keeps above a floor."""
    h = grid.resolution_m
    u = (np.asarray(positions, float).reshape(-1, 3) - grid.origin) / h - 0.5
    shape = np.array(grid.shape)
    low = np.clip(np.floor(u).astype(np.int64), 0, np.maximum(shape - 2, 0))
    t = np.clip(u - low, 0.0, 1.0)
    high = np.minimum(low + 1, shape - 1)
    c = grid.clearance_m
    out = np.zeros(len(u))
    for corner in range(8):
        bits = [(corner >> d) & 1 for d in range(3)]
        index = [high[:, d] if bits[d] else low[:, d] for d in range(3)]
        weight = np.prod([t[:, d] if bits[d] else 1.0 - t[:, d] for d in range(3)], axis=0)
        out += weight * c[index[0], index[1], index[2]]
    return out


#: Arc widening (``guide_path(widen_arcs=True)``): the smoothing length [m] of the penalised
#: second differences, the clearance floor [m] (a point keeps min(its clearance before,
#: this)), the reweighting rounds and the factor by which a point's anchor weight grows when
#: it falls below its floor.
ARC_LENGTH_SCALE_M = 0.5
ARC_CLEARANCE_FLOOR_M = 0.12
ARC_ROUNDS = 40
ARC_WEIGHT_GROWTH = 4.0
#: A point whose clearance is below this [m] (inside an opening, already centred) is held where
#: it is along every world axis on which the robot box is blocked within this distance on both
#: sides: bending such points off the middle left 3 cm of 6 on one side in three 6-7 cm
#: openings in series, where R-SARRT then timed out on every seed (it solved them in 0.2-0.3 s
#: held). Along a wide axis (the width of a low, wide slot) the point still moves.
ARC_PIN_CLEARANCE_M = 0.1


def _narrow_axes(
    scene: Scene, grid: FreeSpaceGrid, points: np.ndarray, candidates: np.ndarray,
    half_width_m: float, step_m: float = 0.0025,
) -> np.ndarray:
    """bool (K, 3): for the candidate points, the world axes along which the robot box (at
    every grid yaw) is blocked within half_width_m [m] on both sides (probed every step_m)."""
    steps = np.arange(1, int(round(half_width_m / step_m)) + 1) * step_m
    narrow = np.zeros((len(points), 3), dtype=bool)
    for i in np.flatnonzero(candidates):
        for d in range(3):
            sides = 0
            for sign in (1.0, -1.0):
                probe = points[i] + sign * steps[:, None] * np.eye(3)[d]
                sides += any(bool(np.any(robot_blocked(scene, probe, yaw))) for yaw in grid.yaws)
            narrow[i, d] = sides == 2
    return narrow


@njit(cache=True)
def _solve_pentadiagonal(d0, d1, d2, rhs):
    """x with A x = rhs (K, M) for the symmetric positive definite pentadiagonal A of diagonal
    d0 (K,), first and second off-diagonals d1 (K-1,), d2 (K-2,): banded Cholesky, O(K)."""
    k = len(d0)
    l0 = np.zeros(k)
    l1 = np.zeros(k)  # l1[i] = L[i, i-1]
    l2 = np.zeros(k)  # l2[i] = L[i, i-2]
    for i in range(k):
        if i >= 2:
            l2[i] = d2[i - 2] / l0[i - 2]
        if i >= 1:
            l1[i] = (d1[i - 1] - l2[i] * l1[i - 1]) / l0[i - 1]
        l0[i] = math.sqrt(d0[i] - l1[i] ** 2 - l2[i] ** 2)
    x = rhs.copy()
    for i in range(k):  # L y = rhs
        for m in range(x.shape[1]):
            value = x[i, m]
            if i >= 1:
                value -= l1[i] * x[i - 1, m]
            if i >= 2:
                value -= l2[i] * x[i - 2, m]
            x[i, m] = value / l0[i]
    for i in range(k - 1, -1, -1):  # L^T x = y
        for m in range(x.shape[1]):
            value = x[i, m]
            if i + 1 < k:
                value -= l1[i + 1] * x[i + 1, m]
            if i + 2 < k:
                value -= l2[i + 2] * x[i + 2, m]
            x[i, m] = value / l0[i]
    return x


def _widen_arcs(
    scene: Scene, points: np.ndarray, grid: FreeSpaceGrid, spacing_m: float,
    length_scale_m: float | None = None, floor_m: float | None = None,
    rounds: int | None = None,
) -> np.ndarray | None:
    """The guide's points (K, 3), every ``spacing_m``, bent onto wider arcs inside the free space:
    the points p minimising sum_i w_i |p_i - a_i|^2 + lam sum_i |p_(i-1) - 2 p_i + p_(i+1)|^2
    (a smoothing spline; a the points given, lam = (length_scale_m / spacing_m)^4 so that
    bends shorter than about the length scale are spread out over it, the ends held), then every
    point whose clearance (``_clearance_field``) fell below min(its clearance before, floor_m)
    gets a larger weight (ARC_WEIGHT_GROWTH) and the system is solved again, up to ``rounds``
    times. Where there is room a turn thus takes a wider arc through the free space (the turn's
    curvature falls and the guide's speed profile rises); the points of a narrow opening,
    already centred, are held along its narrow axes (ARC_PIN_CLEARANCE_M): each world axis is
    solved with its own weights. None when
    nothing moved by a millimetre or the result, checked every h / 4, leaves the free voxels or
    stays below a floor."""
    length_scale_m = ARC_LENGTH_SCALE_M if length_scale_m is None else length_scale_m
    floor_m = ARC_CLEARANCE_FLOOR_M if floor_m is None else floor_m
    rounds = ARC_ROUNDS if rounds is None else rounds
    k = len(points)
    if k < 5:
        return None
    clearance = _clearance_field(grid, points)
    floor = np.minimum(clearance, floor_m) - 1e-9
    lam = (length_scale_m / spacing_m) ** 4
    # the bands of lam D^T D, D the (K-2, K) second-difference matrix (rows 1, -2, 1)
    diagonal = np.full(k, 6.0)
    diagonal[[0, -1]], diagonal[[1, -2]] = 1.0, 5.0
    first = np.full(k - 1, -4.0)
    first[[0, -1]] = -2.0
    second = np.ones(k - 2)
    points = np.ascontiguousarray(points, dtype=float)
    weight = np.ones((k, 3))
    weight[[0, -1]] = 1e9  # the guide starts at the start and ends at the goal
    pinned = _narrow_axes(scene, grid, points, clearance < ARC_PIN_CLEARANCE_M,
                          ARC_PIN_CLEARANCE_M)  # fmt: skip
    weight[pinned] = 1e9  # and keeps to the middle of openings across their narrow axes
    bent = points
    for _ in range(rounds):
        bent = np.stack(
            [
                _solve_pentadiagonal(
                    lam * diagonal + weight[:, d], lam * first, lam * second,
                    (weight[:, d] * points[:, d])[:, None],
                )[:, 0]
                for d in range(3)
            ],
            axis=1,
        )  # fmt: skip
        low = _clearance_field(grid, bent) < floor
        if not np.any(low):
            break
        weight[low] *= ARC_WEIGHT_GROWTH
    else:
        return None
    if float(np.max(np.linalg.norm(bent - points, axis=1))) < 1e-3:
        return None
    dense, _ = _resample(bent, grid.resolution_m / 4.0)
    near_end = (np.linalg.norm(dense - points[0], axis=1) <= grid.resolution_m) | (
        np.linalg.norm(dense - points[-1], axis=1) <= grid.resolution_m
    )
    return bent if bool(np.all(grid.is_free(dense) | near_end)) else None


def _tangents(points: np.ndarray, arc: np.ndarray, half_window: float) -> np.ndarray:
    ahead = np.stack(
        [np.interp(np.minimum(arc + half_window, arc[-1]), arc, points[:, d]) for d in range(3)], 1
    )
    behind = np.stack(
        [np.interp(np.maximum(arc - half_window, 0.0), arc, points[:, d]) for d in range(3)], 1
    )
    tangent = ahead - behind
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    fallback = points[-1] - points[0]
    fallback = fallback / max(np.linalg.norm(fallback), 1e-12)
    return np.where(norm > 1e-12, tangent / np.maximum(norm, 1e-12), fallback)


def _resolutions(scene: Scene, resolution_m: float, fallback: bool) -> list[float]:
    """The grid resolutions [m] guide_path tries in order: a coarser one first for a workspace
    of more than MAX_FIRST_VOXELS voxels, ``resolution_m`` (there no finer than gives
    MAX_GRID_VOXELS voxels), and with ``fallback`` the finer FALLBACK_RESOLUTION_M where its
    grid stays within MAX_FALLBACK_VOXELS."""
    resolutions = [float(resolution_m)]
    volume = float(np.prod(scene.workspace_max - scene.workspace_min))
    if volume / resolution_m**3 > MAX_FIRST_VOXELS:
        resolutions = [(volume / MAX_FIRST_VOXELS) ** (1.0 / 3.0),
                       max(float(resolution_m), (volume / MAX_GRID_VOXELS) ** (1.0 / 3.0))]
    if fallback and FALLBACK_RESOLUTION_M < resolution_m:
        if volume / FALLBACK_RESOLUTION_M**3 <= MAX_FALLBACK_VOXELS:
            resolutions.append(FALLBACK_RESOLUTION_M)
    return resolutions


#: ``passes_nowhere``: the grid resolutions it may use [m], finest first (the first with a
#: non-empty inner cube and at most MAX_FALLBACK_VOXELS voxels).
PASSES_NOWHERE_RESOLUTIONS_M = (0.02, 0.04, 0.08)


def passes_nowhere(
    scene: Scene, start: np.ndarray, goal: np.ndarray, radius_m: float
) -> bool:
    """True only when it is proven that no ball of radius ``radius_m`` [m] moves continuously
    from centre ``start`` to centre ``goal`` (3,) [m] inside the workspace touching no
    obstacle; False when that is not proven. With a ball that lies inside the robot box at
    every attitude (``sampling.proven_closed``), no path exists for the box either.

    The grid (``free_space_grid``, resolution h) is built for the cube of half side
    s = radius / sqrt(3) - 2.5 h grown by h / 2: a point p of a path lies within h / 2 per axis
    of its nearest voxel's centre (within 1.5 h in a last, partial layer of voxels at the
    workspace's upper faces), so that grown cube lies inside the cube of half side s + 2 h
    about p, which lies inside the ball about p at least h sqrt(3) / 2 from its surface (room
    for the grid's one conservative shape: a cylinder that is not upright is tested as its
    circumscribed prism, larger by r (1 / cos(pi / CYLINDER_PRISM_SIDES) - 1), which must not
    exceed it). Along a free path every point's nearest voxel is then free, and consecutive
    points' nearest voxels are 26-neighbours: if the grid connects the start's nearest voxel to
    the goal's by no 26-neighbour chain, no path exists. Not proven (False): the grid connects
    them, s <= 0 at every resolution, the grid would have more than MAX_FALLBACK_VOXELS voxels,
    a prism is larger than that room, or the start's or goal's nearest voxel is blocked (then
    the start or goal itself is not free, which other checks report)."""
    extent = np.asarray(scene.workspace_max, float) - np.asarray(scene.workspace_min, float)
    prism_excess = max((obstacle.radius * (1.0 / math.cos(math.pi / CYLINDER_PRISM_SIDES) - 1.0)
                        for obstacle in scene.obstacles
                        if isinstance(obstacle, Cylinder) and not _is_upright(obstacle)),
                       default=0.0)  # fmt: skip
    for h in PASSES_NOWHERE_RESOLUTIONS_M:
        side = float(radius_m) / math.sqrt(3.0) - 2.5 * h
        if (side > 0.0 and float(np.prod(np.ceil(extent / h))) <= MAX_FALLBACK_VOXELS
                and prism_excess <= 0.5 * math.sqrt(3.0) * h):
            break
    else:
        return False
    cube = dataclasses.replace(scene.robot, half_extents=np.full(3, side), center=np.zeros(3))
    grid = free_space_grid(dataclasses.replace(scene, robot=cube), (0.0,), h)
    ends = grid.nearest_index(np.stack([np.asarray(start, float)[:3],
                                        np.asarray(goal, float)[:3]]))  # fmt: skip
    if not (grid.free[tuple(ends[0])] and grid.free[tuple(ends[1])]):
        return False
    ny, nz = grid.shape[1], grid.shape[2]
    first, last = ((int(i) * ny + int(j)) * nz + int(k) for i, j, k in ends)
    return not _connected(grid.free, first, last, _NEIGHBOURS)


def guide_connects(
    scene: Scene,
    start: np.ndarray,
    goal: np.ndarray,
    yaws: tuple[float, ...] = (0.0,),
    resolution_m: float = GUIDE_RESOLUTION_M,
) -> bool:
    """Whether ``guide_path`` would find a path: its free-space grids (the same resolutions)
    connect the start and goal voxels (flood fill only, no search or smoothing)."""
    start = np.asarray(start, float)[:3]
    goal = np.asarray(goal, float)[:3]
    for h in _resolutions(scene, resolution_m, True):
        grid = free_space_grid(scene, yaws, h)
        first, last = _nearest_free_voxel(grid, start), _nearest_free_voxel(grid, goal)
        if first >= 0 and last >= 0 and _connected(grid.free, first, last, _NEIGHBOURS):
            return True
    return False


def guide_path(
    scene: Scene,
    start: np.ndarray,
    goal: np.ndarray,
    yaws: tuple[float, ...] = (0.0,),
    resolution_m: float = GUIDE_RESOLUTION_M,
    clearance_weight: float = 4.0,
    clearance_ref_m: float = 0.4,
    spacing_m: float = GUIDE_SPACING_M,
    fallback: bool = True,
    centre: bool = True,
    widen_arcs: bool = False,
) -> GuidePath | None:
    """The guide path from the start to the goal position (3,) [m] for the robot box at the
    given yaws (module docstring), or None when the free-space grid connects them at neither
    ``resolution_m`` nor, if ``fallback``, the finer FALLBACK_RESOLUTION_M (a workspace of
    more than MAX_FIRST_VOXELS voxels is searched on a coarser grid of that many first, and at
    ``resolution_m``, or the finest resolution with MAX_GRID_VOXELS voxels, too when that finds
    none or a path longer than COARSE_DETOUR_FACTOR x the start-goal distance).
    ``centre``: move the points of narrow parts to the middle of the free interval (module
    docstring).
    ``widen_arcs``: then bend the path onto wider arcs where the free space has room
    (``_widen_arcs``; the path as before where the result would not be free)."""
    started = time.perf_counter()
    start = np.asarray(start, float)[:3]
    goal = np.asarray(goal, float)[:3]
    resolutions = _resolutions(scene, resolution_m, fallback)
    coarse = len(resolutions) > 1 and resolutions[0] > resolution_m
    found = None  # (grid, voxel centres) of the path kept
    for h in resolutions:
        grid = free_space_grid(scene, yaws, h)
        first = _nearest_free_voxel(grid, start)
        last = _nearest_free_voxel(grid, goal)
        if first < 0 or last < 0:
            continue
        if not _connected(grid.free, first, last, _NEIGHBOURS):
            continue
        weight = 1.0 + clearance_weight * np.maximum(0.0, 1.0 - grid.clearance_m / clearance_ref_m)
        flat = _banded_search(grid.free, weight, first, last, h)
        if len(flat) == 0:
            continue
        ny, nz = grid.shape[1], grid.shape[2]
        index = np.stack([flat // (ny * nz), (flat // nz) % ny, flat % nz], axis=1)
        found = (grid, grid.centres(index))
        if coarse and h == resolutions[0]:
            length = float(np.sum(np.linalg.norm(np.diff(found[1], axis=0), axis=1)))
            if length > COARSE_DETOUR_FACTOR * float(np.linalg.norm(goal - start)):
                continue  # perhaps a detour: the requested resolution decides (kept if none)
        break
    if found is not None:
        grid, voxels = found
        points = np.concatenate([start[None], voxels, goal[None]])
        smooth = _smooth(points, grid)
        smoothed = smooth is not None
        points = smooth if smoothed else points
        resampled, arc = _resample(points, spacing_m)
        tangents = _tangents(resampled, arc, TANGENT_HALF_WINDOW_M)
        centred = _centre(scene, resampled, tangents, grid) if centre else None
        if centred is not None:
            resampled, arc = _resample(centred, spacing_m)
            tangents = _tangents(resampled, arc, TANGENT_HALF_WINDOW_M)
        aligned = _align_passages(scene, resampled, tangents, grid) if centre else None
        if aligned is not None:
            resampled, arc = _resample(aligned, spacing_m)
            tangents = _tangents(resampled, arc, TANGENT_HALF_WINDOW_M)
        widened = _widen_arcs(scene, resampled, grid, spacing_m) if widen_arcs else None
        if widened is not None:
            resampled, arc = _resample(widened, spacing_m)
            tangents = _tangents(resampled, arc, TANGENT_HALF_WINDOW_M)
        return GuidePath(
            points=resampled,
            arc_length_m=arc,
            tangents=tangents,
            clearance_m=grid.clearance_at(resampled),
            grid=grid,
            smoothed=smoothed,
            search_time_s=time.perf_counter() - started,
        )
    return None
