"""Perch-tip tube at the rings over random gain vectors (issue 9): is there a gain vector in
[lo, hi] x nominal whose tip tube under the full delta_p box fits the 2 cm rings?

    .venv/bin/python benchmarks/ring_gain_floor.py \
        --trajectory out/issue9/s1-box/trajectory_initial.csv --gains 512 --seed 0

Scores the nominal gains and --gains random gain vectors (uniform in [lo, hi] x nominal per
gain, seeded) on one trajectory of the rings scene with A-Optim's tip cost (the largest
semi-axis of the perch tip's ellipsoidal tube in each ring's plane, full delta_p box) and
prints the smallest radii found, per ring and for the larger of the two, and the per-parameter
contributions at the best gain vector. Also prints the nominal perch-tip miss at both rings
with and without the straight passes (legs steered directly from waypoint to waypoint).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trajectory", required=True, help="desired-trajectory CSV of rings")
    parser.add_argument("--gains", type=int, default=512, help="random gain vectors (512)")
    parser.add_argument("--low", type=float, default=0.5, help="gain scale lower bound (0.5)")
    parser.add_argument("--high", type=float, default=1.5, help="gain scale upper bound (1.5)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (0)")
    args = parser.parse_args(argv)
    if args.gains < 1 or not 0 < args.low <= args.high:
        print(
            f"ring_gain_floor: --gains must be >= 1 and 0 < --low <= --high, got {args.gains}, "
            f"{args.low}, {args.high}",
            file=sys.stderr,
        )
        return 2

    import sensiplan

    sensiplan.configure_jax()
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.optimisation import AOptim, AOptimParameters
    from sensiplan.optimisation.catch import (
        accuracy_plane_normals,
        catch_monte_carlo,
        nominal_ring_times,
        plane_basis,
        tip_sensitivity,
    )
    from sensiplan.optimisation.rasamp import plan_through_waypoints
    from sensiplan.planners import PlanningProblem
    from sensiplan.scenes import CollisionChecker, load_scene
    from sensiplan.sensitivity import compute_tubes
    from sensiplan.trajectory_io import read_desired_trajectory

    system = make_quadrotor_system()
    scene = load_scene("rings")
    traj = read_desired_trajectory(args.trajectory)
    times, _ = nominal_ring_times(system, scene, traj)
    indices = [int(np.argmin(np.abs(traj.t_s - t))) for t in times]
    problem = PlanningProblem.from_scene(scene)
    optimiser = AOptim(
        system,
        CollisionChecker(scene),
        problem.steering,
        AOptimParameters(accuracy_cost="tip", batch_size=8),
        task_point_m=scene.robot.perch_tip,
        task_normals=accuracy_plane_normals(scene),
    )
    rng = np.random.default_rng(args.seed)
    nominal = system.default_gains
    draws = [nominal] + list(
        nominal * rng.uniform(args.low, args.high, size=(args.gains, nominal.size))
    )
    started = time.perf_counter()
    radii = []
    for b in range(0, len(draws), 8):
        chunk = draws[b : b + 8]
        scores = optimiser.score_batch(
            [traj] * len(chunk), [np.array(indices)] * len(chunk), chunk, traj.num_samples
        )
        radii.extend(s.lambdas for s in scores)
    radii = np.array(radii)  # (G + 1, 2) [m]
    worst = radii.max(axis=1)
    best = int(np.argmin(worst))
    print(f"trajectory {args.trajectory}: ring samples {indices}, {len(draws)} gain vectors "
          f"scored in {time.perf_counter() - started:.1f} s")  # fmt: skip
    print(f"tip tube radius at the nominal gains: {1000 * radii[0]} mm")
    print(f"smallest over the draws: ring 0 {1000 * radii[:, 0].min():.1f} mm, ring 1 "
          f"{1000 * radii[:, 1].min():.1f} mm, max of both {1000 * worst.min():.1f} mm "
          f"(draw {best}, gain scales {np.round(draws[best] / nominal, 2).tolist()})")  # fmt: skip
    tubes = compute_tubes(system, traj, gains=draws[best])
    for k, (index, normal) in enumerate(zip(indices, accuracy_plane_normals(scene), strict=True)):
        sens = np.asarray(tip_sensitivity(system, tubes.q[index][None], tubes.Pi[index][None],
                                          scene.robot.perch_tip))[0]  # fmt: skip
        plane = plane_basis(normal) @ sens * system.delta_p  # (2, np) [m]
        parts = ", ".join(
            f"{name} {1000 * np.linalg.norm(plane[:, j]):.1f}"
            for j, name in enumerate(system.param_names)
        )
        print(f"  ring {k}, best gains, in-plane offset per parameter at delta [mm]: {parts}")

    class _Leg:
        def __init__(self, trajectory):
            self.trajectory, self.planning_time_s = trajectory, 0.0
            self.status, self.solved = "exact_solution", True

        def to_dict(self):
            return {}

    for length in (0.3, 0.0):
        waypoints = tuple(dataclasses.replace(w, pass_length_m=length) for w in scene.waypoints)
        variant = dataclasses.replace(scene, waypoints=waypoints)
        plan = plan_through_waypoints(
            variant, PlanningProblem.from_scene(variant),
            lambda p, k: _Leg(p.steering.steer(p.start, p.goal)),
        )  # fmt: skip
        report = catch_monte_carlo(system, variant, plan.trajectory, system.nominal_params[None])
        print(f"pass_length {length} m, direct legs: nominal closed-loop tip miss "
              f"{report.miss_m[:, 0].tolist()} m, "
              f"desired {report.nominal_miss_m.tolist()} m")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
