"""A second robot for the whole pipeline: a 3-D point mass (a box that never rotates) under a
per-axis PID controller.

    state q = [x, y, z (m), vx, vy, vz (m/s)],  params p = [m (kg), c (N s/m)],
    gains k = [Kp (3) 1/s^2, Kd (3) 1/s, Ki (3) 1/s^3],  controller state xi (3,) (m s)
    f(q, u, p)  = [v, (u - c v) / m - g e3]                       u (3,): force [N]
    g(xi, q, r) = x_d - x
    h(xi, q, r) = m_c (a_d + g e3 + Kp (x_d - x) + Kd (v_d - v) + Ki xi) + c_c v_d

The controller knows only p_c. Its pose is the position with the identity rotation, and the
pose a reference asks for is the desired position (yaw is ignored). Nothing in the planners,
estimators, tubes or verdicts knows it is not a quadrotor: the tests plan with it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import (
    REF_ACCELERATION,
    REF_POSITION,
    REF_VELOCITY,
    ClosedLoopSystem,
)

GRAVITY_M_S2 = 9.81
POINT_MASS_NOMINAL_PARAMS = np.array([1.0, 0.2])
POINT_MASS_DELTA_P = np.array([0.1, 0.05])
POINT_MASS_GAINS = np.array([25.0, 25.0, 25.0, 10.0, 10.0, 10.0, 2.0, 2.0, 2.0])
POINT_MASS_FORCE_LIMIT_N = 40.0
_E3 = np.array([0.0, 0.0, 1.0])


def point_mass_dynamics(q: jax.Array, u: jax.Array, p: jax.Array) -> jax.Array:
    """dq/dt of the damped point mass under gravity."""
    velocity = q[3:6]
    return jnp.concatenate([velocity, (u - p[1] * velocity) / p[0] - GRAVITY_M_S2 * _E3])


def pid_dynamics(xi, q, ref, p_c, k_c):
    """d(xi)/dt = x_d - x (integral of the position error)."""
    del p_c, k_c
    return ref[REF_POSITION] - q[0:3] + 0.0 * xi


def pid_output(xi, q, ref, p_c, k_c):
    """Force u (3,) [N] from the nominal mass and damping."""
    command = (
        ref[REF_ACCELERATION]
        + GRAVITY_M_S2 * _E3
        + k_c[0:3] * (ref[REF_POSITION] - q[0:3])
        + k_c[3:6] * (ref[REF_VELOCITY] - q[3:6])
        + k_c[6:9] * xi
    )
    return p_c[0] * command + p_c[1] * ref[REF_VELOCITY]


def _initial_state(ref0: jax.Array, p_c: jax.Array) -> tuple[jax.Array, jax.Array]:
    del p_c
    ref0 = jnp.asarray(ref0)
    return jnp.concatenate([ref0[REF_POSITION], ref0[REF_VELOCITY]]), jnp.zeros(3)


def _pose(q: jax.Array) -> tuple[jax.Array, jax.Array]:
    return q[0:3], jnp.eye(3, dtype=q.dtype)


def _reference_pose(ref: jax.Array) -> tuple[jax.Array, jax.Array]:
    return ref[REF_POSITION], jnp.eye(3, dtype=ref.dtype)


def make_point_mass_system() -> ClosedLoopSystem:
    """The point mass + PID pair above; |u| <= 40 N per axis, delta_p = [0.1 kg, 0.05 N s/m]."""
    return ClosedLoopSystem(
        name="point_mass",
        state_names=("x", "y", "z", "vx", "vy", "vz"),
        input_names=("fx", "fy", "fz"),
        param_names=("m", "c"),
        controller_state_dim=3,
        dynamics=point_mass_dynamics,
        controller_dynamics=pid_dynamics,
        controller_output=pid_output,
        initial_state=_initial_state,
        pose=_pose,
        reference_pose=_reference_pose,
        nominal_params=POINT_MASS_NOMINAL_PARAMS.copy(),
        default_gains=POINT_MASS_GAINS.copy(),
        delta_p=POINT_MASS_DELTA_P.copy(),
        input_min=np.full(3, -POINT_MASS_FORCE_LIMIT_N),
        input_max=np.full(3, POINT_MASS_FORCE_LIMIT_N),
        state_groups={"position": (0, 1, 2), "velocity": (3, 4, 5)},
        gain_names=tuple(f"{k}_{a}" for k in ("Kp", "Kd", "Ki") for a in "xyz"),
    )
