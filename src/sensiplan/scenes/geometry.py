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
