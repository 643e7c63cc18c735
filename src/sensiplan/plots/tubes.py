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

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from sensiplan.trajectory_io import TubesLike  # noqa: E402

_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")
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
    ax_u = fig.add_subplot(grid[0, 1])
    ax_top = fig.add_subplot(grid[1, 0])
    ax_3d = fig.add_subplot(grid[1, 1], projection="3d")

    # 1. Position radii.
    for i, name in enumerate("xyz"):
        ax_r.plot(t, 1e3 * r_pos[:, i], color=_AXIS_COLORS[i], label=f"$r_{name}$")
    ax_r.plot(t, 1e3 * r_norm, color="black", lw=1.0, ls="--", label="$|r|$")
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

    # 2. Inputs with tubes and bounds.
    for i in range(u.shape[1]):
        color = _INPUT_COLORS[i % len(_INPUT_COLORS)]
        ax_u.fill_between(t, u[:, i] - r_u[:, i], u[:, i] + r_u[:, i], color=color, alpha=0.25,
                          lw=0)
        ax_u.plot(t, u[:, i], color=color, lw=1.2, label=f"$u_{i + 1} \\pm r_{{u{i + 1}}}$")
    lo = float(np.min(u - r_u))
    hi = float(np.max(u + r_u))
    pad = 0.15 * max(hi - lo, 1.0)
    view_lo, view_hi = lo - pad, hi + pad
    outside = np.zeros(len(t), dtype=bool)
    for bound, name in ((input_min, "min"), (input_max, "max")):
        if bound is None:
            continue
        bound = np.asarray(bound, dtype=float)
        level = float(bound.max() if name == "min" else bound.min())
        if name == "min":
            outside |= np.any(u - r_u < bound, axis=1)
        else:
            outside |= np.any(u + r_u > bound, axis=1)
        # Draw a bound only when it lies near the inputs; the text below always gives both.
        if lo - 0.5 * (hi - lo + 1.0) <= level <= hi + 0.5 * (hi - lo + 1.0):
            ax_u.axhline(level, color="crimson", ls="--", lw=1.0, label=f"$u_{{{name}}}$")
            view_lo, view_hi = min(view_lo, level - pad), max(view_hi, level + pad)
    if outside.any():
        ax_u.plot(t[outside], np.max(u + r_u, axis=1)[outside], "x", color="crimson",
                  label="tube outside bounds")
    ax_u.set_ylim(view_lo, view_hi)
    if input_min is not None and input_max is not None:
        verdict = (f"tube OUTSIDE at {int(outside.sum())} samples" if outside.any()
                   else "tube inside")
        ax_u.text(0.99, 0.02,
                  f"admissible [{np.min(input_min):g}, {np.max(input_max):g}]: {verdict}",
                  transform=ax_u.transAxes, ha="right", va="bottom", fontsize=8,
                  color="crimson")
    ax_u.set(xlabel="time [s]", ylabel="squared rotor speed [(rad/s)$^2$]",
             title="Inputs with their tubes")
    ax_u.grid(alpha=0.3)
    ax_u.legend(loc="upper right", fontsize=8, ncol=2)

    # 3. Top view with the magnified x-y tube.
    factor = tube_magnification(position, r_pos)
    stride = max(1, len(t) // 60)
    for j in range(0, len(t), stride):
        ax_top.add_patch(Ellipse((position[j, 0], position[j, 1]),
                                 2 * factor * r_pos[j, 0], 2 * factor * r_pos[j, 1],
                                 facecolor="tab:orange", edgecolor="none", alpha=0.35))
    ax_top.fill([], [], color="tab:orange", alpha=0.35,
                label=f"x-y tube (radii x{factor:g})")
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
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path

