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

Feed-forward (omega_d, omegadot_d), FEEDFORWARD_MODES:

* "lee" (default; Lee et al. 2010): the derivatives of the COMMANDED attitude R_d(A, yaw_d),
  omega_d = vee(R_d^T dR_d/dt) and omegadot_d = d(omega_d)/dt, with
      dA/dt   = -Kx e_v - Kv e_a + m j_d,         e_a = a_hat - a_d
      d2A/dt2 = -Kx e_a - Kv e_j + m s_d,         e_j = j_hat - j_d
  where the robot's acceleration and jerk are predicted from the state with the nominal model
  the controller knows: a_hat = (f/m) R e3 - g e3 and
  j_hat = (f_dot/m) R e3 + (f/m) R hat(omega) e3, f_dot = dA/dt . R e3 + A . R hat(omega) e3.
  The first two time derivatives of rotation_from_thrust_and_yaw along (dA/dt, yaw_rate_d,
  d2A/dt2, yaw_acc_d) are exact (closed form, attitude_rate_and_acceleration; the tests
  compare it with nested jax.jvp and finite differences). This feed-forward
  depends on the state, so it is computed inside the controller (g, h) and the system has no
  reference_features; the sensitivities (autodiff of h) include its dependence on q.
* "flatness": the same derivatives of the feed-forward attitude R_ff(a_d, yaw_d) (body z along
  a_d + g e3, independent of the state and of m) along (j_d, s_d, yaw_rate_d, yaw_acc_d),
  precomputed by the rollout for every stage time (reference_features).
* "yaw": omega_d = [0, 0, yaw_rate_d], omegadot_d = [0, 0, yaw_acc_d] (reference_features).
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
    REF_SNAP,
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


def _skew_vee(rot: jax.Array, rot_dot: jax.Array) -> jax.Array:
    """vee(R^T dR/dt) (3,): the body rate of a rotation R(t), from the three entries
    (R^T dR)_21, _02, _10 = col_2(R) . col_1(dR), col_0(R) . col_2(dR), col_1(R) . col_0(dR)
    (R^T dR is skew for a rotation; the other three entries would only repeat these)."""
    return jnp.sum(rot[:, jnp.array([2, 0, 1])] * rot_dot[:, jnp.array([1, 2, 0])], axis=0)


def _attitude_and_rate(
    thrust_dir: jax.Array, yaw: jax.Array, thrust_dir_dot: jax.Array, yaw_rate: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(R, omega): R = rotation_from_thrust_and_yaw(thrust_dir, yaw) and its body rate
    vee(R^T dR/dt) along (d thrust_dir/dt, d yaw/dt), exact (jax.jvp)."""
    rot, rot_dot = jax.jvp(
        rotation_from_thrust_and_yaw, (thrust_dir, yaw), (thrust_dir_dot, yaw_rate)
    )
    return rot, _skew_vee(rot, rot_dot)


def _unit_and_derivatives(
    c: jax.Array, c_dot: jax.Array, c_ddot: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """n = c / |c| (3,) and its first two time derivatives, given c and its first two:
    with s1 = n . c' (= d|c|/dt) and s2 = n' . c' + n . c'' (= d s1/dt),
    n' = (c' - n s1) / |c| and n'' = (c'' - n' s1 - n s2) / |c| - n' s1 / |c|."""
    inv = jax.lax.rsqrt(jnp.sum(c * c))
    unit = c * inv
    s1 = jnp.sum(unit * c_dot)
    unit_dot = (c_dot - unit * s1) * inv
    s2 = jnp.sum(unit_dot * c_dot) + jnp.sum(unit * c_ddot)
    unit_ddot = (c_ddot - unit_dot * s1 - unit * s2) * inv - unit_dot * (s1 * inv)
    return unit, unit_dot, unit_ddot


def attitude_rate_and_acceleration(
    thrust_dir: jax.Array,
    thrust_dir_dot: jax.Array,
    thrust_dir_ddot: jax.Array,
    yaw: jax.Array,
    yaw_rate: jax.Array,
    yaw_acc: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(R, omega, omegadot) of R(t) = rotation_from_thrust_and_yaw(b(t), yaw(t)) given b and its
    first two time derivatives (3,) and yaw, yaw rate, yaw acceleration: omega = vee(R^T dR/dt)
    [rad/s], omegadot its time derivative [rad/s^2].

    Closed form. With b3 = b / |b| (and b3', b3'' by hand), h = [cos yaw, sin yaw, 0],
    h_perp = [-sin yaw, cos yaw, 0], c = h . b3, s = |b3 x h| = sqrt(1 - c^2),
    b2 = b3 x h / s and b1 = b2 x b3 (the columns of R):
        omega_x = -b2 . b3',  omega_y = b1 . b3',
        omega_z = c omega_x / s + yaw' b3_z / s^2     (from d/dt (b2 . h) = 0),
    and, since b1' = omega_z b2 - omega_y b3 and b2' = omega_x b3 - omega_z b1,
        omega_x' = omega_y omega_z - b2 . b3'',  omega_y' = b1 . b3'' - omega_x omega_z,
        omega_z' = d/dt of omega_z with c' = yaw' h_perp . b3 + h . b3', s' = -c c' / s.
    This runs inside every RK4 stage of the "lee" feed-forward and its sensitivity tangents:
    half the operations of differentiating the three columns twice (the previous closed form;
    docs/results.md). The tests compare it with the nested jax.jvp of
    rotation_from_thrust_and_yaw and with finite differences."""
    b3, b3_dot, b3_ddot = _unit_and_derivatives(thrust_dir, thrust_dir_dot, thrust_dir_ddot)
    cos_yaw, sin_yaw = jnp.cos(yaw), jnp.sin(yaw)
    zero = jnp.zeros_like(cos_yaw)
    heading = jnp.stack([cos_yaw, sin_yaw, zero])
    side = jnp.cross(b3, heading)
    inv_s = jax.lax.rsqrt(jnp.sum(side * side))
    b2 = side * inv_s
    b1 = jnp.cross(b2, b3)
    rot = jnp.stack([b1, b2, b3], axis=1)
    c = jnp.sum(heading * b3)
    # the heading's rate along b3: h' . b3 = yaw' h_perp . b3
    c_dot = yaw_rate * (cos_yaw * b3[1] - sin_yaw * b3[0]) + jnp.sum(heading * b3_dot)
    s_dot_over_s = -c * c_dot * inv_s * inv_s
    omega_x = -jnp.sum(b2 * b3_dot)
    omega_y = jnp.sum(b1 * b3_dot)
    z_term = yaw_rate * b3[2] * inv_s * inv_s
    omega_z = c * omega_x * inv_s + z_term
    omega_x_dot = omega_y * omega_z - jnp.sum(b2 * b3_ddot)
    omega_y_dot = jnp.sum(b1 * b3_ddot) - omega_x * omega_z
    omega_z_dot = (
        (c_dot * omega_x + c * omega_x_dot) * inv_s
        - c * omega_x * inv_s * s_dot_over_s
        + (yaw_acc * b3[2] + yaw_rate * b3_dot[2]) * inv_s * inv_s
        - 2.0 * z_term * s_dot_over_s
    )
    omega = jnp.stack([omega_x, omega_y, omega_z])
    omega_dot = jnp.stack([omega_x_dot, omega_y_dot, omega_z_dot])
    return rot, omega, omega_dot


def desired_body_rate(
    acceleration_d: jax.Array, jerk_d: jax.Array, yaw_d: jax.Array, yaw_rate_d: jax.Array
) -> jax.Array:
    """omega_d (3,) [rad/s] in the desired body frame: vee(R_ff^T dR_ff/dt) (flatness)."""
    return _attitude_and_rate(acceleration_d + GRAVITY_M_S2 * _E3, yaw_d, jerk_d, yaw_rate_d)[1]


def desired_body_rate_and_acceleration(ref: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(omega_d, omegadot_d) [rad/s, rad/s^2] of the flatness attitude R_ff(a_d, yaw_d) from a
    reference vector (REF_DIM,): derivatives along (j_d, s_d, yaw_rate_d, yaw_acc_d)."""
    _, omega, omega_dot = attitude_rate_and_acceleration(
        ref[REF_ACCELERATION] + GRAVITY_M_S2 * _E3,
        ref[REF_JERK],
        ref[REF_SNAP],
        ref[REF_YAW],
        ref[REF_YAW_RATE],
        ref[REF_YAW_ACC],
    )
    return omega, omega_dot


def lee_reference_features(ref: jax.Array, p_c: jax.Array, k_c: jax.Array) -> jax.Array:
    """[omega_d (3), omegadot_d (3)] of the flatness feed-forward (state-independent) for a
    reference (REF_DIM,). The rollout precomputes it for all stage times
    (ClosedLoopSystem.reference_features)."""
    del p_c, k_c
    return jnp.concatenate(desired_body_rate_and_acceleration(ref))


def lee_yaw_reference_features(ref: jax.Array, p_c: jax.Array, k_c: jax.Array) -> jax.Array:
    """[omega_d (3), omegadot_d (3)] = [0, 0, yaw_rate_d, 0, 0, yaw_acc_d]: yaw feed-forward only
    (feedforward="yaw"). History: it was the default while the steering's jerk-limited splines
    switched jerk instantly, which made the flatness body rate jump at every switch."""
    del p_c, k_c
    zero = jnp.zeros(2, dtype=ref.dtype)
    return jnp.concatenate([zero, ref[REF_YAW_RATE][None], zero, ref[REF_YAW_ACC][None]])


FEEDFORWARD_MODES = ("lee", "yaw", "flatness")
DEFAULT_FEEDFORWARD = "lee"
# The rollout precomputes these state-independent feed-forwards (reference_features); "lee"
# depends on the state and is computed inside the controller.
REFERENCE_FEATURES = {"yaw": lee_yaw_reference_features, "flatness": lee_reference_features}


def commanded_force(q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array) -> jax.Array:
    """A = -Kx e_x - Kv e_v + m (g e3 + a_d) (3,) [N]: the force the controller asks for."""
    kx, kv = k_c[0:3], k_c[3:6]
    e_x = q[0:3] - ref[REF_POSITION]
    e_v = q[3:6] - ref[REF_VELOCITY]
    return -kx * e_x - kv * e_v + p_c[0] * (GRAVITY_M_S2 * _E3 + ref[REF_ACCELERATION])


def commanded_attitude(q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array) -> jax.Array:
    """R_d (3, 3): body z along the commanded force A, heading yaw_d (the attitude in e_R)."""
    return rotation_from_thrust_and_yaw(commanded_force(q, ref, p_c, k_c), ref[REF_YAW])


def commanded_attitude_feedforward(
    q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(A, R_d, omega_d, omegadot_d) of the "lee" feed-forward: omega_d = vee(R_d^T dR_d/dt),
    omegadot_d its derivative, along dA/dt and d2A/dt2 from the nominal model's predicted
    acceleration and jerk (module docstring). q (13,), ref (REF_DIM,)."""
    mass = p_c[0]
    kx, kv = k_c[0:3], k_c[3:6]
    vel, omega = q[3:6], q[10:13]
    rot = quaternion_to_rotation(q[6:10])
    force = commanded_force(q, ref, p_c, k_c)
    b3 = rot[:, 2]
    b3_dot = rot[:, 0] * omega[1] - rot[:, 1] * omega[0]  # R hat(omega) e3
    thrust = jnp.sum(force * b3)
    e_v = vel - ref[REF_VELOCITY]
    e_a = thrust / mass * b3 - GRAVITY_M_S2 * _E3 - ref[REF_ACCELERATION]
    force_dot = -kx * e_v - kv * e_a + mass * ref[REF_JERK]
    thrust_dot = jnp.sum(force_dot * b3) + jnp.sum(force * b3_dot)
    e_j = (thrust_dot * b3 + thrust * b3_dot) / mass - ref[REF_JERK]
    force_ddot = -kx * e_a - kv * e_j + mass * ref[REF_SNAP]
    rot_d, omega_d, omega_dot_d = attitude_rate_and_acceleration(
        force, force_dot, force_ddot, ref[REF_YAW], ref[REF_YAW_RATE], ref[REF_YAW_ACC]
    )
    return force, rot_d, omega_d, omega_dot_d


def lee_wrench(
    q: jax.Array,
    ref: jax.Array,
    p_c: jax.Array,
    k_c: jax.Array,
    feedforward: str = DEFAULT_FEEDFORWARD,
) -> jax.Array:
    """[f (N), tau (3, N m)] commanded by the Lee controller for state q (13,) and ref (REF_DIM,)
    with the feed-forward `feedforward` (module docstring). For "yaw" and "flatness" the ref may
    also be (REF_DIM + 6,) = [ref, omega_d, omegadot_d] with the feed-forward precomputed."""
    if feedforward not in FEEDFORWARD_MODES:
        raise ValueError(f"lee_wrench: feedforward must be one of {FEEDFORWARD_MODES}")
    inertia = p_c[3:6]
    kr, kw = k_c[6:9], k_c[9:12]
    omega = q[10:13]
    rot = quaternion_to_rotation(q[6:10])
    if feedforward == "lee":
        force, rot_d, omega_d, omega_dot_d = commanded_attitude_feedforward(q, ref, p_c, k_c)
    else:
        force = commanded_force(q, ref, p_c, k_c)
        rot_d = rotation_from_thrust_and_yaw(force, ref[REF_YAW])
        if ref.shape[0] >= REF_DIM + 6:
            omega_d, omega_dot_d = ref[REF_DIM : REF_DIM + 3], ref[REF_DIM + 3 : REF_DIM + 6]
        else:
            feats = REFERENCE_FEATURES[feedforward](ref[:REF_DIM], p_c, k_c)
            omega_d, omega_dot_d = feats[0:3], feats[3:6]
    thrust = jnp.dot(force, rot[:, 2])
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
    xi: jax.Array,
    q: jax.Array,
    ref: jax.Array,
    p_c: jax.Array,
    k_c: jax.Array,
    feedforward: str = DEFAULT_FEEDFORWARD,
) -> jax.Array:
    """Squared rotor speeds u (4,) [(rad/s)^2] = M(p_c)^-1 [f, tau] (h of paper eq. 2)."""
    del xi
    wrench = lee_wrench(q, ref, p_c, k_c, feedforward)
    return inverse_allocation(wrench, p_c[1:3])


def lee_controller_dynamics(
    xi: jax.Array, q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array
) -> jax.Array:
    """dxi/dt of the Lee controller: it has no internal state, shape (0,)."""
    del q, ref, p_c, k_c
    return jnp.zeros_like(xi)


def reference_pose(ref: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The pose a reference sample asks for: desired position (3,) [m] and the attitude (3, 3)
    implied by the desired acceleration and yaw (flatness)."""
    return ref[REF_POSITION], feedforward_rotation(ref[REF_ACCELERATION], ref[REF_YAW])


def initial_state_on_reference(ref0: jax.Array, p_c: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(q0 (13,), xi0 (0,)): on the desired position and velocity, in the attitude implied by
    the desired acceleration and yaw, turning at the body rate that attitude has (flatness,
    from the desired jerk and yaw rate; zero for a reference at rest), so that a reference
    that starts in motion starts without a transient."""
    del p_c
    ref0 = jnp.asarray(ref0)
    acceleration, yaw = ref0[REF_ACCELERATION], ref0[REF_YAW]
    rho = rotation_to_quaternion(feedforward_rotation(acceleration, yaw))
    omega = desired_body_rate(acceleration, ref0[REF_JERK], yaw, ref0[REF_YAW_RATE])
    q0 = jnp.concatenate([ref0[REF_POSITION], ref0[REF_VELOCITY], rho, omega])
    return q0, jnp.zeros(0)


__all__ = [
    "DEFAULT_FEEDFORWARD",
    "DEFAULT_GAINS",
    "FEEDFORWARD_MODES",
    "GAIN_NAMES",
    "reference_pose",
    "REFERENCE_FEATURES",
    "attitude_rate_and_acceleration",
    "commanded_attitude",
    "commanded_attitude_feedforward",
    "commanded_force",
    "desired_body_rate",
    "desired_body_rate_and_acceleration",
    "feedforward_rotation",
    "initial_state_on_reference",
    "lee_controller_dynamics",
    "lee_controller_output",
    "lee_reference_features",
    "lee_wrench",
    "lee_yaw_reference_features",
]
