"""How fast the closed loop's fastest mode is, and the RK4 step it allows.

The rollouts integrate with a fixed RK4 step. RK4 is stable for h |lambda| up to about 2.8 and
accurate well below it (at h lambda = -1 its one-step factor is 0.375 against exp(-1) = 0.368);
the planners' 0.025 s step gives h |lambda| = 0.44 for the fastest mode of the quadrotor with the
default Lee gains (17.5 1/s at hover). Stiffer gains (a review raised K_Omega_xy from 0.5 to
2.0 N m s/rad: 131 1/s, h |lambda| = 3.3) made the fixed step diverge, giving 86 km tubes.
``stable_step_s`` keeps h |lambda| <= STEP_FACTOR.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import REF_DIM, REF_POSITION, REF_YAW, ClosedLoopSystem

#: h |lambda_max| the step keeps to (0.44 for the default gains at the planners' 0.025 s, 0.61
#: with the "flatness" and "yaw" feed-forwards, whose fastest mode is 24.6 1/s).
STEP_FACTOR = 1.0


# Run once per command: XLA's LLVM optimisation level 0 compiles it in 1.8 instead of 3.0 s of
# CPU (the Lee feed-forward's state derivatives make it a large program).
@partial(jax.jit, static_argnames=("system",),
         compiler_options={"xla_backend_optimization_level": 0})
def _at_rest(system: ClosedLoopSystem, ref: jax.Array, p_c: jax.Array,
             gains: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(Jacobian of the closed loop, inputs u) at the system's initial state on ref."""
    q0, xi0 = system.initial_state(ref, p_c)
    nq = system.state_dim

    def closed_loop(z: jax.Array) -> jax.Array:
        q, xi = z[:nq], z[nq:]
        u = system.controller_output(xi, q, ref, p_c, gains)
        return jnp.concatenate([system.dynamics(q, u, p_c),
                                system.controller_dynamics(xi, q, ref, p_c, gains)])

    z0 = jnp.concatenate([jnp.ravel(q0), jnp.ravel(xi0)])
    return jax.jacfwd(closed_loop)(z0), system.controller_output(xi0, q0, ref, p_c, gains)


def _rest_program(system: ClosedLoopSystem, position: np.ndarray, yaw: float,
                  gains: np.ndarray, p_c: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    ref = np.zeros(REF_DIM)
    ref[REF_POSITION] = np.asarray(position, float)
    ref[REF_YAW] = float(yaw)
    p_c = system.nominal_params if p_c is None else p_c
    jac, inputs = _at_rest(system, jnp.asarray(ref), jnp.asarray(p_c, dtype=jnp.float64),
                           jnp.asarray(gains, dtype=jnp.float64))
    return np.asarray(jac), np.asarray(inputs)


def rest_inputs(
    system: ClosedLoopSystem,
    position: np.ndarray,
    yaw: float,
    gains: np.ndarray,
    p_c: np.ndarray | None = None,
) -> np.ndarray:
    """The inputs u (nu,) the controller commands with the robot at rest on a reference at rest
    at ``position`` (3,) [m] and ``yaw`` [rad] (nominal parameters unless p_c is given): for
    the quadrotor the hover's squared rotor speeds. Outside the input bounds, no trajectory
    can start there."""
    return _rest_program(system, position, yaw, gains, p_c)[1]


def closed_loop_at_rest(
    system: ClosedLoopSystem,
    position: np.ndarray,
    yaw: float,
    gains: np.ndarray,
    p_c: np.ndarray | None = None,
) -> tuple[float, float, np.ndarray]:
    """(``fastest_mode_rate``, growth rate, ``rest_inputs``) from one evaluation of the
    program; the growth rate [1/s] is the largest real part of the same Jacobian's
    eigenvalues: > 0 when the gains make the loop at rest unstable (a small error grows like
    exp(rate t)); inf when the Jacobian is not finite."""
    jac, inputs = _rest_program(system, position, yaw, gains, p_c)
    return _rate(jac), _growth(jac), inputs


def _rate(jac: np.ndarray) -> float:
    if not np.all(np.isfinite(jac)):
        return float("inf")
    return float(np.max(np.abs(np.linalg.eigvals(jac)))) if jac.size else 0.0


def _growth(jac: np.ndarray) -> float:
    if not np.all(np.isfinite(jac)):
        return float("inf")
    return float(np.max(np.linalg.eigvals(jac).real)) if jac.size else 0.0


def fastest_mode_rate(
    system: ClosedLoopSystem,
    position: np.ndarray,
    yaw: float,
    gains: np.ndarray,
    p_c: np.ndarray | None = None,
) -> float:
    """max |eigenvalue| [1/s] of the closed loop's Jacobian d(dq/dt, dxi/dt)/d(q, xi) with the
    robot at rest on a reference at rest at ``position`` (3,) [m] and ``yaw`` [rad] (nominal
    parameters unless p_c is given; gains (nk,))."""
    return _rate(_rest_program(system, position, yaw, gains, p_c)[0])


def stable_step_s(rate_per_s: float, factor: float = STEP_FACTOR) -> float:
    """The largest RK4 step [s] with h |lambda| <= factor for a fastest mode of rate_per_s
    [1/s] (inf for a loop without dynamics)."""
    return float("inf") if rate_per_s <= 0.0 else float(factor) / float(rate_per_s)
