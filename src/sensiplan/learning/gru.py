"""The tube network of paper Sect. III-B / V-B: one GRU layer and a small MLP head (equinox).

Per time step the network reads features of the desired state, one of two feature sets
(`FEATURE_SETS`; the model card's "features" field says which, a card without it means "world"):
    "world":     [vx, vy, vz, yaw_rate, ax, ay, az]   (INPUT_NAMES; m/s, rad/s, m/s^2)
    "yaw_frame": velocity, acceleration, jerk and snap rotated into the yaw frame of the desired
                 state (x along the heading, z up: R_z(yaw)^T v, ...), yaw rate and yaw
                 acceleration (14 numbers; the roll/pitch torque each rotor must produce depends
                 on the body-frame acceleration and its derivatives, not on the world frame)
and writes
    y = [r_x, r_y, r_z, u1..u4, r_u1..r_u4]           (OUTPUT_NAMES; m, (rad/s)^2)
Inputs and outputs are z-scored with statistics stored in the model (`Normalizer`), so
`GruModel.predict` works in physical units. Everything is float32 (the rest of the package runs
in float64; the conversion happens at the model's boundary).

The hidden state goes in and comes out: a tree node keeps `h_F` of its edge and the next edge
starts from it (paper Alg. 2), so predicting two edges one after the other equals predicting the
joined sequence in one call.

The time loop only carries the recurrent half of the GRU: the input projection W_ih x + b of all
steps is one matrix product before the scan, and the head runs on all hidden states after it.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from sensiplan.atomic import atomic_open, to_jsonable

INPUT_NAMES: tuple[str, ...] = ("vx", "vy", "vz", "yaw_rate", "ax", "ay", "az")
INPUT_UNITS: tuple[str, ...] = ("m/s", "m/s", "m/s", "rad/s", "m/s^2", "m/s^2", "m/s^2")
OUTPUT_NAMES: tuple[str, ...] = (
    "r_x", "r_y", "r_z", "u1", "u2", "u3", "u4", "r_u1", "r_u2", "r_u3", "r_u4",
)
OUTPUT_UNITS: tuple[str, ...] = ("m",) * 3 + ("(rad/s)^2",) * 8
INPUT_DIM = len(INPUT_NAMES)
YAW_FRAME_NAMES: tuple[str, ...] = (
    "v_fwd", "v_left", "v_up", "a_fwd", "a_left", "a_up", "j_fwd", "j_left", "j_up",
    "s_fwd", "s_left", "s_up", "yaw_rate", "yaw_acc",
)
YAW_FRAME_UNITS: tuple[str, ...] = (
    ("m/s",) * 3 + ("m/s^2",) * 3 + ("m/s^3",) * 3 + ("m/s^4",) * 3 + ("rad/s", "rad/s^2"))
#: name -> (input names, units). "world" is the original set (cards without a "features" field);
#: "yaw_frame_va" is "yaw_frame" without jerk, snap and yaw acceleration, and "world_js" is
#: "world" with the world-frame jerk, snap and yaw acceleration (the two ablations).
FEATURE_SETS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "world": (INPUT_NAMES, INPUT_UNITS),
    "yaw_frame": (YAW_FRAME_NAMES, YAW_FRAME_UNITS),
    "yaw_frame_va": (YAW_FRAME_NAMES[:6] + ("yaw_rate",),
                     YAW_FRAME_UNITS[:6] + ("rad/s",)),
    "world_js": (INPUT_NAMES + ("jx", "jy", "jz", "sx", "sy", "sz", "yaw_acc"),
                 INPUT_UNITS + ("m/s^3",) * 3 + ("m/s^4",) * 3 + ("rad/s^2",)),
}
LEGACY_FEATURE_SET = "world"
OUTPUT_DIM = len(OUTPUT_NAMES)
# Column groups of the output vector.
R_Q = slice(0, 3)
U = slice(3, 7)
R_U = slice(7, 11)
DTYPE = jnp.float32


def default_head_widths(hidden_size: int) -> tuple[int, ...]:
    """The head's hidden widths for a GRU of `hidden_size` (the authors: 512 -> 256-128)."""
    return (max(hidden_size // 2, 32), max(hidden_size // 4, 16))


class Normalizer(eqx.Module):
    """z-score statistics: x_z = (x - mean) / std for inputs and outputs (float32 arrays)."""

    input_mean: jax.Array
    input_std: jax.Array
    output_mean: jax.Array
    output_std: jax.Array

    @staticmethod
    def identity(input_dim: int = INPUT_DIM) -> Normalizer:
        return Normalizer(
            jnp.zeros(input_dim, DTYPE), jnp.ones(input_dim, DTYPE),
            jnp.zeros(OUTPUT_DIM, DTYPE), jnp.ones(OUTPUT_DIM, DTYPE),
        )

    @staticmethod
    def from_stats(input_mean, input_std, output_mean, output_std) -> Normalizer:
        """Build from arrays of length input_dim / 11; a zero std (constant column) becomes 1."""
        def std(v):
            v = np.asarray(v, dtype=np.float64)
            return jnp.asarray(np.where(v > 1e-12, v, 1.0), DTYPE)

        return Normalizer(
            jnp.asarray(input_mean, DTYPE), std(input_std),
            jnp.asarray(output_mean, DTYPE), std(output_std),
        )

    def to_dict(self) -> dict[str, list[float]]:
        return {k: [float(v) for v in np.asarray(getattr(self, k))]
                for k in ("input_mean", "input_std", "output_mean", "output_std")}


class GruModel(eqx.Module):
    """One GRU layer of `hidden_size` units reading `input_dim` features per step and an MLP
    head (tanh) to the 11 outputs."""

    cell: eqx.nn.GRUCell
    head: tuple[eqx.nn.Linear, ...]
    normalizer: Normalizer
    hidden_size: int = eqx.field(static=True)
    head_widths: tuple[int, ...] = eqx.field(static=True)
    input_dim: int = eqx.field(static=True)

    def __init__(
        self,
        hidden_size: int,
        head_widths: Sequence[int] | None = None,
        *,
        key: jax.Array,
        normalizer: Normalizer | None = None,
        input_dim: int = INPUT_DIM,
    ) -> None:
        if int(hidden_size) < 1:
            raise ValueError(f"hidden_size must be >= 1, got {hidden_size}")
        self.hidden_size = int(hidden_size)
        self.input_dim = int(input_dim)
        widths = tuple(int(w) for w in (head_widths if head_widths is not None
                                        else default_head_widths(self.hidden_size)))
        self.head_widths = widths
        keys = jax.random.split(key, len(widths) + 2)
        self.cell = eqx.nn.GRUCell(self.input_dim, self.hidden_size, dtype=DTYPE, key=keys[0])
        sizes = (self.hidden_size, *widths, OUTPUT_DIM)
        self.head = tuple(
            eqx.nn.Linear(a, b, dtype=DTYPE, key=k)
            for a, b, k in zip(sizes[:-1], sizes[1:], keys[1:], strict=False)
        )
        self.normalizer = (normalizer if normalizer is not None
                           else Normalizer.identity(self.input_dim))

    # ------------------------------------------------------------------ core (z-space)
    def initial_hidden(self, batch: int | None = None) -> jax.Array:
        """The root's hidden state h_0 = 0, shape (H,) or (batch, H)."""
        shape = (self.hidden_size,) if batch is None else (batch, self.hidden_size)
        return jnp.zeros(shape, DTYPE)

    def _head(self, h: jax.Array) -> jax.Array:
        for i, layer in enumerate(self.head):
            h = h @ layer.weight.T + layer.bias
            if i < len(self.head) - 1:
                h = jnp.tanh(h)
        return h

    def forward_z(
        self, x_z: jax.Array, h0: jax.Array, mask: jax.Array | None = None
    ) -> tuple[jax.Array, jax.Array]:
        """Normalised inputs (B, T, input_dim), hidden (B, H), optional mask (B, T) of real steps ->
        (normalised outputs (B, T, 11), final hidden (B, H)). Masked steps keep the hidden state,
        so h_F of a padded sequence is the hidden state after its last real step."""
        cell = self.cell
        x_z = x_z.astype(DTYPE)
        h0 = h0.astype(DTYPE)
        batch, steps = x_z.shape[0], x_z.shape[1]
        if mask is None:
            mask = jnp.ones((batch, steps), bool)
        hidden = self.hidden_size
        igates = jnp.einsum("bti,gi->tbg", x_z, cell.weight_ih) + cell.bias  # (T, B, 3H)
        w_hh_t = cell.weight_hh.T  # (H, 3H)

        def step(h, inputs):
            ig, m = inputs
            hg = h @ w_hh_t
            reset = jax.nn.sigmoid(ig[:, :hidden] + hg[:, :hidden])
            upd = jax.nn.sigmoid(ig[:, hidden:2 * hidden] + hg[:, hidden:2 * hidden])
            new = jnp.tanh(ig[:, 2 * hidden:] + reset * (hg[:, 2 * hidden:] + cell.bias_n))
            h_next = new + upd * (h - new)
            h_next = jnp.where(m[:, None], h_next, h)
            return h_next, h_next

        h_final, hs = jax.lax.scan(step, h0, (igates, mask.T))
        y_z = self._head(jnp.swapaxes(hs, 0, 1))  # (B, T, 11)
        return y_z, h_final

    # ------------------------------------------------------------------ physical units
    def predict(
        self, x: jax.Array, h0: jax.Array | None = None, mask: jax.Array | None = None
    ) -> tuple[jax.Array, jax.Array]:
        """Physical inputs (T, input_dim) or (B, T, input_dim) (the card's feature set) and
        hidden (H,)/(B, H) -> (outputs (T, 11)/(B, T, 11) [m, (rad/s)^2], final hidden).
        Radii are clipped at 0.

        Called outside a trace it runs as one compiled program per shape (``predict_jit``'s
        way; run eagerly, every operation of the scan would compile on its own: 1-2.5 s per
        new shape against 0.1 s) with the same results; inside jit, grad or vmap it is traced
        into the caller's program."""
        x, h0, mask = (a if a is None or isinstance(a, (np.ndarray, jax.Array)) else jnp.asarray(a)
                       for a in (x, h0, mask))  # arrays go to the program as they are
        if any(isinstance(leaf, jax.core.Tracer)
               for leaf in jax.tree_util.tree_leaves((self, x, h0, mask))):
            return self._predict(x, h0, mask)
        return _predict_compiled(self, x, h0, mask)

    def _predict(
        self, x: jax.Array, h0: jax.Array | None = None, mask: jax.Array | None = None
    ) -> tuple[jax.Array, jax.Array]:
        single = x.ndim == 2
        x = jnp.asarray(x, DTYPE)
        if single:
            x = x[None]
            h0 = None if h0 is None else jnp.asarray(h0)[None]
            mask = None if mask is None else jnp.asarray(mask)[None]
        if h0 is None:
            h0 = self.initial_hidden(x.shape[0])
        norm = self.normalizer
        x_z = (x - norm.input_mean) / norm.input_std
        y_z, h_final = self.forward_z(x_z, h0, mask)
        y = y_z * norm.output_std + norm.output_mean
        y = y.at[..., R_Q].set(jnp.maximum(y[..., R_Q], 0.0))
        y = y.at[..., R_U].set(jnp.maximum(y[..., R_U], 0.0))
        if single:
            return y[0], h_final[0]
        return y, h_final


#: GruModel.predict as one compiled program per (model structure, shapes); None is static.
_predict_compiled = eqx.filter_jit(GruModel._predict)


@eqx.filter_jit
def predict_jit(
    model: GruModel, x: jax.Array, h0: jax.Array, mask: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Jitted batched `GruModel.predict`: x (B, T, input_dim), h0 (B, H), mask (B, T)."""
    return model.predict(x, h0, mask)


def _check_feature_set(feature_set: str) -> None:
    if feature_set not in FEATURE_SETS:
        raise ModelError(f"feature set must be one of {sorted(FEATURE_SETS)}, got {feature_set!r}")


def feature_names(feature_set: str = LEGACY_FEATURE_SET) -> tuple[str, ...]:
    _check_feature_set(feature_set)
    return FEATURE_SETS[feature_set][0]


def feature_dim(feature_set: str = LEGACY_FEATURE_SET) -> int:
    return len(feature_names(feature_set))


def features_from_reference(ref, feature_set: str = LEGACY_FEATURE_SET, xp=np):
    """Network inputs from packed reference samples (..., REF_DIM) (layout of
    dynamics/system.py) -> (..., feature_dim(feature_set)) float32.

    "world": [vx, vy, vz, yaw_rate, ax, ay, az] (jerk and snap are not inputs).
    "yaw_frame": [R^T v, R^T a, R^T j, R^T s, yaw_rate, yaw_acc] with R = R_z(yaw) the rotation
    about z by the desired yaw, so the first axis points along the heading.
    "yaw_frame_va": [R^T v, R^T a, yaw_rate].
    "world_js": "world" followed by [jx, jy, jz, sx, sy, sz, yaw_acc] (world frame).
    `xp` is numpy (default) or jax.numpy (inside jitted code); both give the same numbers."""
    from sensiplan.dynamics.system import (
        REF_ACCELERATION,
        REF_JERK,
        REF_SNAP,
        REF_VELOCITY,
        REF_YAW,
        REF_YAW_ACC,
        REF_YAW_RATE,
    )

    _check_feature_set(feature_set)
    ref = xp.asarray(ref)
    if feature_set in ("world", "world_js"):
        parts = [ref[..., REF_VELOCITY], ref[..., REF_YAW_RATE:REF_YAW_RATE + 1],
                 ref[..., REF_ACCELERATION]]
        if feature_set == "world_js":
            parts += [ref[..., REF_JERK], ref[..., REF_SNAP], ref[..., REF_YAW_ACC:REF_YAW_ACC + 1]]
    else:
        yaw = ref[..., REF_YAW:REF_YAW + 1]
        c, s = xp.cos(yaw), xp.sin(yaw)

        def to_yaw_frame(w):  # R_z(yaw)^T w
            return xp.concatenate([c * w[..., 0:1] + s * w[..., 1:2],
                                   -s * w[..., 0:1] + c * w[..., 1:2], w[..., 2:3]], axis=-1)

        if feature_set == "yaw_frame_va":
            parts = [to_yaw_frame(ref[..., REF_VELOCITY]), to_yaw_frame(ref[..., REF_ACCELERATION]),
                     ref[..., REF_YAW_RATE:REF_YAW_RATE + 1]]
        else:
            parts = [to_yaw_frame(ref[..., sl])
                     for sl in (REF_VELOCITY, REF_ACCELERATION, REF_JERK, REF_SNAP)]
            parts += [ref[..., REF_YAW_RATE:REF_YAW_RATE + 1],
                      ref[..., REF_YAW_ACC:REF_YAW_ACC + 1]]
    return xp.concatenate(parts, axis=-1).astype(xp.float32)


def card_feature_set(card: dict) -> str:
    """The feature set a model card declares; a card without the field (made before feature
    sets existed) was trained on the "world" features. ModelError for an unknown name or a
    feature set whose size differs from the architecture's input_dim."""
    features = card.get("features")
    name = LEGACY_FEATURE_SET if features is None else features.get("set")
    if name not in FEATURE_SETS:
        raise ModelError(f"model card: field 'features.set' is {name!r}; known feature sets: "
                         f"{sorted(FEATURE_SETS)}")
    dim = card.get("architecture", {}).get("input_dim")  # absent before the first save
    if dim is not None and int(dim) != feature_dim(name):
        raise ModelError(f"model card: field 'architecture.input_dim' is {dim} but feature set "
                         f"{name!r} has {feature_dim(name)} inputs")
    return name


def count_parameters(model: GruModel) -> int:
    """Number of trainable scalars (GRU + head, not the normalisation statistics)."""
    leaves = jax.tree_util.tree_leaves(eqx.filter((model.cell, model.head), eqx.is_array))
    return int(sum(leaf.size for leaf in leaves))


# ---------------------------------------------------------------------- saving and loading
WEIGHTS_FILE = "weights.eqx"
CARD_FILE = "card.json"


class ModelError(ValueError):
    """A model directory that cannot be used (missing file, bad card, mismatching card)."""


def save_model(directory, model: GruModel, card: dict,
               feature_set: str | None = None) -> None:
    """Write `weights.eqx` (equinox leaf serialisation) and `card.json` atomically into
    `directory`. The card must already hold everything but the architecture, the inputs and
    outputs, which are added. `feature_set` (None: the one the card declares, or "world" for a
    card without it) is recorded as card["features"]; it must match the model's input size."""
    import json
    from pathlib import Path

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    card = dict(card)
    if feature_set is None:
        feature_set = card_feature_set(card) if "features" in card else LEGACY_FEATURE_SET
    names = feature_names(feature_set)
    if len(names) != model.input_dim:
        raise ModelError(f"feature set {feature_set!r} has {len(names)} inputs but the model "
                         f"reads {model.input_dim}")
    card["features"] = {
        "set": feature_set,
        "names": list(names),
        "description": {
            "world": "world-frame desired velocity, yaw rate and acceleration",
            "yaw_frame": "desired velocity, acceleration, jerk and snap rotated into the yaw "
                         "frame (R_z(yaw)^T w: forward, left, up), yaw rate and yaw acceleration",
            "yaw_frame_va": "desired velocity and acceleration rotated into the yaw frame "
                            "(R_z(yaw)^T w: forward, left, up) and yaw rate",
            "world_js": "world-frame desired velocity, yaw rate, acceleration, jerk, snap and "
                        "yaw acceleration",
        }[feature_set],
        "computed_by": "sensiplan.learning.gru.features_from_reference",
    }
    card["architecture"] = {
        "type": "gru",
        "hidden_size": model.hidden_size,
        "head_widths": list(model.head_widths),
        "head_activation": "tanh",
        "input_dim": model.input_dim,
        "output_dim": OUTPUT_DIM,
        "dtype": "float32",
        "parameters": count_parameters(model),
    }
    card["inputs"] = [{"name": n, "unit": u}
                      for n, u in zip(names, FEATURE_SETS[feature_set][1], strict=True)]
    card["outputs"] = [{"name": n, "unit": u}
                       for n, u in zip(OUTPUT_NAMES, OUTPUT_UNITS, strict=True)]
    card["normalization"] = model.normalizer.to_dict()
    with atomic_open(directory / WEIGHTS_FILE) as f:
        eqx.tree_serialise_leaves(f, model)
    with atomic_open(directory / CARD_FILE, "w") as f:
        # paths and numpy values (a card updated with a run's options) as JSON values
        f.write(json.dumps(to_jsonable(card), indent=2, sort_keys=False, allow_nan=False) + "\n")


def read_card(directory) -> dict:
    """The model card of `directory` as a dict; ModelError naming the file when unreadable."""
    import json
    from pathlib import Path

    path = Path(directory) / CARD_FILE
    if not path.is_file():
        raise ModelError(f"{path}: model card not found (is {directory} a model directory?)")
    try:
        card = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: not valid JSON ({exc})") from exc
    for key in ("architecture", "normalization", "delta_p", "gains", "sample_time_s"):
        if key not in card:
            raise ModelError(f"{path}: field '{key}' missing")
    return card


def load_model(directory) -> tuple[GruModel, dict]:
    """Load (model, card) from a directory written by `save_model`; the input size follows the
    card's feature set (`card_feature_set`: "world" for a card without the field)."""
    from pathlib import Path

    directory = Path(directory)
    card = read_card(directory)
    arch = card["architecture"]
    try:
        hidden = int(arch["hidden_size"])
        widths = tuple(int(w) for w in arch["head_widths"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{directory / CARD_FILE}: field 'architecture' invalid ({exc})") from exc
    feature_set = card_feature_set(card)
    # Shapes only (no eager random initialisation, which would compile a dozen small programs):
    # the weights come from the file.
    skeleton = eqx.filter_eval_shape(
        lambda: GruModel(hidden, widths, key=jax.random.PRNGKey(0),
                         input_dim=feature_dim(feature_set)))  # fmt: skip
    path = directory / WEIGHTS_FILE
    if not path.is_file():
        raise ModelError(f"{path}: weights file not found")
    try:
        with open(path, "rb") as f:
            model = eqx.tree_deserialise_leaves(f, skeleton)
    except Exception as exc:  # equinox raises plain errors on shape mismatch / truncation
        raise ModelError(f"{path}: cannot read weights for hidden_size={hidden} ({exc})") from exc
    return model, card


def check_card(
    card: dict,
    *,
    delta_p=None,
    gains=None,
    sample_time_s: float | None = None,
    source: str = "model card",
    rtol: float = 1e-9,
    system_name: str | None = None,
    steering: str | None = None,
    bounds: dict | None = None,
) -> None:
    """Refuse a model trained for another delta_p, gains, sample time, closed-loop system
    (``system_name``: e.g. the Lee controller's feed-forward mode changes the name) or steering
    method (``steering``; a card whose dataset predates the field was made with "ruckig"), or
    steering bounds beyond those of its training references (``bounds``: {"v_max": (4,), ...};
    a review's 8 m/s, 6 m/s^2 scene had 96.7 % of its position radii under-estimated with the
    offset): ModelError naming the field and both values. Arguments left as None are not
    checked."""
    if system_name is not None and card.get("system") != system_name:
        raise ModelError(
            f"{source}: field 'system' is {card.get('system')!r} but the planner uses "
            f"{system_name!r}; the GRU is only valid for the closed loop it was trained on"
        )
    if steering is not None:
        config = card.get("dataset", {}).get("manifest", {}).get("config", {})
        trained = config.get("steering", "ruckig")
        if trained != steering:
            raise ModelError(
                f"{source}: field 'dataset.manifest.config.steering' is {trained!r} but the "
                f"planner uses {steering!r}; the GRU is only valid for the references it was "
                "trained on"
            )
    trained_bounds = card.get("dataset", {}).get("manifest", {}).get("config", {}).get("bounds")
    if bounds is not None and trained_bounds is not None:
        for name, value in bounds.items():
            if name not in trained_bounds:
                continue
            limit = np.asarray(trained_bounds[name], dtype=float)
            want = np.asarray(value, dtype=float)
            if limit.shape == want.shape and np.any(want > limit * (1.0 + 1e-9)):
                raise ModelError(
                    f"{source}: field 'dataset.manifest.config.bounds.{name}' is "
                    f"{limit.tolist()} but the scene's steering bounds are {want.tolist()}; the "
                    "GRU is only valid for motions within the bounds it was trained on"
                )
    checks = (("delta_p", delta_p), ("gains", gains), ("sample_time_s", sample_time_s))
    for field_name, expected in checks:
        if expected is None:
            continue
        stored = np.atleast_1d(np.asarray(card.get(field_name), dtype=float))
        want = np.atleast_1d(np.asarray(expected, dtype=float))
        if stored.shape != want.shape or not np.allclose(stored, want, rtol=rtol, atol=0.0):
            raise ModelError(
                f"{source}: field '{field_name}' is {stored.tolist()} but the scene/system uses "
                f"{want.tolist()}; the GRU is only valid for the values it was trained with"
            )
