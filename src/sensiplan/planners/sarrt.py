"""SARRT: the authors' former framework SAMP as an RRT (paper Sect. VI-B, ref. [10]).

A nominal RRT grows the tree. Whenever it finds a solution, the path is checked with exact tubes
from the root along the whole path (each edge flown from the robust state that the previous edge
ended in). The first non-robust node and its whole subtree are cut from the tree and the search
goes on; the plan is returned when a solution passes the check. Robust states of path nodes that
passed are cached (an RRT never rewires, so a node's path from the root never changes).
``cost_history`` lists only solutions that passed the check (a cut one is not a solution).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import ClassVar

from sensiplan.planners.core import NodeState, PlanningProblem, TubeEstimator
from sensiplan.planners.rrt import RRT, RRTParameters


@dataclass(frozen=True)
class SARRTParameters(RRTParameters):
    """RRT parameters (see ``RRTParameters``); the path check uses the planner's path estimator."""


class SARRT(RRT):
    """Nominal RRT + robust check of each solution path, cutting the first non-robust node."""

    name: ClassVar[str] = "sarrt"
    Parameters: ClassVar[type] = SARRTParameters

    def __init__(
        self,
        problem: PlanningProblem,
        estimator: TubeEstimator,
        parameters: SARRTParameters | None = None,
        *,
        path_estimator: TubeEstimator,
        prescreen_estimator: TubeEstimator | None = None,
    ) -> None:
        self.path_estimator = path_estimator
        super().__init__(problem, estimator, parameters, prescreen_estimator=prescreen_estimator)

    def clear(self) -> None:
        super().clear()
        self._robust_states: dict[int, NodeState] = {}
        self.stats.update({"path_checks": 0, "cuts": 0, "cut_nodes": 0, "path_check_time_s": 0.0})

    def _after_iteration(self) -> None:
        """Nothing: a solution joins ``cost_history`` only once it has passed the robust path
        check (``_solution_ready``); a nominal solution that is cut never appears there."""

    def _solution_ready(self) -> bool:
        if self.goal_index < 0:
            return False
        started = time.perf_counter()
        try:
            robust = self._check_solution_path()
        finally:
            self.stats["path_check_time_s"] += time.perf_counter() - started
        if robust:
            super()._after_iteration()
        return robust

    def _check_solution_path(self) -> bool:
        """True if the current solution is robust; otherwise cut its first non-robust node."""
        self.stats["path_checks"] += 1
        if 0 not in self._robust_states:
            self._robust_states[0] = self.path_estimator.root(self.problem.start)
        path = self.tree.path_to(self.goal_index)
        for index in path[1:]:
            if index in self._robust_states:
                continue
            node = self.tree.nodes[index]
            verdict = self.path_estimator.evaluate([self._robust_states[node.parent]], [node.edge])[
                0
            ]
            self.stats["edge_evaluations"] += 1
            if not verdict.valid:
                removed = self.tree.subtree(index)
                self.stats["cut_nodes"] += self.tree.kill_subtree(index)
                self.stats["cuts"] += 1
                for i in removed:
                    self._robust_states.pop(i, None)
                self.goal_index = -1
                return False
            self._robust_states[index] = verdict.child
        return True

