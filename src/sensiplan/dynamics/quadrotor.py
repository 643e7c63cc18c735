"""Quadrotor with an uncertain centre-of-mass offset (paper Sect. V-A).

State q (13): [x y z | vx vy vz | qw qx qy qz | wx wy wz]
    position of the geometric centre O_B in the world frame [m], its velocity in the world
    frame [m/s], the unit quaternion rho (scalar first, body -> world) and the body angular
    velocity omega expressed in the body frame [rad/s]. World frame ENU, z up.
Inputs u (4): squared rotor speeds [(rad/s)^2], "+" layout: rotor 1 on +x_B, 2 on +y_B,
    3 on -x_B, 4 on -y_B; rotors 1 and 3 give +z yaw torque.
Parameters p (6): [m, x_cx, x_cy, J_x, J_y, J_z] — mass [kg], centre-of-mass offset from O_B in
    the body frame [m] (x_cz = 0, not uncertain), principal inertia about the centre of mass
    [kg m^2].

Dynamics (paper eq. 5-6). With c = [x_cx, x_cy, 0], e3 = [0, 0, 1], g_B = R^T e3:
    f_tot = f e3 - m g g_B - m [w]x [w]x c
    tau_tot = tau - m g [c]x g_B - [w]x (J - m [c]x [c]x) w
    S [alpha; eta] = [f_tot; tau_tot],  S = [[m I, -m [c]x], [m [c]x, J - m [c]x [c]x]]
f and tau are the rotor thrust and torques about O_B. alpha is the inertial acceleration of O_B
expressed in the BODY frame (the Newton equation about a non-centroid point, written in body
axes: it contains no omega x v term), so with v in the world frame  dv/dt = R alpha.
eta = d(omega)/dt. The paper prints the gyroscopic inertia as J - [c]x[c]x; the factor m is
restored here (it is dimensionally required and is what S contains). The authors' code has a
suspect sign on that term; this module follows the paper.

S is inverted in closed form: its Schur complement is J itself, so
    eta = J^-1 (tau_tot - c x f_tot),   alpha = f_tot / m + c x eta,
which tests check against a dense solve of S.

Inside f the quaternion is normalised (rho / |rho|) for the rotation, so a drift in its norm
does not corrupt the forces; the kinematics d(rho)/dt = 1/2 rho (x) [0, omega] use rho itself,
which keeps the attitude rate exact whatever the norm.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.rotations import quaternion_multiply, quaternion_to_rotation
from sensiplan.dynamics.system import ClosedLoopSystem

GRAVITY_M_S2 = 9.81
ARM_LENGTH_M = 0.23
THRUST_COEFF_N_PER_U = 5.9e-4  # thrust per rotor = kf * u  [N / (rad/s)^2]
DRAG_TORQUE_COEFF_NM_PER_U = 1e-5  # yaw drag torque per rotor = km * u  [N m / (rad/s)^2]
# Rotor positions in the body frame (x, y), "+" layout, and their yaw torque signs.
ROTOR_POSITIONS_M = np.array(
    [[ARM_LENGTH_M, 0.0], [0.0, ARM_LENGTH_M], [-ARM_LENGTH_M, 0.0], [0.0, -ARM_LENGTH_M]]
)
ROTOR_YAW_SIGNS = np.array([1.0, -1.0, 1.0, -1.0])

NOMINAL_PARAMS = np.array([1.113, 0.0, 0.0, 0.015, 0.015, 0.007])
DELTA_P = np.array([0.07 * 1.113, 0.03, 0.03, 0.1 * 0.015, 0.1 * 0.015, 0.1 * 0.007])
#: The centre-of-mass offsets' hover limit [m]: with no yaw torque each rotor pair carries half
#: the weight W, and the pitch balance about the CoM asks T1 - T3 = x_c W / L, so the rotor on
#: the far side has T3 = W / 4 - x_c W / (2 L) >= 0 only for |x_c| <= L / 2 (likewise y).
COM_OFFSET_LIMIT_M = ARM_LENGTH_M / 2.0
# Exclusive physical bounds of p: mass and inertias > 0, the CoM offsets within the hover limit
# (mass and inertia have no upper bound here: the input bounds refuse what the rotors cannot
# lift).
PARAM_LOWER_BOUNDS = np.array([0.0, -COM_OFFSET_LIMIT_M, -COM_OFFSET_LIMIT_M, 0.0, 0.0, 0.0])
PARAM_UPPER_BOUNDS = np.array([np.inf, COM_OFFSET_LIMIT_M, COM_OFFSET_LIMIT_M, np.inf, np.inf,
                               np.inf])  # fmt: skip
INPUT_MIN = np.zeros(4)
INPUT_MAX = np.full(4, 20000.0)

STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")
INPUT_NAMES = ("u1", "u2", "u3", "u4")
PARAM_NAMES = ("m", "x_cx", "x_cy", "J_x", "J_y", "J_z")
STATE_GROUPS = {
    "position": (0, 1, 2),
    "velocity": (3, 4, 5),
    "orientation": (6, 7, 8, 9),
    "angular_velocity": (10, 11, 12),
}


def allocation_matrix(com_xy: jax.Array) -> jax.Array:
    """(4, 4) map from squared rotor speeds u to [f, tau_x, tau_y, tau_z]: total thrust [N]
    and rotor torques [N m] about the point (com_xy[0], com_xy[1], 0) of the body frame.

    tau = sum_i (r_i - c) x (0, 0, kf u_i) + km s_i u_i e3 for rotor positions r_i."""
    com_xy = jnp.asarray(com_xy)
    arm = jnp.asarray(ROTOR_POSITIONS_M) - com_xy[None, :]
    kf = THRUST_COEFF_N_PER_U
    return jnp.stack(
        [
            jnp.full(4, kf),
            kf * arm[:, 1],
            -kf * arm[:, 0],
            DRAG_TORQUE_COEFF_NM_PER_U * jnp.asarray(ROTOR_YAW_SIGNS),
        ]
    )


def inverse_allocation(wrench: jax.Array, com_xy: jax.Array) -> jax.Array:
    """Squared rotor speeds u (4,) producing wrench = [f (N), tau (3, N m)] about the point
    (com_xy, 0): the closed-form inverse of allocation_matrix(com_xy) for the "+" layout.

    Moving the reference point only adds c x (f e3) to the torque, so tau_O = tau_c + c x f e3
    is formed first and the symmetric "+" allocation about O_B is inverted by hand."""
    thrust = wrench[0]
    tau_x = wrench[1] + com_xy[1] * thrust  # torque about O_B
    tau_y = wrench[2] - com_xy[0] * thrust
    total = thrust / THRUST_COEFF_N_PER_U
    yaw = wrench[3] / DRAG_TORQUE_COEFF_NM_PER_U
    roll = tau_x / (THRUST_COEFF_N_PER_U * ARM_LENGTH_M)  # u2 - u4
    pitch = tau_y / (THRUST_COEFF_N_PER_U * ARM_LENGTH_M)  # u3 - u1
    odd = 0.5 * (total + yaw)  # u1 + u3
    even = 0.5 * (total - yaw)  # u2 + u4
    return 0.5 * jnp.stack([odd - pitch, even + roll, odd + pitch, even - roll])


def hover_input(params: np.ndarray = NOMINAL_PARAMS) -> np.ndarray:
    """Squared rotor speeds (4,) that hold a CoM-centred quadrotor of mass params[0] still."""
    return np.full(4, params[0] * GRAVITY_M_S2 / (4 * THRUST_COEFF_N_PER_U))


def body_accelerations(q: jax.Array, u: jax.Array, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(alpha, eta): inertial acceleration of O_B in body axes [m/s^2] and angular acceleration
    [rad/s^2] from S [alpha; eta] = [f_tot; tau_tot] (paper Sect. V-A), solved in closed form."""
    mass = p[0]
    com = jnp.stack([p[1], p[2], jnp.zeros_like(p[1])])
    inertia = jnp.stack([p[3], p[4], p[5]])
    omega = q[10:13]
    rot = quaternion_to_rotation(q[6:10])
    # allocation_matrix(0) @ u as an elementwise product and sum (XLA fuses it; a 4x4 dot
    # would be a separate kernel)
    wrench = jnp.sum(allocation_matrix(jnp.zeros(2)) * u[None, :], axis=1)
    thrust, torque = wrench[0], wrench[1:4]
    gravity_body = rot[2, :]  # R^T e3
    f_tot = (
        thrust * jnp.array([0.0, 0.0, 1.0])
        - mass * GRAVITY_M_S2 * gravity_body
        - mass * jnp.cross(omega, jnp.cross(omega, com))
    )
    # (J - m [c]x [c]x) w = J w - m c x (c x w)
    inertia_o_omega = inertia * omega - mass * jnp.cross(com, jnp.cross(com, omega))
    tau_tot = (
        torque
        - mass * GRAVITY_M_S2 * jnp.cross(com, gravity_body)
        - jnp.cross(omega, inertia_o_omega)
    )
    eta = (tau_tot - jnp.cross(com, f_tot)) / inertia
    alpha = f_tot / mass + jnp.cross(com, eta)
    return alpha, eta


def spatial_inertia(p: jax.Array) -> jax.Array:
    """The paper's 6x6 spatial inertia S (used by tests to check the closed-form solve)."""
    from sensiplan.dynamics.rotations import hat

    mass = p[0]
    com_hat = hat(jnp.stack([p[1], p[2], jnp.zeros_like(p[1])]))
    inertia = jnp.diag(jnp.stack([p[3], p[4], p[5]]))
    top = jnp.concatenate([mass * jnp.eye(3), -mass * com_hat], axis=1)
    bottom = jnp.concatenate([mass * com_hat, inertia - mass * com_hat @ com_hat], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def quadrotor_dynamics(q: jax.Array, u: jax.Array, p: jax.Array) -> jax.Array:
    """dq/dt (13,) of the quadrotor (paper eq. 6); state q (13,), inputs u (4,), params p (6,)."""
    alpha, eta = body_accelerations(q, u, p)
    rot = quaternion_to_rotation(q[6:10])
    omega = q[10:13]
    rho_dot = 0.5 * quaternion_multiply(q[6:10], jnp.concatenate([jnp.zeros(1), omega]))
    world_acc = jnp.sum(rot * alpha[None, :], axis=1)  # R alpha, fusible (no dot kernel)
    return jnp.concatenate([q[3:6], world_acc, rho_dot, eta])


_SYSTEM_CACHE: dict[tuple, ClosedLoopSystem] = {}
# ClosedLoopSystem.name per Lee feed-forward mode. "quadrotor" stays the yaw-only closed loop
# that the shipped GRU (models/default) was trained on.
SYSTEM_NAMES = {
    "lee": "quadrotor-lee-ff",
    "flatness": "quadrotor-flatness-ff",
    "yaw": "quadrotor",
}


def quadrotor_pose(q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Body origin position (3,) [m] and rotation (3, 3) of a state (13,) (world frame)."""
    return q[0:3], quaternion_to_rotation(q[6:10])


def make_quadrotor_system(
    delta_p: np.ndarray | None = None,
    gains: np.ndarray | None = None,
    input_min: np.ndarray | None = None,
    input_max: np.ndarray | None = None,
    feedforward: str = "lee",
) -> ClosedLoopSystem:
    """The quadrotor of paper Sect. V-A tracked by the Lee controller (dynamics/lee.py).

    delta_p (6,) uncertainty half-ranges [kg, m, m, kg m^2 x3] (default: reference values);
    gains (12,) [Kx (N/m), Kv (N s/m), K_R (N m/rad), K_Omega (N m s/rad)] per axis;
    input_min/max (4,) squared rotor speed limits [(rad/s)^2]; feedforward (dynamics/lee.py):
    "lee" (default: omega_d, omegadot_d are the derivatives of the commanded attitude R_d,
    state-dependent, computed inside the controller), "flatness" (derivatives of the attitude
    R_ff(a_d, yaw_d) along jerk and snap) or "yaw" (omega_d = yaw rate only). Each mode has
    its own system name (SYSTEM_NAMES), which the GRU model cards record and check.

    Equal arguments return the same instance: a system is a static argument of the jitted
    rollout, compared by identity, so a fresh instance would mean a fresh compilation.
    """
    from sensiplan.dynamics import lee

    if feedforward not in lee.FEEDFORWARD_MODES:
        raise ValueError(
            f"make_quadrotor_system: feedforward must be one of {lee.FEEDFORWARD_MODES}, "
            f"got {feedforward!r}"
        )

    def _vector(value, default, n, name):
        out = np.array(default if value is None else value, dtype=float)
        if out.shape != (n,) or not np.all(np.isfinite(out)):
            raise ValueError(
                f"make_quadrotor_system: {name} must be {n} finite numbers, got {value!r}"
            )
        return out

    vectors = (
        _vector(gains, lee.DEFAULT_GAINS, 12, "gains"),
        _vector(delta_p, DELTA_P, 6, "delta_p"),
        _vector(input_min, INPUT_MIN, 4, "input_min"),
        _vector(input_max, INPUT_MAX, 4, "input_max"),
    )
    key = (feedforward,) + tuple(v.tobytes() for v in vectors)
    if key not in _SYSTEM_CACHE:
        _SYSTEM_CACHE[key] = _build_quadrotor_system(*vectors, feedforward)
    return _SYSTEM_CACHE[key]


def _build_quadrotor_system(gains, delta_p, input_min, input_max, feedforward):
    from sensiplan.dynamics import lee

    def controller_output(xi, q, ref, p_c, k_c):
        # "yaw" / "flatness": the rollout passes [ref, omega_d, omegadot_d] (reference_features);
        # a bare (REF_DIM,) reference gets them computed inside, the same controller either way.
        return lee.lee_controller_output(xi, q, ref, p_c, k_c, feedforward)

    for vector in (gains, delta_p, input_min, input_max):
        vector.setflags(write=False)  # shared by every caller of the cached instance
    return ClosedLoopSystem(
        name=SYSTEM_NAMES[feedforward],
        state_names=STATE_NAMES,
        input_names=INPUT_NAMES,
        param_names=PARAM_NAMES,
        controller_state_dim=0,
        dynamics=quadrotor_dynamics,
        controller_dynamics=lee.lee_controller_dynamics,
        controller_output=controller_output,
        initial_state=lee.initial_state_on_reference,
        pose=quadrotor_pose,
        reference_pose=lee.reference_pose,
        nominal_params=NOMINAL_PARAMS.copy(),
        default_gains=gains,
        delta_p=delta_p,
        input_min=input_min,
        input_max=input_max,
        state_groups=dict(STATE_GROUPS),
        gain_names=lee.GAIN_NAMES,
        reference_features=lee.REFERENCE_FEATURES.get(feedforward),
        param_lower_bounds=PARAM_LOWER_BOUNDS.copy(),
        param_upper_bounds=PARAM_UPPER_BOUNDS.copy(),
        input_lower_bounds=np.zeros(4),  # squared rotor speeds
    )
