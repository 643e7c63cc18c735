"""RRT-family planners that stop at the first solution: RRT, RandUP-RRT and R-SARRT.

They differ only in the estimator they are given (paper Sect. VI-B):
- ``RRT``: the ``nominal`` estimator (desired states checked with the robot shape, no tubes);
- ``RandUPRRT``: the ``particles`` estimator (20 closed loops with sampled parameters);
- ``RSARRT``: paper Alg. 2, the ``exact`` (sensitivity) or ``gru`` tube estimator: every new edge
  is simulated from its parent node's state and checked robustly before it joins the tree.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from sensiplan.planners.core import TreeParameters, TreePlanner


@dataclass(frozen=True)
class RRTParameters(TreeParameters):
    """RRT parameters (see ``TreeParameters``) plus

    samples_per_iteration: random states drawn per iteration; their extensions (each from its
    nearest node in the tree as it was at the start of the iteration) are evaluated in one
    batched estimator call, then the goal connections of all new nodes in a second one.
    """

    samples_per_iteration: int = 1

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.samples_per_iteration < 1:
            raise ValueError(
                f"samples_per_iteration must be >= 1, got {self.samples_per_iteration}"
            )


class RRT(TreePlanner):
    """Rapidly-exploring random tree over flat states with exact goal connection.

    Each iteration: draw a random state (the goal with probability ``goal_bias``), extend the
    nearest node towards it by at most ``range_s`` of spline time, and if the edge is valid add
    the new node and try to connect it exactly to the goal. Stops at the first solution.
    """

    name: ClassVar[str] = "rrt"
    Parameters: ClassVar[type] = RRTParameters

    def _iterate(self) -> None:
        targets = [self._sample() for _ in range(self.parameters.samples_per_iteration)]
        added = self._extend_many(targets)
        if added and self.goal_index < 0 and self.parameters.connect_goal:
            self._try_connect_goal(added)
        for index in added:  # guided sampling's connection attempts along the guide
            if self.goal_index < 0:
                self._connect_along_guide(index)


class RandUPRRT(RRT):
    """RandUP-RRT (paper ref. [8]): RRT whose edges are valid only if all 20 particles (nominal
    parameters + 19 drawn once per plan in the delta_p box) fly them without collision or input
    saturation; no padding. Use with the ``particles`` estimator."""

    name: ClassVar[str] = "randup-rrt"


class RSARRT(RRT):
    """R-SARRT (paper Alg. 2): RRT whose edges are simulated in closed loop from the parent's
    stored state with tubes (exact sensitivity or GRU) and checked robustly (robot grown by r_q,
    inputs u +- r_u within bounds). Use with the ``exact`` or ``gru`` estimator."""

    name: ClassVar[str] = "r-sarrt"
