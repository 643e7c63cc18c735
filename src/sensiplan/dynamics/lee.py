"""Lee geometric tracking controller (Lee, Leok, McClamroch, CDC 2010) for the quadrotor.

The controller only ever sees the nominal parameters p_c = [m, x_cx, x_cy, J_x, J_y, J_z] and the
gains k_c = [Kx (3) N/m, Kv (3) N s/m, K_R (3) N m/rad, K_Omega (3) N m s/rad] (diagonal, per axis;
Kx, Kv in world axes, K_R, K_Omega in body axes). It has no internal state (nxi = 0).

With e_x = x - x_d, e_v = v - v_d (world frame, z up):
    A = -Kx e_x - Kv e_v + m g e3 + m a_d,          f = A . R e3           (thrust, N)
    R_d = [b1d, b2d, b3d], b3d = A / |A|, b2d = b3d x b1c / |.|, b1c = [cos yaw_d, sin yaw_d, 0]
    e_R = 1/2 vee(R_d^T R - R^T R_d),  e_W = omega - R^T R_d omega_d
    tau = -K_R e_R - K_W e_W + omega x J omega - J (hat(omega) R^T R_d omega_d - R^T R_d omegadot_d)
The rotor commands are u = M(c)^-1 [f, tau] with the allocation M built about the nominal centre
of mass c = (p_c[1], p_c[2], 0). No saturation is applied here: the planners check u +- r_u
against the input limits instead (paper Alg. 2).

Feed-forward (differential flatness): the attitude the desired trajectory implies is
R_ff(a_d, yaw_d) = rotation with body z along a_d + g e3 and heading yaw_d (independent of m).
omega_d = vee(R_ff^T dR_ff/dt), with dR_ff/dt the directional derivative of R_ff along
(d a_d/dt, d yaw_d/dt) = (j_d, yaw_rate_d), computed exactly with jax.jvp. omegadot_d is the time
derivative of that omega_d along (j_d, snap = 0, yaw_rate_d, yaw_acc_d): the reference carries no
snap, so the snap contribution is left out (it is small for the smooth splines planned here).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.quadrotor import GRAVITY_M_S2, inverse_allocation
from sensiplan.dynamics.rotations import (
    quaternion_to_rotation,
    rotation_from_thrust_and_yaw,
    rotation_to_quaternion,
    vee,
)
from sensiplan.dynamics.system import (
    REF_ACCELERATION,
    REF_DIM,
    REF_JERK,
    REF_POSITION,
    REF_VELOCITY,
    REF_YAW,
    REF_YAW_ACC,
    REF_YAW_RATE,
)

DEFAULT_GAINS = np.array([20.0, 20.0, 25.0, 9.0, 9.0, 12.0, 4.6, 4.6, 0.8, 0.5, 0.5, 0.08])
GAIN_NAMES = (
    "Kx_x", "Kx_y", "Kx_z",
    "Kv_x", "Kv_y", "Kv_z",
    "KR_x", "KR_y", "KR_z",
    "KW_x", "KW_y", "KW_z",
)  # fmt: skip

_E3 = np.array([0.0, 0.0, 1.0])


def feedforward_rotation(acceleration_d: jax.Array, yaw_d: jax.Array) -> jax.Array:
    """Attitude (3, 3) implied by a desired acceleration [m/s^2] and yaw [rad] (flatness)."""
    return rotation_from_thrust_and_yaw(acceleration_d + GRAVITY_M_S2 * _E3, yaw_d)


def desired_body_rate(
    acceleration_d: jax.Array, jerk_d: jax.Array, yaw_d: jax.Array, yaw_rate_d: jax.Array
) -> jax.Array:
    """omega_d (3,) [rad/s] in the desired body frame: vee(R_ff^T dR_ff/dt)."""
    rot, rot_dot = jax.jvp(feedforward_rotation, (acceleration_d, yaw_d), (jerk_d, yaw_rate_d))
    skew = rot.T @ rot_dot
    return vee(0.5 * (skew - skew.T))


def desired_body_rate_and_acceleration(ref: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(omega_d, omegadot_d) [rad/s, rad/s^2] from a reference vector (REF_DIM,); snap taken 0."""
    acc, jerk = ref[REF_ACCELERATION], ref[REF_JERK]
    yaw, yaw_rate, yaw_acc = ref[REF_YAW], ref[REF_YAW_RATE], ref[REF_YAW_ACC]
    return jax.jvp(
        desired_body_rate,
        (acc, jerk, yaw, yaw_rate),
        (jerk, jnp.zeros_like(jerk), yaw_rate, yaw_acc),
    )


def lee_reference_features(ref: jax.Array, p_c: jax.Array, k_c: jax.Array) -> jax.Array:
    """[omega_d (3), omegadot_d (3)]: the state-independent feed-forward of a reference (15,).
    The rollout precomputes it for all stage times (ClosedLoopSystem.reference_features)."""
    del p_c, k_c
    return jnp.concatenate(desired_body_rate_and_acceleration(ref))


def lee_yaw_reference_features(ref: jax.Array, p_c: jax.Array, k_c: jax.Array) -> jax.Array:
    """[omega_d (3), omegadot_d (3)] = [0, 0, yaw_rate_d, 0, 0, yaw_acc_d]: yaw feed-forward only.

    The default. ruckig's jerk-limited splines switch jerk instantly, so the flatness body rate
    (omega_d ~ jerk / g) jumps by up to ~1.5 rad/s at every phase switch and K_Omega turns each
    jump into a torque spike: on random steering edges 60 % then drive a rotor command (with
    its tube) below 0, against 0 % with yaw-only feed-forward, for a tracking error of a few cm
    instead of a few mm. Robust planning checks u +- r_u against the limits, so it needs the
    smooth inputs; the flatness feed-forward stays available (feedforward="flatness")."""
    del p_c, k_c
    zero = jnp.zeros(2, dtype=ref.dtype)
    return jnp.concatenate([zero, ref[REF_YAW_RATE][None], zero, ref[REF_YAW_ACC][None]])


FEEDFORWARD_MODES = ("yaw", "flatness")


def lee_wrench(q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array) -> jax.Array:
    """[f (N), tau (3, N m)] commanded by the Lee controller for state q (13,) and ref (15,)
    (or ref (21,) = [ref, omega_d, omegadot_d] with the feed-forward already computed)."""
    mass = p_c[0]
    inertia = p_c[3:6]
    kx, kv, kr, kw = k_c[0:3], k_c[3:6], k_c[6:9], k_c[9:12]
    pos, vel, omega = q[0:3], q[3:6], q[10:13]
    rot = quaternion_to_rotation(q[6:10])
    e_x = pos - ref[REF_POSITION]
    e_v = vel - ref[REF_VELOCITY]
    force = -kx * e_x - kv * e_v + mass * (GRAVITY_M_S2 * _E3 + ref[REF_ACCELERATION])
    rot_d = rotation_from_thrust_and_yaw(force, ref[REF_YAW])
    thrust = jnp.dot(force, rot[:, 2])
    if ref.shape[0] >= REF_DIM + 6:
        omega_d, omega_dot_d = ref[REF_DIM : REF_DIM + 3], ref[REF_DIM + 3 : REF_DIM + 6]
    else:
        omega_d, omega_dot_d = desired_body_rate_and_acceleration(ref)
    # Small products as elementwise products and sums: XLA fuses them, a dot is its own kernel.
    rel = jnp.sum(rot[:, :, None] * rot_d[:, None, :], axis=0)  # R^T R_d
    err_m = rel.T - rel  # R_d^T R - R^T R_d
    e_r = 0.5 * vee(err_m)
    omega_d_body = jnp.sum(rel * omega_d[None, :], axis=1)
    e_w = omega - omega_d_body
    torque = (
        -kr * e_r
        - kw * e_w
        + jnp.cross(omega, inertia * omega)
        - inertia * (jnp.cross(omega, omega_d_body) - jnp.sum(rel * omega_dot_d[None, :], axis=1))
    )
    return jnp.concatenate([thrust[None], torque])


def lee_controller_output(
    xi: jax.Array, q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array
) -> jax.Array:
    """Squared rotor speeds u (4,) [(rad/s)^2] = M(p_c)^-1 [f, tau] (h of paper eq. 2)."""
    del xi
    wrench = lee_wrench(q, ref, p_c, k_c)
    return inverse_allocation(wrench, p_c[1:3])


def lee_controller_dynamics(
    xi: jax.Array, q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array
) -> jax.Array:
    """dxi/dt of the Lee controller: it has no internal state, shape (0,)."""
    del q, ref, p_c, k_c
    return jnp.zeros_like(xi)


def initial_state_on_reference(ref0: jax.Array, p_c: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(q0 (13,), xi0 (0,)): on the desired position and velocity, in the attitude implied by
    the desired acceleration and yaw, with zero body rate."""
    del p_c
    ref0 = jnp.asarray(ref0)
    rho = rotation_to_quaternion(feedforward_rotation(ref0[REF_ACCELERATION], ref0[REF_YAW]))
    q0 = jnp.concatenate([ref0[REF_POSITION], ref0[REF_VELOCITY], rho, jnp.zeros(3)])
    return q0, jnp.zeros(0)


__all__ = [
    "DEFAULT_GAINS",
    "FEEDFORWARD_MODES",
    "lee_yaw_reference_features",
    "GAIN_NAMES",
    "desired_body_rate",
    "desired_body_rate_and_acceleration",
    "feedforward_rotation",
    "initial_state_on_reference",
    "lee_controller_dynamics",
    "lee_controller_output",
    "lee_reference_features",
    "lee_wrench",
]
