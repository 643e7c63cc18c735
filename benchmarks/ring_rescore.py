"""Score the initial and final gains of `sensiplan optimise rings` runs with both the tip and
the paper's lambda cost (issue 9), on each run's optimised trajectory.

    .venv/bin/python benchmarks/ring_rescore.py out/issue9/s1-gaussian-lambda out/issue9/s1-gaussian

Prints per run, cost and gain vector the lambda_k at the two rings (tip: perch-tip tube radius
in the ring plane [m], full delta_p box; lambda: 8-norm of the position, quaternion and
angular-velocity radii).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str]) -> int:
    if not argv:
        print("ring_rescore: give optimise output folders", file=sys.stderr)
        return 2
    import sensiplan

    sensiplan.configure_jax()
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.optimisation import AOptim, AOptimParameters
    from sensiplan.optimisation.catch import accuracy_plane_normals, nominal_ring_times
    from sensiplan.planners import PlanningProblem
    from sensiplan.scenes import CollisionChecker, load_scene
    from sensiplan.trajectory_io import read_desired_trajectory

    system, scene = make_quadrotor_system(), load_scene("rings")
    steering = PlanningProblem.from_scene(scene).steering
    optimisers = {
        cost: AOptim(system, CollisionChecker(scene), steering,
                     AOptimParameters(accuracy_cost=cost), task_point_m=scene.robot.perch_tip,
                     task_normals=accuracy_plane_normals(scene))  # fmt: skip
        for cost in ("tip", "lambda")
    }
    for run in argv:
        folder = Path(run)
        result = json.loads((folder / "result.json").read_text())
        traj = read_desired_trajectory(folder / "trajectory.csv")
        times, _ = nominal_ring_times(system, scene, traj)
        indices = np.array([int(np.argmin(np.abs(traj.t_s - t))) for t in times])
        for cost, optimiser in optimisers.items():
            for name in ("gains_initial", "gains_final"):
                score = optimiser.score(traj, indices, np.array(result[name]))
                print(f"{run} {cost} {name}: {np.round(score.lambdas, 4).tolist()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
