"""`sensiplan evaluate-model MODEL DATA [TEST]`: paper Table I and tube coverage of a GRU model.

    sensiplan evaluate-model src/sensiplan/models/default out/learning/train out/learning/test

DATA is the training dataset: the model card's split (seed, 20 %) picks the same validation
trajectories as during training. TEST (optional) is a test set (`sensiplan dataset --test-set`).
Prints the MAE of the norms of r_q [m], u and r_u [(rad/s)^2] (Table I) on validation and test,
the per-output MAE, and the share of samples where the predicted tube is smaller than the exact
one, without and with the card's safety offset (or one refitted on the validation split with
--offset-rule). With TEST it also scores the test samples faster than the training split's 99th
percentile of speed ("test_unseen_speed": speeds the training data hardly contain). The inputs
are the feature set the card declares (a card without it: the world-frame features). DATA must
hold the data the model was trained on: a card that records its dataset's digest
(`dataset.sha256`) refuses other data (exit 2); a card without one (an earlier sensiplan's,
such as the shipped model's) refuses data of another size or generation config and notes that
only those were checked.
Writes EVAL.json (all numbers, command, seed, versions, the digests of DATA, TEST and the
weights) and
a Fig. 3-style plot along one test trajectory (--plot, default MODEL_eval_fig3.png next to
--out).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sensiplan.cli import CliError
from sensiplan.cli.common import (
    add_offset_arguments,
    add_seed_argument,
    check_offset_arguments,
    file_sha256,
    output_file_path,
    prepare_output_path,
    run_metadata,
    write_json_atomic,
)
from sensiplan.cli.outputs import prepare_output_dir, register_inputs


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate-model", help="Table I and coverage of a GRU tube model", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("model", metavar="MODEL", help="model directory (weights.eqx + card.json)")
    p.add_argument("data", metavar="DATA", help="the training dataset (validation split)")
    p.add_argument("test", metavar="TEST", nargs="?", default=None, help="a test dataset")
    p.add_argument("--out", default="out/evaluate_model/eval.json", type=output_file_path,
                   help="JSON report")
    p.add_argument("--plot", default=None, type=output_file_path,
                   help="Fig. 3 PNG (default: beside --out)")
    p.add_argument("--update-card", action="store_true",
                   help="also store the results in MODEL/card.json (errors.validation/test)")
    add_offset_arguments(
        p, None,
        "refit the safety offset on the validation split with this rule (default: use the "
        "card's offset)",
    )  # fmt: skip
    p.add_argument("--trajectory", type=int, default=0,
                   help="row of the test set (or validation set) drawn in the plot (default 0)")
    add_seed_argument(p)
    p.set_defaults(func=run)


def _row(name: str, t1: dict) -> str:
    return (f"{name:<12} {t1['r_q']['mae_of_norms']:>10.2e} {t1['u']['mae_of_norms']:>9.1f} "
            f"{t1['r_u']['mae_of_norms']:>9.1f}")


def _cov(name: str, c: dict) -> str:
    return (f"{name:<28} {100 * c['position_any_axis_smaller']:>7.1f} "
            f"{100 * c['position_norm_smaller']:>7.1f} "
            f"{100 * c['input_interval_not_covered']:>7.1f} "
            f"{100 * c['input_radius_any_smaller']:>7.1f}")


def _recorded_dataset_difference(card: dict, data) -> str | None:
    """How DATA differs from the training dataset a card without a digest records (its size
    and generation config), None when it does not or the card records neither."""
    recorded = card.get("dataset", {})
    size = recorded.get("trajectories")
    if size is not None and int(size) != data.size:
        return f"{data.size} trajectories, the card's dataset.trajectories is {size}"
    config = recorded.get("manifest", {}).get("config")
    if config is None:
        return None
    ours = data.manifest.get("config", {})
    for key in sorted(config):
        if ours.get(key) != config[key]:
            return (f"its manifest's config.{key} is {ours.get(key)!r}, the card's "
                    f"dataset.manifest.config.{key} is {config[key]!r}")
    return None


def run(args: argparse.Namespace) -> int:
    from sensiplan.learning.dataset import DatasetError, load_dataset
    from sensiplan.learning.evaluate import (
        evaluate_predictions,
        offset_for_rule,
        predict_sequences,
    )
    from sensiplan.learning.gru import (
        CARD_FILE,
        WEIGHTS_FILE,
        ModelError,
        card_feature_set,
        check_card,
        load_model,
    )
    from sensiplan.learning.train import dataset_digest, split_indices
    from sensiplan.plots.learning import plot_prediction_norms

    # the model's own files are inputs (--update-card rewrites them through save_model only)
    register_inputs(model_weights=Path(args.model) / WEIGHTS_FILE,
                    model_card=Path(args.model) / CARD_FILE)
    out = prepare_output_path(args.out, "--out")
    plot_path = prepare_output_path(
        Path(args.plot) if args.plot else out.with_name(out.stem + "_fig3.png"), "--plot")
    if args.update_card:
        prepare_output_dir(args.model, "MODEL (--update-card)")
    check_offset_arguments(args)
    try:
        model, card = load_model(args.model)
        feature_set = card_feature_set(card)
    except ModelError as exc:
        raise CliError(str(exc)) from exc
    settings = card.get("training", {}).get("settings", {})
    split_seed = int(settings.get("seed", args.seed))
    fraction = float(settings.get("validation_fraction", 0.2))
    splits = {}
    try:
        data = load_dataset(args.data, require_complete=True, feature_set=feature_set)
        train_rows, val_rows = split_indices(data.size, fraction, split_seed)
        splits["validation"] = data.subset(val_rows)
        if args.test:
            splits["test"] = load_dataset(args.test, require_complete=True,
                                          feature_set=feature_set)
    except DatasetError as exc:
        raise CliError(str(exc)) from exc
    digests = {"data_sha256": dataset_digest(data)}
    if "test" in splits:
        digests["test_sha256"] = dataset_digest(splits["test"])
    trained_on = card.get("dataset", {}).get("sha256")
    if trained_on is None:
        # an earlier sensiplan's card: its record of the dataset's generation still tells
        # other data apart (a review scored the shipped model on 20 trajectories as
        # "validation" and --update-card replaced its card's errors, exit 0)
        differs = _recorded_dataset_difference(card, data)
        if differs:
            raise CliError(
                f"DATA: {args.data} is not the dataset {args.model} was trained on: {differs}; "
                "give the training dataset as DATA (other data go in TEST)")
        recorded = card.get("dataset", {})
        checked = ("its generation settings and size only"
                   if "trajectories" in recorded or "config" in recorded.get("manifest", {})
                   else "nothing: the card records no size or settings either")
        print(f"sensiplan evaluate-model: note: {args.model}/card.json records no dataset "
              f"digest (an earlier sensiplan trained it): DATA was checked against {checked}",
              file=sys.stderr)
    elif trained_on != digests["data_sha256"]:
        raise CliError(
            f"DATA: {args.data} holds other data ({digests['data_sha256'][:12]}...) than "
            f"{args.model} was trained on (its card's dataset.sha256 {trained_on[:12]}...): the "
            "card's split would not pick its validation trajectories; give the training "
            "dataset as DATA (other data go in TEST)")
    for split in splits.values():
        try:
            check_card(card, delta_p=split.manifest["delta_p"], gains=split.manifest["gains"],
                       sample_time_s=split.manifest["sample_time_s"],
                       source=f"{args.model}/card.json vs {split.directory}/manifest.json")
        except ModelError as exc:
            raise CliError(str(exc)) from exc
    preds = {name: predict_sequences(model, s.inputs, s.mask) for name, s in splits.items()}
    if args.offset_rule is not None:
        val = splits["validation"]
        offset, offset_record = offset_for_rule(
            preds["validation"], val.labels, val.mask, args.offset_rule,
            args.offset_percentile, args.offset_max_under)
    else:
        offset = np.asarray(card["safety_offset"]["values"], float)
        offset_record = card["safety_offset"]
    results = {name: evaluate_predictions(preds[name], s.labels, s.mask, offset)
               for name, s in splits.items()}
    if "test" in splits:
        train = data.subset(train_rows)
        speed_limit = float(np.percentile(
            np.linalg.norm(train.inputs[train.mask][:, 0:3], axis=1), 99))
        test = splits["test"]
        fast = test.mask & (np.linalg.norm(test.inputs[..., 0:3], axis=-1) > speed_limit)
        results["test_unseen_speed"] = dict(
            evaluate_predictions(preds["test"], test.labels, fast, offset),
            speed_above_m_s=speed_limit, share_of_test_samples=float(fast.sum() / test.mask.sum()))
    print(f"model {args.model}: H={card['architecture']['hidden_size']}, "
          f"{card['architecture']['parameters']} parameters, features {feature_set}, offset "
          f"rule {offset_record.get('rule', 'percentile')}")
    if "test_unseen_speed" in results:
        r = results["test_unseen_speed"]
        print(f"test_unseen_speed: test samples faster than {r['speed_above_m_s']:.2f} m/s (99th "
              f"percentile of training speeds), {100 * r['share_of_test_samples']:.1f} % of test")
    print("Table I: MAE of the norms   r_q [m]   u [(rad/s)^2]   r_u [(rad/s)^2]")
    for name, r in results.items():
        print(_row(name, r["table_one"]))
    print(_row("paper val", {"r_q": {"mae_of_norms": 2.6e-4}, "u": {"mae_of_norms": 17.3},
                             "r_u": {"mae_of_norms": 64.5}}))
    print(_row("paper test", {"r_q": {"mae_of_norms": 1.1e-3}, "u": {"mae_of_norms": 71.0},
                              "r_u": {"mae_of_norms": 279.8}}))
    print("predicted tube smaller than exact [% of samples]: r_q any axis, ||r_q||, "
          "u +- r_u interval, r_u any rotor")
    for name, r in results.items():
        print(_cov(f"{name} without offset", r["coverage_without_offset"]))
        print(_cov(f"{name} with offset", r["coverage_with_offset"]))
    print("per-output MAE: r_x r_y r_z [m] | u1..u4 | r_u1..r_u4 [(rad/s)^2]")
    for name, r in results.items():
        v = list(r["per_output_mae"].values())
        print(f"{name:<18} " + " ".join(f"{x:.2e}" for x in v[0:3]) + " | "
              + " ".join(f"{x:.1f}" for x in v[3:7]) + " | " + " ".join(f"{x:.1f}" for x in v[7:]))
    split = splits.get("test", splits["validation"])
    row = args.trajectory
    if not 0 <= row < split.size:
        raise CliError(
            f"--trajectory: {row} is not a row of {split.directory} (0..{split.size - 1})")
    n = int(split.length[row])
    pred = predict_sequences(model, split.inputs[row:row + 1], split.mask[row:row + 1])[0, :n]
    plot_prediction_norms(split.t_s[row, :n], split.labels[row, :n].astype(float), pred,
                          plot_path, offset=offset,
                          title=f"{Path(args.model).name}: trajectory {int(split.index[row])} of "
                                f"{Path(split.directory).name}")
    report = {"run": run_metadata("evaluate-model", args, args.seed,
                                  {"model": str(args.model), "data": args.data, "test": args.test,
                                   "weights_sha256": file_sha256(Path(args.model) / WEIGHTS_FILE),
                                   **digests}),
              "model_card_architecture": card["architecture"], "features": feature_set,
              "safety_offset": offset, "safety_offset_record": offset_record,
              "results": results, "plot": str(plot_path),
              "paper_table_one": {"validation": {"r_q": 2.6e-4, "u": 17.3, "r_u": 64.5},
                                  "test": {"r_q": 1.1e-3, "u": 71.0, "r_u": 279.8}}}
    try:
        write_json_atomic(out, report)
    except OSError as exc:
        raise CliError(f"--out {out}: {exc}") from exc
    if args.update_card:
        from sensiplan.learning.gru import save_model

        card["errors"] = {name: dict(r, directory=str(splits.get(name, splits.get("test"))
                                                       .directory))
                          for name, r in results.items()}
        card["safety_offset"] = offset_record
        if "test" in splits:
            card["test_dataset"] = {
                "directory": str(args.test), "trajectories": splits["test"].size,
                "manifest": {k: v for k, v in splits["test"].manifest.items() if k != "shards"}}
        card["errors"]["evaluated_by"] = report["run"]
        save_model(args.model, model, card)
    print(f"wrote {out} and {plot_path}")
    return 0
