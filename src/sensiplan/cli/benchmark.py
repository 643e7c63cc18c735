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

`--executor dask` runs the plans on a Dask cluster (`--scheduler ADDRESS`, else an embedded
LocalCluster of --workers processes on 127.0.0.1, see cli/executor.py): each worker builds and
compiles the estimators once, plans and verifies; this process writes the records in the local
run's order. Plan records equal a local run's except the measured planning_time_s (and the
timings in stats); with --time-limit binding, a plan's outcome depends on its speed anyway.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
from concurrent.futures import as_completed
from pathlib import Path
from typing import Any

from sensiplan.cli import CliError
from sensiplan.cli.common import (
    file_sha256,
    load_scene,
    output_file_path,
    positive_int,
    positive_seconds,
    prepare_output_path,
    run_metadata,
    versions,
)
from sensiplan.cli.executor import add_executor_arguments, check_executor_arguments, dask_executor
from sensiplan.cli.outputs import prepare_output_dir
from sensiplan.cli.plan import (
    PLANNER_NAMES,
    add_planning_arguments,
    build_context,
    check_planner,
    check_tubes,
    edge_check_step,
    make_estimators,
    parse_jerk_max,
)
from sensiplan.scenes import scene_digest

DEFAULT_PLANNERS = ",".join(PLANNER_NAMES)
#: The settings a resumed benchmark must share with the records already in its folder (every
#: one that changes a plan or its verdict): config.json holds them, a resume compares them.
_CONFIG_KEYS = (
    "scene",
    "scene_sha256",
    "plans",
    "mc_runs",
    "mc_sampling",
    "tube_bound",
    "randup_padding_m",
    "seed",
    "time_limit",
    "max_iterations",
    "tubes",
    "model",
    "jerk_max",
    "steering",
    "convergence_iterations",
    "yaw",
    "sampling",
    "max_step_s",
)
#: Keys config.json holds since this version (an older folder's config.json lacks them).
_LATER_CONFIG_KEYS = ("scene_sha256", "model")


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
        type=output_file_path,
        default=None,
        metavar="FILE",
        help="also write the records as an OMPL benchmark log (for ompl_benchmark_statistics.py "
        "and Planner Arena)",
    )
    add_executor_arguments(parser, workers=True)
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


def _model_identity(model: Path | None) -> dict[str, str]:
    """The GRU model a --tubes gru benchmark uses: its folder (absolute) and the SHA-256 of its
    weights and card, so that a resume with another model, or one retrained in place, is
    refused; the shipped model is identified the same way (folder "shipped")."""
    from sensiplan.learning.estimator import DEFAULT_MODEL_DIR

    folder = Path(DEFAULT_MODEL_DIR if model is None else model)
    return {"folder": "shipped" if model is None else str(folder.resolve()),
            **{f"{name.replace('.', '_')}_sha256": file_sha256(folder / name)
               if (folder / name).is_file() else "missing"
               for name in ("weights.eqx", "card.json")}}


def _check_config(out_dir: Path, config: dict[str, Any],
                  unset: dict[str, Any] | None = None) -> None:
    """Refuse resuming ``out_dir`` with other settings than its config.json (or write it);
    ``unset``: what a null in an earlier config.json stands for, by key."""
    path = out_dir / "config.json"
    if path.exists():
        try:
            stored = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise CliError(f"{path}: not a benchmark configuration ({error})") from error
        # config.json of a version before scene_sha256 and model: those cannot be compared
        unrecorded = [k for k in _LATER_CONFIG_KEYS if k not in stored]
        if unrecorded:
            print(f"sensiplan benchmark: note: {path} records no {', '.join(unrecorded)} (an "
                  "earlier sensiplan wrote it): the resumed plans are not checked against "
                  "them", file=sys.stderr)
        unset = unset or {}
        recorded = lambda k: unset[k] if stored.get(k) is None and k in unset else stored.get(k)
        different = [k for k in _CONFIG_KEYS
                     if k not in unrecorded and recorded(k) != config.get(k)]
        if different:
            raise CliError(
                f"--out: {out_dir} holds a benchmark with other settings "
                f"({', '.join(different)}); choose another folder to start a new one"
            )
        if unrecorded:  # from now on the folder is checked against them
            from sensiplan.experiments.benchmark import _write_text_atomic

            stored.update({k: config[k] for k in unrecorded})
            _write_text_atomic(path, json.dumps(stored, indent=2) + "\n")
    else:
        from sensiplan.experiments.benchmark import _write_text_atomic

        _write_text_atomic(path, json.dumps(config, indent=2) + "\n")


def run(args: argparse.Namespace) -> int:
    import datetime

    from tqdm import tqdm

    from sensiplan import __version__
    from sensiplan.experiments.benchmark import (
        RecordStore,
        summarize,
        table_markdown,
        warm_up,
        write_tables,
    )
    from sensiplan.experiments.ompl_log import write_ompl_log
    from sensiplan.planners.sampling import resolve_planning_modes

    planners = _parse_planners(args.planners)
    check_tubes(args)
    check_executor_arguments(args)
    time_limit = positive_seconds("--time-limit", args.time_limit)
    max_step_s = edge_check_step(args)
    jerk_max = parse_jerk_max(args.jerk_max)
    scene = load_scene(args.scene)
    yaw, sampling = resolve_planning_modes(scene, args.yaw, args.sampling)
    out_dir = Path(args.out) if args.out is not None else Path("out") / f"benchmark-{scene.name}"
    out_dir = prepare_output_dir(out_dir, "--out")
    ompl_log = prepare_output_path(args.ompl_log, "--ompl-log") if args.ompl_log else None
    started = datetime.datetime.now()
    context = build_context(scene, args)
    config = {
        "scene": scene.name,
        "scene_sha256": scene_digest(scene),
        "plans": args.plans,
        "mc_runs": args.mc_runs,
        "mc_sampling": args.mc_sampling,
        "tube_bound": args.tube_bound,
        "max_step_s": context.max_step_s,  # resolved: --max-step 0.025 is the default's step
        "randup_padding_m": args.randup_padding,
        "seed": args.seed,
        "time_limit": time_limit,
        "max_iterations": args.max_iterations,
        "tubes": args.tubes,
        "model": _model_identity(args.model) if args.tubes == "gru" else None,
        "jerk_max": jerk_max,
        "steering": args.steering,
        "convergence_iterations": args.convergence_iterations,
        "yaw": yaw,
        "sampling": "uniform" if sampling is None else "guided",
    }
    # config.json of an earlier sensiplan records an unset --max-step as null: the default's
    # step for this scene (its gains are in scene_sha256)
    default_step = (context.max_step_s if max_step_s is None else
                    build_context(scene, argparse.Namespace(**{**vars(args), "max_step_s": None}))
                    .max_step_s)
    _check_config(out_dir, config, unset={"max_step_s": default_step})
    try:
        store = RecordStore(out_dir / "records.jsonl")
    except ValueError as error:
        raise CliError(str(error)) from error

    dask = args.executor == "dask"
    context, problem, estimators = _setup(scene, args, planners, jerk_max, yaw, sampling,
                                          with_estimators=not dask, context=context)
    todo = [(p, i) for p in planners for i in range(args.plans) if not store.has(p, i)]
    code = {k: v for k, v in _code_version().items() if k in ("sensiplan", "git_commit")}
    earlier = sorted({str(r.code_version.get("git_commit")) if r.code_version else "unrecorded"
                      for r in store.records
                      if r.code_version is None or any(r.code_version.get(k) != v
                                                       for k, v in code.items())})
    if earlier:  # a resumed benchmark mixes plans of other code: said, per record in the file
        print(f"sensiplan benchmark: note: {out_dir}/records.jsonl holds plans made by other "
              f"code (git {', '.join(e[:12] for e in earlier)}; this run: "
              f"{str(code.get('git_commit'))[:12]}); each record keeps its code_version",
              file=sys.stderr)
    print(
        f"benchmark on {scene.name}: {len(todo)} plans to run "
        f"({len(planners) * args.plans - len(todo)} already in {out_dir}); "
        + ("compiling on the Dask workers ..." if dask else "compiling ..."),
        file=sys.stderr,
    )
    compile_time = None if dask else warm_up(estimators, all_batch_sizes=True, problem=problem)
    metadata = run_metadata(
        "benchmark",
        args,
        args.seed,
        {
            **config,
            "planners": planners,
            "compile_time_s": compile_time,
            "executor": args.executor,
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
    with tqdm(total=len(todo), desc="plans", unit="plan", file=sys.stderr,
              dynamic_ncols=True) as bar:  # fmt: skip
        if not dask:
            for planner_name, index in todo:
                bar.set_postfix_str(f"{planner_name} #{index}")
                store.append(_plan_record(planner_name, index, scene, problem, context,
                                          estimators, args, time_limit))  # fmt: skip
                write_outputs()
                bar.update(1)
        else:
            key = json.dumps(config, sort_keys=True) + f"|{','.join(planners)}"
            setup = (scene, args, planners, jerk_max, yaw, sampling, time_limit)
            with dask_executor(args.scheduler, args.workers) as executor:
                futures = {
                    executor.submit(_worker_plan, key, setup, planner_name, index): n
                    for n, (planner_name, index) in enumerate(todo)
                }
                finished: dict[int, Any] = {}
                next_record = 0
                for future in as_completed(futures):
                    finished[futures[future]] = future.result()
                    while next_record in finished:  # the local run's order
                        store.append(finished.pop(next_record))
                        next_record += 1
                        write_outputs()
                        bar.update(1)
    write_outputs()
    print(table_markdown(summarize(store.records, planners)))
    tabled = sum(record.planner in planners for record in store.records)
    others = len(store.records) - tabled
    print(
        f"Table II of {tabled} plans on {scene.name} written to "
        f"{out_dir}/table.md, table.csv, table.json (records: records.jsonl"
        + (f", with {others} plans of planners not asked for this time)" if others else ")")
        + (f"; OMPL log: {ompl_log}." if ompl_log is not None else ".")
    )
    return 0


def _setup(scene, args, planners, jerk_max, yaw, sampling, with_estimators=True, context=None):
    """(estimator context, planning problem, estimators of every planner) of a benchmark; the
    context is built from the scene and options unless given."""
    from sensiplan.planners import PlanningProblem

    if context is None:
        context = build_context(scene, args)
    # the resolved sampling is None for "uniform", which from_scene would read as "not given"
    problem = PlanningProblem.from_scene(
        scene, jerk_max=jerk_max, steering=args.steering, yaw=yaw,
        sampling="uniform" if sampling is None else sampling,
    )
    estimators: dict[str, Any] = {}
    if with_estimators:
        for name in planners:
            estimators.update(make_estimators(context, name, args.tubes))
    return context, problem, estimators


@functools.cache
def _code_version() -> dict[str, Any]:
    """The sensiplan version and git revision of this process's code (read once: the modules
    are loaded once, and each lookup runs git)."""
    return {k: v for k, v in versions().items()
            if k in ("sensiplan", "git_commit", "uncommitted_files")}


def _plan_record(planner_name, index, scene, problem, context, estimators, args, time_limit):
    """Plan i of a planner (seed S + i), verified by Monte Carlo: its PlanRecord."""
    from sensiplan.experiments.benchmark import PlanRecord, plan_once, verdict_of

    seed = args.seed + index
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
    return PlanRecord(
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
        verdict=verdict,
        code_version=_code_version(),
    )


#: A Dask worker's benchmark state (context, problem, compiled estimators), built by its first
#: plan of a benchmark and kept for the next ones.
_WORKER_STATE: dict[str, tuple] = {}


def _worker_plan(key: str, setup: tuple, planner_name: str, index: int) -> Any:
    """One plan on a Dask worker: the benchmark's estimators built and compiled once per worker
    (as the local run does before its first plan), then ``_plan_record``."""
    from sensiplan.experiments.benchmark import warm_up

    scene, args, planners, jerk_max, yaw, sampling, time_limit = setup
    state = _WORKER_STATE.get(key)
    if state is None:
        _WORKER_STATE.clear()
        state = _setup(scene, args, planners, jerk_max, yaw, sampling)
        warm_up(state[2], all_batch_sizes=True)
        _WORKER_STATE[key] = state
    context, problem, estimators = state
    return _plan_record(planner_name, index, scene, problem, context, estimators, args,
                        time_limit)  # fmt: skip
