"""RA-SAMP (paper Alg. 1): robust planning through a list of desired states, then A-Optim.

``plan_through_waypoints`` runs one planner (R-SAMP) per leg of list_d = (start, waypoints...,
goal) and concatenates the legs. An accuracy waypoint that moves (``Waypoint.has_pass``) is
flown as a straight constant-velocity pass (``sensiplan.trajectory.straight_pass``,
``pass_length_m`` before and after it): the legs end at the pass's entry and start from its
exit, so the perch tip goes through a ring on a line. Catch rates of the ring scenario are
``catch.catch_monte_carlo``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from sensiplan.trajectory import DesiredTrajectory, straight_pass


@dataclass
class WaypointPlan:
    """Legs planned between consecutive desired states, joined into one trajectory.

    trajectory: the concatenation (None unless every leg was solved); waypoint_indices: sample
    index of each intermediate waypoint in it (a pass's middle sample); accuracy_indices: those
    flagged for accuracy; pass_ranges: (entry, exit) sample indices of each straight pass;
    legs: each leg's PlannerResult.to_dict(); status: "exact_solution" or the first failing
    leg's status (a ``PlannerStatus`` word).
    """

    trajectory: DesiredTrajectory | None
    waypoint_indices: list[int]
    accuracy_indices: list[int]
    legs: list[dict[str, Any]] = field(default_factory=list)
    status: str = "exact_solution"
    planning_time_s: float = 0.0
    pass_ranges: list[tuple[int, int]] = field(default_factory=list)

    @property
    def section_indices(self) -> list[int]:
        """Samples A-Optim's shortcuts may not cross: the waypoints and the pass ends."""
        ends = [i for r in self.pass_ranges for i in r]
        return sorted(set(self.waypoint_indices) | set(ends))


def plan_through_waypoints(
    scene: Any,
    problem: Any,
    solve_leg,
) -> WaypointPlan:
    """Plan start -> waypoint_1 -> ... -> goal, one leg at a time (paper Alg. 1, lines 2-4),
    with a straight pass through each accuracy waypoint that moves.

    problem: the scene's PlanningProblem (its start and goal are replaced per leg);
    solve_leg(leg_problem, leg_index) -> PlannerResult runs R-SAMP on one leg.
    """
    from sensiplan.planners.core import make_flat_state

    passes: list[tuple[DesiredTrajectory, int] | None] = [
        straight_pass(w.state, w.pass_length_m) if w.has_pass else None for w in scene.waypoints
    ]
    entries, exits = [], []
    for w, p in zip(scene.waypoints, passes, strict=True):
        if p is None:
            entries.append(make_flat_state(w.state))
            exits.append(make_flat_state(w.state))
        else:
            flat = p[0].flat_states()
            entries.append(make_flat_state(flat[0]))
            exits.append(make_flat_state(flat[-1]))
    starts = [problem.start] + exits
    goals = entries + [problem.goal]
    legs, pieces = [], []
    total = 0.0
    for k, (start, goal) in enumerate(zip(starts, goals, strict=True)):
        leg_problem = dataclasses.replace(problem, start=start, goal=goal)
        result = solve_leg(leg_problem, k)
        legs.append({"leg": k, **result.to_dict()})
        total += result.planning_time_s
        if not result.solved:
            return WaypointPlan(None, [], [], legs, result.status, total)
        pieces.append(result.trajectory)
        if k < len(passes) and passes[k] is not None:
            pieces.append(passes[k][0])
    trajectory = DesiredTrajectory.concatenate(pieces)
    offset, piece = 0, 0
    waypoint_indices, pass_ranges = [], []
    for k in range(len(scene.waypoints)):
        offset += pieces[piece].num_samples - 1  # the leg into waypoint k
        piece += 1
        if passes[k] is None:
            waypoint_indices.append(offset)
            continue
        pass_traj, middle = passes[k]
        waypoint_indices.append(offset + middle)
        pass_ranges.append((offset, offset + pass_traj.num_samples - 1))
        offset += pass_traj.num_samples - 1
        piece += 1
    accuracy = [i for i, w in zip(waypoint_indices, scene.waypoints, strict=True) if w.accuracy]
    return WaypointPlan(
        trajectory, waypoint_indices, accuracy, legs, "exact_solution", total, pass_ranges
    )
