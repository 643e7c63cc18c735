"""Continuous-time safety: pose tubes, the posed-box growth, and motion between two checks.

Everything here is pure JAX (usable inside jitted edge evaluations) and generic: it only uses the
system's ``pose(q)``; no robot layout is assumed.

**Pose tubes** (`sensiplan.sensitivity.pose_sensitivities`): position radii r_pos (3,) [m]
(world) and body rotation-vector radii r_rot (3,) [rad] from Pi.

**Posed-box growth** (`rotation_growth`). A body point c (relative to the body origin, the centre
of rotation of ``pose``) moves, under a rotation exp([dtheta]x) with |dtheta_i| <= r_i, by
    |(exp([dtheta]x) c - c)_i| <= |(dtheta x c)_i| + (1 - cos phi) |c|
                              <= r_j rho_k + r_k rho_j + |r|^2 / 2 * |rho|      ({i, j, k} cyclic)
with phi = |dtheta| <= |r| and rho_k = max |c_k| over the box (|centre_k| + half_extent_k).
So the box with half extents ``e + |R|^T r_pos + rotation_growth(r_rot)`` (body-aligned at the
nominal pose) encloses every posed box whose position is within r_pos and whose rotation is
within r_rot: the moved box is the hull of its moved corners, each within the bound per body
axis of its nominal place.

**Between two checks** (`motion_margins`). Checked poses k at times t_k (spacing h_k). For a
time tau in [t_k - h_{k-1}/2, t_k + h_k/2], each position component differs from p_k by at most
half the chord to the nearer neighbour plus the linear-interpolation remainder
max|p''| h^2 / 8; the rotation likewise by half the neighbour rotation angle plus its remainder.
The remainders use the discrete second differences of the checked positions and rotation
matrices (the largest of the three around k), doubled (exact for
motion of constant acceleration; the neglected term is third order in h: at h = 2.5 ms and a
jerk of 100 m/s^3 it is below 1e-6 m). Translation margins are world-frame radii (so motion along
x does not grow the box in y), rotation margins enter through `rotation_growth`. The rotation
estimate needs the checks to resolve the turning: where two neighbouring checks are more than
``MAX_RESOLVED_ROTATION_RAD`` (pi/4) apart, a body rate above 31 rad/s at the planners' 25 ms
substeps, the rotation margin is pi, which covers every attitude (a red-team review found
random motions turning about pi per substep escaping the estimate by 228 mm). The angle
between two checks is read in [0, pi], so a turn of more than pi between them (above 125 rad/s
at 25 ms) can read as a small one: the guard assumes less.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

#: Largest rotation between two neighbouring checks [rad] that the motion margin estimates;
#: beyond it the margin covers every attitude (module docstring).
MAX_RESOLVED_ROTATION_RAD = float(np.pi / 4)


def rotation_growth(r_rot, half_extents, center):
    """Body-frame half-extent growth (..., 3) [m] enclosing every rotation within the radii
    r_rot (..., 3) [rad] (body rotation vector, about the body origin) of the box with
    half_extents (3,) around center (3,) (see the module docstring for the bound). Works on
    numpy arrays (in numpy, no JAX dispatch) and on JAX arrays (inside jit)."""
    xp = jnp if isinstance(r_rot, jax.Array) else np
    rho = abs(xp.asarray(center)) + xp.asarray(half_extents)
    r = abs(r_rot)
    first = xp.stack(
        [
            r[..., 1] * rho[2] + r[..., 2] * rho[1],
            r[..., 2] * rho[0] + r[..., 0] * rho[2],
            r[..., 0] * rho[1] + r[..., 1] * rho[0],
        ],
        axis=-1,
    )
    second = 0.5 * xp.sum(r * r, axis=-1, keepdims=True) * xp.sqrt(xp.sum(rho * rho))
    return first + second


def rotation_angle(a: jax.Array, b: jax.Array) -> jax.Array:
    """Angle [rad] (...,) of the rotation a^T b between rotation matrices (..., 3, 3)."""
    cos = 0.5 * (jnp.einsum("...ij,...ij->...", a, b) - 1.0)
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def motion_margins(positions: jax.Array, rotations: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Margins covering the motion between checked poses along the last-but-one axis.

    positions (..., K, 3) [m], rotations (..., K, 3, 3) at K consecutive check times; valid
    (..., K) marks real poses (padding repeats the last real pose, so its chords are zero).
    Returns (world translation radii (..., K, 3) [m], rotation angle radii (..., K) [rad]):
    every pose between t_k - h/2 and t_k + h/2 is within them of pose k (module docstring).
    """
    chord = jnp.abs(jnp.diff(positions, axis=-2))  # (..., K-1, 3)
    angle = rotation_angle(rotations[..., :-1, :, :], rotations[..., 1:, :, :])  # (..., K-1)
    zero_c = jnp.zeros_like(chord[..., :1, :])
    zero_a = jnp.zeros_like(angle[..., :1])
    before_c = jnp.concatenate([zero_c, chord], axis=-2)
    after_c = jnp.concatenate([chord, zero_c], axis=-2)
    before_a = jnp.concatenate([zero_a, angle], axis=-1)
    after_a = jnp.concatenate([angle, zero_a], axis=-1)
    # Second differences (h^2 |p''| estimates), doubled; /8 for the interpolation remainder.
    second = jnp.abs(jnp.diff(positions, n=2, axis=-2))  # (..., K-2, 3)
    second = jnp.concatenate([zero_c, second, zero_c], axis=-2)
    second = jnp.maximum(second, jnp.concatenate([second[..., 1:, :], zero_c], axis=-2))
    second = jnp.maximum(second, jnp.concatenate([zero_c, second[..., :-1, :]], axis=-2))
    # |(R'' c)| <= |R''|_F |c|: the Frobenius norm of R's second difference bounds the rotation
    # part of every body point's remainder per unit lever, like an angle.
    second_r = jnp.diff(rotations, n=2, axis=-3)
    second_a = jnp.sqrt(jnp.sum(second_r * second_r, axis=(-1, -2)))
    second_a = jnp.concatenate([zero_a, second_a, zero_a], axis=-1)
    second_a = jnp.maximum(second_a, jnp.concatenate([second_a[..., 1:], zero_a], axis=-1))
    second_a = jnp.maximum(second_a, jnp.concatenate([zero_a, second_a[..., :-1]], axis=-1))
    translation = 0.5 * jnp.maximum(before_c, after_c) + 2.0 * second / 8.0
    rotation = 0.5 * jnp.maximum(before_a, after_a) + 2.0 * second_a / 8.0
    unresolved = jnp.maximum(before_a, after_a) > MAX_RESOLVED_ROTATION_RAD
    return translation, jnp.where(unresolved, jnp.pi, rotation)


def neighbour_max(values: jax.Array, axis: int = -2) -> jax.Array:
    """Elementwise max of each entry and its two neighbours along ``axis`` (tube radii between
    check times are taken as the larger of the adjacent ones)."""
    values = jnp.moveaxis(values, axis, 0)
    prev = jnp.concatenate([values[:1], values[:-1]], axis=0)
    nxt = jnp.concatenate([values[1:], values[-1:]], axis=0)
    return jnp.moveaxis(jnp.maximum(values, jnp.maximum(prev, nxt)), 0, axis)
