"""Tree planners (RRT, RRT*, SARRT, RandUP-RRT, R-SARRT, R-SARRT*) and tube estimators.

``build_planner(name, problem, context, ...)`` wires a planner to its estimator(s) the way
the paper's Sect. VI-B compares them; the classes can also be built by hand from a
``PlanningProblem`` and any ``TubeEstimator``.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from sensiplan.planners.core import (
    EdgeResult,
    Node,
    NodeState,
    PlannerResult,
    PlannerStatus,
    PlanningProblem,
    Tree,
    TreeParameters,
    TreePlanner,
    TubeEstimator,
    planner_status,
)
from sensiplan.planners.estimators import (
    EstimatorContext,
    ExactEstimator,
    NominalEstimator,
    ParticleEstimator,
    available_estimators,
    make_estimator,
    register_estimator,
)
from sensiplan.planners.rrt import RRT, RSARRT, RandUPRRT, RRTParameters
from sensiplan.planners.rrt_star import RRTStar, RRTStarParameters, RSARRTStar, RSARRTStarParameters
from sensiplan.planners.sarrt import SARRT, SARRTParameters
from sensiplan.planners.termination import (
    AnyOf,
    CostConvergence,
    CostStall,
    IterationLimit,
    PlannerProgress,
    SolutionFound,
    TerminationCondition,
    TimeLimit,
)

#: Planner name -> class, in the order of paper Table II.
PLANNERS: dict[str, type[TreePlanner]] = {
    cls.name: cls for cls in (RRT, RandUPRRT, SARRT, RSARRT, RRTStar, RSARRTStar)
}
#: Planners whose tube method can be chosen (``exact`` or ``gru``).


def planner_parameters(name: str, **values: Any) -> TreeParameters:
    """The planner's Parameters dataclass with the given fields set. Values that are None, and
    fields that only other planners have (a benchmark passes one set to all), are left out; a
    name no planner has (a typo) raises ValueError."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}")
    anywhere = {f.name for planner in PLANNERS.values() for f in fields(planner.Parameters)}
    unknown = sorted(set(values) - anywhere)
    if unknown:
        raise ValueError(f"planner_parameters: no planner has the parameter(s) "
                         f"{', '.join(unknown)}; {name}'s are "
                         f"{', '.join(f.name for f in fields(PLANNERS[name].Parameters))}")
    cls = PLANNERS[name].Parameters
    known = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in values.items() if k in known and v is not None})


def planner_estimators(name: str, tubes: str = "exact") -> dict[str, str]:
    """The one planner-to-estimator table: role -> estimator name for planner ``name``.

    rrt, rrt-star: the nominal check ("edges"); randup-rrt: particles, nominal prescreen;
    r-sarrt, r-sarrt-star: ``tubes`` (exact or gru), nominal prescreen; sarrt: nominal edges
    and a ``tubes`` path check.
    """
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}")
    if name in ("rrt", "rrt-star"):
        return {"edges": "nominal"}
    if name == "sarrt":
        return {"edges": "nominal", "path": tubes}
    edges = "particles" if name == "randup-rrt" else tubes
    return {"edges": edges, "prescreen": "nominal"}


def build_planner(
    name: str,
    problem: PlanningProblem,
    context: EstimatorContext,
    *,
    tubes: str = "exact",
    parameters: TreeParameters | None = None,
    estimators: dict[str, Any] | None = None,
) -> TreePlanner:
    """A planner wired to its estimator(s).

    rrt, rrt-star: nominal; randup-rrt: particles; r-sarrt, r-sarrt-star: ``tubes`` (exact or
    gru), with the nominal check as prescreen; sarrt: nominal tree, ``tubes`` path check.
    ``estimators`` caches built estimators by name so a benchmark compiles them once.
    """
    roles = planner_estimators(name, tubes)
    cache = estimators if estimators is not None else {}

    def get(estimator_name: str) -> Any:
        if estimator_name not in cache:
            cache[estimator_name] = make_estimator(estimator_name, context)
        return cache[estimator_name]

    cls = PLANNERS[name]
    if "path" in roles:
        return cls(problem, get(roles["edges"]), parameters, path_estimator=get(roles["path"]))
    if "prescreen" in roles:
        return cls(problem, get(roles["edges"]), parameters,
                   prescreen_estimator=get(roles["prescreen"]))  # fmt: skip
    return cls(problem, get(roles["edges"]), parameters)


__all__ = [
    "AnyOf",
    "CostConvergence",
    "CostStall",
    "IterationLimit",
    "PlannerProgress",
    "SolutionFound",
    "TerminationCondition",
    "TimeLimit",
    "PLANNERS",
    "RRT",
    "RSARRT",
    "SARRT",
    "EdgeResult",
    "EstimatorContext",
    "ExactEstimator",
    "Node",
    "NodeState",
    "NominalEstimator",
    "ParticleEstimator",
    "PlannerResult",
    "PlannerStatus",
    "PlanningProblem",
    "RRTParameters",
    "RRTStar",
    "RRTStarParameters",
    "RSARRTStarParameters",
    "RSARRTStar",
    "RandUPRRT",
    "SARRTParameters",
    "Tree",
    "TreeParameters",
    "TreePlanner",
    "TubeEstimator",
    "available_estimators",
    "build_planner",
    "planner_estimators",
    "make_estimator",
    "planner_parameters",
    "planner_status",
    "register_estimator",
]
