"""Scene files: built-in scenes against reference.md, and one message per malformed field."""

import copy
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.scenes import Box, Mesh, SceneError, load_scene, scene_from_dict
from sensiplan.scenes.geometry import rotation_z


def _window_dict() -> dict:
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    return tomllib.loads(text)


def _point_in_boxes(points: np.ndarray, boxes: list[Box]) -> np.ndarray:
    inside = np.zeros(len(points), dtype=bool)
    for box in boxes:
        local = (points - box.center) @ box.rotation
        inside |= np.all(np.abs(local) <= box.half_extents, axis=-1)
    return inside


def test_window_scene_matches_reference():
    scene = load_scene("window")
    assert_close(scene.workspace_min, [-3.0, -1.75, 0.0], what="room min")
    assert_close(scene.workspace_max, [3.0, 1.75, 2.5], what="room max")
    assert_close(scene.start.position, [-2.0, -1.0, 1.5])
    assert_close(scene.goal.position, [1.0, 1.0, 1.0])
    assert scene.start.is_rest and scene.goal.is_rest and scene.start.yaw == 0.0
    assert_close(scene.robot.half_extents * 2, [0.5, 0.5, 0.19], what="robot size")
    assert_close(scene.robot.center - scene.robot.half_extents, [-0.25, -0.25, -0.15], atol=1e-12)
    assert_close(scene.robot.center + scene.robot.half_extents, [0.25, 0.25, 0.04], atol=1e-12)
    boxes = [o for o in scene.obstacles if isinstance(o, Box)]
    assert len(boxes) == len(scene.obstacles) == 5
    # Floor slab: the whole room footprint up to z = 0.15.
    floor = [b for b in boxes if b.name == "floor"][0]
    assert_close(floor.center + floor.half_extents, [3.0, 1.75, 0.15], atol=1e-12)
    assert_close(floor.center - floor.half_extents, [-3.0, -1.75, 0.0], atol=1e-12)
    # Wall: on a fine (y, z) grid at the wall's mid-plane x = 0.05 a point is solid exactly
    # when it lies outside the opening y [0.05, 1.15], z [0.65, 1.35]; and nothing solid at
    # x = -0.05 - 1e-6 or x = 0.15 + 1e-6 above the floor.
    wall = [b for b in boxes if b.name != "floor"]
    y, z = np.meshgrid(np.linspace(-1.75, 1.75, 351)[1:-1], np.linspace(0.0, 2.5, 251)[1:-1])
    y, z = y.ravel(), z.ravel()
    eps = 1e-9
    in_opening = (y > 0.05 + eps) & (y < 1.15 - eps) & (z > 0.65 + eps) & (z < 1.35 - eps)
    on_edge = (
        (np.abs(y - 0.05) < eps)
        | (np.abs(y - 1.15) < eps)
        | (np.abs(z - 0.65) < eps)
        | (np.abs(z - 1.35) < eps)
    )
    solid = _point_in_boxes(np.stack([np.full_like(y, 0.05), y, z], -1), wall)
    assert np.array_equal(solid[~on_edge], ~in_opening[~on_edge])
    for x in (-0.05 - 1e-6, 0.15 + 1e-6):
        assert not _point_in_boxes(np.stack([np.full_like(y, x), y, z], -1), wall).any()
    for x in (-0.05 + 1e-6, 0.15 - 1e-6):
        solid = _point_in_boxes(np.stack([np.full_like(y, x), y, z], -1), wall)
        assert np.array_equal(solid[~on_edge], ~in_opening[~on_edge])


def test_rings_scene_matches_reference():
    scene = load_scene("rings")
    assert_close(scene.workspace_min[:2], [-3.2, -2.0])
    assert_close(scene.workspace_max[:2], [3.5, 2.0])
    assert len(scene.obstacles) == 2
    for box in scene.obstacles:
        assert_close(2 * box.half_extents[2], 2.0, what="2 m tall")
        assert_close(box.center[2] - box.half_extents[2], 0.0, atol=1e-12)
    assert_close(scene.rings[0].center, [0.0, -0.8, 1.3])
    assert_close(scene.rings[1].center, [2.6, 0.2, 1.2])
    assert_close(scene.rings[0].axis, [1.0, 0.0, 0.0], atol=1e-12)
    assert_close(scene.rings[1].axis, [0.0, 1.0, 0.0], atol=1e-12)
    assert all(r.inner_radius == 0.02 for r in scene.rings)
    tip = scene.robot.perch_tip
    assert_close(np.linalg.norm(tip[:2]), 0.5, what="perch length")
    assert_close(np.degrees(np.arctan2(tip[1], tip[0])), 45.0)
    assert_close(tip[2], -0.0875)
    # Each accuracy waypoint puts the perch tip on its ring at yaw = ring yaw - 45 deg, moving
    # 0.5 m/s along the ring axis.
    assert len(scene.waypoints) == 2
    for ring, ring_yaw, waypoint in zip(scene.rings, (0.0, 90.0), scene.waypoints, strict=True):
        yaw = waypoint.state[3]
        assert waypoint.accuracy
        assert_close(np.degrees(yaw), ring_yaw - 45.0)
        assert_close(waypoint.position + rotation_z(yaw) @ tip, ring.center, atol=1e-4)
        assert_close(waypoint.state[4:7], 0.5 * ring.axis, atol=1e-12)
    assert scene.events[0].ring_index == 0
    assert scene.events[0].delta_param.shape == (6,)
    # The stated ring mass at the tip: CoM shift dm t / (m + dm), point-mass inertia.
    dm = scene.events[0].delta_param[0]
    assert_close(scene.events[0].delta_param[1:3], dm * tip[:2] / (1.113 + dm), rtol=2e-3)
    assert_close(
        scene.events[0].delta_param[3:],
        dm
        * np.array(
            [tip[1] ** 2 + tip[2] ** 2, tip[0] ** 2 + tip[2] ** 2, tip[0] ** 2 + tip[1] ** 2]
        ),
        rtol=3e-3,
    )


def _set(data: dict, path: tuple, value) -> dict:
    data = copy.deepcopy(data)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


_DELETE = object()

BROKEN = [
    (
        ("obstacles", 2, "half_extents"),
        [1, -2, 0],
        "window.toml: obstacles[2].half_extents: "
        "expected 3 positive finite numbers, got [1, -2, 0]",
    ),
    (("workspace", "min"), [0, 0],
        "window.toml: workspace.min: "
        "expected 3 finite numbers, got [0, 0]"),
    (
        ("workspace", "max"),
        [3.0, 1.75, "high"],
        'window.toml: workspace.max: expected 3 finite numbers, got [3.0, 1.75, "high"]',
    ),
    (("workspace", "max"), [-4.0, 1.75, 2.5], "window.toml: workspace: min must be below max"),
    (
        ("obstacles", 0, "kind"),
        "cone",
        'window.toml: obstacles[0].kind: expected one of "box", "sphere", "cylinder", "mesh", '
        'got "cone"',
    ),
    (
        ("obstacles", 1, "colour"),
        "red",
        'window.toml: obstacles[1].colour: unknown field, got "red"',
    ),
    (
        ("obstacles", 1, "yaw_pitch_roll_deg"),
        [10, 0],
        "window.toml: obstacles[1].yaw_pitch_roll_deg: expected 3 finite numbers, got [10, 0]",
    ),
    (
        ("obstacles", 1, "quaternion"),
        [0, 0, 0, 0],
        "window.toml: obstacles[1].quaternion: "
        "expected 4 finite numbers (not all zero), got [0, 0, 0, 0]",
    ),
    (("start", "position"), _DELETE, "window.toml: start.position: missing required field"),
    (("name",), _DELETE, "window.toml: name: missing required field"),
    (("start", "yaw_deg"), "north",
        'window.toml: start.yaw_deg: '
        'expected a finite number, got "north"'),
    (
        ("bounds", "v_max"),
        [5, 5, 0, 0.5],
        "window.toml: bounds.v_max: expected 4 positive finite numbers, got [5, 5, 0, 0.5]",
    ),
    (
        ("bounds", "s_max"),
        [30, 30, -1, 16],
        "window.toml: bounds.s_max: expected 4 positive finite numbers, got [30, 30, -1, 16]",
    ),
    (
        ("bounds", "s_max"),
        [30, 30, 30],
        "window.toml: bounds.s_max: expected 4 positive finite numbers, got [30, 30, 30]",
    ),
    (
        ("start",),
        {"position": [-2.0, -1.0, 1.5], "velocity": [4.9, 0.0, 0.0], "acceleration": [1.4, 0, 0]},
        "window.toml: start: bringing the acceleration to 0 within the jerk and snap bounds takes"
        " the velocity beyond v_max on x",
    ),
    (
        ("start", "position"),
        [-0.0, -1.0, 1.5],
        "window.toml: start.position: robot at rest collides"
        " with obstacles[1] (wall left of the window), got [-0.0, -1.0, 1.5]",
    ),
    (
        ("goal", "position"),
        [1.0, 1.0, 0.2],
        "window.toml: goal.position: robot at rest collides with"
        " obstacles[0] (floor), got [1.0, 1.0, 0.2]",
    ),
    (
        ("start", "position"),
        [-2.0, -1.6, 1.5],
        "window.toml: start.position: robot box leaves the workspace",
    ),
    (
        ("goal", "position"),
        [1.0, 1.0, 9.0],
        "window.toml: goal.position: robot box leaves the workspace",
    ),
    (
        ("start", "velocity"),
        [0.0, 6.0, 0.0],
        "window.toml: start: velocity beyond the steering bounds"
        " on y (bound [5.0, 5.0, 5.0, 0.5]), got [0.0, 6.0, 0.0, 0.0]",
    ),
    (
        ("goal", "acceleration"),
        [0.0, 0.0, -2.0],
        "window.toml: goal: acceleration beyond the steering"
        " bounds on z (bound [1.5, 1.5, 1.5, 0.25]), got [0.0, 0.0, -2.0, 0.0]",
    ),
    (
        ("overrides",),
        {"delta_p": [0.07, 0.03, -0.03, 0.1, 0.1, 0.1]},
        "window.toml: overrides.delta_p: expected 6 non-negative finite numbers, got "
        "[0.07, 0.03, -0.03, 0.1, 0.1, 0.1]",
    ),
    (
        ("overrides",),
        {"input_min": [0, 0, 0, 0], "input_max": [2e4, 2e4, 0, 2e4]},
        "window.toml: overrides.input_max: must exceed input_min [0.0, 0.0, 0.0, 0.0] on every "
        "rotor, got [20000.0, 20000.0, 0.0, 20000.0]",
    ),
    (("overrides",), {"gains": [1.0] * 11}, "window.toml: overrides.gains: expected 12 positive"),
    (
        ("events",),
        [{"when": "ring:0", "delta_param": [0.01] * 6}],
        'window.toml: events[0].when: the scene has 0 rings, got "ring:0"',
    ),
    (
        ("events",),
        [{"when": -1.0, "delta_param": [0.01] * 6}],
        "window.toml: events[0].when: expected a time in s (a number from 0 to 86400) or "
        '"ring:<index>", got -1.0',
    ),
    (
        ("events",),
        [{"when": 2.0, "delta_param": [0.01] * 5}],
        "window.toml: events[0].delta_param: expected 6 finite numbers, got "
        "[0.01, 0.01, 0.01, 0.01, 0.01]",
    ),
    (
        ("rings",),
        [{"center": [0, 0, 1], "yaw_deg": 0.0, "axis": [1, 0, 0], "inner_radius": 0.02}],
        "window.toml: rings[0]: give exactly one of yaw_deg or axis",
    ),
    (
        ("rings",),
        [{"center": [0, 0, 1], "yaw_deg": 0.0, "inner_radius": 0}],
        "window.toml: rings[0].inner_radius: expected a positive finite number, got 0",
    ),
    (
        ("obstacles", 0),
        {"kind": "sphere", "center": [0, 0, 1], "radius": -0.1},
        "window.toml: obstacles[0].radius: expected a positive finite number, got -0.1",
    ),
    (
        ("obstacles", 0),
        {"kind": "cylinder", "center": [0, 0, 1], "axis": [0, 0, 0], "radius": 0.1, "length": 1.0},
        "window.toml: obstacles[0].axis: expected 3 finite numbers (not all zero), got [0, 0, 0]",
    ),
    (
        ("obstacles", 0),
        {"kind": "cylinder", "center": [0, 0, 1], "radius": 0.1},
        "window.toml: obstacles[0].length: missing required field",
    ),
    (
        ("obstacles", 0),
        {"kind": "mesh", "path": "missing.obj"},
        'window.toml: obstacles[0].path: file not found, got "missing.obj"',
    ),
    (
        ("waypoints",),
        [{"position": [-1.0, 0.0, 1.0], "accuracy": "yes"}],
        'window.toml: waypoints[0].accuracy: Input should be a valid boolean, got "yes"',
    ),
    (
        ("waypoints",),
        [{"position": [0.05, 0.0, 1.0]}],
        "window.toml: waypoints[0].position: robot at"
        " rest collides with obstacles[1] (wall left of the window), got [0.05, 0.0, 1.0]",
    ),
    (
        ("planning",),
        {"yaw": "sideways"},
        'window.toml: planning.yaw: expected one of "free", "fixed", "goal", "velocity", '
        'got "sideways"',
    ),
    (
        ("planning",),
        {"sampling": 3},
        'window.toml: planning.sampling: expected one of "guided", "uniform", got 3',
    ),
    (("planning",), {"yaw_mode": "goal"}, 'window.toml: planning.yaw_mode: unknown field'),
]


@pytest.mark.parametrize(
    "path, value, message",
    BROKEN,
    ids=[".".join(map(str, p)) + f"#{i}" for i, (p, _v, _m) in enumerate(BROKEN)],
)
def test_malformed_field_gives_clear_message(path, value, message, tmp_path):
    data = _set(_window_dict(), path, value)
    with pytest.raises(SceneError) as info:
        scene_from_dict(data, "window.toml", tmp_path)
    assert str(info.value).startswith(message), str(info.value)


def test_several_problems_are_reported_on_one_line(tmp_path):
    # A cylinder written with a misnamed field: its missing length and the unknown name, both.
    bad = {"kind": "cylinder", "center": [0, 0, 1], "radius": 0.1, "half_height": 1.0}
    data = _set(_window_dict(), ("obstacles", 0), bad)
    with pytest.raises(SceneError) as info:
        scene_from_dict(data, "window.toml", tmp_path)
    assert str(info.value) == (
        "window.toml: obstacles[0].length: missing required field; "
        "obstacles[0].half_height: unknown field, got 1.0"
    )


def test_planning_table_sets_yaw_and_sampling(tmp_path):
    from sensiplan.planners.sampling import SAMPLING_MODES
    from sensiplan.planners.sampling import YAW_MODES as PLANNER_YAW_MODES
    from sensiplan.scenes.scene import SAMPLING_MODES as SCENE_SAMPLING_MODES
    from sensiplan.scenes.scene import YAW_MODES

    assert YAW_MODES == PLANNER_YAW_MODES and set(SCENE_SAMPLING_MODES) == set(SAMPLING_MODES)
    plain = scene_from_dict(_window_dict(), "window.toml", tmp_path)
    assert plain.yaw_mode is None and plain.sampling_mode is None
    data = _set(_window_dict(), ("planning",), {"yaw": "velocity", "sampling": "uniform"})
    scene = scene_from_dict(data, "window.toml", tmp_path)
    assert scene.yaw_mode == "velocity" and scene.sampling_mode == "uniform"


def test_load_scene_file_errors(tmp_path: Path):
    with pytest.raises(SceneError, match="nowhere.toml: no such scene file"):
        load_scene(tmp_path / "nowhere.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(SceneError, match="bad.toml: not valid TOML"):
        load_scene(bad)


def test_scene_file_with_every_obstacle_kind(tmp_path: Path):
    import trimesh

    trimesh.creation.box(extents=(0.4, 0.4, 0.4)).export(tmp_path / "cube.obj")
    (tmp_path / "kinds.toml").write_text(
        """
name = "kinds"
[workspace]
min = [-3, -3, 0]
max = [3, 3, 3]
[start]
position = [-2.5, 0, 1]
[goal]
position = [2.5, 0, 1]
yaw_deg = 90
[[obstacles]]
kind = "box"
center = [0, 2, 1]
half_extents = [0.1, 0.2, 0.3]
quaternion = [0.9238795325112867, 0, 0, 0.3826834323650898]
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
yaw_pitch_roll_deg = [90, 0, 0]
scale = 2.0
"""
    )
    scene = load_scene(tmp_path / "kinds.toml")
    box, cylinder, mesh = scene.obstacles
    assert_close(box.rotation, rotation_z(np.pi / 4), atol=1e-12, what="quaternion of 45 deg yaw")
    assert_close(cylinder.axis, [1.0, 0.0, 0.0], atol=1e-12)
    assert cylinder.half_length == 0.5
    assert isinstance(mesh, Mesh)
    assert_close(mesh.vertices.min(0), [1.1, -1.9, 0.6], atol=1e-12, what="scaled, moved cube")
    assert_close(mesh.vertices.max(0), [1.9, -1.1, 1.4], atol=1e-12)
    assert_close(scene.goal.yaw, np.pi / 2)


def test_mesh_files_stl_and_unreadable(tmp_path: Path):
    import trimesh

    trimesh.creation.box(extents=(0.2, 0.2, 0.2)).export(tmp_path / "cube.stl")
    (tmp_path / "empty.obj").write_text("# no faces here\n")
    data = _window_dict()
    data["obstacles"].append({"kind": "mesh", "path": "cube.stl", "position": [2.0, 1.0, 2.0]})
    scene = scene_from_dict(data, "window.toml", tmp_path)
    assert_close(scene.obstacles[-1].vertices.min(0), [1.9, 0.9, 1.9], atol=1e-9)
    assert len(scene.obstacles[-1].faces) == 12
    data["obstacles"][-1]["path"] = "empty.obj"
    with pytest.raises(SceneError) as info:
        scene_from_dict(data, "window.toml", tmp_path)
    assert str(info.value).startswith("window.toml: obstacles[5].path: ")
    assert str(info.value).endswith('got "empty.obj"')


def test_scene_digest_follows_the_content_not_the_layout(tmp_path) -> None:
    """`scene_digest` (recorded by plan, optimise and benchmark): the same for a file whose
    comments, layout and name differ, different when one number changes (an obstacle, the
    robot, an override), and the same in a fresh load of the built-in scene."""
    from sensiplan.scenes import scene_digest

    text = (
        'name = "a"\n[workspace]\nmin = [-2.0, -2.0, 0.0]\nmax = [2.0, 2.0, 2.0]\n'
        "[start]\nposition = [-1.0, 0.0, 1.0]\n[goal]\nposition = [1.0, 0.0, 1.0]\n"
        '[[obstacles]]\nkind = "box"\ncenter = [0.0, 0.0, 1.0]\nhalf_extents = [0.1, 0.5, 1.0]\n'
    )
    base = tmp_path / "a.toml"
    base.write_text(text)
    digest = scene_digest(load_scene(base))
    same = tmp_path / "b.toml"
    same.write_text("# a comment\n" + text.replace('"a"', '"b"').replace("= [", "=   ["))
    assert scene_digest(load_scene(same)) == digest
    for old, new in (("[0.1, 0.5, 1.0]", "[0.1, 0.5, 0.9]"),
                     ("[goal]", "[robot]\nhalf_extents = [0.2, 0.2, 0.05]\n[goal]"),
                     ("[goal]", "[overrides]\ndelta_p = [0.1, 0.03, 0.03, 0.0015, 0.0015, "
                                "0.0007]\n[goal]")):
        changed = tmp_path / "c.toml"
        changed.write_text(text.replace(old, new, 1))
        assert scene_digest(load_scene(changed)) != digest, new
    assert scene_digest(load_scene("window")) == scene_digest(load_scene("window"))


def test_a_local_file_named_like_a_builtin_scene_is_not_silently_shadowed(tmp_path, monkeypatch):
    # an install review: `load_scene("window")` in a folder holding a modified scene named
    # `window` loaded the built-in one, without a word
    monkeypatch.chdir(tmp_path)
    (tmp_path / "window").write_text("name = 'mine'\n")
    with pytest.raises(SceneError, match=r"window: names both the built-in scene and a file "
                                         r"in this folder; write \./window for the file"):
        load_scene("window")
    with pytest.raises(SceneError, match="window"):  # ./window is the file (not a valid scene)
        load_scene("./window")
    (tmp_path / "window").unlink()
    assert load_scene("window").name == "window"


def test_a_robot_box_of_its_own_size_is_centred_on_the_body_origin():
    """[robot] with half_extents and no center: the box is centred on the body origin (the
    reference body's 5.5 cm offset had put a 12 cm drone's box below its body origin); with no
    half_extents the reference body's centre stays, and a given centre is kept."""
    base = {"name": "x", "workspace": {"min": [0, 0, 0], "max": [2, 2, 2]},
            "start": {"position": [0.5, 0.5, 1.0]}, "goal": {"position": [1.5, 1.5, 1.0]}}
    own = scene_from_dict({**base, "robot": {"half_extents": [0.06, 0.06, 0.025]}}, "x.toml")
    assert np.array_equal(own.robot.center, [0.0, 0.0, 0.0])
    kept = scene_from_dict({**base, "robot": {"half_extents": [0.06, 0.06, 0.025],
                                              "center": [0.0, 0.0, -0.01]}}, "x.toml")
    assert np.array_equal(kept.robot.center, [0.0, 0.0, -0.01])
    for robot in ({}, {"perch_tip": [0.1, 0.0, 0.0]}):
        default = scene_from_dict({**base, "robot": robot} if robot else base, "x.toml")
        assert np.array_equal(default.robot.center, [0.0, 0.0, -0.055])
