"""Training the tube network (optax Adam on the masked MSE of z-scored outputs).

Split: trajectories are shuffled with the seed and 20 % go to validation. Normalisation
statistics come from the training split's real samples. One epoch visits every training
trajectory once in a seeded order (the order of epoch e depends only on (seed, e)); after each
epoch the validation loss is measured, the best model is kept, and a checkpoint (model, optimiser
state, history) is written atomically, so a killed run resumes where it stopped. Training stops
after `epochs` or when the validation loss has not improved for `patience` epochs.

The model directory then holds `weights.eqx` + `card.json` (see gru.save_model), the curve
`training_curve.png`, and `checkpoint/` (resume state; may be deleted after training).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from sensiplan.learning.dataset import LoadedDataset, atomic_write_bytes, atomic_write_json
from sensiplan.learning.evaluate import evaluate_split, offset_for_rule, predict_sequences
from sensiplan.learning.gru import GruModel, Normalizer, feature_dim, read_card, save_model

CHECKPOINT_DIR = "checkpoint"


@dataclass(frozen=True)
class TrainSettings:
    """hidden_size: GRU units; head_widths: MLP widths (None = default for hidden_size);
    epochs: maximum epochs; batch_size: sequences per step; learning_rate: Adam step;
    patience: epochs without validation improvement before stopping; validation_fraction;
    grad_clip: global-norm clip (0 = none); seed; features: the input feature set
    (gru.FEATURE_SETS; the data must be loaded with it); offset_rule: "percentile" (per output,
    offset_percentile of |validation error|) or "coverage" (at most offset_max_under of the
    validation samples under-estimated per group, evaluate.coverage_offset);
    max_minutes: stop after the epoch during which this much training time was reached
    (summed over resumed runs; None = no limit)."""

    hidden_size: int = 64
    head_widths: tuple[int, ...] | None = None
    epochs: int = 100
    batch_size: int = 128
    learning_rate: float = 1e-3
    patience: int = 10
    validation_fraction: float = 0.2
    grad_clip: float = 1.0
    seed: int = 0
    offset_percentile: float = 75.0
    max_minutes: float | None = None
    features: str = "world"
    offset_rule: str = "percentile"
    offset_max_under: float = 0.025


def split_indices(n: int, fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(train rows, validation rows) of a seeded permutation; at least one of each when n >= 2."""
    perm = np.random.default_rng([seed, 7]).permutation(n)
    n_val = int(round(n * fraction))
    n_val = min(max(n_val, 1 if n >= 2 else 0), n - 1)
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def normalizer_from(inputs: np.ndarray, labels: np.ndarray, mask: np.ndarray) -> Normalizer:
    x = inputs[mask].astype(np.float64)
    y = labels[mask].astype(np.float64)
    return Normalizer.from_stats(x.mean(0), x.std(0), y.mean(0), y.std(0))


def _masked_mse(model: GruModel, x_z, y_z, mask):
    pred, _ = model.forward_z(x_z, model.initial_hidden(x_z.shape[0]), mask)
    err = jnp.where(mask[..., None], (pred - y_z) ** 2, 0.0)
    return jnp.sum(err) / (jnp.maximum(jnp.sum(mask), 1) * y_z.shape[-1])


def _make_step(optimizer):
    @eqx.filter_jit
    def step(model, opt_state, x_z, y_z, mask):
        loss, grads = eqx.filter_value_and_grad(_masked_mse)(model, x_z, y_z, mask)
        # the normalisation statistics are data, not parameters
        grads = eqx.tree_at(lambda g: g.normalizer, grads,
                            jax.tree_util.tree_map(jnp.zeros_like, model.normalizer))
        updates, opt_state = optimizer.update(grads, opt_state, eqx.filter(model, eqx.is_array))
        model = eqx.apply_updates(model, updates)
        return model, opt_state, loss

    return step


_eval_loss = eqx.filter_jit(_masked_mse)


def _dataset_loss(model, x_z, y_z, mask, batch_size) -> float:
    total, count = 0.0, 0.0
    for s in range(0, x_z.shape[0], batch_size):
        m = mask[s:s + batch_size]
        w = float(np.sum(m))
        if w == 0:
            continue
        loss = _eval_loss(model, jnp.asarray(x_z[s:s + batch_size]),
                          jnp.asarray(y_z[s:s + batch_size]), jnp.asarray(m))
        total += float(loss) * w
        count += w
    return total / max(count, 1.0)


def dataset_digest(data: LoadedDataset) -> str:
    """SHA-256 (hex) of the training data: of its shard files as stored (streamed, in the
    manifest's order) and of the loaded trajectories' indices when the dataset is a folder with
    them, else of the loaded arrays (labels, mask, trajectory indices). The files, not the
    features computed from them at loading, so that another CPU's last-bit differences in
    sin/cos do not refuse a legitimate resume. A resumed training must continue on the data it
    started on."""
    digest = hashlib.sha256()
    shards = [Path(data.directory) / s["file"] for s in data.manifest.get("shards", [])
              if isinstance(s, dict) and "file" in s] if data.directory else []
    if shards and all(path.is_file() for path in shards):
        for path in shards:
            digest.update(path.name.encode())
            with open(path, "rb") as handle:
                for block in iter(lambda handle=handle: handle.read(1 << 20), b""):
                    digest.update(block)
        index = np.ascontiguousarray(data.index)  # which of them were loaded (a subset?)
        digest.update(memoryview(index).cast("B"))
        return digest.hexdigest()
    for array in (data.labels, data.mask, data.index):
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype}{array.shape}".encode())
        digest.update(memoryview(array).cast("B"))  # no copy of the array
    return digest.hexdigest()


def _save_checkpoint(directory: Path, model, opt_state, best_model, state: dict) -> None:
    """Weights first (files named by epoch), the JSON state last, then the old files go: a
    state.json always points at complete weights of the same epoch, so a kill at any moment
    resumes exactly."""
    directory.mkdir(parents=True, exist_ok=True)
    epoch = state["epoch"]
    names = {"train_state_file": f"train_state_{epoch:04d}.eqx",
             "best_file": f"best_{epoch:04d}.eqx"}
    atomic_write_bytes(directory / names["train_state_file"],
                       lambda f: eqx.tree_serialise_leaves(f, (model, opt_state)))
    atomic_write_bytes(directory / names["best_file"],
                       lambda f: eqx.tree_serialise_leaves(f, best_model))
    state.update(names)
    atomic_write_json(directory / "state.json", state)
    for path in directory.glob("*.eqx"):
        if path.name not in names.values():
            path.unlink(missing_ok=True)


def train_model(
    data: LoadedDataset,
    out_dir,
    settings: TrainSettings,
    *,
    progress: bool = True,
    extra_card: dict | None = None,
    log=print,
) -> tuple[GruModel, dict]:
    """Train (or resume training) on `data`; writes the model directory; returns (model, card)."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt = out_dir / CHECKPOINT_DIR
    if data.feature_set != settings.features:
        raise ValueError(f"{data.directory}: loaded with feature set {data.feature_set!r} but the "
                         f"settings ask for {settings.features!r}")
    if data.inputs.shape[-1] != feature_dim(settings.features):
        raise ValueError(f"{data.directory}: inputs have {data.inputs.shape[-1]} columns, feature "
                         f"set {settings.features!r} has {feature_dim(settings.features)}")
    if data.size < 2:
        raise ValueError(
            f"{data.directory}: need at least 2 trajectories to split, got {data.size}")
    train_rows, val_rows = split_indices(data.size, settings.validation_fraction, settings.seed)
    tr, va = data.subset(train_rows), data.subset(val_rows)
    norm = normalizer_from(tr.inputs, tr.labels, tr.mask)
    z = lambda a, mean, std: ((a - np.asarray(mean)) / np.asarray(std)).astype(np.float32)
    xtr = z(tr.inputs, norm.input_mean, norm.input_std)
    ytr = z(tr.labels, norm.output_mean, norm.output_std)
    xva = z(va.inputs, norm.input_mean, norm.input_std)
    yva = z(va.labels, norm.output_mean, norm.output_std)
    model = GruModel(settings.hidden_size, settings.head_widths,
                     key=jax.random.PRNGKey(settings.seed), normalizer=norm,
                     input_dim=feature_dim(settings.features))
    parts = [optax.adam(settings.learning_rate)]
    if settings.grad_clip > 0:
        parts.insert(0, optax.clip_by_global_norm(settings.grad_clip))
    optimizer = optax.chain(*parts)
    opt_state = optimizer.init(eqx.filter(model, eqx.is_array))
    settings_dict = json.loads(json.dumps(asdict(settings)))
    dataset_sha256 = dataset_digest(data)
    state = {"epoch": 0, "history": [], "best_val": None, "best_epoch": None,
             "settings": settings_dict, "dataset_sha256": dataset_sha256,
             "train_seconds": 0.0, "stopped": None}
    best_model = model
    if (ckpt / "state.json").is_file():
        saved = json.loads((ckpt / "state.json").read_text())
        if saved.get("settings") != settings_dict:
            old = saved.get("settings") or {}
            key = next(k for k in settings_dict if old.get(k) != settings_dict[k])
            raise ValueError(
                f"{ckpt / 'state.json'}: field 'settings.{key}' is {old.get(key)!r} but this run "
                f"uses {settings_dict[key]!r}; use another --out or delete the checkpoint")
        if "dataset_sha256" not in saved:  # a checkpoint written before the digest existed
            log(f"note: {ckpt / 'state.json'} records no dataset digest (an earlier sensiplan "
                "wrote it): the resumed training is not checked against its data")
            saved["dataset_sha256"] = dataset_sha256
        if saved["dataset_sha256"] != dataset_sha256:
            raise ValueError(
                f"{ckpt / 'state.json'}: field 'dataset_sha256' is {saved['dataset_sha256'][:12]}"
                f"... but the dataset {data.directory} holds other data ({dataset_sha256[:12]}"
                "...): the checkpoint was trained on another dataset; use another --out or "
                "delete the checkpoint")
        with open(ckpt / saved["train_state_file"], "rb") as f:
            model, opt_state = eqx.tree_deserialise_leaves(f, (model, opt_state))
        with open(ckpt / saved["best_file"], "rb") as f:
            best_model = eqx.tree_deserialise_leaves(f, model)
        state = saved
        log(f"resuming from epoch {state['epoch']} (best validation loss {state['best_val']})")
    if "initial_val_loss" not in state:
        state["initial_val_loss"] = _dataset_loss(model, xva, yva, va.mask, 256)
    step = _make_step(optimizer)
    n_train = xtr.shape[0]
    bs = min(settings.batch_size, n_train)
    steps_per_epoch = max(1, n_train // bs)  # full batches only: one compiled shape
    bar = tqdm(total=settings.epochs, initial=state["epoch"], unit="epoch", disable=not progress,
               desc=f"train H={settings.hidden_size}")
    while state["epoch"] < settings.epochs and state["stopped"] is None:
        epoch = state["epoch"]
        t0 = time.perf_counter()
        order = np.random.default_rng([settings.seed, epoch]).permutation(n_train)
        losses = []
        for k in range(steps_per_epoch):
            rows = order[k * bs:(k + 1) * bs]
            model, opt_state, loss = step(model, opt_state, jnp.asarray(xtr[rows]),
                                          jnp.asarray(ytr[rows]), jnp.asarray(tr.mask[rows]))
            losses.append(float(loss))
        val = _dataset_loss(model, xva, yva, va.mask, max(bs, 256))
        seconds = time.perf_counter() - t0
        state["train_seconds"] += seconds
        state["history"].append({"epoch": epoch + 1, "train_loss": float(np.mean(losses)),
                                 "val_loss": val, "seconds": round(seconds, 3)})
        if state["best_val"] is None or val < state["best_val"]:
            state["best_val"], state["best_epoch"], best_model = val, epoch + 1, model
        state["epoch"] = epoch + 1
        if state["epoch"] - state["best_epoch"] >= settings.patience:
            state["stopped"] = f"early stop: no improvement for {settings.patience} epochs"
        elif (settings.max_minutes is not None
              and state["train_seconds"] >= 60.0 * settings.max_minutes):
            state["stopped"] = f"time limit: {settings.max_minutes:g} min of training"
        bar.set_postfix(train=f"{np.mean(losses):.4f}", val=f"{val:.4f}")
        bar.update(1)
        _save_checkpoint(ckpt, model, opt_state, best_model, state)
    bar.close()
    if state["stopped"] is None:
        state["stopped"] = f"reached {settings.epochs} epochs"
    model = best_model

    # errors, safety offset, coverage
    pred_val = predict_sequences(model, va.inputs, va.mask)
    offset, offset_record = offset_for_rule(pred_val, va.labels, va.mask, settings.offset_rule,
                                            settings.offset_percentile, settings.offset_max_under)
    val_eval = evaluate_split(model, va.inputs, va.labels, va.mask, offset)
    manifest = data.manifest
    card = {
        "model": "sensiplan GRU tube network (paper Sect. III-B, V-B)",
        "delta_p": manifest["delta_p"],
        "gains": manifest["gains"],
        "sample_time_s": manifest["sample_time_s"],
        "nominal_params": manifest.get("nominal_params"),
        "system": manifest.get("system"),
        "radii": manifest.get("radii"),
        "dataset": {"directory": str(data.directory), "trajectories": data.size,
                    "train_trajectories": int(len(train_rows)),
                    "validation_trajectories": int(len(val_rows)),
                    "sha256": dataset_sha256,
                    "manifest": {k: v for k, v in manifest.items() if k != "shards"}},
        "training": {"settings": settings_dict, "epochs_run": state["epoch"],
                     "best_epoch": state["best_epoch"], "best_val_loss": state["best_val"],
                     "initial_val_loss": state["initial_val_loss"],
                     "stopped": state["stopped"], "train_seconds": round(state["train_seconds"], 1),
                     "history": state["history"]},
        "safety_offset": offset_record,
        "errors": {"validation": val_eval},
        "code_version": manifest.get("code_version"),
        "features": {"set": settings.features},  # completed by save_model
    }
    if extra_card:
        card.update(extra_card)
    save_model(out_dir, model, card, feature_set=settings.features)
    card = read_card(out_dir)  # as written: with the architecture, inputs and feature record
    try:
        from sensiplan.plots.learning import plot_training_curve

        plot_training_curve(state["history"], out_dir / "training_curve.png",
                            title=f"GRU H={settings.hidden_size}")
    except ImportError:  # plotting is optional for training itself
        pass
    return model, card


def remove_checkpoint(out_dir) -> None:
    """Delete the resume state of a finished training (keeps weights, card and curve)."""
    ckpt = Path(out_dir) / CHECKPOINT_DIR
    if not ckpt.is_dir():
        return
    for path in [*ckpt.glob("*.eqx"), ckpt / "state.json"]:
        if path.exists():
            os.remove(path)
    if ckpt.is_dir() and not any(ckpt.iterdir()):
        ckpt.rmdir()
