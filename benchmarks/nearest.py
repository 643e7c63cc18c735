"""Nearest neighbours that scale (issue 14, item 4): RRT* time per iteration at 1,000 and 10,000
nodes with the neighbour filter (``neighbor_search="filter"``, planners/neighbours.py) and with
the sweep over all nodes, measured in the same run from the same tree.

    .venv/bin/python benchmarks/nearest.py --sizes 1000 10000 --window 300

Nominal RRT* in the empty 6 x 6 x 3 m room of ``iterations.py`` (default problem: guided
sampling, yaw "goal"), goal connection and goal bias off and the convergence rule out of reach,
so the tree only grows. The tree is grown with the filter; at each size the planner is copied
(tree, random generators) and each copy runs ``--window`` more iterations, one with the filter
and one with the sweep, in turns of ``--chunk`` iterations so that both see the same load on a
shared machine (wall and process CPU time); the two copies must end with the same tree
(checked). Prints ms per
iteration, the ratio sweep / filter and the 10,000 / 1,000 ratio of each, the lower-bound
evaluations per iteration, and at each size, for states drawn by the planner's sampler, how
many nodes each pre-filter admits below the 4th smallest lower bound: max |dp| / v_max (the
speed bound) against the travel bound.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from iterations import EMPTY_ROOM  # noqa: E402


def same_tree(a, b) -> bool:
    """Node for node: flat state, parent, cost, alive, goal flag."""
    if len(a.nodes) != len(b.nodes):
        return False
    return all(
        x.parent == y.parent and x.alive == y.alive and x.is_goal == y.is_goal
        and x.cost_s == y.cost_s and np.array_equal(x.flat, y.flat)
        for x, y in zip(a.nodes, b.nodes, strict=True)
    )  # fmt: skip


def admitted(planner, draws: int, seed: int) -> dict:
    """Median fraction of nodes whose pre-filter bound is below the 4th smallest lower bound,
    over ``draws`` sampled states: speed bound max |dp| / v_max, and the travel bound."""
    from sensiplan.planners.core import time_reversed
    from sensiplan.planners.neighbours import TravelBound, certified

    steering = planner.problem.steering
    bound = TravelBound.for_steering(steering)
    sampler = planner.problem.make_sampler(seed)
    indices = planner.tree.searchable_indices()
    flats = planner.tree.flats(indices)
    states = bound.states(flats)
    speed, travel, fourth = [], [], []
    for _ in range(draws):
        target = np.asarray(sampler.sample().vector, dtype=float)
        lower = steering.duration_lower_bound(time_reversed(target), time_reversed(flats))
        kth = np.partition(lower, 3)[3]
        gap = np.max(np.abs(flats[:, 0:3] - target[0:3]) / steering.bounds.v_max[:3], axis=1)
        speed.append(np.mean(certified(gap) <= kth))
        floor = certified(bound.between(states, bound.states(target)[0], towards=True))
        travel.append(np.mean(floor <= kth))
        fourth.append(kth)
    return {"speed_bound": float(np.median(speed)), "travel_bound": float(np.median(travel)),
            "fourth_lower_bound_s": float(np.median(fourth))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1000, 10000])
    parser.add_argument("--window", type=int, default=300, help="iterations timed per size")
    parser.add_argument("--chunk", type=int, default=50,
                        help="iterations per turn: filter and sweep copies run in turns")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/bench/nearest")
    args = parser.parse_args(argv)
    import sensiplan

    sensiplan.configure_jax()
    from sensiplan.cli.common import versions
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import (
        EstimatorContext,
        PlanningProblem,
        build_planner,
        planner_parameters,
    )
    from sensiplan.scenes import load_scene

    with tempfile.TemporaryDirectory() as tmp:
        scene_path = Path(tmp) / "empty-room.toml"
        scene_path.write_text(EMPTY_ROOM)
        scene = load_scene(str(scene_path))
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=args.seed)
    problem = PlanningProblem.from_scene(scene)
    params = planner_parameters("rrt-star", seed=args.seed, connect_goal=False, goal_bias=0.0,
                                convergence_iterations=10**9, neighbor_search="filter")
    planner = build_planner("rrt-star", problem, context, parameters=params)
    shared = {id(planner.problem): planner.problem, id(planner.estimator): planner.estimator}
    if planner.prescreen_estimator is not None:
        shared[id(planner.prescreen_estimator)] = planner.prescreen_estimator
    planner.solve(time_limit_s=1e9, max_iterations=50)  # compiles the estimator
    rows = []
    grow_started = time.perf_counter()
    for size in sorted(args.sizes):
        while len(planner.tree) < size:
            planner.solve(time_limit_s=1e9, max_iterations=planner.iterations + 100)
        row = {"nodes": len(planner.tree), "iterations_before": planner.iterations}
        copies, wall, cpu, bounds_before = {}, {}, {}, {}
        for search in ("filter", "sweep"):
            copies[search] = copy.deepcopy(planner, memo=dict(shared))
            if search == "sweep":
                copies[search].tree.neighbour_filter = None
            wall[search] = cpu[search] = 0.0
            bounds_before[search] = copies[search].stats["lower_bound_evaluations"]
        # alternate chunks so that both see the same load on a shared machine
        for start in range(0, args.window, args.chunk):
            chunk = min(args.chunk, args.window - start)
            for search, run in copies.items():
                started, started_cpu = time.perf_counter(), time.process_time()
                run.solve(time_limit_s=1e9, max_iterations=run.iterations + chunk)
                wall[search] += time.perf_counter() - started
                cpu[search] += time.process_time() - started_cpu
        for search, run in copies.items():
            row[f"{search}_ms_per_iteration"] = 1e3 * wall[search] / args.window
            row[f"{search}_cpu_ms_per_iteration"] = 1e3 * cpu[search] / args.window
            row[f"{search}_bounds_per_iteration"] = (
                run.stats["lower_bound_evaluations"] - bounds_before[search]) / args.window
        row["nodes_after"] = len(copies["filter"].tree)
        row["same_tree"] = same_tree(copies["filter"].tree, copies["sweep"].tree)
        row["sweep_over_filter"] = row["sweep_ms_per_iteration"] / row["filter_ms_per_iteration"]
        row["sweep_over_filter_cpu"] = (
            row["sweep_cpu_ms_per_iteration"] / row["filter_cpu_ms_per_iteration"])
        row["admitted"] = admitted(planner, draws=50, seed=args.seed + 1)
        rows.append(row)
        print(f"{row['nodes']:6d} nodes: filter {row['filter_ms_per_iteration']:6.2f} ms/it "
              f"({row['filter_bounds_per_iteration']:7.0f} bounds/it), sweep "
              f"{row['sweep_ms_per_iteration']:6.2f} ms/it "
              f"({row['sweep_bounds_per_iteration']:7.0f} bounds/it), "
              f"sweep/filter {row['sweep_over_filter']:.2f}x, same tree "
              f"{row['same_tree']}", flush=True)
    load = os.getloadavg()
    print(f"\ngrowing and timing took {time.perf_counter() - grow_started:.0f} s; load average "
          f"{load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    print("\n| nodes | filter ms/it (CPU) | sweep ms/it (CPU) | sweep / filter | bounds/it filter "
          "| bounds/it sweep | 4th LB [s] | admitted: speed bound | admitted: travel bound "
          "| same tree |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        a = r["admitted"]
        print(f"| {r['nodes']:,} | {r['filter_ms_per_iteration']:.2f} "
              f"({r['filter_cpu_ms_per_iteration']:.2f}) | {r['sweep_ms_per_iteration']:.2f} "
              f"({r['sweep_cpu_ms_per_iteration']:.2f}) | {r['sweep_over_filter']:.2f}x | "
              f"{r['filter_bounds_per_iteration']:.0f} | {r['sweep_bounds_per_iteration']:.0f} | "
              f"{a['fourth_lower_bound_s']:.2f} | {100 * a['speed_bound']:.1f} % | "
              f"{100 * a['travel_bound']:.2f} % | {r['same_tree']} |")
    if len(rows) >= 2:
        first, last = rows[0], rows[-1]
        for search in ("filter", "sweep"):
            ratio = last[f"{search}_ms_per_iteration"] / first[f"{search}_ms_per_iteration"]
            ratio_cpu = (last[f"{search}_cpu_ms_per_iteration"]
                         / first[f"{search}_cpu_ms_per_iteration"])
            print(f"{search}: time per iteration at {last['nodes']:,} nodes = {ratio:.2f}x that "
                  f"at {first['nodes']:,} (CPU time {ratio_cpu:.2f}x; target: <= 2x)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = {"settings": vars(args), "versions": versions(), "load_average": load,
              "cpu_count": os.cpu_count(), "rows": rows}
    (out / "nearest.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    print(f"wrote {out / 'nearest.json'}")
    return 0 if all(r["same_tree"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
