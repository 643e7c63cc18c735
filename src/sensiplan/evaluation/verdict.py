"""The Monte Carlo verdict of a desired trajectory in a scene (paper Sect. VI-B).

N closed loops with parameters drawn uniformly in the delta_p box (seeded) are simulated in one
batched call (`sensitivity.montecarlo.monte_carlo_rollouts`); every sample of every run is checked
with the robot's real (nominal, ungrown) box. A run succeeds when it never touches an obstacle,
never leaves the workspace and stays finite. Reported: success rate, counts, first collision time
per run, minimum clearance (coal signed distance) and input saturation counts.

Scene events change the true parameters during the run (unknown to the controller): an event at a
time t applies ``delta_param`` to every interval starting at or after the first sample with
t_s - t_s[0] >= t; a ``"ring:i"`` event applies it from the sample where the desired trajectory's
perch tip (position + R_d perch_tip, R_d the attitude implied by the desired acceleration and
yaw) is nearest ring i's centre. The rollout then receives a per-interval schedule (N, T-1, np).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.evaluation.robustness import poses_from_states
from sensiplan.scenes.collision import CollisionChecker
from sensiplan.scenes.scene import Scene
from sensiplan.sensitivity.montecarlo import monte_carlo_rollouts, sample_parameters
from sensiplan.trajectory import DesiredTrajectory

#: Clearance (coal, one query per pose and obstacle) is computed on at most this many poses;
#: beyond it every k-th sample of each run is used (``Verdict.clearance_stride`` says which k).
MAX_CLEARANCE_POSES = 20_000


@dataclass(frozen=True)
class Verdict:
    """Monte Carlo outcome; ``to_dict()`` gives the JSON-ready form.

    success_rate in [0, 1]; runs, successes; collisions = runs touching an obstacle (a diverged
    run counts too);
    workspace_exits = runs leaving the workspace; diverged = runs with non-finite states;
    first_collision_time_s per run (None = never; obstacle or workspace, from the trajectory start);
    min_clearance_m over all runs and (every clearance_stride-th) samples, negative when
    penetrating; saturated_samples = samples (over all runs) with some u < u_min or u > u_max,
    saturated_runs = runs with any; event_samples = the sample index each scene event starts at.
    """

    success_rate: float
    runs: int
    successes: int
    collisions: int
    workspace_exits: int
    diverged: int
    first_collision_time_s: tuple[float | None, ...]
    min_clearance_m: float
    clearance_stride: int
    saturated_runs: int
    saturated_samples: int
    seed: int
    sampling: str
    delta_p: tuple[float, ...]
    event_samples: tuple[int, ...]
    scene: str

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["first_collision_time_s"] = list(self.first_collision_time_s)
        out["delta_p"] = list(self.delta_p)
        out["event_samples"] = list(self.event_samples)
        return out


def event_start_samples(
    system: ClosedLoopSystem, scene: Scene, traj: DesiredTrajectory
) -> list[int]:
    """Sample index from which each scene event's parameter change applies (a ring event: the
    sample where the desired pose's perch tip is nearest the ring)."""
    starts = []
    elapsed = traj.t_s - traj.t_s[0]
    for event in scene.events:
        ring = event.ring_index
        if ring is None:
            after = np.flatnonzero(elapsed >= float(event.when) - 1e-12)
            starts.append(int(after[0]) if len(after) else traj.num_samples)
        else:
            positions, rotations = system.reference_poses(jnp.asarray(traj.reference_samples()))
            tips = np.asarray(positions) + np.asarray(rotations) @ scene.robot.perch_tip
            distance = np.linalg.norm(tips - scene.rings[ring].center, axis=-1)
            starts.append(int(np.argmin(distance)))
    return starts


def parameter_schedule(
    params: np.ndarray, deltas: list[np.ndarray], starts: list[int], num_samples: int
) -> np.ndarray:
    """(N, T-1, np) per-interval parameters: params (N, np) plus each delta from its start on."""
    schedule = np.repeat(np.asarray(params, float)[:, None], num_samples - 1, axis=1)
    for delta, start in zip(deltas, starts, strict=True):
        schedule[:, start:] += np.asarray(delta, float)
    return schedule


_CHECKS: dict[int, tuple[Scene, object]] = {}


def _checks(scene: Scene, positions: np.ndarray, rotations: np.ndarray):
    """(obstacle_free, inside_workspace) bool (M,) of the nominal robot box; the jitted check is
    kept per scene so repeated verdicts do not recompile."""
    if id(scene) not in _CHECKS or _CHECKS[id(scene)][0] is not scene:
        checker = CollisionChecker(scene, "jax")

        def both(p, r):
            zero = jax.numpy.zeros_like(p)
            return checker.jax_obstacle_free(p, r, zero), checker.jax_inside_workspace(p, r, zero)

        _CHECKS[id(scene)] = (scene, jax.jit(both))
    free, inside = _CHECKS[id(scene)][1](positions, rotations)
    return np.asarray(free), np.asarray(inside)


def monte_carlo_verdict(
    system: ClosedLoopSystem,
    scene: Scene,
    traj: DesiredTrajectory,
    runs: int = 30,
    seed: int = 0,
    sampling: str = "box",
    gains: np.ndarray | None = None,
    delta_p: np.ndarray | None = None,
    *,
    max_clearance_poses: int = MAX_CLEARANCE_POSES,
) -> Verdict:
    """Simulate ``runs`` closed loops of ``traj`` with seeded random parameters and judge them.

    delta_p (np,) overrides the half-ranges (default: the scene's override, else system.delta_p);
    gains (nk,) the controller gains (default: the scene's override, else system.default_gains);
    input limits: the scene's overrides, else the system's. ``sampling`` is passed to
    `sample_parameters` ("box": uniform in the delta_p box).
    """
    if runs < 1:
        raise ValueError(f"monte_carlo_verdict: runs must be at least 1, got {runs}")
    if delta_p is None:
        delta_p = scene.delta_p if scene.delta_p is not None else system.delta_p
    delta_p = np.asarray(delta_p, dtype=float)
    if delta_p.shape != (system.param_dim,) or np.any(delta_p < 0):
        raise ValueError(
            f"monte_carlo_verdict: delta_p must be {system.param_dim} non-negative "
            f"numbers, got {delta_p.tolist()}"
        )
    if gains is None and scene.gains is not None:
        gains = scene.gains
    u_min = scene.input_min if scene.input_min is not None else system.input_min
    u_max = scene.input_max if scene.input_max is not None else system.input_max

    params = np.asarray(sample_parameters(system, runs, seed, sampling, delta_p=delta_p), float)
    starts = event_start_samples(system, scene, traj)
    if scene.events:
        params = parameter_schedule(
            params, [e.delta_param for e in scene.events], starts, traj.num_samples
        )
    states, inputs = monte_carlo_rollouts(system, traj, params, gains=gains)
    states, inputs = np.asarray(states), np.asarray(inputs)
    n, t = states.shape[:2]

    finite = np.all(np.isfinite(states), axis=-1)  # (N, T)
    safe_states = np.where(finite[..., None], states, 0.0)
    positions, rotations = poses_from_states(system, safe_states.reshape(n * t, -1))
    positions, rotations = np.asarray(positions), np.asarray(rotations)
    free, inside = _checks(scene, positions, rotations)
    free, inside = free.reshape(n, t) & finite, inside.reshape(n, t) & finite
    ok = free & inside
    success = ok.all(axis=1)
    elapsed = traj.t_s - traj.t_s[0]
    first = tuple(
        None if s else float(elapsed[int(np.argmin(row))])
        for s, row in zip(success, ok, strict=True)
    )

    stride = max(1, int(np.ceil(n * t / max_clearance_poses)))
    picked = np.zeros((n, t), dtype=bool)
    picked[:, ::stride] = True
    picked &= finite
    clearance_checker = CollisionChecker(scene, "coal")
    flat = picked.reshape(-1)
    clearance = clearance_checker.clearance(positions[flat], rotations[flat])
    min_clearance = float(clearance.min()) if len(clearance) else float("nan")

    saturated = np.any((inputs < u_min) | (inputs > u_max), axis=-1)  # (N, T)
    return Verdict(
        success_rate=float(success.mean()),
        runs=int(n),
        successes=int(success.sum()),
        collisions=int((~free).any(axis=1).sum()),
        workspace_exits=int((~inside).any(axis=1).sum()),
        diverged=int((~finite).any(axis=1).sum()),
        first_collision_time_s=first,
        min_clearance_m=min_clearance,
        clearance_stride=stride,
        saturated_runs=int(saturated.any(axis=1).sum()),
        saturated_samples=int(saturated.sum()),
        seed=int(seed),
        sampling=str(sampling),
        delta_p=tuple(float(x) for x in delta_p),
        event_samples=tuple(starts),
        scene=scene.name,
    )
