"""`sensiplan dataset`: random obstacle-free trajectories with exact tubes for the GRU.

    sensiplan dataset --n 10000 --seed 1 --out data/train
    sensiplan dataset --n 1000 --seed 2 --out data/test --test-set

Re-running the same command after an interruption resumes: finished shards are kept, the rest
are simulated, and the result equals an uninterrupted run. On Ctrl-C or SIGTERM with --workers
> 1 the shards being simulated finish first (up to one shard's time) and are recorded; the
workers of a run killed outright (SIGKILL) end themselves within a second. `--n` may be
changed between runs in whole shards (trajectory i is the same in every run with the same seed
and profile).

`--executor dask` simulates the shards on a Dask cluster (`--scheduler ADDRESS`, else an
embedded LocalCluster of --workers processes on 127.0.0.1); this process writes every file, and
the shards are the same arrays as a local run's (see cli/executor.py).
"""

from __future__ import annotations

import argparse
import os
import time
from contextlib import nullcontext

from sensiplan.cli import CliError
from sensiplan.cli.common import (
    add_delta_p_argument,
    add_gains_argument,
    add_seed_argument,
    add_steering_argument,
    check_parameters,
    parse_delta_p,
    parse_gains,
    positive_int,
    quadrotor_system,
)
from sensiplan.cli.executor import add_executor_arguments, check_executor_arguments, dask_executor
from sensiplan.cli.outputs import prepare_output_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "dataset",
        help="generate GRU training/test data (random trajectories + exact tubes)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--n", type=positive_int, required=True, help="number of trajectories")
    p.add_argument("--out", required=True, help="dataset directory (created; resumed if present)")
    p.add_argument("--test-set", action="store_true",
                   help="test profile: larger workspace, segments not cut (long fast manoeuvres)")
    p.add_argument("--duration", type=float, default=15.0,
                   help="trajectory duration [s] (default 15)")
    p.add_argument("--shard-size", type=positive_int, default=32,
                   help="trajectories per shard and per batched simulation (default 32)")
    p.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1),
                   help="processes (default: min(2, CPU count))")
    p.add_argument("--max-step", type=float, default=0.01,
                   help="RK4 step of the rollout [s] (default 0.01)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_executor_arguments(p)
    add_seed_argument(p)
    add_steering_argument(p)
    add_delta_p_argument(p)
    add_gains_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sensiplan.learning.dataset import DatasetConfig, DatasetError, generate_dataset

    if not (0.5 <= args.duration <= 120.0):
        raise CliError(f"--duration: {args.duration!r} s must be within 0.5..120 s")
    if not (0.0005 <= args.max_step <= 0.05):
        raise CliError(f"--max-step: {args.max_step!r} s must be within 0.0005..0.05 s")
    delta_p = parse_delta_p(args.delta_p)
    if delta_p is not None:  # the box the runs draw from must keep the mass positive
        check_parameters(quadrotor_system(), None, delta_p, "--delta-p")
    gains = parse_gains(args.gains)
    config = DatasetConfig.for_profile(
        args.n, args.seed, "test" if args.test_set else "train",
        duration_s=float(args.duration), shard_size=int(args.shard_size),
        max_step_s=float(args.max_step),
        delta_p=None if delta_p is None else tuple(float(v) for v in delta_p),
        gains=None if gains is None else tuple(float(v) for v in gains),
        steering=args.steering,
    )
    check_executor_arguments(args)
    prepare_output_dir(args.out, "--out")
    t0 = time.perf_counter()
    try:
        with (dask_executor(args.scheduler, args.workers) if args.executor == "dask"
              else nullcontext()) as executor:
            manifest = generate_dataset(args.out, config, workers=args.workers,
                                        progress=not args.no_progress, executor=executor)
    except DatasetError as exc:
        raise CliError(str(exc)) from exc
    except OSError as exc:
        raise CliError(f"--out {args.out}: {exc}") from exc
    print(f"{args.out}: {manifest['num_trajectories']} trajectories "
          f"({'complete' if manifest['complete'] else 'incomplete'}), this run "
          f"{time.perf_counter() - t0:.1f} s, simulation total "
          f"{manifest['generation_seconds']:.1f} s (summed over workers)")
    return 0
