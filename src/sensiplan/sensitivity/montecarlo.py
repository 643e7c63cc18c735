"""Monte Carlo simulation of the closed loop with sampled true parameters.

The controller always uses p_c (the nominal parameters) and the given gains; only the robot's
true parameters p vary. The runs go through `parameter_batch_rollout` (groups of runs, time chunks).
"""

from __future__ import annotations

import math

import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.sensitivity.rollout import (
    DEFAULT_MAX_STEP_S,
    RolloutState,
    initial_rollout_state,
    parameter_batch_rollout,
)
from sensiplan.trajectory import DesiredTrajectory

SAMPLING_METHODS = ("box", "ellipsoid")


def sample_parameters(
    system: ClosedLoopSystem,
    n: int,
    seed: int,
    sampling: str = "box",
    delta_p: np.ndarray | None = None,
    p_c: np.ndarray | None = None,
) -> np.ndarray:
    """n true-parameter vectors (n, np) around p_c (default system.nominal_params), seeded.

    sampling "box": p_c + dp with dp_j uniform in [-delta_p_j, delta_p_j];
    "ellipsoid": dp uniform inside {dp : sum_j (dp_j / delta_p_j)^2 <= 1} (uniform direction,
    radius U^(1/np)). delta_p defaults to system.delta_p (parameter units)."""
    if sampling not in SAMPLING_METHODS:
        raise ValueError(
            f"sample_parameters: sampling must be one of {SAMPLING_METHODS}, got {sampling!r}"
        )
    if int(n) != n or n < 0:
        raise ValueError(f"sample_parameters: n must be a non-negative integer, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        # None would draw from the OS's entropy: not reproducible
        raise ValueError(f"sample_parameters: seed must be an integer, got {seed!r}")
    npar = system.param_dim
    dp = np.asarray(system.delta_p if delta_p is None else delta_p, dtype=float)
    if dp.shape != (npar,) or not np.all(np.isfinite(dp)) or np.any(dp < 0):
        raise ValueError(
            f"sample_parameters: delta_p must be {npar} finite values >= 0 "
            f"({', '.join(system.param_names)}), got {delta_p!r}"
        )
    center = np.asarray(system.nominal_params if p_c is None else p_c, dtype=float)
    found = system.parameter_range_violation(center - dp, center + dp)
    if found is not None:
        index, value = found
        _, bound = system.parameter_bound_text(index, value)
        raise ValueError(
            f"sample_parameters: the box reaches {system.param_names[index]} = {value:.6g}, "
            f"outside its physical range: {bound}"
        )
    rng = np.random.default_rng(seed)
    n = int(n)
    if sampling == "box":
        unit = rng.uniform(-1.0, 1.0, size=(n, npar))
    else:
        direction = rng.standard_normal((n, npar))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        radius = rng.uniform(0.0, 1.0, size=(n, 1)) ** (1.0 / npar)
        unit = direction * radius
    return center[None, :] + unit * dp[None, :]


def monte_carlo_rollouts(
    system: ClosedLoopSystem,
    traj: DesiredTrajectory,
    params: np.ndarray,
    gains: np.ndarray | None = None,
    init: RolloutState | None = None,
    *,
    p_c: np.ndarray | None = None,
    max_step_s: float = DEFAULT_MAX_STEP_S,
    substeps: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fly traj once per true-parameter vector, in one batched call.

    params (N, np), or (N, T-1, np) per-interval schedules (parameter-change events); the
    controller uses p_c (default system.nominal_params) and gains (default system's).
    init defaults to the robot on the first desired state. Returns (states (N, T, nq),
    inputs (N, T, nu)) as numpy arrays. With ``substeps`` = n the states are returned n times
    per sample interval, at equal steps: (N, (T-1) n + 1, nq) (the inputs stay at the samples);
    the integration still takes RK4 steps of at most max_step_s [s]: each interval is
    integrated in the smallest multiple of n steps that keeps them that short."""
    ref = traj.reference_samples()
    p_nominal = system.nominal_params if p_c is None else np.asarray(p_c, dtype=float)
    if init is None:
        init = initial_rollout_state(system, ref[0], p_nominal)
    params = np.asarray(params, dtype=float)
    if not np.all(np.isfinite(params)):
        raise ValueError("monte_carlo_rollouts: params contain non-finite values")
    intervals = traj.intervals_s()
    integration, every = None, 1
    if substeps is not None:
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"monte_carlo_rollouts: substeps must be >= 1, got {substeps!r}")
        longest = float(np.max(intervals, initial=0.0))
        needed = math.ceil(longest / max_step_s - 1e-9) if longest > 0 else 1
        every = max(1, -(-needed // int(substeps)))  # RK4 steps per returned state
        integration = every * int(substeps)
    out = parameter_batch_rollout(
        system,
        ref,
        intervals,
        init,
        params,
        gains=gains,
        p_c=p_nominal,
        max_step_s=max_step_s,
        with_sensitivity=False,
        dense=substeps is not None,
        substeps=integration,
    )
    q = np.asarray(out.q_dense)[:, ::every] if substeps is not None else out.q
    return np.asarray(q), np.asarray(out.u)
