"""Speed of the planners' edge evaluation and the gain of batching (issue 4).

Measures, on the `window` scene (its own steering bounds, as `sensiplan plan`):
1. one estimator call per estimator (nominal, exact, particles) for 1, 4 and 8 one-second edges
   (21 samples): milliseconds per call and per edge;
2. R-SARRT* with its choose-parent candidates and rewires evaluated in one batched call
   (``batch_neighbors=True``) against one call per edge (``False``), same seeds, a fixed
   iteration budget: planning time, iterations per second and edge evaluations;
3. R-SARRT extending 1 or 4 random states per iteration (all in one batched call).
Times are medians over repeats after compilation. Results are printed as Markdown and written as
JSON to --out (default out/bench-planners.json).

    .venv/bin/python benchmarks/planners.py [--repeats 10] [--iterations 150] [--seeds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import sensiplan
from sensiplan.dynamics import make_quadrotor_system
from sensiplan.experiments.benchmark import warm_up
from sensiplan.planners import (
    EstimatorContext,
    PlanningProblem,
    build_planner,
    make_estimator,
    planner_parameters,
)
from sensiplan.scenes import load_scene


def edge_call_times(context, problem, repeats: int) -> list[dict]:
    """Median ms per call of each estimator for batches of 1, 4 and 8 one-second edges."""
    start = problem.start.vector
    goal = start.copy()
    goal[0:3] += [0.8, 0.6, -0.2]
    edge = problem.steering.steer(start, goal).slice(0, 21)
    rows = []
    for name in ("nominal", "exact", "particles"):
        estimator = make_estimator(name, context)
        root = estimator.root(problem.start)
        for batch in (1, 4, 8):
            estimator.evaluate([root] * batch, [edge] * batch)  # compile
            times = []
            for _ in range(repeats):
                started = time.perf_counter()
                estimator.evaluate([root] * batch, [edge] * batch)
                times.append(time.perf_counter() - started)
            ms = 1000 * statistics.median(times)
            rows.append(
                {"estimator": name, "batch": batch, "ms_per_call": ms, "ms_per_edge": ms / batch}
            )
    return rows


def batching_gain(context, problem, iterations: int, seeds: int) -> list[dict]:
    """R-SARRT* with and without batched neighbour evaluation, same seeds and iterations."""
    estimators: dict = {}
    build_planner("r-sarrt-star", problem, context, estimators=estimators)
    warm_up(estimators, all_batch_sizes=True)
    rows = []
    for batched in (True, False):
        for seed in range(seeds):
            parameters = planner_parameters(
                "r-sarrt-star",
                seed=seed,
                batch_neighbors=batched,
                convergence_iterations=10**6,
            )
            planner = build_planner(
                "r-sarrt-star", problem, context, parameters=parameters, estimators=estimators
            )
            result = planner.solve(time_limit_s=600.0, max_iterations=iterations)
            rows.append(
                {
                    "batch_neighbors": batched,
                    "seed": seed,
                    "status": result.status,
                    "planning_time_s": result.planning_time_s,
                    "iterations_per_s": result.iterations / result.planning_time_s,
                    "edge_evaluations": result.stats["edge_evaluations"],
                    "estimator_calls": result.stats["estimator_calls"],
                    "cost_s": result.cost_s if result.solved else None,
                }
            )
    return rows


def samples_per_iteration_gain(context, problem, seeds: int) -> list[dict]:
    """R-SARRT with 1 or 4 random states extended per iteration (one batched call for all)."""
    estimators: dict = {}
    build_planner("r-sarrt", problem, context, estimators=estimators)
    warm_up(estimators, all_batch_sizes=True)
    rows = []
    for k in (1, 4):
        for seed in range(seeds):
            parameters = planner_parameters("r-sarrt", seed=seed, samples_per_iteration=k)
            planner = build_planner(
                "r-sarrt", problem, context, parameters=parameters, estimators=estimators
            )
            result = planner.solve(time_limit_s=120.0)
            rows.append(
                {
                    "samples_per_iteration": k,
                    "seed": seed,
                    "status": result.status,
                    "planning_time_s": result.planning_time_s,
                    "edge_evaluations": result.stats["edge_evaluations"],
                    "estimator_calls": result.stats["estimator_calls"],
                }
            )
    return rows


def main() -> None:
    sensiplan.configure_jax()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--iterations", type=int, default=150)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("out/bench-planners.json"))
    args = parser.parse_args()
    scene = load_scene("window")
    problem = PlanningProblem.from_scene(scene)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system())
    calls = edge_call_times(context, problem, args.repeats)
    print("| estimator | batch | ms per call | ms per edge |\n|---|---|---|---|")
    for r in calls:
        print(
            f"| {r['estimator']} | {r['batch']} | {r['ms_per_call']:.2f} | {r['ms_per_edge']:.2f} |"
        )
    gain = batching_gain(context, problem, args.iterations, args.seeds)
    print("\n| batch_neighbors | seed | time (s) | it/s | edge evaluations | estimator calls |")
    print("|---|---|---|---|---|---|")
    for r in gain:
        print(
            f"| {r['batch_neighbors']} | {r['seed']} | {r['planning_time_s']:.2f} | "
            f"{r['iterations_per_s']:.1f} | {r['edge_evaluations']} | {r['estimator_calls']} |"
        )
    for batched in (True, False):
        mine = [r["planning_time_s"] for r in gain if r["batch_neighbors"] == batched]
        print(f"batch_neighbors={batched}: total {sum(mine):.2f} s over {len(mine)} runs")
    extend = samples_per_iteration_gain(context, problem, args.seeds)
    print("\n| samples per iteration | seeds | solved | median time (s) | total time (s) |")
    print("|---|---|---|---|---|")
    for k in (1, 4):
        mine = [r for r in extend if r["samples_per_iteration"] == k]
        times = [r["planning_time_s"] for r in mine]
        solved = sum(r["status"] == "exact_solution" for r in mine)
        print(
            f"| {k} | {len(mine)} | {solved} | {statistics.median(times):.2f} | {sum(times):.2f} |"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"edge_calls": calls, "batching": gain, "samples_per_iteration": extend}
    args.out.write_text(json.dumps(payload, indent=2) + "\n")


if __name__ == "__main__":
    main()
