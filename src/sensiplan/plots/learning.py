"""Figures of the learned tubes: training curve, Fig. 3 (predicted vs exact norms along a
trajectory) and Fig. 4 (planner iterations against planning time). Files only (Agg)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from sensiplan.atomic import save_figure_atomic


def _save(fig, path) -> Path:
    """Save atomically (temp file + os.replace) and close."""
    path = save_figure_atomic(fig, path, dpi=120)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_training_curve(history: Sequence[Mapping], path, title: str = "GRU training") -> Path:
    """Training and validation loss (MSE of z-scored outputs, log scale) per epoch."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(epochs, [h["train_loss"] for h in history], label="training")
    ax.semilogy(epochs, [h["val_loss"] for h in history], label="validation")
    if history:
        best = min(history, key=lambda h: h["val_loss"])
        ax.axvline(best["epoch"], color="grey", ls=":", label=f"best epoch {best['epoch']}")
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (z-scored outputs)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def plot_prediction_norms(
    t_s: np.ndarray,
    exact: np.ndarray,
    predicted: np.ndarray,
    path,
    offset: np.ndarray | None = None,
    title: str = "GRU prediction along a test trajectory",
) -> Path:
    """Paper Fig. 3: ||r_q|| [m], ||u|| and ||r_u|| [(rad/s)^2] over time, exact (black) and
    predicted (orange), with the offset-padded radii dashed when `offset` (11,) is given.
    exact/predicted: (T, 11) in the output layout of learning/gru.py."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from sensiplan.learning.evaluate import padded_radii
    from sensiplan.learning.gru import R_Q, R_U, U

    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    rows = (("||r_q|| [m]", R_Q), ("||u|| [(rad/s)^2]", U), ("||r_u|| [(rad/s)^2]", R_U))
    for ax, (label, cols) in zip(axes, rows, strict=True):
        ax.plot(t_s, np.linalg.norm(exact[:, cols], axis=1), color="black", label="exact (eq. 3)")
        ax.plot(t_s, np.linalg.norm(predicted[:, cols], axis=1), color="tab:orange", label="GRU")
        if offset is not None and cols is not U:
            r_q, r_u = padded_radii(predicted, offset)
            padded = r_q if cols is R_Q else r_u
            ax.plot(t_s, np.linalg.norm(padded, axis=1), color="tab:orange", ls="--",
                    label="GRU + safety offset")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_iterations(
    curves: Mapping[str, Mapping[str, Sequence[float]]], path, title: str = ""
) -> Path:
    """Paper Fig. 4: for each planner (one panel) and estimator (one line), the number of
    iterations against planning time. curves[planner][estimator] = (times_s, iterations)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    colors = {"nominal": "tab:blue", "gru": "tab:green", "exact": "tab:red"}
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 4), squeeze=False)
    for ax, (planner, by_est) in zip(axes[0], curves.items(), strict=True):
        for est, (times, iters) in by_est.items():
            ax.plot(times, iters, label=est, color=colors.get(est))
        ax.set_xlabel("planning time [s]")
        ax.set_ylabel("iterations")
        ax.set_title(f"{planner} {title}".strip())
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return _save(fig, path)
