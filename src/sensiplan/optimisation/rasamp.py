"""RA-SAMP (paper Alg. 1): robust planning through a list of desired states, then A-Optim.

``plan_through_waypoints`` runs one robust planner (R-SAMP) per leg of
list_d = (start, waypoints..., goal) and concatenates the legs; ``ring_catches`` is the ring
scenario's Monte Carlo measure (paper Sect. VI-C, Fig. 9): the share of runs whose perch tip
passes through each ring.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np

from sensiplan.dynamics.system import ClosedLoopSystem
from sensiplan.evaluation.robustness import poses_from_states
from sensiplan.evaluation.verdict import event_start_samples, parameter_schedule
from sensiplan.sensitivity.montecarlo import monte_carlo_rollouts, sample_parameters
from sensiplan.trajectory import DesiredTrajectory


@dataclass
class WaypointPlan:
    """Legs planned between consecutive desired states, joined into one trajectory.

    trajectory: the concatenation (None unless every leg was solved); waypoint_indices: sample
    index of each intermediate waypoint in it; accuracy_indices: those flagged for accuracy;
    legs: each leg's PlannerResult.to_dict(); status: "exact_solution" or the first failing
    leg's status (a ``PlannerStatus`` word).
    """

    trajectory: DesiredTrajectory | None
    waypoint_indices: list[int]
    accuracy_indices: list[int]
    legs: list[dict[str, Any]] = field(default_factory=list)
    status: str = "exact_solution"
    planning_time_s: float = 0.0


def plan_through_waypoints(
    scene: Any,
    problem: Any,
    solve_leg,
) -> WaypointPlan:
    """Plan start -> waypoint_1 -> ... -> goal, one leg at a time (paper Alg. 1, lines 2-4).

    problem: the scene's PlanningProblem (its start and goal are replaced per leg);
    solve_leg(leg_problem, leg_index) -> PlannerResult runs R-SAMP on one leg.
    """
    from sensiplan.planners.core import make_flat_state

    states = [problem.start] + [make_flat_state(w.state) for w in scene.waypoints] + [problem.goal]
    legs, results = [], []
    total = 0.0
    for k, (start, goal) in enumerate(zip(states[:-1], states[1:], strict=True)):
        leg_problem = dataclasses.replace(problem, start=start, goal=goal)
        result = solve_leg(leg_problem, k)
        legs.append({"leg": k, **result.to_dict()})
        total += result.planning_time_s
        if not result.solved:
            return WaypointPlan(None, [], [], legs, result.status, total)
        results.append(result)
    trajectory = DesiredTrajectory.concatenate([r.trajectory for r in results])
    ends = np.cumsum([r.trajectory.num_samples - 1 for r in results])[:-1]
    waypoint_indices = [int(i) for i in ends]
    accuracy = [i for i, w in zip(waypoint_indices, scene.waypoints, strict=True) if w.accuracy]
    return WaypointPlan(trajectory, waypoint_indices, accuracy, legs, "exact_solution", total)


@dataclass
class RingReport:
    """Per ring: caught (N,) bool, miss_m (N,) radial distance of the perch tip from the ring
    centre where it crosses the ring plane [m] (inf if it never crosses near the ring);
    all_caught_rate: share of runs that catch every ring."""

    caught: np.ndarray
    miss_m: np.ndarray
    inner_radius_m: np.ndarray
    all_caught_rate: float

    def to_dict(self) -> dict[str, Any]:
        finite = np.where(np.isfinite(self.miss_m), self.miss_m, np.nan)
        return {
            "catch_rate_per_ring": self.caught.mean(axis=1).tolist(),
            "all_caught_rate": self.all_caught_rate,
            "median_miss_m_per_ring": np.nanmedian(finite, axis=1).tolist(),
            "max_miss_m_per_ring": np.nanmax(finite, axis=1).tolist(),
            "inner_radius_m": self.inner_radius_m.tolist(),
            "runs": int(self.caught.shape[1]),
        }


def perch_crossings(
    tips: np.ndarray, center: np.ndarray, axis: np.ndarray, window: tuple[int, int]
) -> np.ndarray:
    """Radial miss [m] of tip paths (N, T, 3) where they cross the plane through ``center``
    normal to ``axis`` within samples window = (lo, hi); inf where there is no crossing.

    The crossing is interpolated linearly between the two samples on either side of the plane.
    """
    lo, hi = window
    rel = tips[:, lo:hi] - center
    axial = rel @ axis
    misses = np.full(tips.shape[0], np.inf)
    for n in range(tips.shape[0]):
        sign_change = np.flatnonzero(np.sign(axial[n, :-1]) * np.sign(axial[n, 1:]) <= 0)
        best = np.inf
        for k in sign_change:
            a0, a1 = axial[n, k], axial[n, k + 1]
            w = 0.0 if a0 == a1 else a0 / (a0 - a1)
            point = rel[n, k] + w * (rel[n, k + 1] - rel[n, k])
            radial = point - (point @ axis) * axis
            best = min(best, float(np.linalg.norm(radial)))
        misses[n] = best
    return misses


def ring_catches(
    system: ClosedLoopSystem,
    scene: Any,
    traj: DesiredTrajectory,
    runs: int = 30,
    seed: int = 0,
    gains: np.ndarray | None = None,
    delta_p: np.ndarray | None = None,
    window_s: float = 1.0,
) -> RingReport:
    """Monte Carlo ring catching: true parameters uniform in the delta_p box (seeded), the
    scene's events applied (a caught ring changes mass, CoM and inertia unknown to the
    controller), and a ring counted caught when the perch tip crosses the ring plane within
    the inner radius, within ``window_s`` of the desired trajectory's closest approach."""
    if not scene.rings:
        raise ValueError(f"scene {scene.name!r} has no rings to catch")
    if scene.robot.perch_tip is None:
        raise ValueError(f"scene {scene.name!r}: robot.perch_tip is needed to catch rings")
    if gains is None and scene.gains is not None:  # the same precedence as monte_carlo_verdict
        gains = scene.gains
    if delta_p is None:
        delta_p = scene.delta_p if scene.delta_p is not None else system.delta_p
    delta_p = np.asarray(delta_p, dtype=float)
    params = np.asarray(sample_parameters(system, runs, seed, "box", delta_p=delta_p), float)
    if scene.events:
        starts = event_start_samples(system, scene, traj)
        params = parameter_schedule(
            params, [e.delta_param for e in scene.events], starts, traj.num_samples
        )
    states, _ = monte_carlo_rollouts(system, traj, params, gains=gains)
    states = np.asarray(states)
    n, t = states.shape[:2]
    positions, rotations = poses_from_states(system, states.reshape(n * t, -1))
    tips = (np.asarray(positions) + np.asarray(rotations) @ scene.robot.perch_tip).reshape(n, t, 3)

    desired_positions, desired_rotations = system.reference_poses(
        jnp.asarray(traj.reference_samples())
    )
    desired_tips = np.asarray(desired_positions) + np.asarray(desired_rotations) @ (
        scene.robot.perch_tip
    )
    half = int(round(window_s / max(float(np.median(traj.intervals_s())), 1e-9)))
    caught, misses = [], []
    for ring in scene.rings:
        nearest = int(np.argmin(np.linalg.norm(desired_tips - ring.center, axis=-1)))
        window = (max(0, nearest - half), min(t, nearest + half + 1))
        miss = perch_crossings(tips, ring.center, ring.axis, window)
        misses.append(miss)
        caught.append(miss <= ring.inner_radius)
    caught = np.array(caught)
    return RingReport(
        caught=caught,
        miss_m=np.array(misses),
        inner_radius_m=np.array([r.inner_radius for r in scene.rings]),
        all_caught_rate=float(caught.all(axis=0).mean()),
    )
