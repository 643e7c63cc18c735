"""The tube figure: how far the uncertain robot may stray from its nominal closed loop.

Four panels:
  1. position radii r_x, r_y, r_z over time [mm] (and their norm);
  2. the four rotor inputs u_i over time with their tubes u_i +- r_u_i and the admissible
     bounds [(rad/s)^2];
  3. top view (x-y) of the nominal path with the x-y tube drawn around it;
  4. a 3-D view of the nominal path coloured by the position-radius norm.
Tube radii are millimetres on a path of metres, so in the path views the tube is drawn
magnified by a stated factor (the legend says by how much) so that its shape is visible.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from sensiplan.atomic import save_figure_atomic  # noqa: E402
from sensiplan.trajectory_io import TubesLike  # noqa: E402

_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")
_AXIS_STYLES = ("-", "--", "-.")
_INPUT_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:purple")


def _nice_factor(value: float) -> float:
    """The largest of 1, 2, 5 x 10^k not above value (at least 1)."""
    if not np.isfinite(value) or value <= 1.0:
        return 1.0
    exponent = np.floor(np.log10(value))
    for mantissa in (5.0, 2.0, 1.0):
        if mantissa * 10**exponent <= value:
            return float(mantissa * 10**exponent)
    return float(10**exponent)


def tube_magnification(position: np.ndarray, radii: np.ndarray, fraction: float = 0.04) -> float:
    """Factor that makes the largest position radius about ``fraction`` of the path extent."""
    extent = float(np.max(np.ptp(position, axis=0))) if len(position) > 1 else 0.0
    largest = float(np.max(radii)) if radii.size else 0.0
    if extent <= 0.0 or largest <= 0.0:
        return 1.0
    return _nice_factor(fraction * extent / largest)


def _plot_inputs(fig: plt.Figure, cell: Any, t: np.ndarray, u: np.ndarray, r_u: np.ndarray,
                 input_min: np.ndarray | None, input_max: np.ndarray | None) -> None:
    """One strip per input: u_i, its tube u_i +- r_u_i, and a bound when it is near."""
    nu = u.shape[1]
    strips = cell.subgridspec(nu, 1, hspace=0.0)
    lo = float(np.min(u - r_u))
    hi = float(np.max(u + r_u))
    pad = 0.1 * max(hi - lo, 1.0)
    view_lo, view_hi = lo - pad, hi + pad
    levels: list[tuple[str, np.ndarray]] = []
    outside = np.zeros(len(t), dtype=bool)
    if input_min is not None:
        input_min = np.broadcast_to(np.asarray(input_min, dtype=float), (nu,))
        outside |= np.any(u - r_u < input_min, axis=1)
        levels.append(("min", input_min))
    if input_max is not None:
        input_max = np.broadcast_to(np.asarray(input_max, dtype=float), (nu,))
        outside |= np.any(u + r_u > input_max, axis=1)
        levels.append(("max", input_max))
    near = 0.5 * (hi - lo + 1.0)
    for _, level in levels:  # widen the view to bounds that lie near the inputs
        for value in level:
            if lo - near <= value <= hi + near:
                view_lo, view_hi = min(view_lo, value - pad), max(view_hi, value + pad)
    first = None
    for i in range(nu):
        ax = fig.add_subplot(strips[i, 0], sharex=first, sharey=first)
        first = first or ax
        color = _INPUT_COLORS[i % len(_INPUT_COLORS)]
        ax.fill_between(t, u[:, i] - r_u[:, i], u[:, i] + r_u[:, i], color=color, alpha=0.3,
                        lw=0, label="tube")
        ax.plot(t, u[:, i], color=color, lw=1.2, label="nominal")
        for name, level in levels:
            if view_lo <= level[i] <= view_hi:
                ax.axhline(level[i], color="crimson", ls="--", lw=1.0, label=f"u_{name}")
        low_i = input_min[i] if input_min is not None else -np.inf
        high_i = input_max[i] if input_max is not None else np.inf
        bad = (u[:, i] - r_u[:, i] < low_i) | (u[:, i] + r_u[:, i] > high_i)
        if bad.any():
            ax.plot(t[bad], u[bad, i], "x", color="crimson", ms=4, label="outside bounds")
        ax.set_ylim(view_lo, view_hi)
        ax.set_ylabel(f"$u_{i + 1}$", rotation=0, labelpad=12)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.text(0.99, 0.92, f"max $r_{{u{i + 1}}}$ = {r_u[:, i].max():.0f}",
                transform=ax.transAxes, ha="right", va="top", fontsize=7)
        if i < nu - 1:
            ax.tick_params(labelbottom=False)
        if i == 0:
            title = "Inputs [(rad/s)$^2$] with their tubes $u \\pm r_u$"
            if input_min is not None and input_max is not None:
                verdict = (f"OUTSIDE at {int(outside.sum())} samples" if outside.any()
                           else "inside")
                title += (f"; admissible [{np.min(input_min):g}, {np.max(input_max):g}]: "
                          f"{verdict}")
            ax.set_title(title, fontsize=10)
            ax.legend(loc="upper left", fontsize=7, ncol=3)
        if i == nu - 1:
            ax.set_xlabel("time [s]")


def plot_tubes(
    tubes: TubesLike,
    path: str | os.PathLike[str],
    *,
    input_min: np.ndarray | None = None,
    input_max: np.ndarray | None = None,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Draw the tube figure of ``tubes`` (t_s, q, u, r_q, r_u; position = q[:, :3]) to ``path``.

    input_min / input_max (nu,) are the admissible inputs drawn as dashed lines [(rad/s)^2].
    Returns the path written (PNG, PDF or SVG by its suffix).
    """
    t = np.asarray(tubes.t_s, dtype=float)
    position = np.asarray(tubes.q, dtype=float)[:, :3]
    r_pos = np.asarray(tubes.r_q, dtype=float)[:, :3]
    u = np.asarray(tubes.u, dtype=float)
    r_u = np.asarray(tubes.r_u, dtype=float)
    r_norm = np.linalg.norm(r_pos, axis=1)

    fig = plt.figure(figsize=(13, 9), layout="constrained")
    grid = fig.add_gridspec(2, 2)
    ax_r = fig.add_subplot(grid[0, 0])
    ax_top = fig.add_subplot(grid[1, 0])
    ax_3d = fig.add_subplot(grid[1, 1], projection="3d")

    # 1. Position radii.
    for i, name in enumerate("xyz"):
        ax_r.plot(t, 1e3 * r_pos[:, i], color=_AXIS_COLORS[i], ls=_AXIS_STYLES[i],
                  lw=2.0 - 0.4 * i, label=f"$r_{name}$")
    ax_r.plot(t, 1e3 * r_norm, color="black", lw=1.0, ls=":", label="$|r|$")
    k = int(np.argmax(r_norm))
    align = "right" if t[k] > t[0] + 0.75 * (t[-1] - t[0]) else "center"
    ax_r.annotate(f"max |r| = {1e3 * r_norm[k]:.2f} mm at {t[k]:.2f} s",
                  (t[k], 1e3 * r_norm[k]), xytext=(0, 8), textcoords="offset points",
                  ha=align, fontsize=8)
    ax_r.set(xlabel="time [s]", ylabel="position tube radius [mm]",
             title="Position tube radii")
    ax_r.set_ylim(bottom=0.0, top=max(1e3 * r_norm.max() * 1.15, 1e-6))
    ax_r.grid(alpha=0.3)
    ax_r.legend(loc="upper left", fontsize=8)

    # 2. Inputs with tubes and bounds: one strip per input, shared scale.
    _plot_inputs(fig, grid[0, 1], t, u, r_u, input_min, input_max)

    # 3. Top view with the magnified x-y tube.
    factor = tube_magnification(position, r_pos)
    stride = max(1, len(t) // 60)
    for j in range(0, len(t), stride):
        ax_top.add_patch(Ellipse((position[j, 0], position[j, 1]),
                                 2 * factor * r_pos[j, 0], 2 * factor * r_pos[j, 1],
                                 facecolor="tab:orange", edgecolor="none", alpha=0.35))
    ax_top.fill([], [], color="tab:orange", alpha=0.35,
                label="x-y tube (to scale)" if factor == 1.0 else f"x-y tube (radii x{factor:g})")
    ax_top.plot(position[:, 0], position[:, 1], color="black", lw=1.2, label="nominal path")
    ax_top.plot(*position[0, :2], "o", color="tab:green", label="start")
    ax_top.plot(*position[-1, :2], "s", color="tab:red", label="end")
    ax_top.set(xlabel="x [m]", ylabel="y [m]", title="Top view")
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.grid(alpha=0.3)
    ax_top.legend(loc="best", fontsize=8)

    # 4. 3-D path coloured by the tube radius.
    points = ax_3d.scatter(position[:, 0], position[:, 1], position[:, 2], c=1e3 * r_norm,
                           cmap="viridis", s=6)
    for a, b, value in zip(position[:-1], position[1:], r_norm[:-1], strict=True):
        color = points.cmap(points.norm(1e3 * value))
        ax_3d.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], color=color, lw=2)
    fig.colorbar(points, ax=ax_3d, shrink=0.7, label="|r| position [mm]")
    ax_3d.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="Nominal path, 3-D")
    centre = 0.5 * (position.max(axis=0) + position.min(axis=0))
    half = 0.5 * max(float(np.max(np.ptp(position, axis=0))), 0.1)
    ax_3d.set_xlim(centre[0] - half, centre[0] + half)
    ax_3d.set_ylim(centre[1] - half, centre[1] + half)
    ax_3d.set_zlim(centre[2] - half, centre[2] + half)

    fig.suptitle(title or "Closed-loop sensitivity tubes")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure_atomic(fig, path, dpi=dpi)
    plt.close(fig)
    return path

