"""Robust edge validity: paper Alg. 2, IsRobust.

An edge (the T samples of one closed-loop rollout with its tubes) is robust when at every sample
the robot box grown by the position radii (r_x, r_y, r_z) is collision-free and inside the
workspace, and every input satisfies ``u - r_u >= u_min`` and ``u + r_u <= u_max``.
The core (`robust_sample_flags`, `robust_samples_ok`) is pure JAX so an estimator can call it
inside its jitted edge evaluation; `robust_edge_check` is the numpy convenience wrapper.

In continuous time (`continuous_pose_flags`, what the rollout estimators use): the nominal
closed loop is checked at every RK4 substep, each substep's box grown by the position tube
(world radii) and the orientation tube (`continuous.rotation_growth`, body frame), both the
largest of the substep and its two neighbours, plus the motion margin to the neighbouring
substeps (`continuous.motion_margins`). Sample k's pose flag covers the substeps of the interval
ending at k, so an edge is robust only if its whole motion is.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.evaluation.continuous import motion_margins, neighbour_max, rotation_growth
from sensiplan.sensitivity.rollout import RolloutOutput
from sensiplan.sensitivity.tubes import pose_tube_radii, tube_radii


def poses_from_states(system: ClosedLoopSystem, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Positions (..., 3) [m] and rotations (..., 3, 3) of states (..., nq), from the system's
    own ``pose`` (pure JAX, any leading shape; compiled once per system and shape)."""
    return _poses_jit(system, jnp.asarray(q))


@partial(jax.jit, static_argnames=("system",))
def _poses_jit(system: ClosedLoopSystem, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    return system.poses(q)


def robust_sample_flags(
    collision_fn: Callable,
    workspace_fn: Callable | None,
    positions: jax.Array,
    rotations: jax.Array,
    r_pos: jax.Array,
    u: jax.Array,
    r_u: jax.Array,
    u_min: jax.Array,
    u_max: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Per-sample (pose_ok (T,), inputs_ok (T,)) booleans, pure JAX.

    collision_fn / workspace_fn: ``(positions (T,3), rotations (T,3,3), radii (T,3)) -> bool (T,)``
    (e.g. ``CollisionChecker.jax_obstacle_free`` and ``.jax_inside_workspace``; workspace_fn may be
    None when collision_fn already checks the workspace, like ``.jax_collision_free``).
    r_pos (T, 3) [m] world position radii; u, r_u (T, nu) inputs and their radii;
    u_min, u_max (nu,).
    """
    pose_ok = collision_fn(positions, rotations, r_pos)
    if workspace_fn is not None:
        pose_ok = pose_ok & workspace_fn(positions, rotations, r_pos)
    inputs_ok = jnp.all((u - r_u >= u_min) & (u + r_u <= u_max), axis=-1)
    return pose_ok, inputs_ok


def robust_samples_ok(
    collision_fn: Callable,
    workspace_fn: Callable | None,
    positions: jax.Array,
    rotations: jax.Array,
    r_pos: jax.Array,
    u: jax.Array,
    r_u: jax.Array,
    u_min: jax.Array,
    u_max: jax.Array,
    mask: jax.Array | None = None,
) -> jax.Array:
    """Scalar bool, pure JAX: every sample with mask True is robust (see `robust_sample_flags`).
    mask (T,) marks the real samples of a padded edge (None = all)."""
    pose_ok, inputs_ok = robust_sample_flags(
        collision_fn, workspace_fn, positions, rotations, r_pos, u, r_u, u_min, u_max
    )
    ok = pose_ok & inputs_ok
    if mask is not None:
        ok = ok | ~mask
    return jnp.all(ok)


def continuous_pose_flags(
    collision_fn: Callable,
    positions: jax.Array,
    rotations: jax.Array,
    r_pos: jax.Array,
    r_rot: jax.Array,
    half_extents: jax.Array,
    center: jax.Array,
    n_sub: int,
) -> jax.Array:
    """Per-sample pose flags (..., T) from dense poses at every substep, pure JAX.

    positions (..., K, 3) [m], rotations (..., K, 3, 3) with K = (T-1) n_sub + 1 (row k n_sub is
    sample k); r_pos (..., K, 3) [m] world position radii and r_rot (..., K, 3) [rad] body
    rotation-vector radii at the substeps (zeros for the robot's own shape); half_extents,
    center (3,) the robot box; collision_fn ``(p (N,3), R (N,3,3), radii (N,3), body_growth
    (N,3)) -> bool (N,)``. Sample 0 covers substep 0; sample k >= 1 the substeps after sample
    k-1 up to k.
    """
    lead, k = positions.shape[:-2], positions.shape[-2]
    translation, angle = motion_margins(positions, rotations)
    radii = neighbour_max(r_pos) + translation
    rot = neighbour_max(r_rot) + angle[..., None]
    growth = rotation_growth(rot, half_extents, center)
    flat = lambda x, shape: x.reshape((-1,) + shape)
    ok = collision_fn(
        flat(positions, (3,)), flat(rotations, (3, 3)), flat(radii, (3,)), flat(growth, (3,))
    ).reshape(lead + (k,))
    t = (k - 1) // n_sub + 1
    inner = jnp.all(ok[..., 1:].reshape(lead + (t - 1, n_sub)), axis=-1)
    return jnp.concatenate([ok[..., :1], inner], axis=-1)


def input_margins(u: jax.Array) -> jax.Array:
    """Margins (..., K, nu) covering how far each input can move between checks at K
    consecutive substeps (axis -2), as ``continuous.motion_margins`` does for positions: half the
    difference to the nearer neighbour plus twice the discrete second difference / 8 (the
    largest of the three around each check). A jump at a sample (the interpolant's snap) is in
    the differences, which makes the margins there larger, not smaller."""
    zero = jnp.zeros_like(u[..., :1, :])
    step = jnp.abs(jnp.diff(u, axis=-2))
    half = 0.5 * jnp.maximum(jnp.concatenate([zero, step], -2), jnp.concatenate([step, zero], -2))
    second = jnp.abs(jnp.diff(u, n=2, axis=-2))
    second = jnp.concatenate([zero, second, zero], axis=-2)
    second = jnp.maximum(second, jnp.concatenate([second[..., 1:, :], zero], axis=-2))
    second = jnp.maximum(second, jnp.concatenate([zero, second[..., :-1, :]], axis=-2))
    return half + 2.0 * second / 8.0


def continuous_input_flags(
    u_dense: jax.Array, r_u_dense: jax.Array, u_min: jax.Array, u_max: jax.Array, n_sub: int
) -> jax.Array:
    """Per-sample input flags (..., T) from the inputs u_dense (..., K, nu) and their tubes at
    every substep (K = (T-1) n_sub + 1), pure JAX: u +- (r_u + ``input_margins``) within
    [u_min, u_max] at every substep; sample 0 covers substep 0, sample k >= 1 the substeps
    after sample k-1 up to k (as ``continuous_pose_flags``)."""
    reach = r_u_dense + input_margins(u_dense)
    ok = jnp.all((u_dense - reach >= u_min) & (u_dense + reach <= u_max), axis=-1)
    lead, k = ok.shape[:-1], ok.shape[-1]
    t = (k - 1) // n_sub + 1
    inner = jnp.all(ok[..., 1:].reshape(lead + (t - 1, n_sub)), axis=-1)
    return jnp.concatenate([ok[..., :1], inner], axis=-1)


def continuous_robust_flags(
    system: ClosedLoopSystem,
    out: RolloutOutput,
    delta_p: jax.Array,
    method: str,
    collision_fn: Callable,
    half_extents: jax.Array,
    center: jax.Array,
    u_min: jax.Array,
    u_max: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(pose_ok, inputs_ok) (..., T) of a dense rollout with sensitivity (``closed_loop_rollout``
    or its batched form, ``dense=True``), and the pose radii r_pos, r_rot (..., K, 3) at its
    substeps they were checked with; pure JAX: the robust check in continuous time that the
    exact estimator and A-Optim share. Poses: every RK4 substep grown by the pose tubes and the
    motion margin (`continuous_pose_flags`); inputs: every substep grown by the tube and the
    input's motion (`continuous_input_flags`), and the side before every sample (the input
    jumps there with the interpolant's snap). T >= 2 samples (ValueError otherwise)."""
    t, k = out.q.shape[-2], out.q_dense.shape[-2]
    if t < 2:  # the motion margins need neighbours; the estimators pad edges to >= 2 samples
        raise ValueError(f"continuous_robust_flags: a rollout of >= 2 samples, got {t}")
    n_sub = (k - 1) // (t - 1)
    positions, rotations = system.poses(out.q_dense)
    r_pos, r_rot = pose_tube_radii(system, out.q_dense, out.Pi_dense, delta_p, method)
    pose_ok = continuous_pose_flags(
        collision_fn, positions, rotations, r_pos, r_rot, half_extents, center, n_sub
    )
    r_u_before = tube_radii(out.Theta_before, delta_p, method)
    inputs_ok = jnp.all(
        (out.u_before - r_u_before >= u_min) & (out.u_before + r_u_before <= u_max), axis=-1
    ) & continuous_input_flags(
        out.u_dense, tube_radii(out.Theta_dense, delta_p, method), u_min, u_max, n_sub
    )
    return pose_ok, inputs_ok, r_pos, r_rot


@dataclass(frozen=True)
class RobustCheck:
    """Outcome of `robust_edge_check`: ``valid``; ``first_invalid`` sample index (-1 when valid);
    ``reason`` ("" | "collision" | "input bounds"); per-sample ``pose_ok`` and ``inputs_ok``."""

    valid: bool
    first_invalid: int
    reason: str
    pose_ok: np.ndarray
    inputs_ok: np.ndarray


def robust_edge_check(
    checker,
    positions: np.ndarray,
    rotations: np.ndarray,
    r_pos: np.ndarray | None,
    u: np.ndarray,
    r_u: np.ndarray | None,
    u_min: np.ndarray,
    u_max: np.ndarray,
    mask: np.ndarray | None = None,
) -> RobustCheck:
    """IsRobust (paper Alg. 2) of one edge, numpy in and out, with the failing sample and why.

    checker: a `sensiplan.scenes.CollisionChecker` (its backend decides jax or coal);
    positions (T, 3) [m], rotations (T, 3, 3), r_pos (T, 3) [m] (None = nominal shape), u (T, nu),
    r_u (T, nu) (None = zero), u_min / u_max (nu,), mask (T,) real samples (None = all).
    """
    positions = np.asarray(positions, dtype=float)
    u = np.asarray(u, dtype=float)
    r_pos = np.zeros_like(positions) if r_pos is None else np.asarray(r_pos, dtype=float)
    r_u = np.zeros_like(u) if r_u is None else np.asarray(r_u, dtype=float)
    pose_ok = checker.collision_free(positions, rotations, r_pos)
    inputs_ok = np.all((u - r_u >= np.asarray(u_min)) & (u + r_u <= np.asarray(u_max)), axis=-1)
    ok = pose_ok & inputs_ok
    if mask is not None:
        ok = ok | ~np.asarray(mask, dtype=bool)
    if ok.all():
        return RobustCheck(True, -1, "", pose_ok, inputs_ok)
    first = int(np.argmin(ok))
    reason = "collision" if not pose_ok[first] else "input bounds"
    return RobustCheck(False, first, reason, pose_ok, inputs_ok)
