"""sensiplan optimise SCENE: RA-SAMP (paper Alg. 1): robust legs through the scene's waypoints,
then A-Optim of the trajectory and the controller gains at its accuracy waypoints.

Each leg start -> waypoint -> ... -> goal is planned by a robust planner (default r-sarrt with
exact tubes); the joined trajectory is then optimised by the robust random shortcut of A-Optim
(paper Sect. IV-C): cost w1 E[L] + w2 V[L] of the 8-norms L of the position, orientation and
angular-velocity radii at the accuracy waypoints, gains drawn in [0.5, 1.5] x the initial ones,
every candidate re-simulated with integrated sensitivity under its own gains and kept only if it
stays robust. Before and after, a Monte Carlo verdict (collisions) and, in a scene with rings,
the share of runs whose perch tip passes through each ring (paper Fig. 9).

Writes to --out: result.json (legs, A-Optim costs, gains, verdicts, ring catches, seed,
versions, parameters), trajectory.csv (optimised), trajectory_initial.csv, tubes.csv (optimised,
under the optimised gains) and aoptim.png.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from sensiplan.cli import CliError
from sensiplan.cli.common import (
    add_seed_argument,
    add_steering_argument,
    load_scene,
    positive_int,
    positive_seconds,
    quadrotor_system,
    run_metadata,
    write_json_atomic,
)
from sensiplan.cli.outputs import prepare_output_dir

ROBUST_PLANNERS = ("r-sarrt", "r-sarrt-star")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `optimise` sub-command."""
    parser = subparsers.add_parser(
        "optimise",
        help="RA-SAMP: robust plan through the waypoints, then A-Optim of accuracy and gains",
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("scene", metavar="SCENE", help="built-in scene (rings) or a TOML file")
    parser.add_argument(
        "--planner",
        default="r-sarrt",
        choices=ROBUST_PLANNERS,
        help="robust planner of each leg (default r-sarrt)",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=60.0,
        metavar="S",
        help="planning time limit per leg [s] (default 60)",
    )
    parser.add_argument(
        "--iterations",
        type=positive_int,
        default=200,
        metavar="N",
        help="A-Optim shortcut attempts (default 200)",
    )
    parser.add_argument(
        "--accuracy-groups",
        default="position,orientation,angular_velocity",
        metavar="G,G",
        help="state groups whose radii enter lambda_k (comma-separated: position, velocity, "
        "orientation, angular_velocity; default the paper's position,orientation,"
        "angular_velocity; the 8-norm is dominated by the largest, usually angular velocity "
        "in rad/s, so 'position' targets the perch-tip accuracy that ring catching needs)",
    )
    parser.add_argument(
        "--mc-runs", type=positive_int, default=30, metavar="M", help="Monte Carlo runs (30)"
    )
    parser.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="output folder (out/optimise-SCENE)"
    )
    add_seed_argument(parser)
    add_steering_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sensiplan.evaluation.verdict import monte_carlo_verdict
    from sensiplan.experiments.benchmark import plan_once, warm_up
    from sensiplan.optimisation import AOptim, AOptimParameters
    from sensiplan.optimisation.rasamp import plan_through_waypoints, ring_catches
    from sensiplan.planners import EstimatorContext, PlanningProblem, make_estimator
    from sensiplan.sensitivity import compute_tubes
    from sensiplan.trajectory_io import write_desired_trajectory, write_tubes_csv

    time_limit = positive_seconds("--time-limit", args.time_limit)
    scene = load_scene(args.scene)
    if not any(w.accuracy for w in scene.waypoints):
        raise CliError(
            f"scene {scene.name!r} has no waypoint with accuracy = true: A-Optim needs at least "
            "one (add [[waypoints]] with accuracy = true to the scene file)"
        )
    system = quadrotor_system()
    groups = tuple(g.strip() for g in str(args.accuracy_groups).split(",") if g.strip())
    unknown = [g for g in groups if g not in system.state_groups]
    if not groups or unknown:  # checked before any planning
        raise CliError(
            f"--accuracy-groups: unknown group(s) {unknown or groups!r}; choose from "
            f"{', '.join(sorted(system.state_groups))}"
        )
    out_dir = Path(args.out) if args.out is not None else Path("out") / f"optimise-{scene.name}"
    out_dir = prepare_output_dir(out_dir, "--out")

    started = time.perf_counter()
    context = EstimatorContext.from_scene(scene, system=system, seed=args.seed)
    context.options["steering"] = args.steering
    problem = PlanningProblem.from_scene(scene, steering=args.steering)
    estimators = {"nominal": make_estimator("nominal", context)}
    estimators["exact"] = make_estimator("exact", context)
    print(f"{args.planner} legs on {scene.name}: compiling the edge checks ...", file=sys.stderr)
    compile_time = warm_up(estimators, all_batch_sizes=args.planner.endswith("-star"))

    def solve_leg(leg_problem, k):
        print(f"  planning leg {k + 1} of {len(scene.waypoints) + 1} ...", file=sys.stderr)
        result, _ = plan_once(
            args.planner,
            scene,
            leg_problem,
            context,
            tubes="exact",
            seed=args.seed + k,
            time_limit_s=time_limit,
            max_iterations=None,
            estimators=estimators,
        )
        return result

    plan = plan_through_waypoints(scene, problem, solve_leg)
    meta = run_metadata(
        "optimise",
        args,
        args.seed,
        {
            "planner": args.planner,
            "time_limit_s": time_limit,
            "aoptim_iterations": args.iterations,
            "accuracy_groups": str(args.accuracy_groups),
            "estimator_context": context.describe(),
            "scene": scene.name,
            "scene_source": getattr(scene, "source", ""),
        },
    )
    if plan.trajectory is None:
        write_json_atomic(
            out_dir / "result.json",
            {"status": plan.status, "reason": "a leg was not solved", "legs": plan.legs, **meta},
        )
        print(f"optimise on {scene.name}: leg planning {plan.status}; see {out_dir}/result.json")
        return 1

    steering = problem.steering
    params = AOptimParameters(iterations=args.iterations, accuracy_groups=groups)
    optimiser = AOptim(
        system,
        context.checker,
        steering,
        params,
        delta_p=context.delta_p,
        input_min=context.input_min,
        input_max=context.input_max,
    )
    print(f"A-Optim: {args.iterations} robust shortcuts with gains ...", file=sys.stderr)
    result = optimiser.optimise(
        plan.trajectory,
        plan.accuracy_indices,
        gains=context.gains,
        section_indices=plan.waypoint_indices,
        seed=args.seed,
    )

    def evaluate(traj, gains):
        verdict = monte_carlo_verdict(
            system,
            scene,
            traj,
            runs=args.mc_runs,
            seed=args.seed,
            gains=gains,
            delta_p=context.delta_p,
        ).to_dict()
        rings = (
            ring_catches(
                system, scene, traj, args.mc_runs, args.seed, gains, context.delta_p
            ).to_dict()
            if scene.rings and scene.robot.perch_tip is not None
            else None
        )
        return verdict, rings

    print(f"verifying both with {args.mc_runs} Monte Carlo runs ...", file=sys.stderr)
    verdict_before, rings_before = evaluate(plan.trajectory, context.gains)
    verdict_after, rings_after = evaluate(result.trajectory, result.gains)

    write_desired_trajectory(out_dir / "trajectory_initial.csv", plan.trajectory)
    write_desired_trajectory(out_dir / "trajectory.csv", result.trajectory)
    tubes_before = compute_tubes(
        system, plan.trajectory, gains=context.gains, delta_p=context.delta_p
    )
    tubes_after = compute_tubes(
        system, result.trajectory, gains=result.gains, delta_p=context.delta_p
    )
    write_tubes_csv(out_dir / "tubes.csv", tubes_after)

    from sensiplan.plots.aoptim import plot_aoptim

    plot_aoptim(
        out_dir / "aoptim.png",
        tubes_before,
        np.asarray(plan.accuracy_indices),
        tubes_after,
        result.waypoint_indices,
        result.history,
        title=f"A-Optim on {scene.name} (seed {args.seed})",
    )
    payload = {
        "status": "exact_solution",
        "scene": scene.name,
        "seed": args.seed,
        "steering": args.steering,
        "legs": plan.legs,
        "leg_planning_time_s": plan.planning_time_s,
        "compile_time_s": compile_time,
        "aoptim": {
            "iterations": result.iterations,
            "accepted": result.accepted,
            "time_s": result.time_s,
            "cost_initial": _finite(result.initial.cost),
            "cost_final": _finite(result.final.cost),
            "initial_robust": result.initial.robust,
            "lambda_initial": result.initial.lambdas.tolist(),
            "lambda_final": result.final.lambdas.tolist(),
            "gains_initial": np.asarray(context.gains).tolist(),
            "gains_final": np.asarray(result.gains).tolist(),
            "history": [[i, _finite(c)] for i, c in result.history],
            "duration_initial_s": plan.trajectory.duration_s,
            "duration_final_s": result.trajectory.duration_s,
        },
        "verdict_initial": verdict_before,
        "verdict": verdict_after,
        "rings_initial": rings_before,
        "rings": rings_after,
        "total_time_s": time.perf_counter() - started,
        **meta,
    }
    write_json_atomic(out_dir / "result.json", payload)
    print(
        _summary(scene, result, verdict_before, verdict_after, rings_before, rings_after, out_dir)
    )
    return 0


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _summary(scene, result, before, after, rings_before, rings_after, out_dir) -> str:
    text = (
        f"optimise on {scene.name}: A-Optim kept {result.accepted} of {result.iterations} "
        f"shortcuts; accuracy cost {result.initial.cost:.4g} -> {result.final.cost:.4g} "
        f"(lambda at the waypoints {np.round(result.initial.lambdas, 4).tolist()} -> "
        f"{np.round(result.final.lambdas, 4).tolist()}); Monte Carlo without collision "
        f"{100 * before['success_rate']:.0f} % -> {100 * after['success_rate']:.0f} %"
    )
    if rings_after is not None:
        text += (
            f"; all rings caught {100 * rings_before['all_caught_rate']:.0f} % -> "
            f"{100 * rings_after['all_caught_rate']:.0f} % of runs (per ring "
            f"{[round(100 * r) for r in rings_before['catch_rate_per_ring']]} -> "
            f"{[round(100 * r) for r in rings_after['catch_rate_per_ring']]} %)"
        )
    return text + f". Files in {out_dir}."
