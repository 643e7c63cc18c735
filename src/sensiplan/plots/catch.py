"""Ring-catching figure: share of runs catching every ring against the ring's inner radius."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sensiplan.atomic import save_figure_atomic  # noqa: E402

#: The paper's flights (Sect. VI-C): both rings caught in 3 of 10 without A-Optim (RRT*), 9 of
#: 10 with it, at 2 cm inner radius.
PAPER_POINTS = (("paper, RRT* (3/10)", 0.3), ("paper, A-Optim (9/10)", 0.9))


def plot_catch_vs_radius(
    path: str | Path,
    curves: dict[str, dict[str, list[dict[str, Any]]]],
    inner_radius_m: float | None = None,
    title: str = "ring catching",
    paper_points: bool = False,
) -> Path:
    """One line per arm and phase (curves[arm][phase] = [{radius_m, both, both_ci95}]): the
    both-ring catch rate [%] against the inner radius [cm], with its 95 % Wilson band; the
    scene's radius is marked, and with paper_points (the paper's own rings scene) the paper's
    two rates at it. Arms other than ra-samp are dashed
    (their line may lie on ra-samp's before-line when both planners found the same legs)."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for arm, phases in curves.items():
        for phase, points in phases.items():
            if not points:
                continue
            r = [100 * p["radius_m"] for p in points]
            rate = [100 * p["both"] for p in points]
            lo = [100 * p["both_ci95"][0] for p in points]
            hi = [100 * p["both_ci95"][1] for p in points]
            style = (
                {"ls": "--", "marker": "s", "mfc": "none"} if arm != "ra-samp" else {"marker": "o"}
            )
            (line,) = ax.plot(r, rate, label=f"{arm}, {phase}", **style)
            ax.fill_between(r, lo, hi, color=line.get_color(), alpha=0.15)
    if inner_radius_m is not None:
        ax.axvline(100 * inner_radius_m, color="grey", lw=0.8, ls=":")
        for (label, rate), marker in zip(PAPER_POINTS if paper_points else (), ("x", "*"),
                                         strict=False):  # fmt: skip
            ax.plot([100 * inner_radius_m], [100 * rate], marker, ms=10, color="k", label=label)
    ax.set_xlabel("ring inner radius [cm]")
    ax.set_ylabel("runs catching every ring [%]")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)
    return path
