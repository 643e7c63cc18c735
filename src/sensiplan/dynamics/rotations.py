"""Quaternion and rotation helpers (pure JAX, differentiable).

Conventions used everywhere in sensiplan:
- quaternions are scalar first, rho = [w, x, y, z], Hamilton product;
- R(rho) maps body-frame coordinates to world-frame coordinates (x_world = R x_body);
- the body angular velocity omega is expressed in the body frame, so
  d(rho)/dt = 1/2 rho (x) [0, omega] and dR/dt = R hat(omega).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def hat(w: jax.Array) -> jax.Array:
    """Skew-symmetric matrix [w]x with hat(w) @ v == cross(w, v); w (3,) -> (3, 3)."""
    return jnp.array(
        [
            [0.0, -w[2], w[1]],
            [w[2], 0.0, -w[0]],
            [-w[1], w[0], 0.0],
        ],
        dtype=w.dtype,
    )


def vee(m: jax.Array) -> jax.Array:
    """Inverse of hat for a skew-symmetric (3, 3) matrix -> (3,)."""
    return jnp.array([m[2, 1], m[0, 2], m[1, 0]])


def quaternion_multiply(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a (x) b of scalar-first quaternions (4,)."""
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quaternion_normalize(rho: jax.Array) -> jax.Array:
    """rho / |rho| for a (4,) quaternion."""
    return rho / jnp.sqrt(jnp.sum(rho * rho))


def quaternion_to_rotation(rho: jax.Array) -> jax.Array:
    """Rotation matrix (3, 3), body to world, of a scalar-first quaternion (normalised here)."""
    w, x, y, z = quaternion_normalize(rho)
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_quaternion(r: jax.Array) -> jax.Array:
    """Unit quaternion (scalar first, w >= 0) of a rotation matrix (3, 3).

    Shepperd's method: of the four algebraically equivalent formulas, the one with the
    largest pivot is used, so the result is accurate for every rotation.
    """
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    pivots = jnp.array([trace, r[0, 0], r[1, 1], r[2, 2]])
    k = jnp.argmax(pivots)
    # Each candidate is 4 * s * q for s = the pivot component; normalise afterwards.
    c0 = jnp.array([1 + trace, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    c1 = jnp.array(
        [r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]]
    )
    c2 = jnp.array(
        [r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1]]
    )
    c3 = jnp.array(
        [r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 - r[0, 0] - r[1, 1] + r[2, 2]]
    )
    q = jnp.stack([c0, c1, c2, c3])[k]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


def quaternion_from_axis_angle(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Unit quaternion of a rotation by angle [rad] about axis (3,) (normalised here)."""
    axis = axis / jnp.linalg.norm(axis)
    half = 0.5 * angle
    return jnp.concatenate([jnp.array([jnp.cos(half)]), jnp.sin(half) * axis])


def rotation_from_thrust_and_yaw(b3: jax.Array, yaw: jax.Array) -> jax.Array:
    """Rotation whose body z axis is b3 (3,) (normalised here) and whose body x axis is the
    projection of the heading [cos yaw, sin yaw, 0] onto the plane normal to b3 (Lee et al. 2010).
    Columns: b1, b2 = b3 x b1c / |b3 x b1c|, b3."""
    # x * rsqrt(x . x) rather than x / norm(x): fewer kernels in the nested derivatives the Lee
    # feed-forward takes of this function (and their linearisation in the sensitivity).
    b3 = b3 * jax.lax.rsqrt(jnp.sum(b3 * b3))
    b1c = jnp.array([jnp.cos(yaw), jnp.sin(yaw), 0.0])
    b2 = jnp.cross(b3, b1c)
    b2 = b2 * jax.lax.rsqrt(jnp.sum(b2 * b2))
    b1 = jnp.cross(b2, b3)
    return jnp.stack([b1, b2, b3], axis=1)
