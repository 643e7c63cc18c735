"""Hard scenes (issue 11): planners x scenes x seeds, with and without the new sampling.

Scenes: ``window`` (the reference) and the hard test scenes of ``tests/scenes/`` (two openings in
series, slalom, slot, clutter; three openings, a zig-zag corridor and the slalom flown backwards
between other heights, written after the sampling was tuned on the first four). Sampling
configurations (``CONFIGS``):

- ``new``: the defaults of ``sensiplan plan`` (yaw ``goal``, guided sampling);
- ``uniform``: yaw ``goal`` with the paper's uniform draws (the new sampling switched off);
- ``paper``: yaw ``free`` and uniform draws, the paper's sampler;
- ``guided-v1``: the guided sampling before frontier draws, guide connections and the narrow
  speed (``frontier_fraction=0, guide_connections=0, narrow_speed=None``), i.e. the ``new`` of
  commit fb13f9d; ``--time-ablations`` (R-SARRT) switches one of the three off at a time:
  ``no-frontier``, ``no-connections``, ``no-narrow-speed``, and of the zig-zag changes
  ``no-fit`` (guide-connection waypoints not fitted to the extension range), ``no-goal-screen``
  (goal connections from guide-connection nodes not screened on the guide's grid) and
  ``chain-8`` (at most 8 chained guide connections, not 32);
- ``guided-v2``: the three zig-zag changes switched off together (``guide_connections=8,
  fit_connections=False, screen_goal_connections=False``), i.e. the ``new`` of commit ae89bfb;
- ``guided-v3``: the two overhead cuts of the zig-zag follow-up switched off
  (``screen_goal_segments=False, prescreen_ahead=1``), i.e. the ``new`` of commit 7d05b2d;
  ``--time-ablations`` adds them one at a time: ``no-goal-segments`` (the goal edge of every
  guide-connection node steered before it is screened, not only where the straight segment to
  the goal is free) and ``prescreen-1`` (guide connections prescreened one at a time, not four
  in one call; the same tree);
- ``guide-arcs``: the guide bent onto wider arcs inside the free space (``guide_arcs=True``,
  ``planners/guide.py``); ``guided-v4``: the guide as before it, ``guide_arcs=False``, whatever
  the default (the ``new`` of commit 8f986c0);
- ablations of the guided sampling (``--ablations``, R-SARRT only): ``no-goal-draws``
  (goal_fraction 0), ``clearance-speeds`` (speeds uniform up to sqrt(2 a_max clearance) instead of
  the profile along the guide), ``no-centring`` (the guide not moved to the middle of narrow
  openings), ``local-spread`` (position spread from the local clearance, no 0.5 m window) and
  ``free-yaw-guided`` (yaw ``free`` with guided sampling).

Besides the wall-clock planning time, each record has the plan's process CPU time (``cpu_s``)
and the exact estimator's rollout calls (``rollout_calls``: one per 21-sample chunk and batch,
counted, independent of the load), with medians in the main table.

Each plan: the planner with seed s, a wall-clock limit (``--time-limit``, the issue's 60 s), then
when solved ``--mc-runs`` Monte Carlo runs (the verdict of ``sensiplan benchmark``). Columns:
solved %, Monte Carlo success % over all runs of the solved plans, median planning time over all
plans (a failed plan counts with its time limit), median iterations and tree nodes, and the ratio
of the median time to the same planner with the same configuration on ``window`` in the same run
(and to ``window`` with the paper's sampler). The guide path (computed once per scene and
configuration, before the first plan) is reported separately as guide_s. Estimators are compiled
per scene before its first plan (every batch bucket and nominal edge length) and one unmeasured
plan warms the rest, so planning times exclude compilation.

``--informed`` adds RRT* with and without informed sampling (a fixed time budget per plan): the
best duration at the end and when the first solution was found.

    .venv/bin/python benchmarks/hard_scenes.py [--seeds 10] [--baseline-seeds 3] \\
        [--time-limit 60] [--mc-runs 30] [--configs new,guided-v1] [--ablations] \\
        [--time-ablations] [--informed] [--out out/bench-hard]

Records go to OUT/records.jsonl as they are made (a second run with the same OUT skips the plans
already there), the tables to OUT/table.md and stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import sensiplan

ROOT = Path(__file__).resolve().parents[1]
HARD_SCENES = ("two_openings", "slalom", "slot", "clutter", "three_openings", "zigzag",
               "slalom_reverse", "two_tight_openings", "three_tight_openings", "close_openings")
#: Hard scenes written after the sampling was tuned (on the first four), to check generality.
#: The tight and close openings (6-8 cm per side, written unseen by reviews of 2026-12-21) are
#: not among them: the guide's passage alignment was made on them.
UNTUNED_SCENES = ("three_openings", "zigzag", "slalom_reverse")
#: name -> (yaw mode, sampling: "guided", "uniform" or SamplingOptions overrides)
CONFIGS = {
    "new": ("goal", "guided"),
    "uniform": ("goal", "uniform"),
    "paper": ("free", "uniform"),
    "no-goal-draws": ("goal", {"goal_fraction": 0.0}),
    "clearance-speeds": ("goal", {"speeds": "clearance"}),
    "no-centring": ("goal", {"centre": False}),
    "local-spread": ("goal", {"narrow_window_m": 0.0}),
    "free-yaw-guided": ("free", "guided"),
    "informed": ("goal", "guided"),
    "not-informed": ("goal", {"informed": False}),
    "guided-v1": ("goal", {"frontier_fraction": 0.0, "guide_connections": 0,
                           "narrow_speed": None}),
    "no-frontier": ("goal", {"frontier_fraction": 0.0}),
    "no-connections": ("goal", {"guide_connections": 0}),
    "no-narrow-speed": ("goal", {"narrow_speed": None}),
    "guided-v2": ("goal", {"guide_connections": 8, "fit_connections": False,
                           "screen_goal_connections": False}),
    "no-fit": ("goal", {"fit_connections": False}),
    "no-goal-screen": ("goal", {"screen_goal_connections": False}),
    "chain-8": ("goal", {"guide_connections": 8}),
    "guided-v3": ("goal", {"screen_goal_segments": False, "prescreen_ahead": 1}),
    "no-goal-segments": ("goal", {"screen_goal_segments": False}),
    "prescreen-1": ("goal", {"prescreen_ahead": 1}),
    "guide-arcs": ("goal", {"guide_arcs": True}),
    "guided-v4": ("goal", {"guide_arcs": False}),
}
INFORMED = ("informed", "not-informed")
ABLATIONS = ("no-goal-draws", "clearance-speeds", "no-centring", "local-spread",
             "free-yaw-guided")
#: Ablations of the planning-time parts (``--time-ablations``, R-SARRT only).
TIME_ABLATIONS = ("no-frontier", "no-connections", "no-narrow-speed", "no-fit", "no-goal-screen",
                  "chain-8", "no-goal-segments", "prescreen-1")
#: Targets of issue 11 (r-sarrt, default settings).
TARGET_SOLVED_PCT = 90.0
TARGET_MC_PCT = 100.0
TARGET_RATIO = 3.0


def _benchmark_helpers():
    from sensiplan.experiments import benchmark as helpers

    return helpers


def load(name: str):
    if name.endswith(".toml"):
        from sensiplan.scenes import load_scene
        return load_scene(name)
    from sensiplan.scenes import load_scene

    return load_scene(name if name == "window" else ROOT / "tests" / "scenes" / f"{name}.toml")


def sampling_of(config: str):
    from sensiplan.planners.sampling import SamplingOptions

    yaw, sampling = CONFIGS[config]
    if isinstance(sampling, dict):
        sampling = SamplingOptions(**sampling)
    return yaw, sampling


class SceneSetup:
    """Scene, estimator context and compiled estimators, built once per scene."""

    def __init__(self, name: str, planners: list[str]) -> None:
        from sensiplan.dynamics import make_quadrotor_system
        from sensiplan.planners import EstimatorContext, make_estimator

        self.name = name
        self.scene = load(name)
        self.context = EstimatorContext.from_scene(
            self.scene, system=make_quadrotor_system(), seed=0
        )
        self.estimators = {"nominal": make_estimator("nominal", self.context)}
        if any(p in ("r-sarrt", "r-sarrt-star", "sarrt") for p in planners):
            self.estimators["exact"] = make_estimator("exact", self.context)
        started = time.perf_counter()
        _benchmark_helpers().warm_up(self.estimators, all_batch_sizes=True)
        self.estimators["nominal"].warmup(lengths=(21, 61, 151, 391))  # every length bucket
        self.compile_s = time.perf_counter() - started
        self.problems: dict[str, object] = {}
        #: exact-estimator rollout calls by padded batch size (load-independent work counters)
        self.rollout_calls: dict[int, int] = {}
        exact = self.estimators.get("exact")
        if exact is not None:
            call = exact._call

            def counted(parents, ref, intervals, mask):
                batch = int(ref.shape[0])
                self.rollout_calls[batch] = self.rollout_calls.get(batch, 0) + 1
                return call(parents, ref, intervals, mask)

            exact._call = counted  # instance attribute: the estimator's chunk loop calls it

    def problem(self, config: str):
        from sensiplan.planners import PlanningProblem

        if config not in self.problems:
            yaw, sampling = sampling_of(config)
            self.problems[config] = PlanningProblem.from_scene(
                self.scene, yaw=yaw, sampling=sampling
            )
            from sensiplan.planners.sampling import problem_guide

            # the guide search once here, so no configuration's first plan pays it in cpu_s
            problem_guide(self.problems[config])
        return self.problems[config]


def run_plan(setup: SceneSetup, config: str, planner: str, seed: int, args) -> dict:
    helpers = _benchmark_helpers()
    problem = setup.problem(config)
    informed = config in INFORMED
    calls_before = dict(setup.rollout_calls)
    guide_started = time.perf_counter()
    cpu_started = time.process_time()
    result, _ = helpers.plan_once(
        planner, setup.scene, problem, setup.context, tubes="exact", seed=seed,
        time_limit_s=args.informed_time if informed else args.time_limit, max_iterations=None,
        estimators=setup.estimators,
        # RRT* runs to the time limit, so the final durations compare equal budgets
        parameter_overrides={"convergence_iterations": 10**9} if informed else None,
    )
    cpu = time.process_time() - cpu_started
    wall = time.perf_counter() - guide_started
    calls = {b: n - calls_before.get(b, 0) for b, n in setup.rollout_calls.items()}
    verdict = helpers.verdict_of(result, setup.context, setup.scene, args.mc_runs, seed)
    sampler = result.stats.get("sampler", {})
    from sensiplan.planners.sampling import problem_guide

    guide = problem_guide(problem)  # cached: its search time is that of the first computation
    yaw = result.trajectory.yaw if result.solved else None
    return {
        "scene": setup.name,
        "config": config,
        "planner": planner,
        "seed": seed,
        "status": str(result.status),
        "solved": bool(result.solved),
        "planning_time_s": result.planning_time_s,
        "wall_s": wall,
        "cpu_s": cpu,  # process CPU time of the plan (the guide was searched in problem())
        "rollout_calls": sum(calls.values()),  # exact rollout chunk calls (any batch size)
        "rollout_calls_by_batch": {str(b): n for b, n in sorted(calls.items()) if n},
        "iterations": result.iterations,
        "nodes": result.tree_size,
        "duration_s": result.cost_s if result.solved else None,
        "mc_runs": verdict["runs"] if verdict else 0,
        "mc_successes": verdict["successes"] if verdict else 0,
        "min_clearance_m": verdict["min_clearance_m"] if verdict else None,
        "yaw_total_change_rad": float(np.sum(np.abs(np.diff(yaw)))) if yaw is not None else None,
        "yaw_range_rad": float(np.ptp(yaw)) if yaw is not None else None,
        "guide_s": guide.search_time_s if guide is not None else None,
        "guide_found": sampler.get("guide_found"),
        "prescreen_rejections": result.stats.get("prescreen_rejections"),
        "estimator_time_s": result.stats.get("estimator_time_s"),
        "edge_evaluations": result.stats.get("edge_evaluations"),
        "guide_connections": result.stats.get("guide_connections"),
        "guide_connections_valid": result.stats.get("guide_connections_valid"),
        "load_average": os.getloadavg()[0],
        "first_solution_time_s": result.stats.get("first_solution_time_s"),
        "first_solution_cost_s": result.stats.get("first_solution_cost_s"),
    }


def summarize(records: list[dict], keys: tuple[str, ...] = ("scene", "planner", "config")):
    groups: dict[tuple, list[dict]] = {}
    for record in records:
        groups.setdefault(tuple(record[k] for k in keys), []).append(record)
    rows = []
    for key, group in groups.items():
        solved = [r for r in group if r["solved"]]
        runs = sum(r["mc_runs"] for r in solved)
        guide = [r["guide_s"] for r in group if r["guide_s"] is not None]
        rows.append({
            **dict(zip(keys, key, strict=True)),
            "plans": len(group),
            "solved_pct": 100.0 * len(solved) / len(group),
            "mc_pct": 100.0 * sum(r["mc_successes"] for r in solved) / runs if runs else None,
            "median_time_s": statistics.median(r["planning_time_s"] for r in group),
            "median_iterations": statistics.median(r["iterations"] for r in group),
            "median_nodes": statistics.median(r["nodes"] for r in group),
            "median_cpu_s": _median_of(group, "cpu_s"),
            "median_rollout_calls": _median_of(group, "rollout_calls"),
            "median_duration_s": _median_of(solved, "duration_s"),
            "load_average": _median_of(group, "load_average"),
            "guide_s": max(guide) if guide else None,
            "yaw_max_change_rad": max((r["yaw_total_change_rad"] for r in solved), default=None),
        })
    return rows


def _median_of(group: list[dict], key: str):
    """Median of a record field over the records that have it (older records may not)."""
    values = [r[key] for r in group if r.get(key) is not None]
    return statistics.median(values) if values else None


def _fmt(value, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def main_table(rows: list[dict]) -> str:
    window = {(r["planner"], r["config"]): r["median_time_s"] for r in rows
              if r["scene"] == "window"}
    window_cpu = {(r["planner"], r["config"]): r["median_cpu_s"] for r in rows
                  if r["scene"] == "window"}
    lines = [
        "| scene | planner | sampling | plans | solved % | MC success % | median time [s] | "
        "x window (same) | x window (paper) | median CPU [s] | CPU x window (same) | "
        "median rollout calls | median flight [s] | median iterations | median nodes | "
        "guide [s] | max yaw change [rad] | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    order = {name: i for i, name in enumerate(CONFIGS)}
    scene_order = {name: i for i, name in enumerate(("window", *HARD_SCENES))}
    for r in sorted(rows, key=lambda r: (scene_order.get(r["scene"], 9), r["planner"],
                                         order[r["config"]])):
        same = window.get((r["planner"], r["config"]))
        paper = window.get((r["planner"], "paper"))
        cpu_same = window_cpu.get((r["planner"], r["config"]))
        cpu = r["median_cpu_s"]
        lines.append(
            f"| {r['scene']} | {r['planner']} | {r['config']} | {r['plans']} | "
            f"{_fmt(r['solved_pct'], 0)} | {_fmt(r['mc_pct'], 1)} | {_fmt(r['median_time_s'])} | "
            f"{_fmt(r['median_time_s'] / same if same else None, 1)} | "
            f"{_fmt(r['median_time_s'] / paper if paper else None, 1)} | "
            f"{_fmt(cpu, 3)} | {_fmt(cpu / cpu_same if cpu is not None and cpu_same else None, 1)}"
            f" | {_fmt(r['median_rollout_calls'], 1)} | {_fmt(r['median_duration_s'], 1)} | "
            f"{_fmt(r['median_iterations'], 0)} | {_fmt(r['median_nodes'], 0)} | "
            f"{_fmt(r['guide_s'])} | {_fmt(r['yaw_max_change_rad'])} | "
            f"{_fmt(r['load_average'], 1)} |"
        )
    return "\n".join(lines)


def targets(rows: list[dict]) -> str:
    window = {(r["planner"], r["config"]): r["median_time_s"] for r in rows
              if r["scene"] == "window"}
    lines = ["| scene | r-sarrt solved % (>= 90) | MC % (100) | median time [s] | "
             "x window new (<= 3) | x window paper (<= 3) | rrt solved % | rrt MC % | "
             "rrt x window new |", "|---|---|---|---|---|---|---|---|---|"]
    for scene in HARD_SCENES:
        rs = next((r for r in rows if r["scene"] == scene and r["planner"] == "r-sarrt"
                   and r["config"] == "new"), None)
        rrt = next((r for r in rows if r["scene"] == scene and r["planner"] == "rrt"
                    and r["config"] == "new"), None)
        if rs is None:
            continue
        same, paper = window.get(("r-sarrt", "new")), window.get(("r-sarrt", "paper"))
        rrt_window = window.get(("rrt", "new"))
        name = scene + (" (untuned)" if scene in UNTUNED_SCENES else "")
        lines.append(
            f"| {name} | {_fmt(rs['solved_pct'], 0)} | {_fmt(rs['mc_pct'], 1)} | "
            f"{_fmt(rs['median_time_s'])} | "
            f"{_fmt(rs['median_time_s'] / same if same else None, 1)} | "
            f"{_fmt(rs['median_time_s'] / paper if paper else None, 1)} | "
            f"{_fmt(rrt['solved_pct'], 0) if rrt else '-'} | "
            f"{_fmt(rrt['mc_pct'], 1) if rrt else '-'} | "
            f"{_fmt(rrt['median_time_s'] / rrt_window if rrt and rrt_window else None, 1)} |"
        )
    return "\n".join(lines)


def informed_table(records: list[dict]) -> str:
    lines = ["| scene | planner | informed | plans | solved % | median first solution [s] | "
             "median first duration [s] | median final duration [s] | median iterations |",
             "|---|---|---|---|---|---|---|---|---|"]
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault((r["scene"], r["planner"], r["config"]), []).append(r)
    for (scene, planner, config), group in sorted(groups.items()):
        solved = [r for r in group if r["solved"]]
        med = lambda key, rows=solved: (
            statistics.median(r[key] for r in rows if r[key] is not None)
            if any(r[key] is not None for r in rows) else None
        )
        lines.append(
            f"| {scene} | {planner} | {'yes' if config == 'informed' else 'no'} | {len(group)} | "
            f"{_fmt(100.0 * len(solved) / len(group), 0)} | {_fmt(med('first_solution_time_s'))} |"
            f" {_fmt(med('first_solution_cost_s'))} | {_fmt(med('duration_s'))} | "
            f"{_fmt(statistics.median(r['iterations'] for r in group), 0)} |"
        )
    return "\n".join(lines)


def main() -> int:
    sensiplan.configure_jax(one_core=True)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds of the new sampling")
    parser.add_argument("--baseline-seeds", type=int, default=3,
                        help="seeds of the uniform and paper configurations and ablations")
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--mc-runs", type=int, default=30)
    parser.add_argument("--planners", default="rrt,r-sarrt")
    parser.add_argument("--scenes", default=",".join(("window", *HARD_SCENES)),
                        help="names of tests/scenes/ files, window, or paths to scene .toml files")
    parser.add_argument("--configs", default="new,uniform,paper")
    parser.add_argument("--ablations", action="store_true", help="R-SARRT ablation configs")
    parser.add_argument("--time-ablations", action="store_true",
                        help="R-SARRT without each planning-time part (frontier draws, guide "
                             "connections, narrow speed)")
    parser.add_argument("--informed", action="store_true", help="RRT* informed on / off")
    parser.add_argument("--informed-time", type=float, default=20.0)
    parser.add_argument("--out", type=Path, default=Path("out/bench-hard"))
    args = parser.parse_args()
    planners = [p for p in args.planners.split(",") if p]
    scenes = [s for s in args.scenes.split(",") if s]
    configs = [c for c in args.configs.split(",") if c]
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "records.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    done = {(r["scene"], r["config"], r["planner"], r["seed"]) for r in records}

    jobs = []
    for config in configs:
        seeds = args.seeds if config == "new" else args.baseline_seeds
        jobs += [(s, config, p, seed) for s in scenes for p in planners for seed in range(seeds)]
    if args.ablations:
        jobs += [(s, config, "r-sarrt", seed) for config in ABLATIONS for s in HARD_SCENES
                 for seed in range(args.baseline_seeds)]
    if args.time_ablations:
        jobs += [(s, config, "r-sarrt", seed) for config in TIME_ABLATIONS
                 for s in scenes if s != "window" for seed in range(args.baseline_seeds)]
    informed_jobs = []
    if args.informed:
        informed_jobs = [(s, config, "rrt-star", seed) for s in ("window", "two_openings")
                         for config in ("informed", "not-informed") for seed in range(5)]
    # scene by scene, and within a scene seed by seed with every configuration in turn, so that
    # the configurations compared share the machine's load (a shared, noisy machine)
    scene_rank = {name: i for i, name in enumerate(scenes)}
    config_rank = {name: i for i, name in enumerate(CONFIGS)}
    todo = sorted(
        (j for j in dict.fromkeys(jobs + informed_jobs) if j not in done),
        key=lambda j: (scene_rank.get(j[0], len(scenes)), j[3], j[2], config_rank[j[1]]),
    )
    print(f"{len(todo)} plans to run ({len(done)} in {path}); load average "
          f"{os.getloadavg()[0]:.2f}", file=sys.stderr)
    setups: dict[str, SceneSetup] = {}
    warmed: set[str] = set()
    with path.open("a") as stream:
        for scene, config, planner, seed in todo:
            if scene not in setups:
                all_planners = sorted({p for (s, _c, p, _x) in todo if s == scene})
                setups[scene] = SceneSetup(scene, all_planners)
            setup = setups[scene]
            if (scene, planner) not in warmed:  # one unmeasured plan: remaining first-call costs
                run_plan(setup, "new", planner, 10**6, args)
                warmed.add((scene, planner))
            record = run_plan(setup, config, planner, seed, args)
            records.append(record)
            stream.write(json.dumps(record) + "\n")
            stream.flush()
            print(f"{scene} {planner} {config} seed {seed}: {record['status']} "
                  f"{record['planning_time_s']:.2f} s, {record['iterations']} iterations, MC "
                  f"{record['mc_successes']}/{record['mc_runs']}", file=sys.stderr, flush=True)
    main_records = [r for r in records if r["config"] not in INFORMED]
    rows = summarize(main_records)
    text = [
        f"# Hard scenes (issue 11): {args.time_limit:g} s limit, {args.mc_runs} Monte Carlo runs",
        "",
        main_table(rows),
        "",
        "Targets (r-sarrt, new sampling):",
        "",
        targets(rows),
    ]
    informed = [r for r in records if r["config"] in INFORMED]
    if informed:
        text += ["", f"RRT* informed sampling ({args.informed_time:g} s per plan):", "",
                 informed_table(informed)]
    table = "\n".join(text) + "\n"
    (args.out / "table.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
