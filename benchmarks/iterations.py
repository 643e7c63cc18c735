"""Paper Fig. 4: planner iterations against planning time, obstacle-free, per tube estimator.

    .venv/bin/python benchmarks/iterations.py --seconds 60 --out out/bench/iterations

Robust RRT (R-SARRT) and RRT* (R-SARRT*) are run with the `gru` and `exact` tube estimators, and
the standard RRT / RRT* with the `nominal` check, in an empty 6 x 6 x 3 m room. Goal connection
and goal bias are switched off and states are drawn uniformly (the paper's sampler) so every run
grows its tree for the whole time budget (the paper counts iterations of the main loop). The
estimators are compiled by a short warm-up run first (not counted).

The planners of a family grow their trees in alternating turns of `--turn-seconds` of planning
time until each has had `--seconds` (on a shared machine the load moves by the minute, and runs
one after the other measured it at different times: RRT alone gave 333-456 it/s in three runs),
`--repeats` times with fresh trees. Prints, per repeat, iterations and iterations per second
of planning time (wall, as `solve` reports it, JIT compilation excluded) and per second of
process CPU time, each against the nominal planner of the same repeat, the gru/exact ratio (the
paper's Fig. 4 measure), the load average, and for repeat 0 the time each needs to reach given
iteration counts; writes iterations.json (curves and per-turn numbers of every run, settings,
seed, versions, commit) and iterations.png (the last repeat). XLA runs on one pinned pool
thread as the sensiplan commands do (`--xla-pool default`: XLA's own pool).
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


def build_runs(family: str, estimators: list[str], scene, context, cache: dict, seed: int,
               model: str | None, warm_s: float) -> dict:
    """One planner per estimator of `family`, each warmed up on a throw-away planner first
    (compiles the estimators' length/batch buckets; not counted)."""
    from sensiplan.planners import (
        PlanningProblem,
        build_planner,
        make_estimator,
        planner_parameters,
    )

    runs = {}
    for estimator in estimators:
        name = FAMILIES[family][estimator]
        tubes = "exact" if estimator == "nominal" else estimator
        if estimator == "gru" and "gru" not in cache:
            cache["gru"] = make_estimator("gru", context, model=model)
        params = planner_parameters(name, seed=seed, connect_goal=False, goal_bias=0.0)
        # The paper's uniform sampler: the guided one draws the goal itself, which ends an RRT
        # run at once in an empty room (it stops at its first solution).
        problem = PlanningProblem.from_scene(scene, sampling="uniform")
        warm = build_planner(name, problem, context, tubes=tubes, parameters=params,
                             estimators=cache)
        for est in cache.values():
            if hasattr(est, "warmup"):
                est.warmup(lengths=(21, 60), batches=(1, 4, 16))
        warm.solve(time_limit_s=warm_s)
        planner = build_planner(name, problem, context, tubes=tubes, parameters=params,
                                estimators=cache)
        runs[estimator] = {"planner": planner, "name": name, "time_s": 0.0, "cpu_s": 0.0,
                           "curve": [], "turns": [], "result": None}
    return runs


def alternate(runs: dict, seconds: float, turn_s: float) -> None:
    """Grow every planner's tree for `seconds` of planning time in alternating turns of
    `turn_s` (`solve` continues the same tree), so that the machine's load, which moves by
    the minute on a shared VM, falls on every planner alike. Per turn: iterations, planning
    time (wall, JIT compilation excluded, as `solve` reports it) and process CPU time."""
    while any(r["time_s"] < seconds - 1e-9 for r in runs.values()):
        for run in runs.values():
            left = seconds - run["time_s"]
            if left <= 1e-9:
                continue
            planner = run["planner"]
            before, offset = planner.iterations, run["time_s"]
            curve = run["curve"]
            cpu = time.process_time()
            result = planner.solve(
                time_limit_s=min(turn_s, left),
                progress=lambda it, size, t, cost, o=offset, c=curve: c.append((o + t, it)))
            cpu = time.process_time() - cpu
            run["time_s"] += result.planning_time_s
            run["cpu_s"] += cpu
            run["turns"].append({"iterations": result.iterations - before,
                                 "time_s": result.planning_time_s, "cpu_s": cpu,
                                 "tree_size": result.tree_size})
            run["result"] = result


def summarise(run: dict) -> dict:
    result = run["result"]
    return {"planner": run["name"], "iterations": result.iterations, "time_s": run["time_s"],
            "cpu_s": run["cpu_s"], "tree_size": result.tree_size,
            "iterations_per_s": result.iterations / run["time_s"],
            "iterations_per_cpu_s": result.iterations / run["cpu_s"],
            "curve": run["curve"], "turns": run["turns"],
            "stats": {k: v for k, v in result.stats.items() if isinstance(v, int | float)}}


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


def _git_commit() -> dict | None:
    """HEAD and the files under src/ and benchmarks/ that differ from it (shared tree)."""
    import subprocess

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent.parent).stdout

    try:
        changed = git("status", "--porcelain", "--", "src", "benchmarks").splitlines()
        return {"commit": git("rev-parse", "HEAD").strip(),
                "uncommitted": [line[3:] for line in changed]}
    except (OSError, subprocess.CalledProcessError):
        return None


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
    parser.add_argument("--repeats", type=int, default=1,
                        help="runs of every planner with a fresh tree, each giving its ratios")
    parser.add_argument("--turn-seconds", type=float, default=1.0,
                        help="the planners of a family take turns of this much planning time")
    parser.add_argument("--xla-pool", choices=("pinned", "default"), default="pinned",
                        help="pinned: one XLA thread on the idlest core, as the sensiplan "
                        "commands run (sensiplan.jax_config.run_xla_on_one_core); default: "
                        "XLA's own pool")
    args = parser.parse_args(argv)
    if args.repeats < 1 or not args.turn_seconds > 0:
        parser.error("--repeats must be >= 1 and --turn-seconds > 0")
    code = _git_commit()  # the tree as the modules are imported (others may commit meanwhile)
    import sensiplan

    sensiplan.configure_jax(one_core=args.xla_pool == "pinned")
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
    for repeat in range(args.repeats):
        for family in args.families:
            load_before = os.getloadavg()
            built = build_runs(family, args.estimators, scene, context, cache, args.seed,
                               args.model, min(5.0, args.seconds))
            alternate(built, args.seconds, args.turn_seconds)
            load_after = os.getloadavg()
            base = built.get("nominal")
            for est, run in built.items():
                r = summarise(run)
                r.update(family=family, estimator=est, repeat=repeat,
                         load_before=load_before, load_after=load_after)
                if base is not None:
                    b = summarise(base)
                    r["wall_ratio_to_nominal"] = r["iterations_per_s"] / b["iterations_per_s"]
                    r["cpu_ratio_to_nominal"] = (r["iterations_per_cpu_s"]
                                                 / b["iterations_per_cpu_s"])
                runs.append(r)
                ratio = ("" if base is None else
                         f", x nominal {r['wall_ratio_to_nominal']:.3f} wall "
                         f"{r['cpu_ratio_to_nominal']:.3f} CPU")
                print(f"[{repeat}] {family:>8} {est:>8} ({r['planner']}): {r['iterations']:6d} "
                      f"iterations in {r['time_s']:.1f} s = {r['iterations_per_s']:8.2f} it/s "
                      f"wall, {r['iterations_per_cpu_s']:8.2f} it/s CPU ({r['cpu_s']:.1f} s), "
                      f"tree {r['tree_size']}{ratio}", flush=True)
            print(f"    load average {load_before[0]:.2f} -> {load_after[0]:.2f} (1 min)",
                  flush=True)
    summary = {}
    for family in args.families:
        fam = [r for r in runs if r["family"] == family]
        by_rep = [{r["estimator"]: r for r in fam if r["repeat"] == k}
                  for k in range(args.repeats)]
        entry: dict = {}
        for est in args.estimators:
            if est == "nominal" or "nominal" not in args.estimators:
                continue
            wall = [b[est]["wall_ratio_to_nominal"] for b in by_rep]
            cpu = [b[est]["cpu_ratio_to_nominal"] for b in by_rep]
            entry[f"{est}_over_nominal"] = {"wall": wall, "cpu": cpu,
                                            "wall_median": float(np.median(wall)),
                                            "cpu_median": float(np.median(cpu))}
            print(f"{family}: {est} / nominal iterations per second, per repeat: wall "
                  f"{', '.join(f'{x:.3f}' for x in wall)} (median {np.median(wall):.3f}); "
                  f"CPU {', '.join(f'{x:.3f}' for x in cpu)} (median {np.median(cpu):.3f})")
        if "gru" in args.estimators and "exact" in args.estimators:
            wall = [b["gru"]["iterations_per_s"] / b["exact"]["iterations_per_s"]
                    for b in by_rep]
            cpu = [b["gru"]["iterations_per_cpu_s"] / b["exact"]["iterations_per_cpu_s"]
                   for b in by_rep]
            g, e = by_rep[0]["gru"], by_rep[0]["exact"]
            reach = {}
            for n in sorted({max(1, e["iterations"] // 4), max(1, e["iterations"] // 2),
                             e["iterations"]}):
                tg, te = time_to_reach(g["curve"], n), time_to_reach(e["curve"], n)
                reach[n] = {"gru_s": tg, "exact_s": te,
                            "speedup": (te / tg) if tg and te else None}
            entry.update(iterations_per_s_speedup_gru_over_exact=float(np.median(wall)),
                         gru_over_exact={"wall": wall, "cpu": cpu}, time_to_reach=reach)
            word = "faster" if min(wall) >= 1 else "SLOWER in some repeat"
            print(f"{family}: gru / exact (the paper's Fig. 4 ratio), per repeat: wall "
                  f"{', '.join(f'{x:.2f}' for x in wall)}, CPU "
                  f"{', '.join(f'{x:.2f}' for x in cpu)} (gru {word} than exact on this CPU)")
            for n, v in reach.items():
                if v["speedup"]:
                    print(f"   {n:6d} iterations: gru {v['gru_s']:.1f} s, exact "
                          f"{v['exact_s']:.1f} s -> {v['speedup']:.2f}x (repeat 0)")
        summary[family] = entry
    runs_last = [r for r in runs if r["repeat"] == args.repeats - 1]
    curves = {fam: {r["estimator"]: ([0.0] + [t for t, _ in r["curve"]],
                                     [0] + [it for _, it in r["curve"]])
                    for r in runs_last if r["family"] == fam} for fam in args.families}
    plot_iterations(curves, out / "iterations.png", title="(obstacle-free)")
    report = {"settings": vars(args), "seed": args.seed, "versions": versions(),
              "git_commit": code, "sensiplan_file": sensiplan.__file__,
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
