"""`sensiplan train DATA --out MODEL`: train the GRU tube network on a dataset directory.

    sensiplan train data/train --out models/h64 --hidden 64 --epochs 100 --seed 0
    sensiplan train data/train --out models/h64 --test-data data/test   # also scores the test set

The inputs are the --features set (default yaw_frame; `world` is the original world-frame set)
computed from the desired reference stored in the dataset's shards. The safety offset is fitted
on the validation split (--offset-rule; default coverage: at most --offset-max-under of the
validation samples with some r_q, resp. r_u, output under-estimated).

Writes MODEL/weights.eqx, MODEL/card.json (feature set, inputs/outputs, normalisation, delta_p,
gains, sample time, system, dataset manifest (steering, commit), training settings and curve,
validation (and test) errors, safety offset rule and values, command/options/seed/versions,
wall time), MODEL/training_curve.png. Re-running the same command after an
interruption resumes from MODEL/checkpoint/ (removed at the end unless --keep-checkpoint).
"""

from __future__ import annotations

import argparse
import time

from sensiplan.cli import CliError
from sensiplan.cli.common import (
    add_offset_arguments,
    add_seed_argument,
    check_offset_arguments,
    positive_int,
    run_metadata,
)
from sensiplan.cli.outputs import prepare_output_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train the GRU tube network", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("data", metavar="DATA", help="dataset directory written by `sensiplan dataset`")
    p.add_argument("--out", required=True, metavar="MODEL", help="model directory")
    p.add_argument("--hidden", type=positive_int, default=64, help="GRU hidden size (default 64)")
    p.add_argument("--head", nargs="+", type=positive_int, default=None, metavar="W",
                   help="MLP head widths (default H/2, H/4)")
    p.add_argument("--epochs", type=positive_int, default=100, help="maximum epochs (default 100)")
    p.add_argument("--batch-size", type=positive_int, default=128,
                   help="sequences per step (default 128)")
    p.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--patience", type=positive_int, default=10,
                   help="early stopping: epochs without validation improvement (default 10)")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop after the epoch that reaches this much training time [min]")
    p.add_argument("--features", choices=("world", "yaw_frame", "yaw_frame_va", "world_js"),
                   default="yaw_frame",
                   help="input feature set (recorded in the card; default yaw_frame: v, a, jerk, "
                        "snap in the yaw frame, yaw rate and acceleration; world: the original "
                        "[vx, vy, vz, yaw_rate, ax, ay, az]; yaw_frame_va: yaw-frame v, a and "
                        "yaw rate; world_js: world plus world-frame jerk, snap, yaw acceleration)")
    add_offset_arguments(
        p, "coverage",
        "safety offset fitted on the validation set: coverage (default: at most "
        "--offset-max-under of the samples under-estimated per group) or percentile "
        "(--offset-percentile of |error| per output)",
    )  # fmt: skip
    p.add_argument("--test-data", default=None, metavar="TEST",
                   help="a test dataset to score and record in the card (Table I test columns)")
    p.add_argument("--keep-checkpoint", action="store_true", help="keep MODEL/checkpoint/")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_seed_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import math

    from sensiplan.learning.dataset import DatasetError, load_dataset
    from sensiplan.learning.evaluate import evaluate_split
    from sensiplan.learning.gru import save_model
    from sensiplan.learning.train import TrainSettings, remove_checkpoint, train_model

    if not (math.isfinite(args.lr) and 0 < args.lr < 1):
        raise CliError(f"--lr: {args.lr!r} must be within (0, 1)")
    if args.max_minutes is not None and not (math.isfinite(args.max_minutes)
                                             and args.max_minutes > 0):
        raise CliError(f"--max-minutes: {args.max_minutes!r} must be a positive number")
    check_offset_arguments(args)
    prepare_output_dir(args.out, "--out")
    try:
        data = load_dataset(args.data, require_complete=True, feature_set=args.features)
        test = (load_dataset(args.test_data, require_complete=True, feature_set=args.features)
                if args.test_data else None)
    except DatasetError as exc:
        raise CliError(str(exc)) from exc
    if test is not None:
        for key in ("delta_p", "gains", "sample_time_s"):
            if test.manifest.get(key) != data.manifest.get(key):
                raise CliError(f"{args.test_data}/manifest.json: field '{key}' is "
                               f"{test.manifest.get(key)} but the training data has "
                               f"{data.manifest.get(key)}")
    settings = TrainSettings(
        hidden_size=args.hidden, head_widths=tuple(args.head) if args.head else None,
        epochs=args.epochs, batch_size=args.batch_size, learning_rate=float(args.lr),
        patience=args.patience, seed=args.seed, max_minutes=args.max_minutes,
        features=args.features, offset_rule=args.offset_rule,
        offset_max_under=float(args.offset_max_under),
        offset_percentile=float(args.offset_percentile),
    )
    t0 = time.perf_counter()
    meta = run_metadata("train", args, args.seed, {"settings": settings.__dict__})
    try:
        model, card = train_model(data, args.out, settings, progress=not args.no_progress,
                                  extra_card={"run": meta})
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    if test is not None:
        import numpy as np

        offset = np.asarray(card["safety_offset"]["values"])
        card["errors"]["test"] = evaluate_split(model, test.inputs, test.labels, test.mask, offset)
        card["errors"]["test"]["directory"] = str(args.test_data)
        card["test_dataset"] = {"directory": str(args.test_data), "trajectories": test.size,
                                "manifest": {k: v for k, v in test.manifest.items()
                                             if k != "shards"}}
        save_model(args.out, model, card)
    if not args.keep_checkpoint:
        remove_checkpoint(args.out)
    tr = card["training"]
    val = card["errors"]["validation"]["table_one"]
    card["wall_seconds"] = round(time.perf_counter() - t0, 1)
    save_model(args.out, model, card)
    print(f"{args.out}: H={args.hidden}, features {args.features}, {tr['epochs_run']} epochs "
          f"({tr['stopped']}), best epoch "
          f"{tr['best_epoch']}, training {tr['train_seconds']:.0f} s, this run "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"validation MAE of norms: r_q {val['r_q']['mae_of_norms']:.3e} m, u "
          f"{val['u']['mae_of_norms']:.1f}, r_u {val['r_u']['mae_of_norms']:.1f} (rad/s)^2")
    if test is not None:
        te = card["errors"]["test"]["table_one"]
        print(f"test MAE of norms: r_q {te['r_q']['mae_of_norms']:.3e} m, u "
              f"{te['u']['mae_of_norms']:.1f}, r_u {te['r_u']['mae_of_norms']:.1f} (rad/s)^2")
    return 0
