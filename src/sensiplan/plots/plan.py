"""The plan figure (paper Fig. 5): scene, planned path, its tube, Monte Carlo runs.

Three panels: a 3-D view, the top view (x-y) and the side view (x-z). Box obstacles are drawn
as translucent grey boxes (other obstacle kinds as their centres), the planned desired path in
black, the nominal closed loop's position tube as a translucent band, and the Monte Carlo runs in
green (no collision) or red (collision).

Tube magnification: millimetre tubes vanish on metre paths, so the band's radii are drawn
multiplied by the factor of ``tube_magnification``: the largest of 1, 2, 5 x 10^k that draws
the largest radius at most 2 % of the workspace's longest side (1: to scale). The factor
therefore differs between plans; the legend and a line under the title state it, with the
largest true radius.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from sensiplan.atomic import save_figure_atomic  # noqa: E402

_BOX_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def _box_corners(center: np.ndarray, rotation: np.ndarray, half: np.ndarray) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return center + (signs * half) @ np.asarray(rotation).T


def _surface(obstacle: Any, n: int = 24) -> tuple[np.ndarray, list]:
    """(points (P, 3), faces) of a sphere, cylinder or mesh obstacle for drawing [m]."""
    if obstacle.kind == "mesh":
        triangles = np.asarray(obstacle.triangles, float)
        return triangles.reshape(-1, 3), list(triangles[:: max(1, len(triangles) // 2000)])
    angle = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    if obstacle.kind == "sphere":
        polar = np.linspace(0.0, np.pi, n // 2 + 1)
        unit = np.stack(
            [
                np.outer(np.sin(polar), np.cos(angle)),
                np.outer(np.sin(polar), np.sin(angle)),
                np.outer(np.cos(polar), np.ones(n)),
            ],
            axis=-1,
        )
        grid = np.asarray(obstacle.center, float) + obstacle.radius * unit  # (n/2+1, n, 3)
    else:  # cylinder: two rims about its axis
        rim = obstacle.radius * np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], axis=1)
        ends = [rim + [0.0, 0.0, z] for z in (-obstacle.half_length, obstacle.half_length)]
        grid = np.stack(ends) @ np.asarray(obstacle.rotation, float).T + obstacle.center
    faces = [
        [grid[i, j], grid[i, (j + 1) % n], grid[i + 1, (j + 1) % n], grid[i + 1, j]]
        for i in range(grid.shape[0] - 1)
        for j in range(n)
    ]
    return grid.reshape(-1, 3), faces


def _hull_2d(points: np.ndarray) -> np.ndarray:
    """Convex hull (K, 2) of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in np.round(points, 12)})
    if len(pts) < 3:
        return np.asarray(pts)

    def half(seq):
        out: list[tuple[float, float]] = []
        for p in seq:
            while len(out) >= 2 and (
                (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1])
                - (out[-1][1] - out[-2][1]) * (p[0] - out[-2][0])
            ) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]

    return np.asarray(half(pts) + half(pts[::-1]))


def _band(points: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Polygon (2N, 2) of a 2-D path widened by +-radii along its normals."""
    tangent = np.gradient(points, axis=0)
    norm = np.linalg.norm(tangent, axis=1, keepdims=True)
    tangent = np.where(norm > 1e-12, tangent / np.maximum(norm, 1e-12), [1.0, 0.0])
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    width = np.abs(normal[:, :1]) * radii[:, :1] + np.abs(normal[:, 1:]) * radii[:, 1:]
    return np.concatenate([points + normal * width, (points - normal * width)[::-1]])


def tube_magnification(radii: np.ndarray, extent_m: float, fraction: float = 0.02) -> float:
    """The largest factor 1, 2 or 5 x 10^k (at least 1) that draws the largest radius at most
    ``fraction`` of ``extent_m``."""
    largest = float(np.max(radii)) if radii.size else 0.0
    if largest <= 0 or extent_m <= 0:
        return 1.0
    target = fraction * extent_m / largest
    if target <= 1:
        return 1.0
    exponent = np.floor(np.log10(target))
    for mantissa in (5.0, 2.0, 1.0):
        if mantissa * 10**exponent <= target:
            return float(mantissa * 10**exponent)
    return float(10**exponent)


def plot_plan(
    path: str | os.PathLike[str],
    scene: Any,
    desired_position: np.ndarray,
    nominal_position: np.ndarray | None = None,
    position_radii: np.ndarray | None = None,
    runs_position: np.ndarray | None = None,
    runs_success: Sequence[bool] | None = None,
    title: str = "",
    runs_first_collision: Sequence[int | None] | None = None,
) -> Path:
    """Write the plan figure as PNG.

    desired_position (T, 3) [m]; nominal_position (T, 3) [m] and position_radii (T, 3) [m] the
    nominal closed loop and its tube; runs_position (N, T, 3) [m] Monte Carlo runs with
    runs_success (N,) booleans. Returns the written path.
    """
    path = Path(path)
    desired_position = np.asarray(desired_position, float)
    fig = plt.figure(figsize=(17, 5.5))
    grid = fig.add_gridspec(1, 3, width_ratios=(1.15, 1.0, 1.0), wspace=0.42)
    ax3 = fig.add_subplot(grid[0, 0], projection="3d")
    ax_xy = fig.add_subplot(grid[0, 1])
    ax_xz = fig.add_subplot(grid[0, 2])
    lo, hi = np.asarray(scene.workspace_min, float), np.asarray(scene.workspace_max, float)
    for obstacle in scene.obstacles:
        kind = obstacle.kind
        if kind == "box":
            corners = _box_corners(obstacle.center, obstacle.rotation, obstacle.half_extents)
            faces = [[corners[i] for i in face] for face in _BOX_FACES]
        else:
            corners, faces = _surface(obstacle)
        ax3.add_collection3d(
            Poly3DCollection(faces, facecolor="0.6", edgecolor="0.4", alpha=0.15, lw=0.3)
        )
        for ax, (a, b) in ((ax_xy, (0, 1)), (ax_xz, (0, 2))):
            if ax is ax_xy and corners[:, 2].max() <= lo[2] + 0.3:
                continue  # a floor slab would hide the whole top view
            # The view of a convex obstacle is the hull of its projected points (exact for
            # boxes, to the sampling for spheres and cylinders; a mesh's outline hull).
            ax.add_patch(Polygon(_hull_2d(corners[:, [a, b]]), color="0.6", alpha=0.5))

    legend: dict[str, Any] = {}
    if runs_position is not None and runs_success is not None:
        for run, ok in zip(np.asarray(runs_position), runs_success, strict=True):
            color = "tab:green" if ok else "tab:red"
            label = "MC run, no collision" if ok else "MC run, collision"
            (line,) = ax3.plot(run[:, 0], run[:, 1], run[:, 2], color=color, lw=0.6, alpha=0.6)
            ax_xy.plot(run[:, 0], run[:, 1], color=color, lw=0.6, alpha=0.6)
            ax_xz.plot(run[:, 0], run[:, 2], color=color, lw=0.6, alpha=0.6)
            legend[label] = line
        for run, first in zip(np.asarray(runs_position), runs_first_collision or (), strict=False):
            if first is None or first >= len(run):
                continue
            point = run[first]
            marker = ax3.scatter(*point, color="red", marker="x", s=40, zorder=5)
            ax_xy.plot(point[0], point[1], "x", color="red", ms=7)
            ax_xz.plot(point[0], point[2], "x", color="red", ms=7)
            legend["first collision"] = marker
    magnification = 1.0
    note = ""
    if nominal_position is not None and position_radii is not None:
        nominal_position = np.asarray(nominal_position, float)
        radii = np.asarray(position_radii, float)
        magnification = tube_magnification(radii, float(np.max(hi - lo)))
        for ax, (a, b) in ((ax_xy, (0, 1)), (ax_xz, (0, 2))):
            band = _band(nominal_position[:, [a, b]], magnification * radii[:, [a, b]])
            patch = Polygon(band, closed=True, color="tab:blue", alpha=0.3, lw=0)
            ax.add_patch(patch)
        largest_mm = 1e3 * float(np.max(radii)) if radii.size else 0.0
        if magnification == 1.0:
            legend["position tube (to scale)"] = patch
            note = f"Tube drawn to scale (largest radius {largest_mm:.3g} mm)."
        else:
            legend[f"position tube, radii x{magnification:g}"] = patch
            note = (
                f"Tube radii drawn x{magnification:g} (largest true radius {largest_mm:.3g} mm): "
                "the largest factor 1, 2 or 5 x 10^k that draws it at most 2 % of the "
                "workspace's longest side."
            )
    (line,) = ax3.plot(*desired_position.T, color="black", lw=1.8)
    ax_xy.plot(desired_position[:, 0], desired_position[:, 1], color="black", lw=1.8)
    ax_xz.plot(desired_position[:, 0], desired_position[:, 2], color="black", lw=1.8)
    legend["planned desired path"] = line
    for ax in (ax3, ax_xy, ax_xz):
        ends = (desired_position[0], desired_position[-1])
        kwargs = dict(marker="o", color="black", ls="")
        if ax is ax3:
            ax.plot(*np.stack(ends).T, **kwargs)
        else:
            a, b = (0, 1) if ax is ax_xy else (0, 2)
            ax.plot([e[a] for e in ends], [e[b] for e in ends], **kwargs)
    ax3.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]))
    ax3.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
    ax3.zaxis.labelpad = 2  # keep the 3-D z label clear of the top view's y label
    ax3.set_box_aspect(tuple(hi - lo))
    ax_xy.set(
        xlim=(lo[0], hi[0]),
        ylim=(lo[1], hi[1]),
        xlabel="x [m]",
        ylabel="y [m]",
        title="top view",
        aspect="equal",
    )
    ax_xz.set(
        xlim=(lo[0], hi[0]),
        ylim=(lo[2], hi[2]),
        xlabel="x [m]",
        ylabel="z [m]",
        title="side view",
        aspect="equal",
    )
    fig.legend(list(legend.values()), list(legend.keys()), loc="lower center", ncol=4)
    if title:
        fig.suptitle(title)
    if note:
        fig.text(0.5, 0.905, note, ha="center", va="top", fontsize=9)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.16, top=0.86)
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)
    return path
