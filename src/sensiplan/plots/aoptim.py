"""A-Optim figure: accepted cost over iterations and the accuracy radii before and after."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sensiplan.atomic import save_figure_atomic  # noqa: E402


def plot_aoptim(
    path: str | Path,
    tubes_before,
    waypoints_before: np.ndarray,
    tubes_after,
    waypoints_after: np.ndarray,
    history: list[tuple[int, float]],
    title: str = "A-Optim",
) -> Path:
    """Three panels: cost (eq. 5) of each accepted candidate; the position tube radius
    |r_xyz| [mm] along the trajectory before and after, with the accuracy waypoints marked;
    the orientation (quaternion) radius along both."""
    path = Path(path)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    its = [i for i, c in history if np.isfinite(c)]
    costs = [c for _, c in history if np.isfinite(c)]
    if its:
        axes[0].step(its, costs, where="post", color="tab:green")
        axes[0].plot(its, costs, "o", color="tab:green", ms=3)
    axes[0].set_xlabel("iteration")
    axes[0].set_ylabel("cost w1 E[L] + w2 V[L]")
    axes[0].set_title("accepted candidates")
    for ax, rows, label, scale in (
        (axes[1], slice(0, 3), "position radius |r_xyz| [mm]", 1000.0),
        (axes[2], slice(6, 10), "orientation radius |r_rho| [-]", 1.0),
    ):
        for tubes, marks, colour, name in (
            (tubes_before, waypoints_before, "tab:red", "before"),
            (tubes_after, waypoints_after, "tab:green", "after"),
        ):
            radius = scale * np.linalg.norm(np.asarray(tubes.r_q)[:, rows], axis=1)
            t = np.asarray(tubes.t_s)
            ax.plot(t, radius, color=colour, label=name)
            marks = np.asarray(marks, dtype=int)
            ax.plot(t[marks], radius[marks], "v", color=colour, ms=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(label)
        ax.legend(title="triangles: accuracy waypoints", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)
    return path
