"""Small rigid-body geometry helpers shared by scenes, collision checking and the verdict.

All angles in radians unless a name ends in ``_deg``; rotation matrices map body-frame vectors
to the world frame (x_world = R @ x_body + p).
"""

from __future__ import annotations

import numpy as np

GRAVITY_M_S2 = 9.81


def rotation_z(yaw_rad: float | np.ndarray) -> np.ndarray:
    """Rotation about world z by yaw [rad]; shape (3, 3) or (..., 3, 3) for an array of yaws."""
    yaw = np.asarray(yaw_rad, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    zeros, ones = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack(
        [
            np.stack([c, -s, zeros], -1),
            np.stack([s, c, zeros], -1),
            np.stack([zeros, zeros, ones], -1),
        ],
        -2,
    )


def rotation_from_yaw_pitch_roll_deg(yaw_pitch_roll_deg: np.ndarray) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (intrinsic z-y'-x'' Tait-Bryan angles) from degrees."""
    yaw, pitch, roll = np.deg2rad(np.asarray(yaw_pitch_roll_deg, dtype=float))
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def rotation_from_quaternion(quaternion_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion [w, x, y, z] (scalar first); normalised here."""
    q = np.asarray(quaternion_wxyz, dtype=float)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_z_to_axis(axis: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector along ``axis`` (body z -> axis)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    b1 = np.cross(helper, a)
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(a, b1)
    return np.stack([b1, b2, a], axis=1)


def desired_attitude(acceleration: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """Attitude a quadrotor needs to follow a desired acceleration [m/s^2] with a yaw [rad].

    Thrust axis b3 = (a + g e3) / |a + g e3|; b2 = b3 x c1 normalised with
    c1 = (cos yaw, sin yaw, 0); b1 = b2 x b3 (the Lee controller's construction).
    Shapes (T, 3), (T,) -> (T, 3, 3).
    """
    acc = np.atleast_2d(np.asarray(acceleration, dtype=float))
    yaw = np.atleast_1d(np.asarray(yaw_rad, dtype=float))
    thrust = acc + np.array([0.0, 0.0, GRAVITY_M_S2])
    b3 = thrust / np.linalg.norm(thrust, axis=-1, keepdims=True)
    c1 = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
    b2 = np.cross(b3, c1)
    b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
    b1 = np.cross(b2, b3)
    return np.stack([b1, b2, b3], axis=-1)


def grown_half_extents(
    half_extents: np.ndarray,
    rotations: np.ndarray,
    radii: np.ndarray,
    body_growth: np.ndarray | None = None,
):
    """Body-frame half extents [m] of the box enclosing the rotated body box (+) the world box of
    radii, plus an optional body-frame growth: ``e + |R|^T r + body_growth``.

    The Minkowski sum of the body box {R b : |b_i| <= e_i} and the world axis-aligned box
    {w : |w_k| <= r_k} is enclosed in the body-aligned box of half extents e + |R|^T r, because
    the body-frame coordinates of any w are R^T w with |(R^T w)_i| <= sum_k |R_ki| r_k. The bound
    is exact when R is a signed permutation (for example the identity). ``body_growth`` (N, 3) or
    (3,) [m] is then added as is, in the body frame (for example an attitude margin); None means
    zero. Works for numpy and JAX arrays: shapes (3,), (N, 3, 3), (N, 3)[, (N, 3)] -> (N, 3).
    """
    abs_rt = abs(rotations).swapaxes(-1, -2)
    grown = half_extents + (abs_rt @ radii[..., None])[..., 0]
    return grown if body_growth is None else grown + body_growth


def box_corners(center: np.ndarray, rotation: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of a box with world centre, rotation and half extents."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return center + (signs * half_extents) @ np.asarray(rotation).T


def mesh_is_closed(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when a triangle mesh bounds a solid: after merging vertices at identical positions and
    dropping faces that repeat a vertex, every directed edge (u, v) of a face occurs exactly once
    and its reverse (v, u) exactly once, i.e. every edge is shared by exactly two faces that
    traverse it in opposite directions (closed and consistently oriented). vertices (V, 3) [m],
    faces (F, 3) int."""
    vertices = np.asarray(vertices, dtype=float).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return False
    _, merged = np.unique(vertices, axis=0, return_inverse=True)
    f = merged.reshape(-1)[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])]
    if len(f) == 0:
        return False
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    unique, counts = np.unique(directed, axis=0, return_counts=True)
    if np.any(counts != 1):
        return False
    reverse = np.unique(directed[:, ::-1], axis=0)
    return bool(np.array_equal(unique, reverse))


def solid_angles(points, triangles, xp=np):
    """Signed solid angles (N, M) [sr] of triangles (M, 3, 3) seen from points (N, 3) [m], by the
    Van Oosterom-Strackee formula tan(omega / 2) = a.(b x c) / (|a||b||c| + (a.b)|c| + (a.c)|b|
    + (b.c)|a|), a, b, c the vertices relative to the point (0 for a point on a vertex). Positive
    for a triangle counter-clockwise seen from the point. ``xp`` is ``numpy`` or ``jax.numpy``."""
    rel = triangles[None] - points[:, None, None]  # (N, M, 3, 3)
    a, b, c = rel[..., 0, :], rel[..., 1, :], rel[..., 2, :]
    la, lb, lc = (xp.sqrt(xp.sum(v * v, -1)) for v in (a, b, c))
    numerator = xp.sum(a * xp.cross(b, c), -1)
    denominator = (
        la * lb * lc + xp.sum(a * b, -1) * lc + xp.sum(a * c, -1) * lb + xp.sum(b * c, -1) * la
    )
    return 2.0 * xp.arctan2(numerator, denominator)


def winding_numbers(points: np.ndarray, triangles: np.ndarray, block: int = 1024) -> np.ndarray:
    """Generalised winding numbers (N,) of a triangle mesh (M, 3, 3) at points (N, 3) [m] (numpy):
    the sum of the signed solid angles / (4 pi); +-1 inside a closed consistently oriented mesh
    (the sign is the orientation's), 0 outside. Evaluated ``block`` points at a time."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    triangles = np.asarray(triangles, dtype=float).reshape(-1, 3, 3)
    out = np.zeros(len(points))
    for start in range(0, len(points), block):
        omega = solid_angles(points[start : start + block], triangles)
        out[start : start + block] = omega.sum(-1) / (4.0 * np.pi)
    return out
