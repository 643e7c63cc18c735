"""plan.html: a self-contained interactive 3-D view of a plan (plotly, its JavaScript embedded).

What it draws (one legend entry each, click to hide): the workspace box, every obstacle (boxes,
spheres, cylinders and meshes as translucent triangle surfaces, from ``plots.primitives``),
rings and waypoints, start and goal, the planned desired path, the nominal closed loop, the
position tube as axis-aligned boxes along the nominal closed loop (half extents = the tube
radii r_x, r_y, r_z times the factor of ``plots.plan.tube_magnification``, stated in the legend
and the title; the same rule as plan.png), the Monte Carlo runs coloured by outcome (green: no
collision, red: collision, with a cross at the first collision; grey when the outcome is not
known) and, for time playback (play button and time slider), the robot's body box at the nominal
closed loop's pose, the desired position and every run's position at that time.

The page needs no network: plotly.js (MIT) is written into it (about 4.8 MB; the README gives
the sizes measured against viser). After drawing, the plot's div carries
``data-sensiplan-traces`` (the number of traces drawn), ``data-sensiplan-frames`` (playback
frames) and ``data-sensiplan-webgl`` (the width of the 3-D scene's WebGL drawing buffer, or
"none"), which the browser test reads.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sensiplan.atomic import atomic_open
from sensiplan.plots.primitives import (
    BOX_SIGNS,
    BOX_TRIANGLES,
    boxes_mesh,
    quaternion_rotation,
    scene_primitives,
)

PLOT_DIV_ID = "sensiplan-plan"
#: At most this many playback frames (samples are taken evenly along the trajectory).
MAX_FRAMES = 200
#: Coordinates are written rounded to 0.1 um (smaller pages; far below any drawn detail).
DECIMALS = 7

_OBSTACLE_COLOR = "rgb(140,140,150)"
_SUCCESS_COLOR = "rgb(44,160,44)"
_COLLISION_COLOR = "rgb(214,39,40)"
_UNKNOWN_COLOR = "rgb(127,127,127)"
_TUBE_COLOR = "rgb(31,119,180)"


@dataclass(frozen=True)
class PlanView:
    """What plan.html shows. Arrays in world coordinates [m], times [s].

    t_s (T,) sample times and desired_position (T, 3): the planned desired trajectory (None for
    a plan without a solution: scene, start and goal only). nominal_states (T, 13) the nominal
    closed loop (x, y, z, v, quaternion w x y z, body rates) and position_radii (T, 3) its tube.
    runs_position (N, T', 3) Monte Carlo runs (T' samples at the same step from t = 0) with
    runs_success (N,) bool (None: outcome not known) and runs_first_collision (N,) sample
    index or None.
    """

    scene: Any
    t_s: np.ndarray | None = None
    desired_position: np.ndarray | None = None
    nominal_states: np.ndarray | None = None
    position_radii: np.ndarray | None = None
    runs_position: np.ndarray | None = None
    runs_success: Sequence[bool] | None = None
    runs_first_collision: Sequence[int | None] | None = None
    title: str = ""


def _lines(segments: Sequence[np.ndarray]) -> tuple[list, list, list]:
    """x, y, z lists of polylines separated by None (one trace for many lines)."""
    xs: list = []
    ys: list = []
    zs: list = []
    for points in segments:
        points = np.round(np.asarray(points, float), DECIMALS)
        xs += [*points[:, 0].tolist(), None]
        ys += [*points[:, 1].tolist(), None]
        zs += [*points[:, 2].tolist(), None]
    return xs, ys, zs


def _scatter3d(**properties: Any) -> dict[str, Any]:
    """A plotly scatter3d trace as a plain dict (plotly's validating classes cost about 2.5 s
    for a plan's 600 playback traces; the tests validate the figure with them instead)."""
    return dict(type="scatter3d", **properties)


def _mesh3d(**properties: Any) -> dict[str, Any]:
    """A plotly mesh3d trace as a plain dict (see ``_scatter3d``)."""
    return dict(type="mesh3d", **properties)


def _mesh_trace(vertices: np.ndarray, triangles: np.ndarray, **kwargs: Any) -> dict[str, Any]:
    vertices = np.round(np.asarray(vertices, float), DECIMALS)
    triangles = np.asarray(triangles)
    return _mesh3d(
        x=vertices[:, 0], y=vertices[:, 1], z=vertices[:, 2],
        i=triangles[:, 0], j=triangles[:, 1], k=triangles[:, 2],
        flatshading=True, showlegend=True, **kwargs,
    )  # fmt: skip


def _robot_box(scene: Any, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Corners (8, 3) of the robot's collision box at a pose."""
    robot = scene.robot
    local = np.asarray(robot.center, float) + BOX_SIGNS * np.asarray(robot.half_extents, float)
    return np.asarray(position, float) + local @ np.asarray(rotation, float).T


def frame_indices(num_samples: int, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Sample indices of the playback frames: every sample, or ``max_frames`` evenly spread
    ones (first and last included)."""
    if num_samples <= max_frames:
        return np.arange(num_samples)
    return np.unique(np.round(np.linspace(0, num_samples - 1, max_frames)).astype(int))


def plan_figure(view: PlanView) -> dict[str, Any]:
    """The plotly figure of a plan view as a dict (``data``, ``layout``, ``frames``: traces,
    playback frames, slider; see module doc). ``plotly.graph_objects.Figure(fig)`` validates
    it."""
    from sensiplan.plots.plan import tube_magnification

    scene = view.scene
    prims = scene_primitives(scene)
    traces: list[Any] = []
    xs, ys, zs = _lines(list(prims.workspace_edges))
    traces.append(_scatter3d(x=xs, y=ys, z=zs, mode="lines", name="workspace",
                               line=dict(color="rgb(190,190,190)", width=2), hoverinfo="skip"))
    for index, mesh in enumerate(prims.obstacles):
        traces.append(_mesh_trace(
            mesh.vertices, mesh.triangles, name=f"{mesh.kind}: {mesh.name}",
            color=_OBSTACLE_COLOR, opacity=0.35, legendgroup="obstacles",
            **({"legendgrouptitle": dict(text="obstacles")} if index == 0 else {}),
            hovertemplate=f"{mesh.kind} {mesh.name}<extra></extra>",
        ))  # fmt: skip
    for index, ring in enumerate(prims.rings):
        traces.append(_scatter3d(
            x=ring[:, 0], y=ring[:, 1], z=ring[:, 2], mode="lines", name=f"ring {index}",
            line=dict(color="rgb(255,127,14)", width=6), legendgroup="rings",
        ))  # fmt: skip
    if len(prims.waypoints):
        labels = [
            f"waypoint {i}{' (accuracy)' if a else ''}"
            for i, a in enumerate(prims.waypoint_accuracy)
        ]
        traces.append(_scatter3d(
            x=prims.waypoints[:, 0], y=prims.waypoints[:, 1], z=prims.waypoints[:, 2],
            mode="markers", name="waypoints", text=labels, hoverinfo="text",
            marker=dict(size=5, symbol="diamond", color=[
                "rgb(148,103,189)" if a else "rgb(188,189,34)" for a in prims.waypoint_accuracy
            ]),
        ))  # fmt: skip
    for label, point, color in (("start", prims.start, "rgb(0,0,0)"),
                                ("goal", prims.goal, "rgb(255,187,0)")):
        traces.append(_scatter3d(
            x=[point[0]], y=[point[1]], z=[point[2]], mode="markers", name=label,
            marker=dict(size=6, color=color, symbol="circle" if label == "start" else "diamond"),
        ))  # fmt: skip

    title = view.title
    animated: list[Any] = []  # (trace index, function of the sample index -> trace update)
    t_s = None if view.t_s is None else np.asarray(view.t_s, float)
    if view.desired_position is not None and t_s is not None:
        desired = np.asarray(view.desired_position, float)
        traces.append(_scatter3d(
            x=np.round(desired[:, 0], DECIMALS), y=np.round(desired[:, 1], DECIMALS),
            z=np.round(desired[:, 2], DECIMALS), mode="lines", name="planned desired path",
            line=dict(color="black", width=5), customdata=np.round(t_s, 4),
            hovertemplate="t = %{customdata} s<br>(%{x}, %{y}, %{z}) m<extra>desired</extra>",
        ))  # fmt: skip
    nominal = None if view.nominal_states is None else np.asarray(view.nominal_states, float)
    if nominal is not None:
        traces.append(_scatter3d(
            x=np.round(nominal[:, 0], DECIMALS), y=np.round(nominal[:, 1], DECIMALS),
            z=np.round(nominal[:, 2], DECIMALS), mode="lines", name="nominal closed loop",
            line=dict(color=_TUBE_COLOR, width=3),
        ))  # fmt: skip
        if view.position_radii is not None:
            radii = np.asarray(view.position_radii, float)[:, 0:3]
            lo, hi = np.asarray(scene.workspace_min, float), np.asarray(scene.workspace_max, float)
            factor = tube_magnification(radii, float(np.max(hi - lo)))
            vertices, triangles = boxes_mesh(nominal[:, 0:3], factor * radii)
            scale = "to scale" if factor == 1.0 else f"radii x{factor:g}"
            largest_mm = 1e3 * float(np.max(radii)) if radii.size else 0.0
            traces.append(_mesh_trace(
                vertices, triangles, name=f"position tube boxes ({scale})",
                color=_TUBE_COLOR, opacity=0.18, hoverinfo="skip",
            ))  # fmt: skip
            note = (f"tube drawn {scale} (largest true radius {largest_mm:.3g} mm)")
            title = f"{title}<br><sub>{note}</sub>" if title else note

    runs = None if view.runs_position is None else np.asarray(view.runs_position, float)
    success = None if view.runs_success is None else [bool(s) for s in view.runs_success]
    if runs is not None and len(runs):
        groups = (
            [("Monte Carlo runs", _UNKNOWN_COLOR, list(range(len(runs))))]
            if success is None
            else [
                ("MC runs, no collision", _SUCCESS_COLOR, [i for i, s in enumerate(success) if s]),
                ("MC runs, collision", _COLLISION_COLOR,
                 [i for i, s in enumerate(success) if not s]),
            ]
        )  # fmt: skip
        for label, color, members in groups:
            if not members:
                continue
            xs, ys, zs = _lines([runs[i] for i in members])
            traces.append(_scatter3d(x=xs, y=ys, z=zs, mode="lines", name=f"{label} "
                                       f"({len(members)})", line=dict(color=color, width=2),
                                       opacity=0.6, hoverinfo="skip"))  # fmt: skip
        firsts = [
            runs[i, f] for i, f in enumerate(view.runs_first_collision or ())
            if f is not None and 0 <= f < runs.shape[1]
        ]  # fmt: skip
        if firsts:
            points = np.asarray(firsts)
            traces.append(_scatter3d(
                x=points[:, 0], y=points[:, 1], z=points[:, 2], mode="markers",
                name="first collision", marker=dict(size=4, symbol="x", color=_COLLISION_COLOR),
            ))  # fmt: skip

    # Playback: the robot box at the nominal pose (else the desired position, level), the
    # desired position and the runs' positions at the frame's time.
    frames: list[Any] = []
    if t_s is not None and view.desired_position is not None:
        desired = np.asarray(view.desired_position, float)
        indices = frame_indices(len(t_s))
        run_colors = (
            [_UNKNOWN_COLOR] * (0 if runs is None else len(runs)) if success is None
            else [_SUCCESS_COLOR if s else _COLLISION_COLOR for s in success]
        )  # fmt: skip

        def robot_corners(k: int) -> np.ndarray:
            if nominal is not None:
                return _robot_box(scene, nominal[k, 0:3], quaternion_rotation(nominal[k, 6:10]))
            return _robot_box(scene, desired[k], np.eye(3))

        def robot_trace(k: int) -> Any:
            corners = np.round(robot_corners(k), DECIMALS)
            return _mesh3d(x=corners[:, 0], y=corners[:, 1], z=corners[:, 2],
                             i=BOX_TRIANGLES[:, 0], j=BOX_TRIANGLES[:, 1], k=BOX_TRIANGLES[:, 2],
                             color="rgb(23,190,207)", opacity=0.8, flatshading=True,
                             name="robot box (nominal pose)", showlegend=True)  # fmt: skip

        def marker_trace(k: int) -> Any:
            return _scatter3d(x=[desired[k, 0]], y=[desired[k, 1]], z=[desired[k, 2]],
                                mode="markers", name="desired position at t",
                                marker=dict(size=5, color="black"))  # fmt: skip

        def runs_trace(k: int) -> Any:
            at = np.round(runs[:, min(k, runs.shape[1] - 1)], DECIMALS)
            return _scatter3d(x=at[:, 0], y=at[:, 1], z=at[:, 2], mode="markers",
                                name="MC runs at t", marker=dict(size=3, color=run_colors))

        makers = [robot_trace, marker_trace] + ([runs_trace] if runs is not None and len(runs)
                                                else [])  # fmt: skip
        first = len(traces)
        traces += [make(int(indices[0])) for make in makers]
        animated = list(range(first, first + len(makers)))
        for k in indices:
            frames.append(dict(name=f"{t_s[k]:.2f}", traces=animated,
                               data=[make(int(k)) for make in makers]))  # fmt: skip

    lo, hi = np.asarray(scene.workspace_min, float), np.asarray(scene.workspace_max, float)
    span = hi - lo
    layout: dict[str, Any] = dict(
        title=dict(text=title or f"scene {scene.name}", x=0.01, font=dict(size=14)),
        scene=dict(
            xaxis=dict(title=dict(text="x [m]"), range=[lo[0], hi[0]]),
            yaxis=dict(title=dict(text="y [m]"), range=[lo[1], hi[1]]),
            zaxis=dict(title=dict(text="z [m]"), range=[lo[2], hi[2]]),
            aspectmode="manual",
            aspectratio=dict(x=1.0, y=span[1] / span[0], z=span[2] / span[0]),
            camera=dict(eye=dict(x=-0.9, y=-1.9, z=0.9)),  # from the -y side, x to the right
        ),
        legend=dict(groupclick="toggleitem", itemsizing="constant"),
        margin=dict(l=0, r=0, t=60, b=0),
        uirevision="keep",
    )
    if frames:
        step_ms = 1e3 * float(np.median(np.diff(t_s[frame_indices(len(t_s))]))) if len(
            t_s) > 1 else 50.0  # fmt: skip
        play = dict(frame=dict(duration=step_ms, redraw=True), transition=dict(duration=0),
                    fromcurrent=True, mode="immediate")
        pause = dict(frame=dict(duration=0, redraw=False), mode="immediate")
        layout.update(
            updatemenus=[dict(
                type="buttons", direction="left", x=0.0, y=0.0, xanchor="left", yanchor="top",
                buttons=[dict(label="play", method="animate", args=[None, play]),
                         dict(label="pause", method="animate", args=[[None], pause])],
            )],
            sliders=[dict(
                active=0, x=0.12, y=0.0, len=0.86, yanchor="top",
                currentvalue=dict(prefix="t = ", suffix=" s"),
                steps=[dict(label=frame["name"], method="animate",
                            args=[[frame["name"]], dict(mode="immediate",
                                                     frame=dict(duration=0, redraw=True),
                                                     transition=dict(duration=0))])
                       for frame in frames],
            )],
        )  # fmt: skip
    return dict(data=traces, layout=layout, frames=frames)


def plan_html(view: PlanView) -> str:
    """The page's HTML text (plotly.js embedded; no network needed)."""
    fig = plan_figure(view)
    marker = (
        "var gd = document.getElementById('{plot_id}');"
        "gd.setAttribute('data-sensiplan-traces', String(gd.data.length));"
        "gd.setAttribute('data-sensiplan-frames', String((gd._transitionData &&"
        " gd._transitionData._frames || []).length));"
        "var canvas = gd.querySelector('canvas');"
        "var gl = canvas && (canvas.getContext('webgl') || canvas.getContext('webgl2'));"
        "gd.setAttribute('data-sensiplan-webgl', gl ? String(gl.drawingBufferWidth) : 'none');"
    )
    import plotly.io

    # the template a validated Figure would have taken (plotly's default look)
    fig["layout"].setdefault(
        "template", plotly.io.templates[plotly.io.templates.default].to_plotly_json()
    )
    return plotly.io.to_html(
        fig, validate=False, include_plotlyjs=True, full_html=True, div_id=PLOT_DIV_ID,
        auto_play=False,
        post_script=marker, config=dict(displaylogo=False, responsive=True),
        default_width="100%", default_height="92vh",
    )  # fmt: skip


def write_plan_html(path: str | os.PathLike[str], view: PlanView) -> Path:
    """Write plan.html atomically; returns the path."""
    path = Path(path)
    text = plan_html(view)
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return path
