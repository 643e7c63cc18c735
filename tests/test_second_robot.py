"""A second robot (a 3-D point mass with PID) through the generic pipeline: planning with
r-sarrt (exact tubes), tubes, and the Monte Carlo verdict; plus the layer rules: no generic
module imports the quadrotor or the Lee controller."""

import ast
import pathlib

import numpy as np

from sensiplan.dynamics.point_mass import make_point_mass_system
from sensiplan.evaluation import monte_carlo_verdict
from sensiplan.planners import EstimatorContext, PlanningProblem, build_planner, planner_parameters
from sensiplan.scenes import CollisionChecker, scene_from_dict
from sensiplan.sensitivity import compute_tubes, monte_carlo_rollouts, sample_parameters

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "src" / "sensiplan"
GENERIC_FOLDERS = ("planners", "evaluation", "sensitivity", "scenes", "steering")
ROBOT_MODULES = ("sensiplan.dynamics.quadrotor", "sensiplan.dynamics.lee")

# A wall across the room (y from -1.5 to 0.5) with the room open beside it (y 0.5 to 1.1) and a
# window above (y 1.1 to 1.5, z 1.2 to 1.9): the direct connection collides, so the tree has to
# go around.
WALL_SCENE = {
    "name": "wall-for-a-point-mass",
    "workspace": {"min": [-2.0, -1.5, 0.0], "max": [2.0, 1.5, 2.5]},
    "robot": {"half_extents": [0.15, 0.15, 0.15], "center": [0.0, 0.0, 0.0]},
    "start": {"position": [-1.4, -0.8, 1.2]},
    "goal": {"position": [1.4, -0.8, 1.2]},
    "obstacles": [
        {"kind": "box", "center": [0.0, -0.5, 1.25], "half_extents": [0.05, 1.0, 1.25]},
        {"kind": "box", "center": [0.0, 1.3, 0.6], "half_extents": [0.05, 0.2, 0.6]},
        {"kind": "box", "center": [0.0, 1.3, 2.2], "half_extents": [0.05, 0.2, 0.3]},
    ],
}


def test_point_mass_plans_with_r_sarrt_and_its_plan_passes_monte_carlo():
    system = make_point_mass_system()
    scene = scene_from_dict(WALL_SCENE, "wall.toml")
    context = EstimatorContext.from_scene(scene, system=system, seed=0)
    problem = PlanningProblem.from_scene(scene)
    planner = build_planner("r-sarrt", problem, context,
                            parameters=planner_parameters("r-sarrt", seed=1))  # fmt: skip
    result = planner.solve(time_limit_s=60.0, max_iterations=3000)
    assert result.solved, result.reason
    # The wall blocks the direct connection (iteration 0): a tree of several edges was needed.
    assert result.iterations >= 1 and len(result.path) >= 3, (result.iterations, result.path)
    traj = result.trajectory
    # the path passes the wall beside it: y >= 0.5 m + the robot's half width at x = 0
    crossing = int(np.argmin(np.abs(traj.position[:, 0])))
    assert traj.position[crossing, 1] >= 0.65, traj.position[crossing]
    # the exact tubes along the plan are the point mass's own (6 states, 3 inputs)
    tubes = compute_tubes(system, traj)
    assert tubes.r_q.shape[1] == 6 and tubes.r_u.shape[1] == 3 and tubes.r_q.max() > 0
    # independent check: every sample of every Monte Carlo run is collision free
    verdict = monte_carlo_verdict(system, scene, traj, runs=12, seed=2)
    assert verdict.success_rate == 1.0, verdict.to_dict()
    params = np.asarray(sample_parameters(system, 12, 2, "box"))
    states, _ = monte_carlo_rollouts(system, traj, params)
    positions = np.asarray(states)[:, :, 0:3].reshape(-1, 3)
    free = CollisionChecker(scene, backend="coal").collision_free(
        positions, np.broadcast_to(np.eye(3), (len(positions), 3, 3)), None
    )
    assert free.all()


def _imported_modules(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return names


def test_no_generic_module_imports_the_quadrotor_or_the_lee_controller():
    offenders = []
    for folder in GENERIC_FOLDERS:
        for path in sorted((PACKAGE / folder).rglob("*.py")):
            for name in _imported_modules(path):
                if name.startswith(ROBOT_MODULES) or name in (
                    "sensiplan.dynamics.make_quadrotor_system", "sensiplan.dynamics.lee",
                ):  # fmt: skip
                    offenders.append(f"{path.relative_to(PACKAGE)}: {name}")
    assert offenders == [], offenders
