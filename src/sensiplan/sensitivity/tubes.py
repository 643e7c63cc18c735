"""Uncertainty tubes (paper eq. 4) from the closed-loop sensitivities.

For a parameter deviation dp with |dp_j| <= delta_p_j, the first-order deviation of state i is
Pi_i dp. Two radii are offered:
- "ellipsoid" (the paper's): r_i = sqrt(Pi_i W Pi_i^T), W = diag(delta_p^2). It is the exact
  maximum of |Pi_i dp| over the ellipsoid sum_j (dp_j / delta_p_j)^2 <= 1 (Cauchy-Schwarz), so
  it does NOT cover the corners of the parameter box.
- "box": r_i = sum_j |Pi_ij| delta_p_j, the exact maximum of |Pi_i dp| over the whole box.
The same formulas with Theta give the input radii.

Pose tubes: the first-order deviation of the robot's pose (`ClosedLoopSystem.pose`) from
dq = Pi dp is dpos = J_p dq (world frame) and the body rotation vector
dtheta = vee(R^T J_R dq), both by forward-mode autodiff of ``pose`` (no state layout assumed;
for the quadrotor J_p picks the position rows and dtheta = 2 E(rho)^T drho from the quaternion
rows). Their sensitivities (3, np) give ``r_pos`` [m] and ``r_rot`` [rad] by the same formulas.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.sensitivity.rollout import (
    DEFAULT_MAX_STEP_S,
    RolloutState,
    closed_loop_rollout,
    initial_rollout_state,
    pad_reference,
)
from sensiplan.trajectory import DesiredTrajectory

TUBE_METHODS = ("ellipsoid", "box")


def tube_radii(
    sensitivity: jax.Array | np.ndarray,
    delta_p: jax.Array | np.ndarray,
    method: str = "ellipsoid",
) -> jax.Array:
    """Tube radii (..., n) from a sensitivity (..., n, np) (Pi or Theta) and delta_p (np,).

    Units: those of the state (or input) component; delta_p in the parameters' units.
    method "ellipsoid": sqrt(diag(Pi W Pi^T)), W = diag(delta_p^2); "box": sum_j |Pi_ij| delta_p_j.
    Pure JAX, usable inside jit."""
    if method not in TUBE_METHODS:
        raise ValueError(f"tube_radii: method must be one of {TUBE_METHODS}, got {method!r}")
    sens = jnp.asarray(sensitivity)
    dp = jnp.asarray(delta_p)
    if dp.ndim != 1 or sens.shape[-1] != dp.shape[0]:
        raise ValueError(
            f"tube_radii: delta_p shape {dp.shape} does not match sensitivity shape {sens.shape}"
        )
    if method == "ellipsoid":
        return jnp.sqrt(jnp.sum((sens * dp) ** 2, axis=-1))
    return jnp.sum(jnp.abs(sens) * dp, axis=-1)


def pose_sensitivities(
    system: ClosedLoopSystem, q: jax.Array, sensitivity: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(S_pos (..., 3, np) world [m per parameter unit], S_rot (..., 3, np) body [rad per unit])
    of states q (..., nq) with state sensitivities Pi (..., nq, np)."""
    lead = q.shape[:-1]
    flat_q = q.reshape(-1, q.shape[-1])
    flat_pi = sensitivity.reshape((-1,) + sensitivity.shape[-2:])

    def one(qk, pik):
        def column(dq):
            (pos, rot), (dpos, drot) = jax.jvp(system.pose, (qk,), (dq,))
            skew = rot.T @ drot
            dtheta = 0.5 * jnp.array(
                [skew[2, 1] - skew[1, 2], skew[0, 2] - skew[2, 0], skew[1, 0] - skew[0, 1]]
            )
            return dpos, dtheta

        dpos, dtheta = jax.vmap(column, in_axes=1, out_axes=1)(pik)
        return dpos, dtheta

    s_pos, s_rot = jax.vmap(one)(flat_q, flat_pi)
    npar = sensitivity.shape[-1]
    return s_pos.reshape(lead + (3, npar)), s_rot.reshape(lead + (3, npar))


def pose_tube_radii(
    system: ClosedLoopSystem,
    q: jax.Array | np.ndarray,
    sensitivity: jax.Array | np.ndarray,
    delta_p: jax.Array | np.ndarray,
    method: str = "ellipsoid",
) -> tuple[jax.Array, jax.Array]:
    """(r_pos (..., 3) world [m], r_rot (..., 3) body rotation vector [rad]) of states q
    (..., nq) with sensitivities Pi (..., nq, np); pure JAX."""
    s_pos, s_rot = pose_sensitivities(system, jnp.asarray(q), jnp.asarray(sensitivity))
    return tube_radii(s_pos, delta_p, method), tube_radii(s_rot, delta_p, method)


@partial(jax.jit, static_argnames=("system", "method"))
def _pose_tubes_jit(system, q, sensitivity, delta_p, method):
    positions, rotations = system.poses(q)
    r_pos, r_rot = pose_tube_radii(system, q, sensitivity, delta_p, method)
    return positions, rotations, r_pos, r_rot


@dataclass(frozen=True)
class Tubes:
    """Nominal closed-loop run and its uncertainty tubes at the T samples of a trajectory.

    t_s (T,) [s]; q (T, nq) nominal state; u (T, nu) nominal input; r_q (T, nq) state radii;
    r_u (T, nu) input radii; Pi (T, nq, np); Theta (T, nu, np); method "ellipsoid" | "box";
    final: the RolloutState at the last sample (to continue from); positions (T, 3) [m] and
    rotations (T, 3, 3) the nominal poses; r_pos (T, 3) [m] world position radii and r_rot
    (T, 3) [rad] body rotation-vector radii of the pose (None where not computed).
    With ``compute_tubes(..., dense_inputs=True)``: u_dense (K, nu) and r_u_dense (K, nu), the
    input and its radius at every RK4 substep, K = (T-1) substeps + 1, row k substeps being
    sample k (at a sample: the interval after it, as u), ``substeps`` per interval, and
    u_before (T, nu), r_u_before (T, nu) at each sample for the interval that ends there (the
    input jumps at a sample with the interpolant's snap; row 0: as u)."""

    t_s: np.ndarray
    q: np.ndarray
    u: np.ndarray
    r_q: np.ndarray
    r_u: np.ndarray
    Pi: np.ndarray
    Theta: np.ndarray
    method: str = "ellipsoid"
    final: RolloutState | None = None
    positions: np.ndarray | None = None
    rotations: np.ndarray | None = None
    r_pos: np.ndarray | None = None
    r_rot: np.ndarray | None = None
    u_dense: np.ndarray | None = None
    r_u_dense: np.ndarray | None = None
    substeps: int | None = None
    u_before: np.ndarray | None = None
    r_u_before: np.ndarray | None = None

    def group_radii(self, system: ClosedLoopSystem, group: str) -> np.ndarray:
        """Radii (T, k) of a named state group, e.g. "position" -> r_x, r_y, r_z."""
        if group not in system.state_groups:
            raise KeyError(
                f"state group {group!r} unknown for {system.name}; "
                f"known: {sorted(system.state_groups)}"
            )
        return self.r_q[:, list(system.state_groups[group])]


def compute_tubes(
    system: ClosedLoopSystem,
    traj: DesiredTrajectory,
    init: RolloutState | None = None,
    gains: np.ndarray | None = None,
    delta_p: np.ndarray | None = None,
    method: str = "ellipsoid",
    *,
    p_c: np.ndarray | None = None,
    max_step_s: float = DEFAULT_MAX_STEP_S,
    dense_inputs: bool = False,
) -> Tubes:
    """Simulate the nominal closed loop (p = p_c) along traj with its sensitivity, and return
    the tubes. init defaults to the robot on the first desired state with Pi = 0; delta_p
    defaults to system.delta_p; gains to system.default_gains. dense_inputs: also the input
    and its radius at every RK4 substep (``Tubes.u_dense``, ``r_u_dense``): the interpolant's
    snap jumps at samples, and so does u, so the samples alone do not bound the inputs."""
    ref = traj.reference_samples()
    p_nominal = system.nominal_params if p_c is None else np.asarray(p_c, dtype=float)
    if init is None:
        init = initial_rollout_state(system, ref[0], p_nominal)
    dp = system.delta_p if delta_p is None else np.asarray(delta_p, dtype=float)
    if dp.shape != (system.param_dim,) or not np.all(np.isfinite(dp)) or np.any(dp < 0):
        raise ValueError(
            f"compute_tubes: delta_p must be {system.param_dim} finite values >= 0 "
            f"({', '.join(system.param_names)}), got {delta_p!r}"
        )
    # Padded to a bucket length (zero-length intervals are exact identities), so trajectories
    # of other lengths reuse one compiled rollout; the outputs are cut back to the T samples.
    t_len = ref.shape[0]
    ref_padded, intervals_padded = pad_reference(ref, traj.intervals_s(), tubes_bucket(t_len))
    out = closed_loop_rollout(
        system,
        ref_padded,
        intervals_padded,
        init,
        p=p_nominal,
        gains=gains,
        p_c=p_nominal,
        max_step_s=max_step_s,
        with_sensitivity=True,
        dense=dense_inputs,
    )
    positions, rotations, r_pos, r_rot = _pose_tubes_jit(
        system, out.q, out.Pi, jnp.asarray(dp), method
    )
    cut = lambda a: np.asarray(a)[:t_len]
    u_dense = r_u_dense = substeps = u_before = r_u_before = None
    if dense_inputs:
        substeps = (out.u_dense.shape[0] - 1) // (ref_padded.shape[0] - 1)
        k_len = (t_len - 1) * substeps + 1
        u_dense = np.asarray(out.u_dense)[:k_len]
        r_u_dense = np.asarray(tube_radii(out.Theta_dense, dp, method))[:k_len]
        u_before = cut(out.u_before)
        r_u_before = cut(tube_radii(out.Theta_before, dp, method))
    return Tubes(
        t_s=np.asarray(traj.t_s),
        q=cut(out.q),
        u=cut(out.u),
        r_q=cut(tube_radii(out.Pi, dp, method)),
        r_u=cut(tube_radii(out.Theta, dp, method)),
        Pi=cut(out.Pi),
        Theta=cut(out.Theta),
        method=method,
        final=out.final,
        positions=cut(positions),
        rotations=cut(rotations),
        r_pos=cut(r_pos),
        r_rot=cut(r_rot),
        u_dense=u_dense,
        r_u_dense=r_u_dense,
        substeps=substeps,
        u_before=u_before,
        r_u_before=r_u_before,
    )


#: compute_tubes pads a trajectory of T samples to the first of these lengths >= T, beyond the
#: last to a multiple of it: at most 2x the samples, and a handful of compiled rollouts.
TUBES_BUCKETS = (32, 64, 128, 256, 512)


def tubes_bucket(num_samples: int) -> int:
    """The padded length compute_tubes simulates a trajectory of ``num_samples`` samples at."""
    for size in TUBES_BUCKETS:
        if num_samples <= size:
            return size
    last = TUBES_BUCKETS[-1]
    return -(-num_samples // last) * last
