"""Collision checking of the robot's body box against a scene, nominal and grown by tube radii.

Two backends give the same answers (tests compare them on 10,000 random poses):

* ``"jax"``: pure, vectorised JAX separating-axis tests, callable inside another jitted function
  (``CollisionChecker.jax_collision_free``). Box-box: the 15 SAT axes (exact up to a 1e-12 m
  slack). Box-sphere: closest point of the box (exact). Box-triangle (meshes): the 13 SAT axes
  (exact). Box-cylinder (``cylinders_hit``): exact for the cylinder grown by
  ``CYLINDER_SLACK_M`` = 1e-9 m radially and axially (so a collision may be reported at a true
  gap of at most sqrt(2) * 1e-9 m, at the rim; never free when they touch): the axis segment
  clipped by the box, the 3 silhouette box edges that face the axis (clipped to the slab between
  the cap planes, radial distance minimised) and the cuts of the 3 box faces that face each cap
  centre by the cap plane (see ``cylinders_hit``). It costs about as much as box-box (measured in
  benchmarks/collision.py); the previous test, SAT against the circumscribed 64-gon prism
  (``cylinders_hit_prism``, conservative by ``radius * (1 / cos(pi / 64) - 1)``), is kept for
  that benchmark.
* ``"coal"``: the coal library (``coal.Box`` / ``Sphere`` / ``Cylinder`` / ``BVHModelOBBRSS`` with
  ``coal.collide``); ``clearance`` (signed distance) always uses coal.
  coal is ``LIBRARY_BACKEND``, the one collision library the project depends on: it has the
  signed distance the verdict's clearances need (python-fcl 0.7 has no penetration depth, and
  was measured at about the same speed per query, so it was dropped: issue 10).

Robust growth by the tube radii r = (r_x, r_y, r_z) of one sample (world frame, m): the body box
of half extents e is replaced by the body-aligned box of half extents ``e + |R|^T r``, which
encloses the Minkowski sum of the rotated body box and the world axis-aligned box of the radii
(exact when R is the identity or a signed permutation); an optional ``body_growth`` g (N, 3) [m]
of every check is then added in the body frame: ``e + |R|^T r + g``; see
``geometry.grown_half_extents``.

Workspace: a pose is inside when all 8 corners of the (grown) box are inside the workspace box,
i.e. ``c +- |R| e_grown`` lies within [workspace_min, workspace_max] (touching counts as inside).
Touching an obstacle counts as a collision in both backends (only exact zero-gap contact; the
tests keep a 1e-9 m band around contact out of the comparison).
Meshes: a mesh is a solid when it is closed (``geometry.mesh_is_closed``: after merging
vertices at identical positions, every edge is shared by exactly two faces that traverse it in
opposite directions; detected when the scene arrays are built), otherwise a triangle surface.
Every backend reports a box that touches a triangle; for a closed mesh it also reports a box
whose centre is inside (|generalised winding number| > 1/2: the sum of the triangles' signed
solid angles / 4 pi, Van Oosterom-Strackee), which covers a box wholly inside without touching a
triangle (a box that touches no triangle is wholly inside or wholly outside). A box inside an
open mesh is not a collision.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.scenes.geometry import (
    grown_half_extents,
    mesh_is_closed,
    solid_angles,
    winding_numbers,
)
from sensiplan.scenes.scene import Box, Cylinder, Mesh, Scene, Sphere

CYLINDER_PRISM_SIDES = 64  # sides of the prism of cylinders_hit_prism (and planners/guide.py)
CYLINDER_SLACK_M = 1e-9  # growth [m] of cylinders in the exact test (absorbs rounding)
BACKENDS = ("jax", "coal")
LIBRARY_BACKEND = "coal"


# ----------------------------------------------------------------------------- pure JAX tests
def _robot_world_boxes(positions, rotations, radii, half_extents, center_offset, body_growth=None):
    """World centres (N, 3) and grown body half extents (N, 3) of the robot box [m]."""
    centers = positions + jnp.einsum("nij,j->ni", rotations, center_offset)
    halves = grown_half_extents(half_extents, rotations, radii, body_growth)
    return centers, halves


def _separated_on_axes(axes, offset, robot_rot, robot_half, other_radius):
    """SAT along world axes (..., K, 3): offset (..., 3) = other centre - robot centre;
    other_radius (..., K) the other shape's support radius along each axis. True where some axis
    separates (any axis, not necessarily unit, is a sound test)."""
    robot_radius = jnp.sum(
        robot_half[..., None, :] * jnp.abs(jnp.einsum("...ki,...ij->...kj", axes, robot_rot)), -1
    )
    distance = jnp.abs(jnp.einsum("...ki,...i->...k", axes, offset))
    return jnp.any(distance > robot_radius + other_radius, axis=-1)


def _cross_axes(a, b):
    """All cross products a_i x b_j: a (..., I, 3), b (..., J, 3) -> (..., I*J, 3)."""
    cross = jnp.cross(a[..., :, None, :], b[..., None, :, :])
    return cross.reshape(*cross.shape[:-3], -1, 3)


def boxes_hit(centers, rots, halves, box_centers, box_rots, box_halves):
    """(N, B) bool: robot boxes (N) overlap obstacle boxes (B), touching = hit.

    The 15-axis separating-axis test in the robot box frame (Gottschalk et al., OBBTree):
    R = A^T B, t = A^T (c_b - c_a); face axes of A and B, then the 9 edge-edge axes A_i x B_j.
    ``|R| + 1e-12`` keeps near-parallel edge pairs from inventing a separation (conservative).
    """
    r = jnp.einsum("nki,bkj->nbij", rots, box_rots)  # (N, B, 3, 3), R_ij = A_i . B_j
    abs_r = jnp.abs(r) + 1e-12
    t = jnp.einsum("nki,nbk->nbi", rots, box_centers[None] - centers[:, None])  # (N, B, 3)
    a = jnp.broadcast_to(halves[:, None], t.shape)
    b = jnp.broadcast_to(box_halves[None], t.shape)
    sep_a = jnp.abs(t) > a + jnp.einsum("nbij,nbj->nbi", abs_r, b)
    sep_b = jnp.abs(jnp.einsum("nbi,nbij->nbj", t, r)) > jnp.einsum("nbi,nbij->nbj", a, abs_r) + b
    roll = lambda x, k, axis: jnp.roll(x, -k, axis=axis)
    ra = roll(a, 1, -1)[..., :, None] * roll(abs_r, 2, -2) + roll(a, 2, -1)[..., :, None] * roll(
        abs_r, 1, -2
    )
    rb = roll(b, 1, -1)[..., None, :] * roll(abs_r, 2, -1) + roll(b, 2, -1)[..., None, :] * roll(
        abs_r, 1, -1
    )
    dist = jnp.abs(
        roll(t, 2, -1)[..., :, None] * roll(r, 1, -2)
        - roll(t, 1, -1)[..., :, None] * roll(r, 2, -2)
    )
    sep_cross = jnp.any(dist > ra + rb, axis=(-1, -2))
    return ~(jnp.any(sep_a, -1) | jnp.any(sep_b, -1) | sep_cross)


def spheres_hit(centers, rots, halves, sphere_centers, sphere_radii):
    """(N, S) bool: exact box-sphere overlap via the box's closest point (touching = hit)."""
    local = jnp.einsum("nji,nsj->nsi", rots, sphere_centers[None] - centers[:, None])
    closest = jnp.clip(local, -halves[:, None], halves[:, None])
    gap2 = jnp.sum((local - closest) ** 2, -1)
    return gap2 <= sphere_radii[None] ** 2


def _prism_directions(sides: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit vertex directions and unit face normals (sides, 2) of a regular polygon."""
    theta = 2 * np.pi * np.arange(sides) / sides
    vertices = np.stack([np.cos(theta), np.sin(theta)], -1)
    normals = np.stack([np.cos(theta + np.pi / sides), np.sin(theta + np.pi / sides)], -1)
    return vertices, normals


def _interval(offset, slope, inv_slope, lo, hi):
    """The parameter interval {u : lo <= offset + u * slope <= hi} as (start, end), given
    inv_slope = 1 / slope where slope != 0; the whole line or nothing where slope == 0 (start > end
    means empty)."""
    flat = slope == 0
    u1, u2 = (lo - offset) * inv_slope, (hi - offset) * inv_slope
    inside = (offset >= lo) & (offset <= hi)
    start = jnp.where(flat, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(u1, u2))
    end = jnp.where(flat, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(u1, u2))
    return start, end


def _safe_inverse(x):
    """1 / x, and 1 where x == 0 (callers mask those)."""
    return 1.0 / jnp.where(x == 0, 1.0, x)


def cylinders_hit(
    centers,
    rots,
    halves,
    cyl_centers,
    cyl_rots,
    cyl_radii,
    cyl_half_lengths,
    slack: float = CYLINDER_SLACK_M,
):
    """(N, C) bool: exact overlap of robot boxes with solid cylinders (touching = hit).

    In the box frame (box [-e, e], cylinder centre t, unit axis a, radius rho, half length h),
    with Q = box ∩ slab {|a.(x - t)| <= h}: the box meets the cylinder iff the projection of Q
    along a comes within rho of the axis point, i.e. iff

    1. the axis segment t + s a, |s| <= h, meets the box (slab clipping), or
    2. an edge of Q is within rho of the axis line: outside a convex polygon the closest point is
       on an edge that faces the point, and the edges of the projection of Q are images of box
       edges clipped to the slab (2a) or of the cuts of box faces by the two cap planes (2b).

    Exact for the cylinder grown by ``slack`` [m] radially and axially (default 1e-9 m, which
    absorbs rounding), so never free when the true shapes touch. Written as elementwise
    operations on (N, C) arrays, 6 divisions per pair. Shapes: centres (N, 3), rotations
    (N, 3, 3), half extents (N, 3); cylinders (C, 3), (C, 3, 3) (axis = third column), radii (C,),
    half lengths (C,) [m].
    """
    offset = cyl_centers[None] - centers[:, None]  # (N, C, 3) world
    axis = cyl_rots[:, :, 2]  # (C, 3)
    # Box-frame components t_i = sum_j R_ji offset_j, a_i likewise, each (N, C).
    t = [sum(rots[:, j, i, None] * offset[..., j] for j in range(3)) for i in range(3)]
    a = [sum(rots[:, j, i, None] * axis[None, :, j] for j in range(3)) for i in range(3)]
    e = [halves[:, None, i] for i in range(3)]  # (N, 1)
    h = (cyl_half_lengths + slack)[None, :]  # (1, C)
    rho2 = ((cyl_radii + slack) ** 2)[None, :]
    inv_a = [_safe_inverse(x) for x in a]
    # c2_k = a_i^2 + a_j^2 = 1 - a_k^2 (i = k + 1, j = k + 2 mod 3): |P u_k|^2, P the projection
    # perpendicular to a.
    c2 = [a[(k + 1) % 3] ** 2 + a[(k + 2) % 3] ** 2 for k in range(3)]
    inv_c2 = [_safe_inverse(x) for x in c2]

    # 1. Axis segment t + s a vs the box: slab method over the box axes and |s| <= h.
    lo, hi = -h, h
    for i in range(3):
        start, end = _interval(t[i], a[i], inv_a[i], -e[i], e[i])
        lo, hi = jnp.maximum(lo, start), jnp.minimum(hi, end)
    hit = lo <= hi

    # 2a. Box edges. The projection of the box along a is a hexagon whose edges are the images of
    # 6 silhouette box edges, 2 parallel to each u_k; only the one on the side facing the axis
    # point can hold the closest point: outward normal sigma n_k, n_k = a x u_k, sigma =
    # sign(n_k.t), and the edge has q_i = s_i e_i, q_j = s_j e_j with s_i = sigma sign(a_j),
    # s_j = -sigma sign(a_i) (n_k.u_i = a_j, n_k.u_j = -a_i). Zero components of a count as +0:
    # the limit of a slightly perturbed axis, whose silhouette is a closed loop. The edge
    # q + lam u_k, |lam| <= e_k, is clipped to |a.(w + lam u_k)| <= h with w = q - t; its radial
    # distance^2 |w + lam u_k|^2 - (a.w + lam a_k)^2 = c0 + 2 c1 lam + c2 lam^2 is minimised on
    # the clipped interval.
    sign_a = [jnp.where(x >= 0, 1.0, -1.0) for x in a]
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3
        sigma = jnp.where(a[j] * t[i] - a[i] * t[j] >= 0, 1.0, -1.0)
        wi, wj, wk = sigma * sign_a[j] * e[i] - t[i], -sigma * sign_a[i] * e[j] - t[j], -t[k]
        aw = a[i] * wi + a[j] * wj + a[k] * wk
        start, end = _interval(aw, a[k], inv_a[k], -h, h)
        start, end = jnp.maximum(start, -e[k]), jnp.minimum(end, e[k])
        c1 = wk - a[k] * aw
        lam = jnp.where(c2[k] == 0, start, jnp.clip(-c1 * inv_c2[k], start, end))
        r2 = wi**2 + wj**2 + wk**2 - aw**2 + 2.0 * c1 * lam + c2[k] * lam**2
        hit |= (start <= end) & (r2 <= rho2)

    # 2b. Cap cuts. The cap plane a.x = a.m through a cap centre m = t +- h a cuts the face
    # x_k = f along a_i x_i + a_j x_j = a.m - a_k f. Of the two faces of axis k only the one with
    # f = sign(m_k) e_k can face m. In the face, the foot of m on that line is
    # F = (m_i, m_j) - g (a_i, a_j), g = a_k (f - m_k) / c2_k, at distance^2 (f - m_k)^2 / c2_k
    # from m; the line F + nu (-a_j, a_i) is clipped to the face and the distance^2 to m is
    # (f - m_k)^2 / c2_k + nu^2 c2_k at the clipped nu closest to 0 (compared times c2_k).
    for cap in (-1.0, 1.0):
        m = [t[i] + cap * h * a[i] for i in range(3)]
        for k in range(3):
            i, j = (k + 1) % 3, (k + 2) % 3
            df = jnp.where(m[k] >= 0, e[k], -e[k]) - m[k]
            g = a[k] * df * inv_c2[k]
            fi, fj = m[i] - g * a[i], m[j] - g * a[j]
            start_i, end_i = _interval(fi, -a[j], -inv_a[j], -e[i], e[i])
            start_j, end_j = _interval(fj, a[i], inv_a[i], -e[j], e[j])
            start, end = jnp.maximum(start_i, start_j), jnp.minimum(end_i, end_j)
            nu = jnp.clip(0.0, start, end)
            d2c2 = df**2 + nu**2 * c2[k] ** 2
            hit |= (c2[k] > 0) & (start <= end) & (d2c2 <= rho2 * c2[k])
    return hit


def cylinders_hit_prism(
    centers,
    rots,
    halves,
    cyl_centers,
    cyl_rots,
    cyl_radii,
    cyl_half_lengths,
    sides: int = CYLINDER_PRISM_SIDES,
):
    """(N, C) bool: robot box vs the circumscribed ``sides``-prism of each cylinder (conservative by
    ``radius * (1 / cos(pi / sides) - 1)``). The previous cylinder test, 135 SAT axes for 64 sides;
    kept as the reference of benchmarks/collision.py (``cylinders_hit`` replaces it).

    Axes: box faces (3), cylinder axis (1), prism side normals (sides/2 distinct), box edges x
    cylinder axis (3), box edges x polygon edges (3 * sides/2): every SAT axis of box vs prism.
    """
    vertex_dirs, normal_dirs = _prism_directions(sides)
    half = sides // 2 if sides % 2 == 0 else sides
    n = centers.shape[0]
    u = cyl_rots[:, :, 0]  # (C, 3) in-plane basis
    v = cyl_rots[:, :, 1]
    a = cyl_rots[:, :, 2]  # axis
    face_normals = (
        normal_dirs[None, :half, 0, None] * u[:, None]
        + normal_dirs[None, :half, 1, None] * v[:, None]
    )
    edge_dirs = jnp.cross(a[:, None], face_normals)  # polygon edge directions (C, half, 3)
    vertices = (
        vertex_dirs[None, :, 0, None] * u[:, None] + vertex_dirs[None, :, 1, None] * v[:, None]
    )
    box_axes = jnp.swapaxes(rots, -1, -2)  # (N, 3, 3) rows
    box_axes_b = jnp.broadcast_to(box_axes[:, None], (n, cyl_centers.shape[0], 3, 3))
    fixed = jnp.concatenate([a[:, None], face_normals], axis=1)  # (C, 1+half, 3)
    fixed_b = jnp.broadcast_to(fixed[None], (n,) + fixed.shape)
    edges = jnp.concatenate([a[:, None], edge_dirs], axis=1)
    edges_b = jnp.broadcast_to(edges[None], (n,) + edges.shape)
    axes = jnp.concatenate([box_axes_b, fixed_b, _cross_axes(box_axes_b, edges_b)], axis=-2)
    offset = cyl_centers[None] - centers[:, None]
    circumradius = cyl_radii / np.cos(np.pi / sides)
    along_axis = jnp.abs(jnp.einsum("ncki,ci->nck", axes, a)) * cyl_half_lengths[None, :, None]
    in_plane = (
        jnp.max(jnp.einsum("ncki,cvi->nckv", axes, vertices), -1) * circumradius[None, :, None]
    )
    other_radius = along_axis + in_plane
    rots_b = jnp.broadcast_to(rots[:, None], (n, cyl_centers.shape[0], 3, 3))
    return ~_separated_on_axes(axes, offset, rots_b, halves[:, None], other_radius)


def triangles_hit(centers, rots, halves, triangles):
    """(N, M) bool: robot box vs triangles (M, 3, 3) with the 13 SAT axes (touching = hit)."""
    n, m = centers.shape[0], triangles.shape[0]
    # Work in each box's frame: vertices (N, M, 3, 3).
    local = jnp.einsum("nji,nmvj->nmvi", rots, triangles[None] - centers[:, None, None])
    edges = local[:, :, [1, 2, 0]] - local  # (N, M, 3, 3)
    normal = jnp.cross(edges[:, :, 0], edges[:, :, 1])[:, :, None]  # (N, M, 1, 3)
    box_axes = jnp.broadcast_to(jnp.eye(3), (n, m, 3, 3))
    axes = jnp.concatenate([box_axes, normal, _cross_axes(box_axes, edges)], axis=-2)  # 13
    proj = jnp.einsum("nmki,nmvi->nmkv", axes, local)
    box_radius = jnp.sum(jnp.abs(axes) * halves[:, None, None], -1)
    separated = (jnp.min(proj, -1) > box_radius) | (jnp.max(proj, -1) < -box_radius)
    return ~jnp.any(separated, -1)


def inside_workspace(centers, rots, halves, workspace_min, workspace_max):
    """(N,) bool: all corners of the boxes inside [workspace_min, workspace_max]."""
    extent = jnp.einsum("nij,nj->ni", jnp.abs(rots), halves)
    return jnp.all((centers - extent >= workspace_min) & (centers + extent <= workspace_max), -1)


@dataclass(frozen=True)
class SceneArrays:
    """The scene's obstacles as stacked arrays (numpy; closed over by the JAX functions).

    ``triangles`` holds every mesh triangle (surfaces); the meshes that bound a solid
    (``geometry.mesh_is_closed``: every edge shared by exactly two faces in opposite directions)
    are also in ``closed_triangles`` (Mc, 3, 3), with the index of their closed mesh in
    ``closed_mesh_index`` (Mc,) (0 .. number of closed meshes - 1), for the point-in-solid test.
    ``mesh_closed`` has one flag per mesh obstacle, in scene order.
    """

    box_centers: np.ndarray
    box_rotations: np.ndarray
    box_half_extents: np.ndarray
    sphere_centers: np.ndarray
    sphere_radii: np.ndarray
    cylinder_centers: np.ndarray
    cylinder_rotations: np.ndarray
    cylinder_radii: np.ndarray
    cylinder_half_lengths: np.ndarray
    triangles: np.ndarray
    closed_triangles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    closed_mesh_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    mesh_closed: tuple[bool, ...] = ()

    @classmethod
    def from_scene(cls, scene: Scene) -> SceneArrays:
        of = lambda kind: [o for o in scene.obstacles if isinstance(o, kind)]
        boxes, spheres, cylinders, meshes = of(Box), of(Sphere), of(Cylinder), of(Mesh)
        stack = lambda items, shape: np.array(items, dtype=float).reshape((-1,) + shape)
        closed = tuple(mesh_is_closed(m.vertices, m.faces) for m in meshes)
        solids = [m for m, c in zip(meshes, closed, strict=True) if c]
        return cls(
            stack([b.center for b in boxes], (3,)),
            stack([b.rotation for b in boxes], (3, 3)),
            stack([b.half_extents for b in boxes], (3,)),
            stack([s.center for s in spheres], (3,)),
            stack([s.radius for s in spheres], ()),
            stack([c.center for c in cylinders], (3,)),
            stack([c.rotation for c in cylinders], (3, 3)),
            stack([c.radius for c in cylinders], ()),
            stack([c.half_length for c in cylinders], ()),
            np.concatenate([m.triangles for m in meshes]) if meshes else np.zeros((0, 3, 3)),
            np.concatenate([m.triangles for m in solids]) if solids else np.zeros((0, 3, 3)),
            np.concatenate([np.full(len(m.faces), k) for k, m in enumerate(solids)])
            if solids
            else np.zeros(0, dtype=np.int64),
            closed,
        )


#: Obstacle counts per kind are padded to the next of these (then to multiples of the largest),
#: so that scenes of similar sizes share compiled programs (a kind that is absent stays absent).
OBSTACLE_BUCKETS: tuple[int, ...] = (4, 8, 16, 32, 64, 128)
_FAR_M = 1.0e6  # padded obstacles sit this far away (and are masked out anyway)
_FAR_TRIANGLE = _FAR_M + np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _bucket(n: int) -> int:
    if n == 0:
        return 0
    for b in OBSTACLE_BUCKETS:
        if n <= b:
            return b
    largest = OBSTACLE_BUCKETS[-1]
    return -(-n // largest) * largest


def _world_float() -> Any:
    """The float type of the world's arrays: float64 when JAX has x64 (configure_jax)."""
    return jnp.float64 if jax.config.read("jax_enable_x64") else jnp.float32


class WorldArrays(NamedTuple):
    """The scene as padded JAX arrays (a pytree): what jitted checks take as an ARGUMENT, so a new
    scene with the same padded sizes (``OBSTACLE_BUCKETS``) or new obstacle values reuses the
    compiled program instead of compiling one with the scene baked in.

    Per kind: the stacked geometry (as `SceneArrays`) padded with far-away copies and a ``*_valid``
    mask; closed meshes as their triangles with a one-hot (Mc, K) map to their mesh; the workspace
    box [m] and the robot box (half extents, centre offset in the body frame) [m].
    """

    box_centers: jax.Array
    box_rotations: jax.Array
    box_half_extents: jax.Array
    box_valid: jax.Array
    sphere_centers: jax.Array
    sphere_radii: jax.Array
    sphere_valid: jax.Array
    cylinder_centers: jax.Array
    cylinder_rotations: jax.Array
    cylinder_radii: jax.Array
    cylinder_half_lengths: jax.Array
    cylinder_valid: jax.Array
    triangles: jax.Array
    triangle_valid: jax.Array
    closed_triangles: jax.Array
    closed_mesh_onehot: jax.Array
    workspace_min: jax.Array
    workspace_max: jax.Array
    robot_half_extents: jax.Array
    robot_center: jax.Array

    @classmethod
    def from_scene(cls, scene: Scene) -> WorldArrays:
        arrays = SceneArrays.from_scene(scene)

        def pad(values: np.ndarray, fill: np.ndarray) -> tuple[jax.Array, jax.Array]:
            n = len(values)
            extra = _bucket(n) - n
            filled = np.concatenate([values, np.broadcast_to(fill, (extra,) + values.shape[1:])])
            valid = np.concatenate([np.ones(n, bool), np.zeros(extra, bool)])
            # float64 with configure_jax's x64, else float32 (asked for explicitly: float64
            # would warn on every scene load)
            return jnp.asarray(filled, dtype=_world_float()), jnp.asarray(valid)

        far3, eye = np.full(3, _FAR_M), np.eye(3)
        box_c, box_valid = pad(arrays.box_centers, far3)
        box_r, _ = pad(arrays.box_rotations, eye)
        box_h, _ = pad(arrays.box_half_extents, np.full(3, 1.0))
        sph_c, sph_valid = pad(arrays.sphere_centers, far3)
        sph_r, _ = pad(arrays.sphere_radii, np.array(1.0))
        cyl_c, cyl_valid = pad(arrays.cylinder_centers, far3)
        cyl_r, _ = pad(arrays.cylinder_rotations, eye)
        cyl_rad, _ = pad(arrays.cylinder_radii, np.array(1.0))
        cyl_h, _ = pad(arrays.cylinder_half_lengths, np.array(1.0))
        tri, tri_valid = pad(arrays.triangles, _FAR_TRIANGLE)
        closed, closed_valid = pad(arrays.closed_triangles, _FAR_TRIANGLE)
        count = int(arrays.closed_mesh_index.max()) + 1 if len(arrays.closed_mesh_index) else 0
        onehot = np.zeros((len(closed), count))
        onehot[np.arange(len(arrays.closed_mesh_index)), arrays.closed_mesh_index] = 1.0
        f64 = lambda x: jnp.asarray(np.asarray(x, dtype=float))
        return cls(
            box_c, box_r, box_h, box_valid,
            sph_c, sph_r, sph_valid,
            cyl_c, cyl_r, cyl_rad, cyl_h, cyl_valid,
            tri, tri_valid, closed, f64(onehot),
            f64(scene.workspace_min), f64(scene.workspace_max),
            f64(scene.robot.half_extents), f64(scene.robot.center),
        )  # fmt: skip


def world_obstacle_free(world: WorldArrays, positions, rotations, radii, body_growth=None):
    """Pure JAX: bool (N,), the grown robot box touches no obstacle of ``world`` (the workspace
    is not checked). Arguments and units as ``make_obstacle_free_fn``'s function."""
    centers, halves = _robot_world_boxes(
        positions, rotations, radii, world.robot_half_extents, world.robot_center, body_growth
    )
    hit = jnp.zeros(positions.shape[0], dtype=bool)
    if world.box_centers.shape[0]:
        hit |= jnp.any(
            boxes_hit(
                centers, rotations, halves,
                world.box_centers, world.box_rotations, world.box_half_extents,
            ) & world.box_valid,
            -1,
        )  # fmt: skip
    if world.sphere_centers.shape[0]:
        hit |= jnp.any(
            spheres_hit(centers, rotations, halves, world.sphere_centers, world.sphere_radii)
            & world.sphere_valid,
            -1,
        )
    if world.cylinder_centers.shape[0]:
        hit |= jnp.any(
            cylinders_hit(
                centers, rotations, halves,
                world.cylinder_centers, world.cylinder_rotations,
                world.cylinder_radii, world.cylinder_half_lengths,
            ) & world.cylinder_valid,
            -1,
        )  # fmt: skip
    if world.triangles.shape[0]:
        hit |= jnp.any(
            triangles_hit(centers, rotations, halves, world.triangles) & world.triangle_valid, -1
        )
    if world.closed_triangles.shape[0]:
        # Padded triangles have a zero row in the one-hot map: they add no winding.
        omega = solid_angles(centers, world.closed_triangles, xp=jnp)  # (N, Mc)
        winding = (omega @ world.closed_mesh_onehot) / (4.0 * np.pi)
        hit |= jnp.any(jnp.abs(winding) > 0.5, -1)
    return ~hit


def world_inside_workspace(world: WorldArrays, positions, rotations, radii, body_growth=None):
    """Pure JAX: bool (N,), every corner of the grown box inside the workspace of ``world``."""
    centers, halves = _robot_world_boxes(
        positions, rotations, radii, world.robot_half_extents, world.robot_center, body_growth
    )
    return inside_workspace(centers, rotations, halves, world.workspace_min, world.workspace_max)


def world_collision_free(world: WorldArrays, positions, rotations, radii, body_growth=None):
    """Pure JAX: `world_obstacle_free` and `world_inside_workspace` together."""
    return world_obstacle_free(world, positions, rotations, radii, body_growth) & (
        world_inside_workspace(world, positions, rotations, radii, body_growth)
    )


def make_obstacle_free_fn(scene: Scene) -> Callable:
    """Pure JAX ``(positions, rotations, radii, body_growth=None) -> bool (N,)``: the grown robot
    box touches no obstacle (the workspace is not checked here).

    positions (N, 3) [m] of the body origin, rotations (N, 3, 3) body->world, radii (N, 3) [m]
    world-frame tube radii, body_growth (N, 3) [m] extra body-frame half extents added after the
    radii growth (None = 0; see ``geometry.grown_half_extents``). The scene is closed over (its
    arrays become constants of a jitted caller); pass `WorldArrays` to `world_obstacle_free`
    instead where the scene should be an argument."""
    return functools.partial(world_obstacle_free, WorldArrays.from_scene(scene))


def make_inside_workspace_fn(scene: Scene) -> Callable:
    """Pure JAX ``(positions, rotations, radii, body_growth=None) -> bool (N,)``: every corner of
    the grown box (arguments and units as ``make_obstacle_free_fn``) inside the workspace."""
    return functools.partial(world_inside_workspace, WorldArrays.from_scene(scene))


# ----------------------------------------------------------------------------- bounded memory
@functools.lru_cache(maxsize=64)
def _jitted_check(fn: Callable, with_growth: bool, with_world: bool) -> Callable:
    """One jitted wrapper per (check function, body growth given, world given): reused by every
    call (with a world, by every scene of the same padded sizes)."""
    if with_world:
        if with_growth:
            return jax.jit(lambda w, p, r, d, g: fn(w, p, r, d, g))
        return jax.jit(lambda w, p, r, d: fn(w, p, r, d))
    if with_growth:
        return jax.jit(lambda p, r, d, g: fn(p, r, d, g))
    return jax.jit(lambda p, r, d: fn(p, r, d))


#: ``chunked_check`` with a world: the most (pose, mesh triangle) pairs one chunk tests. The
#: triangle test holds (poses, triangles, 3, 3) arrays, so 4,096 poses against a 4,680-triangle
#: mesh (padded to 4,736) took 15.6 GB and 388 s in a review's 10-run verdict.
POSE_TRIANGLE_PAIRS = 2**20


def mesh_chunk(chunk: int, world: WorldArrays) -> int:
    """``chunk`` poses, or fewer (a power of two, at least 8) so that a chunk tests at most
    POSE_TRIANGLE_PAIRS (pose, triangle) pairs of the world's meshes (padded counts)."""
    triangles = int(world.triangles.shape[0]) + int(world.closed_triangles.shape[0])
    if triangles == 0 or chunk * triangles <= POSE_TRIANGLE_PAIRS:
        return chunk
    fit = max(8, POSE_TRIANGLE_PAIRS // triangles)
    return min(chunk, 1 << (fit.bit_length() - 1))


#: The padding row of each obstacle field of ``WorldArrays`` (``WorldArrays.from_scene``).
_PADDING_ROWS = {
    "box_centers": np.full(3, _FAR_M), "box_rotations": np.eye(3),
    "box_half_extents": np.full(3, 1.0), "sphere_centers": np.full(3, _FAR_M),
    "sphere_radii": np.array(1.0), "cylinder_centers": np.full(3, _FAR_M),
    "cylinder_rotations": np.eye(3), "cylinder_radii": np.array(1.0),
    "cylinder_half_lengths": np.array(1.0), "triangles": _FAR_TRIANGLE,
}


#: ``_near_world`` leaves a world of at most this many padded boxes, spheres and cylinders
#: (and at most 64 mesh triangles) whole: each culled size compiles the check once (`window`,
#: 8 padded boxes, had compiled a 4-box program too).
BROAD_PHASE_MIN_OBSTACLES = 16


def _near_world(world: WorldArrays, positions, rotations, radii, body_growth=None):
    """``world`` with only the obstacles that may touch a pose of the chunk: a broad phase for
    the (poses, obstacles) tests. An obstacle is kept when its bounding box (boxes, spheres and
    cylinders: a cube of their circumscribed radius; mesh surface triangles: their own) meets
    the chunk's (the poses' body origins grown by the largest grown robot box's half diagonal).
    Each kind is then padded to its bucket (``OBSTACLE_BUCKETS``; triangles to a power of two, at
    least 8) with far-away copies, and left as it was where that saves nothing, so a chunk far
    from everything runs the smallest program. The closed meshes' inside test keeps every
    triangle (it needs the whole surface). The poses are rows of the padded chunk, so a
    trajectory checked in time order (``monte_carlo_verdict``) culls most of a large scene."""
    solids = sum(getattr(world, name).shape[0]
                 for name in ("box_valid", "sphere_valid", "cylinder_valid"))
    if solids <= BROAD_PHASE_MIN_OBSTACLES and world.triangle_valid.shape[0] <= 64:
        return world  # too few to pay for the culled sizes' own compilations
    # world radii r grow each body half extent by sum_j |R_ji| r_j <= |r|
    grow = np.max(np.linalg.norm(radii, axis=1), initial=0.0) + (
        0.0 if body_growth is None else np.max(np.abs(body_growth), initial=0.0))
    reach = float(np.linalg.norm(np.abs(np.asarray(world.robot_center)) + np.asarray(
        world.robot_half_extents) + grow)) + 1e-6
    lo, hi = positions.min(axis=0) - reach, positions.max(axis=0) + reach
    replaced = {}

    def cull(fields: tuple[str, ...], valid_name: str, low, high, size_of) -> None:
        valid = np.asarray(getattr(world, valid_name))
        if not len(valid):
            return
        near = valid & np.all(high >= lo, axis=1) & np.all(low <= hi, axis=1)
        count = int(near.sum())
        size = size_of(count)
        if size >= len(valid):
            return
        keep = np.flatnonzero(near)
        for name in fields:
            values = np.asarray(getattr(world, name))
            fill = _PADDING_ROWS[name]  # as WorldArrays.from_scene pads (far away, masked out)
            rows = np.concatenate([values[keep], np.broadcast_to(fill, (size - count,)
                                                                  + values.shape[1:])])
            replaced[name] = jnp.asarray(rows, dtype=values.dtype)
        replaced[valid_name] = jnp.asarray(np.arange(size) < count)

    bucket = lambda n: max(_bucket(n), OBSTACLE_BUCKETS[0])  # noqa: E731
    centres = np.asarray(world.box_centers)
    extent = np.linalg.norm(np.asarray(world.box_half_extents), axis=1)[:, None]
    cull(("box_centers", "box_rotations", "box_half_extents"), "box_valid",
         centres - extent, centres + extent, bucket)
    centres = np.asarray(world.sphere_centers)
    extent = np.asarray(world.sphere_radii).reshape(-1, 1)
    cull(("sphere_centers", "sphere_radii"), "sphere_valid", centres - extent, centres + extent,
         bucket)
    centres = np.asarray(world.cylinder_centers)
    extent = np.hypot(np.asarray(world.cylinder_radii),
                      np.asarray(world.cylinder_half_lengths)).reshape(-1, 1)
    cull(("cylinder_centers", "cylinder_rotations", "cylinder_radii", "cylinder_half_lengths"),
         "cylinder_valid", centres - extent, centres + extent, bucket)
    triangles = np.asarray(world.triangles)
    if triangles.shape[0] > 64:
        cull(("triangles",), "triangle_valid", triangles.min(axis=1), triangles.max(axis=1),
             lambda n: max(8, 1 << max(0, int(n - 1).bit_length())))
    return world._replace(**replaced) if replaced else world


def chunked_check(
    fn: Callable,
    positions,
    rotations,
    radii=None,
    body_growth=None,
    chunk: int = 4096,
    world: WorldArrays | None = None,
    broad_phase: bool = True,
) -> np.ndarray:
    """Evaluate a pure JAX pose check in fixed-size chunks: bool (N,), the same as ``fn`` on all
    N poses at once, with the check's work arrays bounded by one chunk.

    ``fn(positions, rotations, radii[, body_growth]) -> bool (n,)`` is any check of this module
    (``make_obstacle_free_fn``, ``make_inside_workspace_fn``, ``CollisionChecker.jax_*``), or,
    with ``world`` (a `WorldArrays`), ``fn(world, positions, ...)`` (``world_obstacle_free``,
    ``world_inside_workspace``, ``world_collision_free``): the world is then an argument of the
    compiled program, which every scene of the same padded sizes reuses. positions (N, 3) [m],
    rotations (N, 3, 3), radii (N, 3) [m] or None (zeros), body_growth (N, 3) [m] or None (then
    ``fn`` gets no growth argument). ``fn`` is jitted for one shape, ``chunk`` poses (with a
    world of many mesh triangles fewer, ``mesh_chunk``; cached per
    ``fn`` object: pass the same object to reuse the compilation); the last chunk is padded with
    copies of the last pose and the padding is dropped. Call it from Python (numpy or JAX arrays
    in, numpy out), not inside a jitted function. With ``world`` and ``broad_phase`` each chunk
    gets only the obstacles near its poses (``_near_world``); pass False for a check that reads
    no obstacles (``world_inside_workspace``), whose program would otherwise compile again for
    every culled size.
    """
    if chunk < 1:
        raise ValueError(f"chunk must be a positive number of poses, got {chunk}")
    if world is not None:
        chunk = mesh_chunk(chunk, world)
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    n = len(positions)
    rotations = np.asarray(rotations, dtype=float).reshape(n, 3, 3)
    radii = np.zeros((n, 3)) if radii is None else np.asarray(radii, float).reshape(n, 3)
    arrays = [positions, rotations, radii]
    if body_growth is not None:
        arrays.append(np.broadcast_to(np.asarray(body_growth, float), (n, 3)))
    out = np.empty(n, dtype=bool)
    if n == 0:
        return out
    check = _jitted_check(fn, body_growth is not None, world is not None)
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        index = np.minimum(np.arange(start, start + chunk), n - 1)
        chunk_arrays = [x[index] for x in arrays]
        lead = () if world is None else (
            (_near_world(world, *chunk_arrays) if broad_phase else world),)
        out[start:stop] = np.asarray(check(*lead, *chunk_arrays))[: stop - start]
    return out


# ----------------------------------------------------------------------------- coal backend
def _coal_geometry(obstacle):
    import coal

    if isinstance(obstacle, Box):
        return coal.Box(*(2.0 * obstacle.half_extents)), obstacle.rotation, obstacle.center
    if isinstance(obstacle, Sphere):
        return coal.Sphere(obstacle.radius), np.eye(3), obstacle.center
    if isinstance(obstacle, Cylinder):
        return (
            coal.Cylinder(obstacle.radius, 2.0 * obstacle.half_length),
            obstacle.rotation,
            obstacle.center,
        )
    model = coal.BVHModelOBBRSS()
    model.beginModel(len(obstacle.faces), len(obstacle.vertices))
    model.addVertices(np.asarray(obstacle.vertices, dtype=float))
    model.addTriangles(np.asarray(obstacle.faces, dtype=np.int64))
    model.endModel()
    return model, np.eye(3), np.zeros(3)


class CollisionChecker:
    """Checks robot poses against a scene (see module docstring for the exact semantics).

    ``world`` is the scene as `WorldArrays` (padded, a pytree): jitted callers pass it as an
    argument to ``world_collision_free`` and friends so that the scene is not baked into their
    programs; ``jax_obstacle_free`` etc. are those functions with this world bound.

    positions (N, 3) [m] of the body origin, rotations (N, 3, 3) body->world, radii (N, 3) [m]
    world-frame tube radii (None = nominal robot shape).
    """

    def __init__(self, scene: Scene, backend: str = "jax") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"CollisionChecker backend must be one of {BACKENDS}, got {backend!r}")
        self.scene = scene
        self.backend = backend
        self.workspace_min = np.asarray(scene.workspace_min, dtype=float)
        self.workspace_max = np.asarray(scene.workspace_max, dtype=float)
        self.world = WorldArrays.from_scene(scene)
        self.jax_obstacle_free = functools.partial(world_obstacle_free, self.world)
        self.jax_inside_workspace = functools.partial(world_inside_workspace, self.world)
        self._jitted = jax.jit(self.jax_collision_free)
        self._coal = None
        self._spheres: tuple[np.ndarray, np.ndarray] | None = None
        #: obstacle index -> triangles (M, 3, 3) of the meshes that bound a solid
        self._solids = {
            index: obstacle.triangles
            for index, obstacle in enumerate(scene.obstacles)
            if isinstance(obstacle, Mesh) and mesh_is_closed(obstacle.vertices, obstacle.faces)
        }

    # -- pure JAX -------------------------------------------------------------------------
    def jax_collision_free(self, positions, rotations, radii, body_growth=None):
        """Pure JAX: (N,3) [m], (N,3,3), (N,3) [m][, (N,3) [m]] -> bool (N,): the grown robot box
        touches no obstacle and stays inside the workspace. ``body_growth`` is added to the half
        extents in the body frame after the radii growth (None = 0). Safe to call inside another
        jitted function."""
        return self.jax_obstacle_free(
            positions, rotations, radii, body_growth
        ) & self.jax_inside_workspace(positions, rotations, radii, body_growth)

    # -- numpy API ------------------------------------------------------------------------
    @staticmethod
    def _prepare(positions, rotations, radii, body_growth=None):
        positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        rotations = np.asarray(rotations, dtype=float).reshape(-1, 3, 3)
        if len(rotations) != len(positions):
            raise ValueError(f"{len(positions)} positions but {len(rotations)} rotations")
        radii = (
            np.zeros_like(positions) if radii is None else np.asarray(radii, float).reshape(-1, 3)
        )
        if len(radii) != len(positions):
            raise ValueError(f"{len(positions)} positions but {len(radii)} radii")
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(rotations))):
            raise ValueError("positions and rotations must be finite")
        ok = np.isfinite(radii) & (radii >= 0)  # a negative radius would shrink the robot
        if not np.all(ok):
            bad = float(radii[~ok][0])
            raise ValueError(f"radii must be finite and >= 0, got {bad!r}")
        gram = np.einsum("nji,njk->nik", rotations, rotations) - np.eye(3)
        if np.max(np.abs(gram), initial=0.0) > 1e-6:
            raise ValueError("rotations must be orthonormal (R^T R = I to 1e-6), got one off by "
                             f"{float(np.max(np.abs(gram))):.3g}")
        growth = (
            np.zeros_like(positions)
            if body_growth is None
            else np.broadcast_to(np.asarray(body_growth, float), positions.shape)
        )
        return positions, rotations, radii, growth

    def collision_free(self, positions, rotations, radii=None, body_growth=None) -> np.ndarray:
        """bool (N,): no obstacle touched and inside the workspace (numpy in, numpy out).

        positions (N, 3) [m], rotations (N, 3, 3), radii (N, 3) [m] world-frame tube radii or
        None, body_growth (N, 3) [m] body-frame half-extent growth added after the radii or None.
        """
        positions, rotations, radii, growth = self._prepare(
            positions, rotations, radii, body_growth
        )
        if self.backend == "jax":
            return np.asarray(self._jitted(positions, rotations, radii, growth))
        inside = self.inside_workspace(positions, rotations, radii, growth)
        free = np.array(
            [
                not self._coal_colliding(p, r, d, first_only=True, body_growth=g)
                for p, r, d, g in zip(positions, rotations, radii, growth, strict=True)
            ],
            dtype=bool,
        )
        return inside & free

    def inside_workspace(self, positions, rotations, radii=None, body_growth=None) -> np.ndarray:
        """bool (N,): every corner of the grown robot box inside the workspace (numpy; arguments
        and units as ``collision_free``)."""
        positions, rotations, radii, growth = self._prepare(
            positions, rotations, radii, body_growth
        )
        halves = grown_half_extents(self.scene.robot.half_extents, rotations, radii, growth)
        centers = positions + rotations @ self.scene.robot.center
        extent = np.einsum("nij,nj->ni", np.abs(rotations), halves)
        return np.all(
            (centers - extent >= self.workspace_min) & (centers + extent <= self.workspace_max), -1
        )

    def colliding_obstacles(self, position, rotation, radii=None, body_growth=None) -> list[int]:
        """Indices of the scene obstacles the (grown) robot box touches at one pose (coal);
        position (3,) [m], rotation (3, 3), radii and body_growth (3,) [m] or None."""
        radii = np.zeros(3) if radii is None else np.asarray(radii, float)
        growth = None if body_growth is None else np.asarray(body_growth, float)[None]
        return self._coal_colliding(
            np.asarray(position, float),
            np.asarray(rotation, float),
            radii,
            first_only=False,
            body_growth=growth,
        )

    def clearance(self, positions, rotations) -> np.ndarray:
        """Signed distance (N,) [m] of the nominal robot box to the scene, via coal: the smaller of
        the distance to the nearest obstacle (negative = penetration depth, for primitives; meshes
        give 0 when touching; a box wholly inside a closed mesh gives minus its distance to the
        surface, a bound on the depth from below in magnitude) and the workspace margin (min over
        corners and faces of the distance to the workspace boundary, negative outside)."""
        import coal

        positions, rotations, _, _ = self._prepare(positions, rotations, None)
        obstacles = self._coal_objects()
        half = self.scene.robot.half_extents
        robot = coal.Box(*(2.0 * half))
        request = coal.DistanceRequest()
        # Obstacles by a lower bound on their distance (circumscribed spheres), stopping where
        # the bound passes the best distance found: the same minimum (a convex primitive's
        # penetration depth is at most its spheres' overlap), a few queries per pose in a large
        # scene instead of one per obstacle. Solid meshes (their inside test) are always asked.
        sphere_centres, sphere_radii = self._bounding_spheres()
        robot_radius = float(np.linalg.norm(half))
        solid = np.array([index in self._solids for index in range(len(obstacles))], bool)
        out = np.empty(len(positions))
        for k, (p, rot) in enumerate(zip(positions, rotations, strict=True)):
            center = p + rot @ self.scene.robot.center
            tf = coal.Transform3s(rot, center)
            best = np.inf
            bound = (np.linalg.norm(sphere_centres - center, axis=1) - sphere_radii
                     - robot_radius)  # fmt: skip
            order = np.concatenate([np.flatnonzero(solid),
                                    np.flatnonzero(~solid)[np.argsort(bound[~solid])]])
            for index in order:
                if not solid[index] and bound[index] >= best:
                    break
                geometry, obstacle_tf = obstacles[index]
                result = coal.DistanceResult()
                d = coal.distance(robot, tf, geometry, obstacle_tf, request, result)
                if d > 0 and self._inside_solid(int(index), center):
                    d = -d
                best = min(best, d)
            extent = np.abs(rot) @ half
            margin = min(
                np.min(center - extent - self.workspace_min),
                np.min(self.workspace_max - center - extent),
            )
            out[k] = min(best, margin)
        return out

    def _bounding_spheres(self) -> tuple[np.ndarray, np.ndarray]:
        """Centres (M, 3) [m] and radii (M,) [m] of spheres enclosing each obstacle."""
        if self._spheres is None:
            centres, radii = [], []
            for obstacle in self.scene.obstacles:
                if isinstance(obstacle, Box):
                    centre, radius = obstacle.center, np.linalg.norm(obstacle.half_extents)
                elif isinstance(obstacle, Sphere):
                    centre, radius = obstacle.center, obstacle.radius
                elif isinstance(obstacle, Cylinder):
                    centre, radius = obstacle.center, np.hypot(obstacle.radius,
                                                                 obstacle.half_length)
                else:
                    vertices = np.asarray(obstacle.vertices, float)
                    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
                    radius = np.max(np.linalg.norm(vertices - centre, axis=1), initial=0.0)
                centres.append(np.asarray(centre, float))
                radii.append(float(radius) * (1.0 + 1e-9) + 1e-9)
            self._spheres = (np.reshape(np.array(centres, float), (-1, 3)),
                             np.array(radii, float))  # fmt: skip
        return self._spheres

    def _inside_solid(self, index: int, center: np.ndarray) -> bool:
        """Obstacle ``index`` is a closed mesh and the point ``center`` (3,) [m] is inside it
        (|generalised winding number| > 1/2, numpy)."""
        triangles = self._solids.get(index)
        return triangles is not None and abs(winding_numbers(center[None], triangles)[0]) > 0.5

    # -- coal internals -------------------------------------------------------------------
    def _coal_objects(self):
        import coal

        if self._coal is None:
            self._coal_request = (coal.CollisionRequest(), coal.CollisionResult())
            objects = []
            for obstacle in self.scene.obstacles:
                geometry, rot, center = _coal_geometry(obstacle)
                objects.append((geometry, coal.Transform3s(rot, center)))
            self._coal = objects
        return self._coal

    def _coal_colliding(self, position, rotation, radii, first_only: bool, body_growth=None):
        import coal

        objects = self._coal_objects()
        half = grown_half_extents(
            self.scene.robot.half_extents, rotation[None], radii[None], body_growth
        )[0]
        robot = coal.Box(*(2.0 * half))
        center = position + rotation @ self.scene.robot.center
        tf = coal.Transform3s(rotation, center)
        request, result = self._coal_request
        hits = []
        for index, (geometry, obstacle_tf) in enumerate(objects):
            result.clear()  # reusing one result is about 2x faster than a new one per query
            if coal.collide(
                robot, tf, geometry, obstacle_tf, request, result
            ) or self._inside_solid(index, center):
                if first_only:
                    return True
                hits.append(index)
        return hits if not first_only else False

