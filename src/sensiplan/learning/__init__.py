"""Learned uncertainty tubes (paper Sect. III-B, IV-B, V-B, VI-A).

- `dataset`: random obstacle-free trajectories simulated with exact sensitivity, in resumable
  shards (`generate_dataset`, `load_dataset`).
- `gru`: the equinox GRU + MLP head (`GruModel`), its card and (de)serialisation.
- `train`: optax training with early stopping and checkpoints (`train_model`).
- `evaluate`: Table I, coverage and the safety offset.
- `estimator`: the `gru` tube estimator for the planners (`GruEstimator`) and
  `predict_tubes` for one trajectory.
"""

from sensiplan.learning.gru import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    GruModel,
    ModelError,
    check_card,
    load_model,
    save_model,
)

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "GruModel",
    "ModelError",
    "check_card",
    "load_model",
    "save_model",
]
