"""Paper Fig. 4: planner iterations against planning time, obstacle-free, per tube estimator.

    .venv/bin/python benchmarks/iterations.py --seconds 60 --out out/bench/iterations

Robust RRT (R-SARRT) and RRT* (R-SARRT*) are run with the `gru` and `exact` tube estimators, and
the standard RRT / RRT* with the `nominal` check, in an empty 6 x 6 x 3 m room. Goal connection
and goal bias are switched off and states are drawn uniformly (the paper's sampler) so every run
grows its tree for the whole time budget (the paper counts iterations of the main loop). The
estimators are compiled by a short warm-up run first (not counted). Prints iterations reached
and iterations per second, the per-iteration speed-up of gru over exact, and for RRT* the time
each needs to reach given iteration counts; writes
iterations.json (curves, settings, seed, versions) and iterations.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

EMPTY_ROOM = """
name = "empty-room"
[workspace]
min = [-3.0, -3.0, 0.0]
max = [3.0, 3.0, 3.0]
[robot]
half_extents = [0.25, 0.25, 0.095]
center = [0.0, 0.0, -0.055]
[start]
position = [-2.0, -2.0, 1.5]
yaw_deg = 0.0
[goal]
position = [2.0, 2.0, 1.5]
yaw_deg = 0.0
"""

FAMILIES = {"rrt": {"nominal": "rrt", "gru": "r-sarrt", "exact": "r-sarrt"},
            "rrt-star": {"nominal": "rrt-star", "gru": "r-sarrt-star", "exact": "r-sarrt-star"}}


def run_one(family: str, estimator: str, scene, context, cache: dict, seconds: float, seed: int,
            model: str | None) -> dict:
    from sensiplan.planners import PlanningProblem, build_planner, planner_parameters

    name = FAMILIES[family][estimator]
    tubes = "exact" if estimator == "nominal" else estimator
    if estimator == "gru" and "gru" not in cache:
        from sensiplan.planners import make_estimator

        cache["gru"] = make_estimator("gru", context, model=model)
    params = planner_parameters(name, seed=seed, connect_goal=False, goal_bias=0.0)
    # The paper's uniform sampler: the guided one draws the goal itself, which ends an RRT run
    # at once in an empty room (it stops at its first solution).
    problem = PlanningProblem.from_scene(scene, sampling="uniform")
    # warm-up (compiles the estimator's length/batch buckets), not counted
    warm = build_planner(name, problem, context, tubes=tubes, parameters=params,
                         estimators=cache)
    for est in cache.values():
        if hasattr(est, "warmup"):
            est.warmup(lengths=(21, 60), batches=(1, 4, 16))
    warm.solve(time_limit_s=min(5.0, seconds))
    planner = build_planner(name, problem, context, tubes=tubes, parameters=params,
                            estimators=cache)
    curve: list[tuple[float, int]] = []
    result = planner.solve(time_limit_s=seconds,
                           progress=lambda it, size, t, cost: curve.append((t, it)))
    return {"planner": name, "estimator": estimator, "iterations": result.iterations,
            "time_s": result.planning_time_s, "tree_size": result.tree_size,
            "curve": curve, "stats": {k: v for k, v in result.stats.items()
                                      if isinstance(v, int | float)}}


def edge_timing(scene, context, cache: dict, model: str | None, seed: int,
                repeats: int = 20) -> dict:
    """Median wall time [ms] of one `evaluate` call on 1 and on 16 random 1 s edges from the
    root, per estimator (compiled first)."""
    from sensiplan.planners import make_estimator
    from sensiplan.planners.core import truncate_edge
    from sensiplan.steering import KinosplineSteering, StateSampler

    steering = KinosplineSteering(scene.bounds)
    sampler = StateSampler(scene.workspace_min, scene.workspace_max, scene.bounds, seed=seed)
    edges = []
    while len(edges) < 16:
        traj = steering.steer(scene.start, sampler.sample())
        if traj is not None:
            edges.append(truncate_edge(traj, 1.0)[0])
    out = {}
    for name in ("nominal", "gru", "exact"):
        if name not in cache:
            cache[name] = make_estimator(name, context, **({"model": model} if name == "gru"
                                                           else {}))
        est = cache[name]
        root = est.root(scene.start)
        row = {}
        for batch in (1, 16):
            est.evaluate([root] * batch, edges[:batch])  # compile
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                est.evaluate([root] * batch, edges[:batch])
                times.append(time.perf_counter() - t0)
            row[f"batch_{batch}_ms"] = 1e3 * float(np.median(times))
        out[name] = row
        print(f"edge evaluation {name:>8}: 1 edge {row['batch_1_ms']:7.2f} ms, 16 edges "
              f"{row['batch_16_ms']:7.2f} ms (median of {repeats})", flush=True)
    return out


def time_to_reach(curve: list, n: int) -> float | None:
    for t, it in curve:
        if it >= n:
            return t
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="time budget per run [s]")
    parser.add_argument("--families", nargs="+", default=["rrt", "rrt-star"],
                        choices=list(FAMILIES))
    parser.add_argument("--estimators", nargs="+", default=["nominal", "gru", "exact"],
                        choices=["nominal", "gru", "exact"])
    parser.add_argument("--model", default=None, help="GRU model directory (default: shipped)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="out/bench/iterations")
    args = parser.parse_args(argv)
    import sensiplan

    sensiplan.configure_jax()
    from sensiplan.cli.common import versions
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import EstimatorContext
    from sensiplan.plots.learning import plot_iterations
    from sensiplan.scenes import load_scene

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        scene_path = Path(tmp) / "empty-room.toml"
        scene_path.write_text(EMPTY_ROOM)
        scene = load_scene(str(scene_path))
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=args.seed)
    cache: dict = {}
    edges = edge_timing(scene, context, cache, args.model, args.seed)
    for b in ("batch_1_ms", "batch_16_ms"):
        print(f"per-edge speed-up of gru over exact ({b[:-3]}): "
              f"{edges['exact'][b] / edges['gru'][b]:.2f}x")
    runs = []
    for family in args.families:
        for est in args.estimators:
            t0 = time.perf_counter()
            r = run_one(family, est, scene, context, cache, args.seconds, args.seed, args.model)
            r["family"] = family
            runs.append(r)
            print(f"{family:>8} {est:>8} ({r['planner']}): {r['iterations']:6d} iterations in "
                  f"{r['time_s']:.1f} s = {r['iterations'] / r['time_s']:8.2f} it/s, tree "
                  f"{r['tree_size']} (wall incl. warm-up {time.perf_counter() - t0:.0f} s)",
                  flush=True)
    summary = {}
    for family in args.families:
        by = {r["estimator"]: r for r in runs if r["family"] == family}
        if "gru" in by and "exact" in by:
            g, e = by["gru"], by["exact"]
            speedup = (g["iterations"] / g["time_s"]) / max(e["iterations"] / e["time_s"], 1e-12)
            reach = {}
            for n in sorted({max(1, e["iterations"] // 4), max(1, e["iterations"] // 2),
                             e["iterations"]}):
                tg, te = time_to_reach(g["curve"], n), time_to_reach(e["curve"], n)
                reach[n] = {"gru_s": tg, "exact_s": te,
                            "speedup": (te / tg) if tg and te else None}
            summary[family] = {"iterations_per_s_speedup_gru_over_exact": speedup,
                               "time_to_reach": reach}
            word = "faster" if speedup >= 1 else "SLOWER"
            print(f"{family}: gru runs {speedup:.2f}x the iterations per second of exact "
                  f"(gru {word} than exact on this CPU)")
            for n, v in reach.items():
                if v["speedup"]:
                    print(f"   {n:6d} iterations: gru {v['gru_s']:.1f} s, exact "
                          f"{v['exact_s']:.1f} s -> {v['speedup']:.2f}x")
    curves = {fam: {r["estimator"]: ([0.0] + [t for t, _ in r["curve"]],
                                     [0] + [it for _, it in r["curve"]])
                    for r in runs if r["family"] == fam} for fam in args.families}
    plot_iterations(curves, out / "iterations.png", title="(obstacle-free)")
    report = {"settings": vars(args), "seed": args.seed, "versions": versions(),
              "sensiplan": sensiplan.__version__, "cpu_count": os.cpu_count(),
              "edge_timing_ms": edges, "runs": runs, "summary": summary}
    tmp = out / ".iterations.json.tmp"
    tmp.write_text(json.dumps(report, indent=2, default=float) + "\n")
    os.replace(tmp, out / "iterations.json")
    print(f"wrote {out / 'iterations.json'} and {out / 'iterations.png'}")
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    sys.exit(main())
