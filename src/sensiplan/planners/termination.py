"""Composable termination conditions of the tree planners (OMPL's PlannerTerminationCondition).

A condition looks at the planner's progress after each iteration and either lets it go on
(``reason`` returns None) or says why it stops. Conditions combine with ``|`` (stop when any
does): ``TimeLimit(60) | IterationLimit(5000) | CostConvergence(3000, 0.01)``. A limit
(``is_limit``) ends the run with ``exact_solution`` if the goal is in the tree and ``timeout``
otherwise (OMPL's words); the others (a solution was found, the cost converged) end it with
``exact_solution``. ``TreePlanner.solve(stop=...)`` adds a condition to the planner's own rule
(RRT and the SARRT family: the first solution; RRT*: cost convergence; R-SARRT*: cost
convergence or a cost stall) and to its time and iteration limits.
"""

from __future__ import annotations

import abc
import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, final


@dataclass(frozen=True)
class PlannerProgress:
    """What a condition sees: iterations done, planning time elapsed_s [s] since ``solve`` began
    (wall time less the JAX compilation inside it),
    whether the goal is in the tree, and the best solution cost [s] after every iteration
    (inf before the first solution)."""

    iterations: int
    elapsed_s: float
    goal_found: bool
    best_cost_by_iteration: Sequence[float]


class TerminationCondition(abc.ABC):
    """Abstract: ``reason(progress)`` is None to go on, else the (human) reason to stop."""

    is_limit: ClassVar[bool] = False

    @abc.abstractmethod
    def reason(self, progress: PlannerProgress) -> str | None:
        """None to continue; a sentence saying why the planner stops."""

    def __or__(self, other: TerminationCondition) -> AnyOf:
        left = self.conditions if isinstance(self, AnyOf) else (self,)
        right = other.conditions if isinstance(other, AnyOf) else (other,)
        return AnyOf(left + right)


@final
@dataclass(frozen=True)
class TimeLimit(TerminationCondition):
    """Stop after ``seconds`` [s] of planning time (``PlannerProgress.elapsed_s``: wall time
    less the JAX compilation inside ``solve``)."""

    seconds: float
    is_limit: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not (self.seconds > 0 and math.isfinite(self.seconds)):
            raise ValueError(f"TimeLimit: seconds must be > 0, got {self.seconds!r}")

    def reason(self, progress: PlannerProgress) -> str | None:
        if progress.elapsed_s >= self.seconds:
            return f"time limit of {self.seconds:g} s reached"
        return None


@final
@dataclass(frozen=True)
class IterationLimit(TerminationCondition):
    """Stop after ``iterations`` iterations."""

    iterations: int
    is_limit: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if int(self.iterations) != self.iterations or self.iterations < 0:
            raise ValueError(f"IterationLimit: iterations must be >= 0, got {self.iterations!r}")

    def reason(self, progress: PlannerProgress) -> str | None:
        if progress.iterations >= self.iterations:
            return f"iteration limit of {self.iterations} reached"
        return None


@final
@dataclass(frozen=True)
class SolutionFound(TerminationCondition):
    """Stop as soon as the goal is in the tree (the RRT family's rule)."""

    def reason(self, progress: PlannerProgress) -> str | None:
        return "first solution found" if progress.goal_found else None


@final
@dataclass(frozen=True)
class CostConvergence(TerminationCondition):
    """Stop once a solution exists and its cost improved by at most ``tolerance`` (relative)
    over the last ``iterations`` iterations (the RRT* family's rule)."""

    iterations: int = 3000
    tolerance: float = 0.01

    def __post_init__(self) -> None:
        if int(self.iterations) != self.iterations or self.iterations < 1:
            raise ValueError(f"CostConvergence: iterations must be >= 1, got {self.iterations!r}")
        if not 0.0 <= self.tolerance < 1.0:
            raise ValueError(f"CostConvergence: tolerance must be in [0, 1), got {self.tolerance}")

    def reason(self, progress: PlannerProgress) -> str | None:
        history = progress.best_cost_by_iteration
        if not progress.goal_found or len(history) <= self.iterations:
            return None
        then, now = history[-1 - self.iterations], history[-1]
        if not math.isfinite(then) or then - now > self.tolerance * now:
            return None
        return (
            f"cost converged: less than {100 * self.tolerance:g} % improvement over "
            f"{self.iterations} iterations"
        )


@final
@dataclass(frozen=True)
class CostStall(TerminationCondition):
    """Stop once a solution exists and the best cost has not improved for
    max(``iterations``, ``factor`` x i) iterations, i being the iteration at whose end it last
    improved (the first solution counts as an improvement): the search has spent ``factor``
    times as many iterations without progress as it took to reach its best cost, and at least
    ``iterations``. Counted in iterations, not seconds, so that a seed gives the same plan
    under any load (the robust RRT* family's rule; planners/README.md)."""

    iterations: int = 100
    factor: float = 3.0

    def __post_init__(self) -> None:
        if int(self.iterations) != self.iterations or self.iterations < 1:
            raise ValueError(f"CostStall: iterations must be >= 1, got {self.iterations!r}")
        if not (self.factor >= 0 and math.isfinite(self.factor)):
            raise ValueError(f"CostStall: factor must be a finite number >= 0, got {self.factor}")

    def reason(self, progress: PlannerProgress) -> str | None:
        history = progress.best_cost_by_iteration
        if not progress.goal_found or not history or not math.isfinite(history[-1]):
            return None
        # The best cost never rises: the first index holding it is a bisection away.
        first = bisect.bisect_left(history, -history[-1], key=lambda cost: -cost)
        improved_at = first + 1  # history[k] is the best cost after iteration k + 1
        stalled = len(history) - improved_at
        window = max(self.iterations, math.ceil(self.factor * improved_at))
        if stalled < window:
            return None
        return (
            f"cost stalled: no improvement over {stalled} iterations since iteration "
            f"{improved_at} (window max({self.iterations}, {self.factor:g} x {improved_at}))"
        )


@final
@dataclass(frozen=True)
class AnyOf(TerminationCondition):
    """Stop when any of ``conditions`` does (the first one, in order, gives the reason)."""

    conditions: tuple[TerminationCondition, ...]

    def __post_init__(self) -> None:
        if not self.conditions:
            raise ValueError("AnyOf needs at least one condition")

    def reason(self, progress: PlannerProgress) -> str | None:
        return self.first(progress)[1]

    def first(self, progress: PlannerProgress) -> tuple[TerminationCondition | None, str | None]:
        """(the first condition that stops, its reason), or (None, None)."""
        for condition in self.conditions:
            if isinstance(condition, AnyOf):
                inner, why = condition.first(progress)
                if why is not None:
                    return inner, why
                continue
            why = condition.reason(progress)
            if why is not None:
                return condition, why
        return None, None


__all__ = [
    "AnyOf",
    "CostConvergence",
    "CostStall",
    "IterationLimit",
    "PlannerProgress",
    "SolutionFound",
    "TerminationCondition",
    "TimeLimit",
]
