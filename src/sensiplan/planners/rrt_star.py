"""Asymptotically optimal planners minimising trajectory duration: RRT* and R-SARRT*.

Per iteration (paper Sect. IV-B/VI-B, OMPL's RRT* structure over steering durations):
1. draw a state, extend the nearest node towards it by at most ``range_s`` -> x_new;
2. near neighbours of x_new: nodes whose steering duration to x_new is at most
   ``neighbor_radius_s``, the ``k`` closest of them with k = min(max_neighbors,
   ceil(k_factor * log(n))) (lower-bound prefilter, exact duration on the survivors);
3. choose parent: the candidate edges (nearest's edge + one steered edge per near node), sorted
   by cost-to-come, are evaluated lazily in that order, the cheapest alone, then in batched
   calls of 8 (``parent_batches``), until one is valid: the valid one of lowest cost-to-come
   wins, as if all had been evaluated;
4. rewire: each near node that x_new reaches more cheaply gets x_new as parent. For a
   path-dependent estimator (exact tubes, GRU, particles) the rewired node's state changes, so its
   whole subtree is re-simulated level by level (one batched call per level) from the new state and
   rechecked; the rewire is kept only if every edge of the subtree stays valid;
5. exact goal connection from x_new when it can lower the best cost.

Stop rule ("converged"): after the first solution, stop when the best duration improved by less
than ``convergence_tolerance`` (relative, 1 %) over the last ``convergence_iterations``
iterations; R-SARRT* also stops when the best duration has not improved for
max(``stall_iterations``, ``stall_factor`` x i) iterations, i the iteration of its last
improvement (``CostStall``); otherwise at the time or iteration limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from sensiplan.planners.core import (
    DesiredTrajectory,
    EdgeResult,
    NodeState,
    TreeParameters,
    TreePlanner,
    same_flat_state,
)
from sensiplan.planners.termination import CostConvergence, CostStall, TerminationCondition


@dataclass(frozen=True)
class RRTStarParameters(TreeParameters):
    """RRT* parameters (see ``TreeParameters``) plus

    neighbor_radius_s: steering-duration radius of the near neighbourhood [s].
    max_neighbors, k_factor: at most min(max_neighbors, ceil(k_factor * log(n))) near nodes.
    batch_neighbors: evaluate the choose-parent candidates in groups (``parent_batches``) and all
        rewires in one batched call; False: one edge per call.
    parent_batches: group sizes of the lazy choose-parent evaluation, in cost order (the last
        size repeats): (1, 8) tries the cheapest candidate alone, then 8 at a time; (16,)
        evaluates up to 16 at once (the earlier "all in one call").
    convergence_iterations, convergence_tolerance: the stop rule (relative improvement).
    stall_iterations, stall_factor: also stop when the best cost has not improved for
        max(stall_iterations, stall_factor x i) iterations, i the iteration of its last
        improvement (``termination.CostStall``); None: no such rule (RRT*'s default).
    """

    neighbor_radius_s: float = 2.0
    max_neighbors: int = 8
    k_factor: float = 2.0
    batch_neighbors: bool = True
    parent_batches: tuple[int, ...] = (1, 8)
    convergence_iterations: int = 3000
    convergence_tolerance: float = 0.01
    stall_iterations: int | None = None
    stall_factor: float = 3.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.stall_iterations is not None:
            CostStall(self.stall_iterations, self.stall_factor)  # raises on bad values
        if not self.neighbor_radius_s > 0:
            raise ValueError(f"neighbor_radius_s must be > 0 s, got {self.neighbor_radius_s}")
        if self.max_neighbors < 1:
            raise ValueError(f"max_neighbors must be >= 1, got {self.max_neighbors}")
        if not self.parent_batches or any(int(b) < 1 for b in self.parent_batches):
            raise ValueError(f"parent_batches must be sizes >= 1, got {self.parent_batches}")
        if self.convergence_iterations < 1:
            raise ValueError("convergence_iterations must be >= 1")
        if not 0.0 <= self.convergence_tolerance < 1.0:
            raise ValueError("convergence_tolerance must be in [0, 1)")


class RRTStar(TreePlanner):
    """RRT* over steering durations (cost = desired-trajectory duration from the root)."""

    name: ClassVar[str] = "rrt-star"
    Parameters: ClassVar[type] = RRTStarParameters

    def clear(self) -> None:
        super().clear()
        self.rewired_nodes: set[int] = set()
        self.stats.update(
            {
                "rewires_accepted": 0,
                "rewires_rejected": 0,
                "rewire_resimulated_edges": 0,
                "choose_parent_candidates": 0,
                "choose_parent_evaluated": 0,
                "first_solution_iteration": None,
                "first_solution_time_s": None,
                "first_solution_cost_s": None,
            }
        )

    # -- neighbourhoods ------------------------------------------------------------------------

    def _neighbor_count(self) -> int:
        n = max(self.tree.num_alive, 2)
        return int(
            min(self.parameters.max_neighbors, math.ceil(self.parameters.k_factor * math.log(n)))
        )

    def _near(self, x_new: np.ndarray, towards: bool) -> list[tuple[int, float]]:
        """(node, exact duration) for the near nodes: duration(node -> x_new) if ``towards``,
        else duration(x_new -> node); at most ``_neighbor_count()``, within the radius. Nodes
        are tried in (lower bound, index) order among those whose bound is within the radius
        (``TreePlanner._by_lower_bound``: the filter or the sweep, the same sequence)."""
        radius = self.parameters.neighbor_radius_s
        k = self._neighbor_count()
        found: list[tuple[int, float]] = []
        if k < 1:
            return found
        for i, _ in self._by_lower_bound(x_new, towards, radius):
            a, b = (self.tree.nodes[i].flat, x_new) if towards else (x_new, self.tree.nodes[i].flat)
            duration = self._duration(a, b)
            if duration <= radius:
                found.append((i, duration))
                if len(found) >= k:
                    break  # before the next node is drawn: the filter would look further
        return found

    # -- one iteration ------------------------------------------------------------------------

    def _iterate(self) -> None:
        extension = self._extension_edge(self._sample())
        if extension is None:
            return
        nearest, nearest_edge, x_new = extension
        candidates: list[tuple[float, int, DesiredTrajectory]] = [
            (self.tree.nodes[nearest].cost_s + nearest_edge.duration_s, nearest, nearest_edge)
        ]
        for index, _ in self._near(x_new, towards=True):
            if index == nearest:
                continue
            edge = self._steer(self.tree.nodes[index].flat, x_new)
            if edge is not None:
                candidates.append((self.tree.nodes[index].cost_s + edge.duration_s, index, edge))
        candidates.sort(key=lambda item: item[0])
        self.stats["choose_parent_candidates"] += len(candidates)
        chosen = self._choose_parent(candidates)
        if chosen is None:
            return
        cost, parent, edge, child = chosen
        if same_flat_state(x_new, self._goal):
            self._offer_goal(parent, edge, child)
            return
        new = self.tree.add(x_new, parent, edge, child)
        self._rewire(new.index)
        if self.parameters.connect_goal:
            self._connect_goal_star(new.index)

    def _choose_parent(
        self, candidates: list[tuple[float, int, DesiredTrajectory]]
    ) -> tuple[float, int, DesiredTrajectory, NodeState] | None:
        """The lowest-cost valid candidate edge. ``candidates`` are sorted by cost, so they are
        evaluated in that order in groups of ``parent_batches`` (the last size repeats) until
        a group holds a valid one: the same choice as evaluating all of them, with fewer edges
        simulated when a cheap candidate is valid. Without ``batch_neighbors``, one by one."""
        sizes = self.parameters.parent_batches if self.parameters.batch_neighbors else (1,)
        start, group = 0, 0
        while start < len(candidates):
            size = sizes[min(group, len(sizes) - 1)]
            chunk = candidates[start : start + size]
            verdicts = self._evaluate([c[1] for c in chunk], [c[2] for c in chunk])
            self.stats["choose_parent_evaluated"] += len(chunk)
            for (cost, parent, edge), verdict in zip(chunk, verdicts, strict=True):
                if verdict.valid:
                    return cost, parent, edge, verdict.child
            start += size
            group += 1
        return None

    # -- rewiring -----------------------------------------------------------------------------

    def _rewire(self, new: int) -> None:
        """Rewire near nodes through ``new`` where it lowers their cost (see module doc)."""
        node = self.tree.nodes[new]
        proposals: list[tuple[int, DesiredTrajectory]] = []
        for index, duration in self._near(node.flat, towards=False):
            if index in (new, node.parent, 0):
                continue
            if node.cost_s + duration >= self.tree.nodes[index].cost_s - 1e-9:
                continue
            edge = self._steer(node.flat, self.tree.nodes[index].flat)
            if (
                edge is not None
                and node.cost_s + edge.duration_s < self.tree.nodes[index].cost_s - 1e-9
            ):
                proposals.append((index, edge))
        if not proposals:
            return
        if self.parameters.batch_neighbors:
            verdicts = self._evaluate([new] * len(proposals), [e for _, e in proposals])
        else:
            verdicts = [self._evaluate([new], [e])[0] for _, e in proposals]
        for (index, edge), verdict in zip(proposals, verdicts, strict=True):
            if not verdict.valid:
                continue
            if node.cost_s + edge.duration_s >= self.tree.nodes[index].cost_s - 1e-9:
                continue  # an earlier rewire of this batch already improved it
            if self._is_ancestor(index, new):
                continue
            new_states = self._resimulate_subtree(index, verdict.child)
            if new_states is None:
                self.stats["rewires_rejected"] += 1
                continue
            self.tree.reparent(index, new, edge, verdict.child)
            for i, state in new_states.items():
                self.tree.nodes[i].state = state
            self.rewired_nodes.update(new_states)
            self.stats["rewires_accepted"] += 1

    def _is_ancestor(self, candidate: int, index: int) -> bool:
        while index >= 0:
            if index == candidate:
                return True
            index = self.tree.nodes[index].parent
        return False

    def _resimulate_subtree(self, index: int, state: NodeState) -> dict[int, NodeState] | None:
        """New estimator states of ``index``'s subtree when ``index`` starts from ``state``;
        None when some edge of the subtree becomes invalid. One batched call per tree level."""
        new_states: dict[int, NodeState] = {index: state}
        if not self.estimator.path_dependent:
            for i in self.tree.subtree(index)[1:]:
                new_states[i] = self.tree.nodes[i].state
            return new_states
        frontier = [index]
        while frontier:
            children = [
                c for p in frontier for c in self.tree.nodes[p].children if self.tree.nodes[c].alive
            ]
            if not children:
                break
            verdicts: list[EdgeResult] = self._evaluate(
                [self.tree.nodes[c].parent for c in children],
                [self.tree.nodes[c].edge for c in children],
                states=[new_states[self.tree.nodes[c].parent] for c in children],
            )
            self.stats["rewire_resimulated_edges"] += len(children)
            for c, verdict in zip(children, verdicts, strict=True):
                if not verdict.valid:
                    return None
                new_states[c] = verdict.child
            frontier = children
        return new_states

    # -- goal ----------------------------------------------------------------------------------

    def _offer_goal(self, parent: int, edge: DesiredTrajectory, child: NodeState) -> None:
        """Make (parent, edge) the goal's incoming edge if it lowers the best cost."""
        cost = self.tree.nodes[parent].cost_s + edge.duration_s
        if self.goal_index < 0:
            goal = self.tree.add(self._goal, parent, edge, child, is_goal=True)
            self._set_goal(goal.index)
        elif cost < self.tree.nodes[self.goal_index].cost_s - 1e-9:
            self.tree.reparent(self.goal_index, parent, edge, child)
        else:
            return
        if self.stats["first_solution_iteration"] is None:
            # counted from 1, as the stop rules' reasons; 0: the start connected to the goal
            # before the first iteration
            found_at = self.iterations + 1 if self._in_iteration else 0
            self.stats["first_solution_iteration"] = found_at
            # the planning clock of cost_history: JAX compilation inside solve excluded
            self.stats["first_solution_time_s"] = self.planning_clock_s()
            self.stats["first_solution_cost_s"] = self._best_cost()

    def _connect_goal_star(self, index: int) -> None:
        node = self.tree.nodes[index]
        best = self._best_cost()
        bound = float(self.problem.steering.duration_lower_bound(node.flat, self._goal[None])[0])
        if node.cost_s + bound >= best:
            return
        edge = self._goal_edge(index)
        if edge is None or node.cost_s + edge.duration_s >= best - 1e-9:
            return
        self.stats["goal_attempts"] += 1
        verdict = self._evaluate([index], [edge])[0]
        if verdict.valid:
            self._offer_goal(index, edge, verdict.child)

    def _try_connect_goal(self, indices) -> bool:  # the root's attempt at the start of solve
        for index in indices:
            self._connect_goal_star(index)
        return self.goal_index >= 0

    # -- stop rule -----------------------------------------------------------------------------

    def default_stop(self) -> TerminationCondition:
        """Cost convergence: less than ``convergence_tolerance`` relative improvement over the
        last ``convergence_iterations`` iterations, once a solution exists; with
        ``stall_iterations``, or a cost stall (``CostStall``), whichever comes first."""
        p = self.parameters
        rule = CostConvergence(p.convergence_iterations, p.convergence_tolerance)
        if p.stall_iterations is None:
            return rule
        return rule | CostStall(p.stall_iterations, p.stall_factor)


@dataclass(frozen=True)
class RSARRTStarParameters(RRTStarParameters):
    """R-SARRT*'s parameters: RRT*'s, with the cost-stall stop rule on by default (see
    ``RRTStarParameters``; planners/README.md gives the measurements behind the numbers)."""

    stall_iterations: int | None = 100
    stall_factor: float = 3.0


class RSARRTStar(RRTStar):
    """R-SARRT*: RRT* with robust edges (exact or GRU tubes); rewired subtrees re-simulated."""

    name: ClassVar[str] = "r-sarrt-star"
    Parameters: ClassVar[type] = RSARRTStarParameters
