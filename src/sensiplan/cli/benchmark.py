"""`sensiplan benchmark SCENE [--planners a,b,c] [--plans N] [--mc-runs M] [--seed S]
[--time-limit T] [--max-iterations I] [--tubes exact|gru] [--jerk-max J] [--out DIR]`:
paper Table II (success rate, planning time mean ± std and median) for several planners.

Plan i of every planner uses seed S + i (planner draws and Monte Carlo draws). After every plan
its record is appended to DIR/records.jsonl and DIR/table.md, table.csv and table.json are
rewritten, all atomically; running the same command again resumes at the first missing plan
(a DIR holding a benchmark with other settings is refused). Definitions of the columns:
``sensiplan.experiments.benchmark``. Planning times exclude JIT compilation (estimators are
compiled before the first plan). The jerk bound, --yaw and --sampling are those of `sensiplan
plan` (see its help); for the paper's Table II use `--yaw free --sampling uniform`.

With --ompl-log FILE the records are also written, after every plan, as an OMPL benchmark log
(the format of ompl::tools::Benchmark, read by ompl_benchmark_statistics.py and Planner Arena;
statuses and properties: ``sensiplan.experiments.ompl_log``). DIR (and FILE) are checked for
writing before any work and locked while the run writes: a second run into them is refused.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from sensiplan.cli import CliError
from sensiplan.cli.common import (
    load_scene,
    positive_int,
    positive_seconds,
    prepare_output_path,
    run_metadata,
)
from sensiplan.cli.outputs import prepare_output_dir
from sensiplan.cli.plan import (
    PLANNER_NAMES,
    add_planning_arguments,
    build_context,
    check_planner,
    check_tubes,
    make_estimators,
    parse_jerk_max,
)

DEFAULT_PLANNERS = ",".join(PLANNER_NAMES)
#: Settings that must match for a benchmark folder to be resumed.
_CONFIG_KEYS = (
    "scene",
    "plans",
    "mc_runs",
    "seed",
    "time_limit",
    "max_iterations",
    "tubes",
    "jerk_max",
    "convergence_iterations",
    "yaw",
    "sampling",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `benchmark` sub-command."""
    parser = subparsers.add_parser(
        "benchmark",
        help="paper Table II: success rate and planning time of several planners",
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
    )
    parser.add_argument("scene", metavar="SCENE", help="built-in scene name or TOML file")
    parser.add_argument(
        "--planners",
        default=DEFAULT_PLANNERS,
        metavar="LIST",
        help=f"comma-separated planners (default {DEFAULT_PLANNERS})",
    )
    parser.add_argument(
        "--plans", type=positive_int, default=20, metavar="N", help="plans per planner (default 20)"
    )
    add_planning_arguments(parser, planner_option=False)
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (default out/benchmark-SCENE)",
    )
    parser.add_argument(
        "--ompl-log",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write the records as an OMPL benchmark log (for ompl_benchmark_statistics.py "
        "and Planner Arena)",
    )
    parser.set_defaults(func=run, time_limit=120.0)


def _parse_planners(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise CliError("--planners: give at least one planner")
    for name in names:
        check_planner(name)
    if len(set(names)) != len(names):
        raise CliError(f"--planners: {text!r} names a planner twice")
    return names


def _check_config(out_dir: Path, config: dict[str, Any]) -> None:
    path = out_dir / "config.json"
    if path.exists():
        try:
            stored = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise CliError(f"{path}: not a benchmark configuration ({error})") from error
        different = [k for k in _CONFIG_KEYS if stored.get(k) != config.get(k)]
        if different:
            raise CliError(
                f"--out: {out_dir} holds a benchmark with other settings "
                f"({', '.join(different)}); choose another folder to start a new one"
            )
    else:
        from sensiplan.experiments.benchmark import _write_text_atomic

        _write_text_atomic(path, json.dumps(config, indent=2) + "\n")


def run(args: argparse.Namespace) -> int:
    import datetime

    from tqdm import tqdm

    from sensiplan import __version__
    from sensiplan.experiments.benchmark import (
        PlanRecord,
        RecordStore,
        plan_once,
        summarize,
        table_markdown,
        verdict_of,
        warm_up,
        write_tables,
    )
    from sensiplan.experiments.ompl_log import write_ompl_log
    from sensiplan.planners import PlanningProblem
    from sensiplan.planners.sampling import resolve_planning_modes

    planners = _parse_planners(args.planners)
    check_tubes(args)
    time_limit = positive_seconds("--time-limit", args.time_limit)
    jerk_max = parse_jerk_max(args.jerk_max)
    scene = load_scene(args.scene)
    yaw, sampling = resolve_planning_modes(scene, args.yaw, args.sampling)
    out_dir = Path(args.out) if args.out is not None else Path("out") / f"benchmark-{scene.name}"
    out_dir = prepare_output_dir(out_dir, "--out")
    ompl_log = prepare_output_path(args.ompl_log, "--ompl-log") if args.ompl_log else None
    started = datetime.datetime.now()
    config = {
        "scene": scene.name,
        "plans": args.plans,
        "mc_runs": args.mc_runs,
        "mc_sampling": args.mc_sampling,
        "tube_bound": args.tube_bound,
        "randup_padding_m": args.randup_padding,
        "seed": args.seed,
        "time_limit": time_limit,
        "max_iterations": args.max_iterations,
        "tubes": args.tubes,
        "jerk_max": jerk_max,
        "steering": args.steering,
        "convergence_iterations": args.convergence_iterations,
        "yaw": yaw,
        "sampling": "uniform" if sampling is None else "guided",
    }
    _check_config(out_dir, config)
    try:
        store = RecordStore(out_dir / "records.jsonl")
    except ValueError as error:
        raise CliError(str(error)) from error

    context = build_context(scene, args)
    # the resolved sampling is None for "uniform", which from_scene would read as "not given"
    problem = PlanningProblem.from_scene(
        scene, jerk_max=jerk_max, steering=args.steering, yaw=yaw,
        sampling="uniform" if sampling is None else sampling,
    )
    estimators: dict[str, Any] = {}
    for name in planners:
        estimators.update(make_estimators(context, name, args.tubes))
    todo = [(p, i) for p in planners for i in range(args.plans) if not store.has(p, i)]
    print(
        f"benchmark on {scene.name}: {len(todo)} plans to run "
        f"({len(planners) * args.plans - len(todo)} already in {out_dir}); compiling ...",
        file=sys.stderr,
    )
    compile_time = warm_up(estimators, all_batch_sizes=True)
    metadata = run_metadata(
        "benchmark",
        args,
        args.seed,
        {
            **config,
            "planners": planners,
            "compile_time_s": compile_time,
            "steering_bounds": problem.bounds.to_dict(),
            "estimator_context": context.describe(),
        },
    )

    def write_outputs() -> None:
        write_tables(out_dir, summarize(store.records, planners), metadata)
        if ompl_log is not None:
            write_ompl_log(ompl_log, store.records, planners, config, version=__version__,
                           started=started)

    # The bar is closed (its line ended) however the loop ends, Ctrl-C included.
    with tqdm(todo, desc="plans", unit="plan", file=sys.stderr, dynamic_ncols=True) as bar:
        for planner_name, index in bar:
            seed = args.seed + index
            bar.set_postfix_str(f"{planner_name} #{index}")
            result, _ = plan_once(
                planner_name,
                scene,
                problem,
                context,
                tubes=args.tubes,
                seed=seed,
                time_limit_s=time_limit,
                max_iterations=args.max_iterations,
                estimators=estimators,
                parameter_overrides={"convergence_iterations": args.convergence_iterations},
            )
            verdict = verdict_of(
                result, context, scene, args.mc_runs, seed, estimators.get("exact"),
                sampling=args.mc_sampling,
            )  # fmt: skip
            store.append(
                PlanRecord(
                    planner=planner_name,
                    tubes=args.tubes,
                    plan_index=index,
                    seed=seed,
                    status=result.status,
                    reason=result.reason,
                    planning_time_s=result.planning_time_s,
                    iterations=result.iterations,
                    tree_size=result.tree_size,
                    duration_s=result.cost_s if result.solved else None,
                    mc_runs=args.mc_runs if verdict else 0,
                    mc_successes=verdict["successes"] if verdict else None,
                    success_rate=verdict["success_rate"] if verdict else None,
                    stats=result.stats,
                )
            )
            write_outputs()
    write_outputs()
    print(table_markdown(summarize(store.records, planners)))
    print(
        f"Table II of {len(store.records)} plans on {scene.name} written to "
        f"{out_dir}/table.md, table.csv, table.json (records: records.jsonl)"
        + (f"; OMPL log: {ompl_log}." if ompl_log is not None else ".")
    )
    return 0
