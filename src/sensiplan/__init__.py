"""sensiplan: robust quadrotor motion planning with closed-loop sensitivity tubes.

Importing the package has no side effects. Call ``sensiplan.configure_jax()`` once before the
first computation (float64, XLA flags, compilation cache); the command line does it itself.

The names a user plans with are re-exported here and imported on first use (PEP 562), so that
``import sensiplan`` stays cheap and imports no JAX module before ``configure_jax()``
(``from sensiplan import *`` imports them all, JAX included)::

    import sensiplan
    sensiplan.configure_jax()
    scene = sensiplan.load_scene("window")
    problem = sensiplan.PlanningProblem.from_scene(scene)
    context = sensiplan.EstimatorContext.from_scene(scene,
                                                    system=sensiplan.make_quadrotor_system())
    planner = sensiplan.build_planner("r-sarrt", problem, context)
    result = planner.solve(time_limit_s=60.0)
"""

from __future__ import annotations

import importlib
from typing import Any

from sensiplan.jax_config import configure_jax

__version__ = "0.1.0"

#: Public name -> the module that defines it (for a subpackage, a name of its __all__).
_EXPORTS: dict[str, str] = {
    **{name: "sensiplan.scenes" for name in (
        "Scene", "SceneError", "load_scene", "scene_from_dict", "CollisionChecker")},
    **{name: "sensiplan.dynamics" for name in (
        "ClosedLoopSystem", "make_quadrotor_system", "make_double_integrator_system")},
    **{name: "sensiplan.steering" for name in (
        "FlatState", "SteeringBounds", "KinosplineSteering", "RuckigSteering", "make_steering")},
    **{name: "sensiplan.sensitivity" for name in (
        "Tubes", "compute_tubes", "closed_loop_rollout", "monte_carlo_rollouts",
        "sample_parameters")},
    **{name: "sensiplan.planners" for name in (
        "PlanningProblem", "EstimatorContext", "TubeEstimator", "PlannerResult",
        "PlannerStatus", "build_planner", "make_estimator", "planner_parameters", "PLANNERS")},
    **{name: "sensiplan.evaluation" for name in ("Verdict", "monte_carlo_verdict")},
    **{name: "sensiplan.export" for name in (
        "write_px4_csv", "write_crazyflie_csv", "fit_crazyflie_pieces", "write_ros2_bag")},
    "DesiredTrajectory": "sensiplan.trajectory",
    "read_desired_trajectory": "sensiplan.trajectory_io",
    "write_desired_trajectory": "sensiplan.trajectory_io",
}

__all__ = ["__version__", "configure_jax", *_EXPORTS]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'sensiplan' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
