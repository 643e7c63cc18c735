"""sensiplan optimise SCENE: RA-SAMP (paper Alg. 1): robust legs through the scene's waypoints,
then A-Optim of the trajectory and the controller gains at its accuracy waypoints.

Each leg start -> waypoint -> ... -> goal is planned by a robust planner (default r-sarrt-star
with exact tubes); an accuracy waypoint that moves is flown as a straight constant-velocity pass
(the scene's pass_length before and after it, default 0.3 m). The joined trajectory is then
optimised by the robust random shortcut of A-Optim (paper Sect. IV-C; the passes are never
shortcut), scored in batches: --accuracy-cost tip (default in a scene with rings: the perch
tip's tube radius in each ring's plane, position radii plus attitude radii times the lever),
lambda (the paper's eq. 5 over the 8-norms of --accuracy-groups) or position; gains drawn in
[0.5, 1.5] x the initial ones, every candidate re-simulated with integrated sensitivity under
its own gains and kept only if it stays robust.

In a scene with rings, catch rates are the result (paper Fig. 9): --mc-runs runs with parameters
drawn from --distribution (box: uniform in delta_p; gaussian: sd = delta_p / 3 clipped to the
box; mass-only: only the mass, uniform in +-delta_m) for the paper's two arms: a time-optimal
--baseline planner trajectory (rrt-star) without A-Optim, and RA-SAMP before and after A-Optim.
A ring counts as caught when the perch tip crosses its plane in the ring's direction within the
inner radius; a ring event (the ring's mass on the perch) fires only in runs that caught the
ring. Rates come with 95 % Wilson intervals, and a catch-rate-versus-ring-radius curve.
A Monte Carlo collision verdict of every trajectory is kept too.

--executor dask runs these Monte Carlo sweeps on a Dask cluster (--scheduler ADDRESS, else an
embedded LocalCluster of --workers processes on 127.0.0.1, see cli/executor.py), one task per
verdict, per catch rate of an arm and phase and per radius of the curve. The catch parameters
are drawn once in this process from --seed and sent with every task; a verdict draws its own
from --seed, as the local run does. So the results equal the local run's. Leg planning and
A-Optim stay in this process.

Writes to --out: result.json (legs, A-Optim costs and history, gains, catch rates, verdicts,
seed, versions, parameters), trajectory.csv (optimised), trajectory_initial.csv,
trajectory_baseline.csv, tubes.csv (optimised, under the optimised gains), aoptim.png and
catch.png.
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
    check_parameters,
    load_scene,
    monte_carlo_runs,
    positive_int,
    positive_seconds,
    quadrotor_system,
    run_metadata,
    stiffness_checked_context,
    write_json_atomic,
)
from sensiplan.cli.executor import add_executor_arguments, check_executor_arguments, dask_executor
from sensiplan.cli.outputs import prepare_output_dir
from sensiplan.cli.plan import stall_diagnosis
from sensiplan.scenes import scene_digest

ROBUST_PLANNERS = ("r-sarrt", "r-sarrt-star")
BASELINE_PLANNERS = ("rrt-star", "rrt", "none")
ACCURACY_COSTS = ("tip", "lambda", "position")
DISTRIBUTIONS = ("box", "gaussian", "mass-only")
DEFAULT_CURVE_RADII_M = "0.01,0.015,0.02,0.025,0.03,0.04,0.05"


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
        default="r-sarrt-star",
        choices=ROBUST_PLANNERS,
        help="robust planner of each RA-SAMP leg (default r-sarrt-star, the paper's)",
    )
    parser.add_argument(
        "--baseline",
        default="rrt-star",
        choices=BASELINE_PLANNERS,
        help="planner of the time-optimal arm without A-Optim (default rrt-star; none: skip)",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=30.0,
        metavar="S",
        help="planning time limit per leg [s] (default 30; the RRT* planners use all of it)",
    )
    parser.add_argument(
        "--iterations",
        type=positive_int,
        default=200,
        metavar="N",
        help="A-Optim candidates (default 200)",
    )
    parser.add_argument(
        "--batch-size",
        type=positive_int,
        default=8,
        metavar="B",
        help="A-Optim candidates scored per vmapped rollout (default 8)",
    )
    parser.add_argument(
        "--accuracy-cost",
        default=None,
        choices=ACCURACY_COSTS,
        help="lambda_k of A-Optim: tip (perch-tip tube in the ring plane [m]; default in a "
        "scene with rings), lambda (the paper's 8-norm of --accuracy-groups; default otherwise) "
        "or position (8-norm of the position radii)",
    )
    parser.add_argument(
        "--accuracy-groups",
        default="position,orientation,angular_velocity",
        metavar="G,G",
        help="state groups whose radii enter lambda_k with --accuracy-cost lambda "
        "(comma-separated: position, velocity, orientation, angular_velocity; default the "
        "paper's position,orientation,angular_velocity)",
    )
    parser.add_argument(
        "--mc-runs",
        type=monte_carlo_runs,
        default=200,
        metavar="M",
        help="Monte Carlo runs per trajectory (default 200)",
    )
    parser.add_argument(
        "--distribution",
        default="gaussian",
        choices=DISTRIBUTIONS,
        help="true parameters of the catch runs: box (uniform in delta_p), gaussian (sd = "
        "delta_p / 3, clipped to the box; default) or mass-only (mass uniform in +-delta_m); "
        "A-Optim's accuracy tubes cover the same parameters",
    )
    parser.add_argument(
        "--curve-radii",
        default=DEFAULT_CURVE_RADII_M,
        metavar="R,R",
        help=f"ring inner radii [m] of the catch-rate curve (default {DEFAULT_CURVE_RADII_M})",
    )
    parser.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="output folder (out/optimise-SCENE)"
    )
    add_seed_argument(parser)
    add_steering_argument(parser)
    add_executor_arguments(parser, workers=True)
    parser.set_defaults(func=run)


def _radii(text: str) -> list[float]:
    try:
        values = [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        values = []
    if not values or not all(np.isfinite(v) and v > 0 for v in values):
        raise CliError(
            f"--curve-radii: expected positive numbers [m] separated by commas, got {text!r}"
        )
    return values


def run(args: argparse.Namespace) -> int:
    from sensiplan.evaluation.verdict import monte_carlo_verdict
    from sensiplan.experiments.benchmark import plan_once, warm_up
    from sensiplan.optimisation import AOptim, AOptimParameters
    from sensiplan.optimisation.aoptim import AOptimNotRobust
    from sensiplan.optimisation.catch import (
        accuracy_plane_normals,
        catch_monte_carlo,
        distribution_delta_p,
        sample_distribution,
    )
    from sensiplan.optimisation.rasamp import plan_through_waypoints
    from sensiplan.planners import EstimatorContext, PlanningProblem, make_estimator
    from sensiplan.sensitivity import compute_tubes
    from sensiplan.trajectory_io import write_desired_trajectory, write_tubes_csv

    check_executor_arguments(args)
    time_limit = positive_seconds("--time-limit", args.time_limit)
    scene = load_scene(args.scene)
    if not any(w.accuracy for w in scene.waypoints):
        raise CliError(
            f"scene {scene.name!r} has no waypoint with accuracy = true: A-Optim needs at least "
            "one (add [[waypoints]] with accuracy = true to the scene file)"
        )
    rings = bool(scene.rings) and scene.robot.perch_tip is not None
    warnings = []
    if scene.rings and scene.robot.perch_tip is None:
        warnings.append(
            f"the scene has {len(scene.rings)} ring(s) but no robot.perch_tip (the point that "
            "must pass through them): no catch rates are computed and the rings are ignored"
        )
        print(f"sensiplan optimise: warning: {warnings[-1]}", file=sys.stderr)
    cost_kind = args.accuracy_cost or ("tip" if rings else "lambda")
    if cost_kind == "tip" and scene.robot.perch_tip is None:
        raise CliError(
            f"--accuracy-cost: 'tip' needs robot.perch_tip in scene {scene.name!r}, got 'tip'"
        )
    radii = _radii(args.curve_radii)
    system = quadrotor_system()
    groups = tuple(g.strip() for g in str(args.accuracy_groups).split(",") if g.strip())
    unknown = [g for g in groups if g not in system.state_groups]
    if not groups or unknown:  # checked before any planning
        raise CliError(
            f"--accuracy-groups: unknown group(s) {unknown or groups!r}; choose from "
            f"{', '.join(sorted(system.state_groups))}"
        )
    normals = None
    if cost_kind == "tip":
        try:
            normals = accuracy_plane_normals(scene)
        except ValueError as exc:
            raise CliError(f"--accuracy-cost: {exc}, got 'tip'") from None
    out_dir = Path(args.out) if args.out is not None else Path("out") / f"optimise-{scene.name}"
    out_dir = prepare_output_dir(out_dir, "--out")

    started = time.perf_counter()
    # the paper's A-Optim and catch rates over the scene's box; the ring events are simulated
    context = stiffness_checked_context(EstimatorContext.from_scene, scene, system=system,
                                        seed=args.seed, events_as_uncertainty=False)
    _check_optimise_stiffness(scene, system, context)
    # the parameter box and events must keep the true parameters physical (mass > 0)
    check_parameters(scene=scene, system=system, delta_p=context.delta_p,
                     field="overrides.delta_p" if scene.delta_p is not None else "delta_p")
    context.options["steering"] = args.steering
    problem = PlanningProblem.from_scene(scene, steering=args.steering)
    estimators = {"nominal": make_estimator("nominal", context)}
    estimators["exact"] = make_estimator("exact", context)
    print(f"{args.planner} legs on {scene.name}: compiling the edge checks ...", file=sys.stderr)
    compile_time = warm_up(estimators, all_batch_sizes=True, problem=problem)

    stalls: dict[int, dict] = {}  # leg index -> where a robust leg planner stalled

    def legs_with(planner: str, seed_offset: int):
        def solve_leg(leg_problem, k):
            print(f"  {planner}: leg {k + 1} of {len(scene.waypoints) + 1} ...", file=sys.stderr)
            result, _ = plan_once(
                planner,
                scene,
                leg_problem,
                context,
                tubes="exact",
                seed=args.seed + seed_offset + k,
                time_limit_s=time_limit,
                max_iterations=None,
                estimators=estimators,
            )
            if not result.solved and planner in ROBUST_PLANNERS and seed_offset == 0:
                stall = stall_diagnosis(leg_problem, result, estimators["exact"])
                if stall is not None:
                    stalls[k] = stall
            return result

        return plan_through_waypoints(scene, problem, solve_leg)

    plan = legs_with(args.planner, 0)
    baseline = None if args.baseline == "none" else legs_with(args.baseline, 1000)
    meta = run_metadata(
        "optimise",
        args,
        args.seed,
        {
            "planner": args.planner,
            "baseline": args.baseline,
            "time_limit_s": time_limit,
            "aoptim_iterations": args.iterations,
            "aoptim_batch_size": args.batch_size,
            "accuracy_cost": cost_kind,
            "accuracy_groups": str(args.accuracy_groups),
            "distribution": args.distribution,
            "estimator_context": context.describe(),
            "scene": scene.name,
            "scene_source": scene.source,
            "scene_sha256": scene_digest(scene),
        },
    )
    if plan.trajectory is None:
        write_json_atomic(
            out_dir / "result.json",
            {"status": plan.status, "reason": "a leg was not solved", "legs": plan.legs,
             "stall": {str(k): v for k, v in stalls.items()} or None, **meta},
        )  # fmt: skip
        where = "".join(f" Leg {k + 1}: {v['text']}" for k, v in sorted(stalls.items()))
        print(f"optimise on {scene.name}: leg planning {plan.status}; see "
              f"{out_dir}/result.json.{where}")  # fmt: skip
        return 1

    steering = problem.steering
    params = AOptimParameters(
        iterations=args.iterations,
        accuracy_groups=groups,
        accuracy_cost=cost_kind,
        batch_size=args.batch_size,
    )
    delta_p = np.asarray(context.delta_p, dtype=float)
    optimiser = AOptim(
        system,
        context.checker,
        steering,
        params,
        delta_p=delta_p,
        input_min=context.input_min,
        input_max=context.input_max,
        cost_delta_p=distribution_delta_p(args.distribution, delta_p),
        task_point_m=scene.robot.perch_tip,
        task_normals=normals,
    )
    print(f"A-Optim: {args.iterations} robust candidates ({cost_kind} cost) ...", file=sys.stderr)
    try:
        result = optimiser.optimise(
            plan.trajectory,
            plan.accuracy_indices,
            gains=context.gains,
            section_indices=plan.section_indices,
            seed=args.seed,
            frozen_ranges=plan.pass_ranges,
        )
    except AOptimNotRobust as exc:
        write_json_atomic(
            out_dir / "result.json",
            {"status": "not_robust", "reason": str(exc), "legs": plan.legs, **meta},
        )
        print(f"optimise on {scene.name}: {exc}; see {out_dir}/result.json")
        return 1

    mc_params = sample_distribution(system, args.mc_runs, args.seed, args.distribution, delta_p)

    def verdict_of(traj, gains):
        return monte_carlo_verdict(
            system, scene, traj, runs=args.mc_runs, seed=args.seed, gains=gains, delta_p=delta_p
        ).to_dict()

    def catch_of(traj, gains):
        report = catch_monte_carlo(system, scene, traj, mc_params, gains, radii_m=radii)
        return report.to_dict(), _curve_rows(report.radius_curve, report.runs)

    print(
        f"verifying with {args.mc_runs} Monte Carlo runs ({args.distribution}) ...", file=sys.stderr
    )
    arms = {
        "ra-samp": {
            "before": (plan.trajectory, context.gains),
            "after": (result.trajectory, result.gains),
        }
    }
    if baseline is not None and baseline.trajectory is not None:
        arms = {
            "rrt-star" if args.baseline == "rrt-star" else args.baseline: {
                "before": (baseline.trajectory, context.gains)
            },
            **arms,
        }
    catch, curves = {}, {}
    if args.executor == "dask":
        verdicts = _dask_sweeps(args, scene, arms, rings, radii, mc_params, delta_p, catch, curves)
    else:
        verdicts = {
            arm: {ph: verdict_of(*tg) for ph, tg in phases.items()} for arm, phases in arms.items()
        }
        if rings:
            for arm, phases in arms.items():
                catch[arm], curves[arm] = {}, {}
                for phase, (traj, gains) in phases.items():
                    catch[arm][phase], curves[arm][phase] = catch_of(traj, gains)

    write_desired_trajectory(out_dir / "trajectory_initial.csv", plan.trajectory)
    write_desired_trajectory(out_dir / "trajectory.csv", result.trajectory)
    if baseline is not None and baseline.trajectory is not None:
        write_desired_trajectory(out_dir / "trajectory_baseline.csv", baseline.trajectory)
    tubes_before = compute_tubes(system, plan.trajectory, gains=context.gains, delta_p=delta_p)
    tubes_after = compute_tubes(system, result.trajectory, gains=result.gains, delta_p=delta_p)
    write_tubes_csv(out_dir / "tubes.csv", tubes_after)

    from sensiplan.plots.aoptim import plot_aoptim

    plot_aoptim(
        out_dir / "aoptim.png",
        tubes_before,
        np.asarray(plan.accuracy_indices),
        tubes_after,
        result.waypoint_indices,
        result.history,
        title=f"A-Optim on {scene.name} (seed {args.seed}, {cost_kind} cost)",
    )
    if rings:
        from sensiplan.plots.catch import plot_catch_vs_radius

        plot_catch_vs_radius(
            out_dir / "catch.png",
            curves,
            inner_radius_m=float(scene.rings[0].inner_radius),
            title=f"{scene.name}: {_rings_caught(len(scene.rings))} ({args.distribution}, "
            f"{args.mc_runs} runs, seed {args.seed})",
            paper_points=str(args.scene) == "rings",  # the paper's own scene, built in
        )
        for text in _missed_ring_warnings(scene, catch):
            warnings.append(text)
            print(f"sensiplan optimise: warning: {text}", file=sys.stderr)
    payload = {
        "status": "exact_solution",
        "scene": scene.name,
        "seed": args.seed,
        "steering": args.steering,
        "distribution": args.distribution,
        "runs": args.mc_runs,
        "catch": catch if rings else None,
        "catch_vs_radius": curves if rings else None,
        "gains_initial": np.asarray(context.gains).tolist(),
        "gains_final": np.asarray(result.gains).tolist(),
        "legs": plan.legs,
        "pass_ranges": [list(r) for r in plan.pass_ranges],
        "baseline_legs": baseline.legs if baseline is not None else None,
        "baseline_status": baseline.status if baseline is not None else None,
        "leg_planning_time_s": plan.planning_time_s,
        "compile_time_s": compile_time,
        "aoptim": {
            "accuracy_cost": cost_kind,
            "iterations": result.iterations,
            "batch_size": args.batch_size,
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
        "verdicts": verdicts,
        "verdict_initial": verdicts["ra-samp"]["before"],
        "verdict": verdicts["ra-samp"]["after"],
        "total_time_s": time.perf_counter() - started,
        "warnings": warnings,
        **meta,
    }
    write_json_atomic(out_dir / "result.json", payload)
    print(_summary(scene, result, verdicts, catch if rings else None, out_dir))
    return 0


def _curve_rows(pairs, runs: int) -> list[dict]:
    """The catch_vs_radius rows of [(radius [m], both-caught count)] of ``runs`` runs."""
    from sensiplan.optimisation.catch import wilson_interval

    return [
        {"radius_m": r, "both": k / runs, "both_ci95": list(wilson_interval(k, runs))}
        for r, k in pairs
    ]


def _dask_sweeps(args, scene, arms, rings, radii, mc_params, delta_p, catch, curves) -> dict:
    """--executor dask: the verdicts (returned) and, with rings, the catch rates and curves
    (filled into ``catch`` and ``curves``) of every arm and phase, one Dask task per verdict,
    catch rate and curve radius, assembled in the local run's order."""
    print(f"  on Dask ({args.scheduler or f'{args.workers} local workers'}) ...", file=sys.stderr)
    with dask_executor(args.scheduler, args.workers) as executor:
        verdict_jobs = {
            (arm, phase): executor.submit(
                _verdict_task, scene, traj, gains, args.mc_runs, args.seed, delta_p
            )
            for arm, phases in arms.items()
            for phase, (traj, gains) in phases.items()
        }
        catch_jobs, curve_jobs = {}, {}
        if rings:
            for arm, phases in arms.items():
                for phase, (traj, gains) in phases.items():
                    catch_jobs[arm, phase] = executor.submit(
                        _catch_task, scene, traj, gains, mc_params
                    )
                    curve_jobs[arm, phase] = [
                        executor.submit(_curve_task, scene, traj, gains, mc_params, r)
                        for r in radii
                    ]
        verdicts: dict = {}
        for (arm, phase), job in verdict_jobs.items():
            verdicts.setdefault(arm, {})[phase] = job.result()
        for (arm, phase), job in catch_jobs.items():
            catch.setdefault(arm, {})[phase] = job.result()
            pairs = [point.result() for point in curve_jobs[arm, phase]]
            curves.setdefault(arm, {})[phase] = _curve_rows(pairs, len(mc_params))
    return verdicts


def _verdict_task(scene, traj, gains, runs, seed, delta_p) -> dict:
    """A Dask task: the Monte Carlo collision verdict of one trajectory (seeded by ``seed``)."""
    from sensiplan.evaluation.verdict import monte_carlo_verdict

    return monte_carlo_verdict(
        quadrotor_system(), scene, traj, runs=runs, seed=seed, gains=gains, delta_p=delta_p
    ).to_dict()


def _catch_task(scene, traj, gains, mc_params) -> dict:
    """A Dask task: the catch rates of one trajectory at the scene's ring radii."""
    from sensiplan.optimisation.catch import catch_monte_carlo

    return catch_monte_carlo(quadrotor_system(), scene, traj, mc_params, gains).to_dict()


def _curve_task(scene, traj, gains, mc_params, radius_m) -> tuple[float, int]:
    """A Dask task: one radius of one trajectory's catch-rate curve."""
    from sensiplan.optimisation.catch import catch_curve_count

    return catch_curve_count(quadrotor_system(), scene, traj, mc_params, gains, radius_m)


def _finite(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def _check_optimise_stiffness(scene: object, system: object, context: object) -> None:
    """Refuse gains that A-Optim's candidates (gains drawn up to gain_scale_range's top times
    the scene's) or the catch runs, both integrated with fixed 0.01 s RK4 steps, would make
    unstable or inaccurate: the fastest mode at rest at the top gains must keep h |lambda| <=
    STEP_FACTOR at those steps (the planners' own checks choose their step; stiffness.py)."""
    from sensiplan.optimisation import AOptimParameters
    from sensiplan.optimisation.catch import CATCH_SAMPLE_S
    from sensiplan.sensitivity.stiffness import STEP_FACTOR, fastest_mode_rate

    params = AOptimParameters()
    top = float(params.gain_scale_range[1])
    step = max(float(params.max_step_s), float(CATCH_SAMPLE_S))
    rate = fastest_mode_rate(system, scene.start.position, scene.start.yaw,
                             top * np.asarray(context.gains, float))  # fmt: skip
    if rate * step > STEP_FACTOR:
        field = "overrides.gains" if scene.gains is not None else "gains (the defaults)"
        raise CliError(
            f"{scene.source or scene.name}: {field}: optimise integrates A-Optim's candidates "
            f"(gains up to {top:g}x) and the catch runs with {step:g} s RK4 steps; at {top:g}x "
            f"these gains the closed loop's fastest mode at rest is {rate:.4g} 1/s (h |lambda| "
            f"= {rate * step:.2g}, at most {STEP_FACTOR:g}), got "
            f"{np.asarray(context.gains).tolist()}"
        )


def _rings_caught(count: int) -> str:
    """'the ring caught', 'both rings caught' or 'all N rings caught'."""
    return {1: "the ring caught", 2: "both rings caught"}.get(count, f"all {count} rings caught")


def _missed_ring_warnings(scene: object, catch: dict) -> list[str]:
    """One warning per ring that RA-SAMP's final trajectory does not pass: the perch tip at its
    desired poses (``catch.nominal_ring_times``) crosses the ring's plane forwards farther from
    the centre than the inner radius, or never (the catch rate then says nothing about
    accuracy)."""
    after = catch.get("ra-samp", {}).get("after")
    if not after:
        return []
    out = []
    for index, ring in enumerate(scene.rings):
        miss = after["nominal_miss_m"][index]
        rate = 100 * after[f"ring_{index}"]
        if miss is None:
            out.append(f"rings[{index}]: the optimised trajectory's planned tip never crosses "
                       f"the ring forwards (along its axis); caught in {rate:.0f} % of runs")
        elif miss > ring.inner_radius:
            out.append(f"rings[{index}]: the optimised trajectory's planned tip passes "
                       f"{miss:.3g} m from the centre, outside the inner radius "
                       f"{ring.inner_radius:g} m; caught in {rate:.0f} % of runs")
    return out


def _summary(scene, result, verdicts, catch, out_dir) -> str:
    text = (
        f"optimise on {scene.name}: A-Optim kept {result.accepted} of {result.iterations} "
        f"candidates; accuracy cost {result.initial.cost:.4g} -> {result.final.cost:.4g} "
        f"(lambda at the waypoints {np.round(result.initial.lambdas, 4).tolist()} -> "
        f"{np.round(result.final.lambdas, 4).tolist()}); Monte Carlo without collision "
        f"{100 * verdicts['ra-samp']['before']['success_rate']:.0f} % -> "
        f"{100 * verdicts['ra-samp']['after']['success_rate']:.0f} %"
    )
    if catch:
        parts = []
        for arm, phases in catch.items():
            for phase, rates in phases.items():
                lo, hi = rates["both_ci95"]
                parts.append(
                    f"{arm} {phase} {100 * rates['both']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
                )
        text += f"; {_rings_caught(len(scene.rings))}: " + ", ".join(parts)
    return text + f". Files in {out_dir}."
