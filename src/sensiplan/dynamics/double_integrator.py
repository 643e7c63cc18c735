"""A tiny closed-loop system with a known sensitivity, used to test the generic code.

A 1-D mass with viscous damping, pushed by a force u and tracking the x component of the
reference with a PID controller that has one integral state xi:

    state q = [x (m), v (m/s)],  params p = [m (kg), c (N s/m)],  gains k = [Kp (1/s^2), Kd (1/s),
    Ki (1/s^3)]
    f(q, u, p)  = [v, (u - c v) / m]
    g(xi, q, r) = x_d - x                                                    (xi in m s)
    h(xi, q, r) = m_c (a_d + Kp (x_d - x) + Kd (v_d - v) + Ki xi) + c_c v_d  (u in N)

At fixed p the closed loop is linear and time invariant, and so is its sensitivity system
(paper eq. 3), so for a polynomial reference the state, Pi, Pi_xi and Theta follow exactly from
one matrix exponential (tests/test_dynamics.py builds it by hand with scipy).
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

DOUBLE_INTEGRATOR_NOMINAL_PARAMS = np.array([2.0, 0.5])
DOUBLE_INTEGRATOR_DELTA_P = np.array([0.2, 0.1])
DOUBLE_INTEGRATOR_GAINS = np.array([16.0, 8.0, 4.0])


def double_integrator_dynamics(q: jax.Array, u: jax.Array, p: jax.Array) -> jax.Array:
    """[dx/dt, dv/dt] of the damped mass."""
    return jnp.stack([q[1], (u[0] - p[1] * q[1]) / p[0]])


def pid_controller_dynamics(
    xi: jax.Array, q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array
) -> jax.Array:
    """d(xi)/dt = x_d - x (integral of the position error)."""
    del p_c, k_c
    return jnp.stack([ref[REF_POSITION][0] - q[0]]) + 0.0 * xi


def pid_controller_output(
    xi: jax.Array, q: jax.Array, ref: jax.Array, p_c: jax.Array, k_c: jax.Array
) -> jax.Array:
    """Force u (1,) [N] from the nominal mass and damping."""
    x_d, v_d, a_d = ref[REF_POSITION][0], ref[REF_VELOCITY][0], ref[REF_ACCELERATION][0]
    acc_cmd = a_d + k_c[0] * (x_d - q[0]) + k_c[1] * (v_d - q[1]) + k_c[2] * xi[0]
    return jnp.stack([p_c[0] * acc_cmd + p_c[1] * v_d])


def _initial_state(ref0: jax.Array, p_c: jax.Array) -> tuple[jax.Array, jax.Array]:
    del p_c
    ref0 = jnp.asarray(ref0)
    return jnp.stack([ref0[REF_POSITION][0], ref0[REF_VELOCITY][0]]), jnp.zeros(1)


def _pose(q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The mass on the world x axis, never rotated."""
    return jnp.stack([q[0], 0.0 * q[0], 0.0 * q[0]]), jnp.eye(3, dtype=q.dtype)


def _reference_pose(ref: jax.Array) -> tuple[jax.Array, jax.Array]:
    x = ref[REF_POSITION][0]
    return jnp.stack([x, 0.0 * x, 0.0 * x]), jnp.eye(3, dtype=ref.dtype)


def make_double_integrator_system() -> ClosedLoopSystem:
    """The damped mass + PID pair above, with delta_p = [0.2 kg, 0.1 N s/m]."""
    return ClosedLoopSystem(
        name="double_integrator",
        state_names=("x", "v"),
        input_names=("force",),
        param_names=("m", "c"),
        controller_state_dim=1,
        dynamics=double_integrator_dynamics,
        controller_dynamics=pid_controller_dynamics,
        controller_output=pid_controller_output,
        initial_state=_initial_state,
        pose=_pose,
        reference_pose=_reference_pose,
        nominal_params=DOUBLE_INTEGRATOR_NOMINAL_PARAMS.copy(),
        default_gains=DOUBLE_INTEGRATOR_GAINS.copy(),
        delta_p=DOUBLE_INTEGRATOR_DELTA_P.copy(),
        input_min=np.array([-100.0]),
        input_max=np.array([100.0]),
        state_groups={"position": (0,), "velocity": (1,)},
        gain_names=("Kp", "Kd", "Ki"),
    )
