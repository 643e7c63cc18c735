"""plan.html (issue 10 item 1): scene-to-primitives geometry, the plotly figure, and the page in a
real headless browser (Debian's chromium, installed by .ci/run)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.plots.primitives import (
    BOX_EDGES,
    box_mesh,
    boxes_mesh,
    cylinder_mesh,
    mesh_volume,
    quaternion_rotation,
    ring_polyline,
    scene_primitives,
    sphere_mesh,
)


def _rotation(yaw: float, pitch: float = 0.0) -> np.ndarray:
    cz, sz, cy, sy = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    return rz @ ry


def _edge_use(triangles: np.ndarray) -> Counter:
    """How many triangles use each undirected edge (2 everywhere for a closed surface)."""
    count: Counter = Counter()
    for a, b, c in np.asarray(triangles):
        for u, v in ((a, b), (b, c), (c, a)):
            count[(min(u, v), max(u, v))] += 1
    return count


def _directed_edges_unique(triangles: np.ndarray) -> bool:
    """Consistent winding: no directed edge is used twice."""
    edges = [(u, v) for a, b, c in np.asarray(triangles) for u, v in ((a, b), (b, c), (c, a))]
    return len(edges) == len(set(edges))


def test_box_gives_8_corners_and_12_outward_triangles_at_its_place() -> None:
    center, half = np.array([0.5, -1.0, 2.0]), np.array([0.1, 0.2, 0.3])
    rotation = _rotation(0.7, 0.3)
    vertices, triangles = box_mesh(center, rotation, half)
    assert vertices.shape == (8, 3) and triangles.shape == (12, 3)
    # every corner is centre + R (+-hx, +-hy, +-hz): in the body frame exactly the 8 sign patterns
    local = (vertices - center) @ rotation
    assert_close(np.abs(local), np.tile(half, (8, 1)), atol=1e-12, what="body-frame corners")
    assert len({tuple(np.sign(p)) for p in local}) == 8
    assert set(_edge_use(triangles).values()) == {2} and _directed_edges_unique(triangles)
    # each triangle's normal points away from the centre (outward winding)
    tri = vertices[triangles]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", normals, tri.mean(axis=1) - center) > 0)
    assert_close(mesh_volume(vertices, triangles), 8 * np.prod(half), rtol=1e-12, what="volume")
    # the 12 box edges have the three side lengths, 4 each
    lengths = np.linalg.norm(vertices[BOX_EDGES[:, 0]] - vertices[BOX_EDGES[:, 1]], axis=1)
    assert_close(np.sort(lengths), np.repeat(np.sort(2 * half), 4), rtol=1e-12)


def test_sphere_and_cylinder_surfaces_are_closed_outward_and_in_place() -> None:
    center = np.array([1.0, 2.0, 0.5])
    vertices, triangles = sphere_mesh(center, 0.4, rings=10, segments=20)
    assert_close(np.linalg.norm(vertices - center, axis=1), np.full(len(vertices), 0.4), rtol=1e-12)
    assert set(_edge_use(triangles).values()) == {2} and _directed_edges_unique(triangles)
    volume = mesh_volume(vertices, triangles)
    assert 0.9 * 4 / 3 * np.pi * 0.4**3 < volume < 4 / 3 * np.pi * 0.4**3  # inscribed polyhedron

    rotation = _rotation(0.4, 1.1)
    sides, radius, half_length = 16, 0.25, 0.6
    vertices, triangles = cylinder_mesh(center, rotation, radius, half_length, sides=sides)
    assert vertices.shape == (2 * sides + 2, 3) and triangles.shape == (4 * sides, 3)
    assert set(_edge_use(triangles).values()) == {2} and _directed_edges_unique(triangles)
    axis = rotation[:, 2]
    along = (vertices - center) @ axis
    rims = vertices[: 2 * sides] - center
    radial = rims - np.outer(rims @ axis, axis)
    assert_close(np.linalg.norm(radial, axis=1), np.full(2 * sides, radius), rtol=1e-12)
    assert_close(np.sort(np.unique(np.round(along, 12))), [-half_length, half_length], rtol=1e-12)
    prism = 0.5 * sides * np.sin(2 * np.pi / sides) * radius**2 * 2 * half_length
    assert_close(mesh_volume(vertices, triangles), prism, rtol=1e-12, what="prism volume")


def test_boxes_mesh_ring_polyline_and_quaternions() -> None:
    centers = np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 3.0]])
    half = np.array([[0.01, 0.02, 0.03], [0.1, 0.1, 0.2]])
    vertices, triangles = boxes_mesh(centers, half)
    assert vertices.shape == (16, 3) and triangles.shape == (24, 3)
    for i in range(2):
        box = vertices[8 * i: 8 * i + 8]
        assert_close(box.min(0), centers[i] - half[i], rtol=1e-12)
        assert_close(box.max(0), centers[i] + half[i], rtol=1e-12)
        assert triangles[12 * i: 12 * i + 12].min() == 8 * i
        assert triangles[12 * i: 12 * i + 12].max() == 8 * i + 7
    ring = ring_polyline([1.0, 0.0, 2.0], [0.0, 3.0, 0.0], 0.05, points=40)
    assert ring.shape == (41, 3) and np.array_equal(ring[0], ring[-1])
    assert_close(np.linalg.norm(ring - [1.0, 0.0, 2.0], axis=1), np.full(41, 0.05), rtol=1e-12)
    assert_close(ring[:, 1], np.zeros(41), atol=1e-15, what="circle in the plane normal to y")
    half_turn = np.pi / 4  # a 90 deg yaw: w = cos 45 deg, z = sin 45 deg
    rotation = quaternion_rotation([np.cos(half_turn), 0.0, 0.0, np.sin(half_turn)])
    assert_close(rotation, _rotation(np.pi / 2), atol=1e-12, what="quaternion of 90 deg yaw")


SCENE = """
name = "all-kinds"
[workspace]
min = [-3, -3, 0]
max = [3, 3, 3]
[start]
position = [-2.5, 0, 1]
[goal]
position = [2.5, 0, 1]
[[obstacles]]
kind = "box"
name = "tilted box"
center = [0, 2, 1]
half_extents = [0.1, 0.2, 0.3]
yaw_pitch_roll_deg = [30, 0, 0]
[[obstacles]]
kind = "sphere"
center = [0, -2, 1]
radius = 0.3
[[obstacles]]
kind = "cylinder"
center = [1, 1, 1]
axis = [1, 0, 0]
radius = 0.2
length = 1.0
[[obstacles]]
kind = "mesh"
path = "cube.obj"
position = [1.5, -1.5, 1.0]
[[rings]]
center = [0.0, 0.0, 1.3]
yaw_deg = 0.0
inner_radius = 0.1
[[waypoints]]
position = [-1.0, 0.0, 1.3]
accuracy = true
[[waypoints]]
position = [1.0, 0.0, 1.0]
"""


@pytest.fixture
def all_kinds_scene(tmp_path: Path):
    import trimesh

    from sensiplan.scenes import load_scene

    trimesh.creation.box(extents=(0.4, 0.4, 0.4)).export(tmp_path / "cube.obj")
    (tmp_path / "kinds.toml").write_text(SCENE)
    return load_scene(tmp_path / "kinds.toml")


def test_scene_primitives_of_every_obstacle_kind(all_kinds_scene) -> None:
    scene = all_kinds_scene
    prims = scene_primitives(scene)
    assert [m.kind for m in prims.obstacles] == ["box", "sphere", "cylinder", "mesh"]
    assert prims.obstacles[0].name == "tilted box"
    box, sphere, cylinder, mesh = prims.obstacles
    assert box.vertices.shape == (8, 3) and box.triangles.shape == (12, 3)
    assert_close(box.vertices.mean(0), [0.0, 2.0, 1.0], atol=1e-12, what="box centre")
    assert_close(mesh_volume(box.vertices, box.triangles), 8 * 0.1 * 0.2 * 0.3, rtol=1e-12)
    assert_close(np.linalg.norm(sphere.vertices - [0.0, -2.0, 1.0], axis=1),
                 np.full(len(sphere.vertices), 0.3), rtol=1e-12)  # fmt: skip
    assert_close(cylinder.vertices[:, 0].min(), 0.5) and assert_close(
        cylinder.vertices[:, 0].max(), 1.5)  # axis along x, length 1
    assert np.array_equal(mesh.vertices, scene.obstacles[3].vertices)
    assert np.array_equal(mesh.triangles, scene.obstacles[3].faces)
    assert_close(abs(mesh_volume(mesh.vertices, mesh.triangles)), 0.4**3, rtol=1e-9)
    assert prims.workspace_edges.shape == (12, 2, 3)
    assert_close(prims.start, [-2.5, 0.0, 1.0]) and assert_close(prims.goal, [2.5, 0.0, 1.0])
    assert prims.waypoints.shape == (2, 3) and prims.waypoint_accuracy.tolist() == [True, False]
    (ring,) = prims.rings
    assert_close(np.linalg.norm(ring - [0.0, 0.0, 1.3], axis=1), np.full(len(ring), 0.1),
                 rtol=1e-12)  # fmt: skip
    assert_close((ring - [0.0, 0.0, 1.3]) @ scene.rings[0].axis, np.zeros(len(ring)), atol=1e-15)


def _view(scene, runs: int = 4, samples: int = 30, with_tubes: bool = True):
    from sensiplan.plots.html import PlanView

    t = np.arange(samples) * 0.05
    s = t / t[-1]
    desired = np.stack([-2.5 + 5.0 * s, 0.3 * np.sin(np.pi * s), 1.0 + 0.2 * s], axis=1)
    nominal = np.zeros((samples, 13))
    nominal[:, 0:3] = desired + 1e-3
    nominal[:, 6] = 1.0
    radii = np.tile([0.01, 0.02, 0.005], (samples, 1))
    rng = np.random.default_rng(3)
    runs_position = desired[None] + rng.normal(0.0, 0.02, (runs, samples, 3))
    success = [i != 1 for i in range(runs)]
    first = [None if ok else 12 for ok in success]
    return PlanView(scene, t, desired, nominal if with_tubes else None,
                    radii if with_tubes else None, runs_position, success, first, title="test")


def test_plan_figure_traces_frames_and_offline_page(all_kinds_scene, tmp_path: Path) -> None:
    import plotly.graph_objects as go

    from sensiplan.plots.html import plan_figure, plan_html, write_plan_html

    view = _view(all_kinds_scene)
    fig = go.Figure(plan_figure(view))  # plotly's classes validate every property
    names = [trace.name for trace in fig.data]
    # workspace, 4 obstacles, 1 ring, waypoints, start, goal, desired, nominal, tube, runs ok,
    # runs with collision, first collision, then robot box, desired marker, runs at t
    assert len(names) == 18, names
    assert names[1:5] == ["box: tilted box", "sphere: obstacles[1]", "cylinder: obstacles[2]",
                         "mesh: obstacles[3]"]
    tube = next(trace for trace in fig.data if str(trace.name).startswith("position tube"))
    factor = float(re.search(r"radii x([0-9.]+)", tube.name).group(1))
    assert_close(np.max(tube.x) - np.min(tube.x), 5.0 + 2e-2 * factor, rtol=1e-6,
                 what="tube boxes span the path plus the magnified x radius")  # fmt: skip
    assert "MC runs, collision (1)" in names and "MC runs, no collision (3)" in names
    assert len(fig.frames) == 30 and all(len(f.data) == 3 for f in fig.frames)
    assert_close(fig.frames[29].data[1].x, [view.desired_position[29, 0]], rtol=1e-9)
    text = plan_html(view)
    assert text == plan_html(view), "the page is deterministic"
    assert not re.search(r"<script[^>]+src=", text), "no script is fetched"
    assert not re.search(r"<link[^>]+href=[\"']https?:", text), "no style sheet is fetched"
    assert 3e6 < len(text.encode()) < 8e6  # plotly.js (about 4.8 MB) is embedded
    path = write_plan_html(tmp_path / "plan.html", view)
    assert path.read_text(encoding="utf-8") == text
    # without tubes (a trajectory alone) the robot box follows the desired positions
    fig = go.Figure(plan_figure(_view(all_kinds_scene, runs=0, with_tubes=False)))
    assert len(fig.data) == 12 and len(fig.frames[0].data) == 2


def test_frame_indices_are_capped_and_keep_both_ends() -> None:
    from sensiplan.plots.html import frame_indices

    assert frame_indices(5).tolist() == [0, 1, 2, 3, 4]
    picked = frame_indices(1001, max_frames=200)
    assert len(picked) == 200 and picked[0] == 0 and picked[-1] == 1000


def chromium_binary() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


def run_chromium(page: Path, *args: str) -> subprocess.CompletedProcess:
    """Headless chromium on a local page, with every host name unresolvable (offline)."""
    command = [
        chromium_binary(), "--headless", "--no-sandbox", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--host-resolver-rules=MAP * ~NOTFOUND",
        "--virtual-time-budget=20000", "--window-size=1200,900", *args, page.as_uri(),
    ]  # fmt: skip
    env = {**os.environ, "HOME": str(page.parent)}  # chromium's profile in the test folder
    return subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)


@pytest.fixture
def chromium() -> str:
    binary = chromium_binary()
    if binary is None:
        if os.environ.get("CI"):
            pytest.fail("no chromium binary in CI: .ci/run installs Debian's chromium package")
        pytest.skip("no chromium binary (apt-get install chromium; .ci/run installs it)")
    return binary


def test_plan_html_draws_in_headless_chromium(chromium, all_kinds_scene, tmp_path: Path) -> None:
    from sensiplan.plots.html import PLOT_DIV_ID, plan_figure, write_plan_html

    view = _view(all_kinds_scene)
    page = write_plan_html(tmp_path / "plan.html", view)
    shot = tmp_path / "shot.png"
    # one launch gives both the DOM after the scripts ran and the pixels
    dom = run_chromium(page, "--dump-dom", f"--screenshot={shot}")
    assert dom.returncode == 0 and shot.exists(), dom.stderr[-2000:]
    div = re.search(rf'<div[^>]*id="{PLOT_DIV_ID}"[^>]*>', dom.stdout)
    assert div, "the plot div is in the page"
    traces = re.search(r'data-sensiplan-traces="(\d+)"', div.group(0))
    frames = re.search(r'data-sensiplan-frames="(\d+)"', div.group(0))
    assert traces and frames, "plotly finished drawing (its post-plot script ran)"
    assert int(traces.group(1)) == len(plan_figure(view)["data"])
    assert int(frames.group(1)) == len(view.t_s)
    webgl = re.search(r'data-sensiplan-webgl="(\w+)"', div.group(0))
    assert webgl and webgl.group(1).isdigit() and int(webgl.group(1)) > 0, "a WebGL canvas drew"
    # the pixels: the 3-D scene is drawn (obstacle grey, run green and red on white)
    import matplotlib.image

    pixels = (matplotlib.image.imread(shot)[:, :, :3] * 255).round().astype(int)
    inside = pixels[80:650, 150:950]  # the 3-D scene, left of the legend
    greenish = (inside[:, :, 1] > inside[:, :, 0] + 40) & (inside[:, :, 1] > inside[:, :, 2] + 40)
    reddish = (inside[:, :, 0] > inside[:, :, 1] + 60) & (inside[:, :, 0] > inside[:, :, 2] + 60)
    not_white = np.any(inside < 235, axis=2)
    assert not_white.mean() > 0.05, "the scene was drawn"
    assert greenish.sum() > 30 and reddish.sum() > 10, (greenish.sum(), reddish.sum())
