"""Scene validation limits (red-team 2): bounded coordinates and angles (D2), physical true
parameters against a system's lower bounds (D3), safe scene names (D6) and mesh files read
without charset_normalizer (D7)."""

import argparse
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from sensiplan.cli import main
from sensiplan.dynamics.quadrotor import (
    COM_OFFSET_LIMIT_M,
    GRAVITY_M_S2,
    inverse_allocation,
    make_quadrotor_system,
)
from sensiplan.scenes import BUILTIN_SCENES, SceneError, load_scene, scene_from_dict
from sensiplan.scenes.scene import MAX_ANGLE_DEG, MAX_COORDINATE_M, check_scene_parameters

CUBE_OBJ = (
    "v -0.1 -0.1 -0.1\nv 0.1 -0.1 -0.1\nv 0.1 0.1 -0.1\nv -0.1 0.1 -0.1\n"
    "v -0.1 -0.1 0.1\nv 0.1 -0.1 0.1\nv 0.1 0.1 0.1\nv -0.1 0.1 0.1\n"
    "f 1 3 2\nf 1 4 3\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\n"
    "f 2 3 7\nf 2 7 6\nf 3 4 8\nf 3 8 7\nf 4 1 5\nf 4 5 8\n"
)


def _window() -> dict:
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    return tomllib.loads(text)


def _refused(data: dict, tmp_path: Path) -> str:
    with pytest.raises(SceneError) as info:
        scene_from_dict(data, "w.toml", tmp_path)
    message = str(info.value)
    assert "\n" not in message
    return message


# ----------------------------------------------------------------------------- D2
@pytest.mark.parametrize(
    "section, key, value, field",
    [
        ("workspace", "max", [1e308, 1.75, 2.5], "workspace.max"),
        ("workspace", "min", [-3.0, -2e4, 0.0], "workspace.min"),
        ("start", "position", [-2.0, -1.0, 1e300], "start.position"),
        ("goal", "yaw_deg", 1e300, "goal.yaw_deg"),
        ("start", "yaw_deg", -3601.0, "start.yaw_deg"),
        ("robot", "center", [0.0, 0.0, 1e20], "robot.center"),
    ],
)
def test_absurd_coordinates_and_angles_are_refused(section, key, value, field, tmp_path):
    data = _window()
    data[section][key] = value
    message = _refused(data, tmp_path)
    assert message.startswith(f"w.toml: {field}: expected "), message
    assert "magnitude at most" in message


@pytest.mark.parametrize(
    "key, value, field",
    [
        ("center", [1e308, 0.0, 0.0], "center"),
        ("half_extents", [0.1, 1e12, 0.1], "half_extents"),
        ("yaw_pitch_roll_deg", [0.0, 0.0, 1e9], "yaw_pitch_roll_deg"),
    ],
)
def test_absurd_obstacle_sizes_and_centres_are_refused(key, value, field, tmp_path):
    data = _window()
    data["obstacles"][0][key] = value
    message = _refused(data, tmp_path)
    assert message.startswith(f"w.toml: obstacles[0].{field}: expected "), message


def test_limits_leave_large_real_scenes_alone(tmp_path):
    assert MAX_COORDINATE_M >= 1000.0 and MAX_ANGLE_DEG == 3600.0
    data = _window()
    data["workspace"] = {"min": [-500.0, -500.0, 0.0], "max": [500.0, 500.0, 100.0]}
    data["start"]["yaw_deg"] = 3600.0
    data["obstacles"] = [{"kind": "box", "center": [0.0, 0.0, 0.05],
                          "half_extents": [500.0, 500.0, 0.05]}]  # fmt: skip
    scene = scene_from_dict(data, "w.toml", tmp_path)
    assert scene.workspace_max.tolist() == [500.0, 500.0, 100.0]


def test_plan_refuses_a_huge_workspace_in_one_line(tmp_path, capsys):
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    text = text.replace("max = [3.0, 1.75, 2.5]", "max = [1e308, 1.75, 2.5]")
    assert "1e308" in text
    (tmp_path / "huge.toml").write_text(text)
    code = main(["plan", str(tmp_path / "huge.toml"), "--out", str(tmp_path / "o"),
                 "--max-iterations", "1", "--mc-runs", "2"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "huge.toml: workspace.max: expected 3 finite numbers" in err and "\n" not in err, err


# ----------------------------------------------------------------------------- D3
def _event_scene(tmp_path, deltas, delta_p=None):
    data = _window()
    data["events"] = [{"when": 0.5 + i, "delta_param": d} for i, d in enumerate(deltas)]
    if delta_p is not None:
        data["overrides"] = {"delta_p": delta_p}
    return scene_from_dict(data, "w.toml", tmp_path)


def test_quadrotor_declares_mass_and_inertias_positive():
    system = make_quadrotor_system()
    bounds = system.param_lower_bounds
    assert bounds is not None and bounds.shape == (system.param_dim,)
    by_name = dict(zip(system.param_names, bounds, strict=True))
    assert by_name["m"] == 0 and by_name["J_x"] == by_name["J_y"] == by_name["J_z"] == 0
    assert by_name["x_cx"] == by_name["x_cy"] == -COM_OFFSET_LIMIT_M
    upper = dict(zip(system.param_names, system.param_upper_bounds, strict=True))
    assert upper["x_cx"] == upper["x_cy"] == COM_OFFSET_LIMIT_M and upper["m"] == np.inf
    assert system.parameter_bound_violation(system.delta_p) is None


def test_the_centre_of_mass_limit_is_where_hover_needs_a_negative_rotor_speed():
    """The quadrotor's CoM offset bound against its own allocation: hovering (thrust m g, no
    torque about the CoM) needs only non-negative squared rotor speeds just inside the limit,
    and a negative one just beyond it, on either axis and both sides."""
    weight = 1.113 * GRAVITY_M_S2
    hover = np.array([weight, 0.0, 0.0, 0.0])
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            for factor, ok in ((0.999, True), (1.001, False)):
                com = np.zeros(2)
                com[axis] = sign * factor * COM_OFFSET_LIMIT_M
                u = np.asarray(inverse_allocation(hover, com))
                assert bool(np.all(u >= 0.0)) == ok, (axis, sign, factor, u)
    # a box about another centre is checked at its own corners (centre 0.1 m + 0.03 m)
    from sensiplan.sensitivity import sample_parameters

    system = make_quadrotor_system()
    centre = np.asarray(system.nominal_params, float) + [0.0, 0.1, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"x_cx = 0.13, outside its physical range: it must "
                                         r"stay below 0.115"):  # fmt: skip
        sample_parameters(system, 4, 0, p_c=centre)


def test_a_centre_of_mass_box_beyond_the_hover_limit_is_refused(tmp_path, capsys):
    """A CoM half-range that puts the centre of mass beyond the hover limit (a review gave
    5 m and 1e308 m: accepted, then a timeout blaming the goal) is refused before any work,
    by ``plan`` (one line naming the scene field, exit 2) and by ``simulate --delta-p``; an
    event pushing the CoM out is refused at the box corner nominal + delta_p with it."""
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    (tmp_path / "com.toml").write_text(
        text + "\n[overrides]\ndelta_p = [0.07, 5.0, 0.03, 0.0015, 0.0015, 0.0007]\n")
    capsys.readouterr()
    code = main(["plan", str(tmp_path / "com.toml"), "--out", str(tmp_path / "o"),
                 "--max-iterations", "1"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err, err
    assert "com.toml: overrides.delta_p: the true x_cx reaches -5 (box corner nominal - " \
           "delta_p); it must stay above -0.115" in err, err
    assert not (tmp_path / "o").exists()
    system = make_quadrotor_system()
    scene = _event_scene(tmp_path, [[0.0, 0.0, 0.1, 0, 0, 0]])
    with pytest.raises(SceneError) as info:
        check_scene_parameters(scene, system, system.delta_p)
    message = str(info.value)
    assert "events[0].delta_param: the true x_cy reaches 0.13 (box corner nominal + delta_p " \
           "plus the increases of events[0]); it must stay below 0.115" in message, message


def test_an_event_that_makes_the_mass_negative_is_refused(tmp_path):
    system = make_quadrotor_system()
    scene = _event_scene(tmp_path, [[-10.0, 0, 0, 0, 0, 0]])
    with pytest.raises(SceneError) as info:
        check_scene_parameters(scene, system, system.delta_p)
    message = str(info.value)
    assert message.startswith("w.toml: events[0].delta_param: the true m reaches -8.96"), message
    assert "must stay above 0" in message


def test_events_are_checked_cumulatively_in_order(tmp_path):
    system = make_quadrotor_system()
    # each inertia change alone is fine (0.015 - 0.0015 - 0.008 > 0), the two together are not
    scene = _event_scene(tmp_path, [[0, 0, 0, -0.008, 0, 0], [0, 0, 0, -0.008, 0, 0]])
    with pytest.raises(SceneError, match=r"^w.toml: events\[1\].delta_param: the true J_x "):
        check_scene_parameters(scene, system, system.delta_p)
    # an increase never excuses a drop, whatever the list order (events fire by time, ring
    # events when a ring is caught): +1 kg listed first, then -1.1 kg, reaches 1.035 - 1.1 kg
    raised = _event_scene(tmp_path, [[1.0, 0, 0, 0, 0, 0], [-1.1, 0, 0, 0, 0, 0]])
    with pytest.raises(SceneError, match=r"^w.toml: events\[1\].delta_param: the true m reaches "
                                         r"-0.06"):  # fmt: skip
        check_scene_parameters(raised, system, system.delta_p)
    # a drop that leaves the mass positive is fine
    fine = _event_scene(tmp_path, [[0.5, 0, 0, 0, 0, 0], [-1.0, 0, 0, 0, 0, 0]])
    check_scene_parameters(fine, system, system.delta_p)
    # the centre of mass may move anywhere within its hover limit (0.115 m), not beyond
    check_scene_parameters(_event_scene(tmp_path, [[0, -0.08, 0.08, 0, 0, 0]]), system,
                           system.delta_p)  # fmt: skip
    with pytest.raises(SceneError, match=r"the true x_cx reaches -5.03"):
        check_scene_parameters(_event_scene(tmp_path, [[0, -5.0, 5.0, 0, 0, 0]]), system,
                               system.delta_p)  # fmt: skip


def test_a_delta_p_box_below_zero_mass_is_refused(tmp_path):
    system = make_quadrotor_system()
    scene = _event_scene(tmp_path, [], delta_p=[1.2, 0.03, 0.03, 0.0015, 0.0015, 0.0007])
    with pytest.raises(SceneError, match=r"^w.toml: overrides.delta_p: the true m reaches -0.087"):
        check_scene_parameters(scene, system, scene.delta_p)
    with pytest.raises(SceneError, match=r"^--delta-p: the true J_z reaches "):
        check_scene_parameters(scene, system, np.array([0, 0, 0, 0, 0, 0.01]), "--delta-p")


def test_a_system_without_bounds_checks_nothing(tmp_path):
    from sensiplan.dynamics.point_mass import make_point_mass_system

    system = make_point_mass_system()
    assert system.param_lower_bounds is None
    assert system.parameter_bound_violation(np.full(system.param_dim, 1e9)) is None


def _context_args(**kw):
    base = dict(max_step_s=None, seed=0, tube_bound="ellipsoid", steering="snap",
                randup_padding=0.0, tubes="exact", model=None)  # fmt: skip
    base.update(kw)
    return argparse.Namespace(**base)


def test_plan_context_refuses_a_negative_mass_event(tmp_path):
    from sensiplan.cli import CliError
    from sensiplan.cli.plan import build_context

    scene = _event_scene(tmp_path, [[-10.0, 0, 0, 0, 0, 0]])
    with pytest.raises(CliError, match=r"^w.toml: events\[0\].delta_param: the true m "):
        build_context(scene, _context_args())


def test_plan_exits_2_on_a_negative_mass_event(tmp_path, capsys):
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    text += "\n[[events]]\nwhen = 0.5\ndelta_param = [-10, 0, 0, 0, 0, 0]\n"
    (tmp_path / "neg.toml").write_text(text)
    code = main(["plan", str(tmp_path / "neg.toml"), "--out", str(tmp_path / "o"),
                 "--max-iterations", "1", "--mc-runs", "2"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "neg.toml: events[0].delta_param: the true m reaches" in err and "\n" not in err
    assert not (tmp_path / "o").exists(), "a refused run leaves no empty output folder"
    kept = tmp_path / "kept"
    kept.mkdir()
    code = main(["plan", str(tmp_path / "neg.toml"), "--out", str(kept / "a" / "b"),
                 "--max-iterations", "1", "--mc-runs", "2"])  # fmt: skip
    assert code == 2 and capsys.readouterr().err.count("\n") == 1
    assert kept.is_dir() and list(kept.iterdir()) == [], "only the folders it made are removed"


# ----------------------------------------------------------------------------- D6
@pytest.mark.parametrize(
    "name", ["", "   ", "x/../../../escaped", "../etc", "a\\b", "a\0b", ".", ".."]
)
def test_unsafe_scene_names_are_refused(name, tmp_path):
    data = _window()
    data["name"] = name
    message = _refused(data, tmp_path)
    assert message.startswith("w.toml: name: expected a non-empty name without '/'"), message


def test_builtin_and_test_scenes_still_load():
    for name in BUILTIN_SCENES:
        load_scene(name)
    files = sorted((Path(__file__).parent / "scenes").glob("*.toml"))
    assert files
    for path in files:
        load_scene(path)


# ----------------------------------------------------------------------------- D7
def _mesh_scene(tmp_path: Path, filename: str) -> dict:
    data = _window()
    data["obstacles"].append({"kind": "mesh", "path": filename, "position": [2.0, -1.0, 1.0]})
    return data


def test_a_latin1_obj_loads(tmp_path):
    (tmp_path / "cube.obj").write_bytes("# caf\u00e9 mesh\n".encode("latin-1") + CUBE_OBJ.encode())
    scene = scene_from_dict(_mesh_scene(tmp_path, "cube.obj"), "w.toml", tmp_path)
    mesh = scene.obstacles[-1]
    assert len(mesh.faces) == 12
    np.testing.assert_allclose(mesh.vertices.min(0), [1.9, -1.1, 0.9], atol=1e-12)


def test_a_binary_stl_with_a_non_utf8_header_loads(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(0.2, 0.2, 0.2)).export(tmp_path / "cube.stl")
    data = bytearray((tmp_path / "cube.stl").read_bytes())
    data[0:80] = b"\xff\xfe solid made by a tool".ljust(80, b"\xe9")
    (tmp_path / "cube.stl").write_bytes(bytes(data))
    scene = scene_from_dict(_mesh_scene(tmp_path, "cube.stl"), "w.toml", tmp_path)
    assert len(scene.obstacles[-1].faces) == 12


def test_binary_garbage_names_the_file_not_a_module(tmp_path):
    (tmp_path / "junk.obj").write_bytes(bytes(range(256)) * 4)
    message = _refused(_mesh_scene(tmp_path, "junk.obj"), tmp_path)
    assert message.startswith("w.toml: obstacles[5].path: cannot read mesh"), message
    assert message.endswith('got "junk.obj"')
    assert "module" not in message and "charset" not in message


def test_simulate_refuses_a_negative_mass_event_and_delta_p_box(tmp_path, capsys):
    """`simulate --scene` checks the events like plan does, and `--delta-p` without a scene
    its box corner: exit 2 and one line each (before, the runs flew 136 m out of the room)."""
    text = resources.files("sensiplan.scenes.builtin").joinpath("window.toml").read_text()
    text += "\n[[events]]\nwhen = 0.5\ndelta_param = [-10, 0, 0, 0, 0, 0]\n"
    (tmp_path / "neg.toml").write_text(text)
    traj = Path(__file__).parent.parent / "examples" / "maneuver.csv"
    capsys.readouterr()
    assert main(["simulate", str(traj), "--scene", str(tmp_path / "neg.toml"), "--runs", "2",
                 "--report", str(tmp_path / "v.json")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "neg.toml: events[0].delta_param: the true m reaches" in err and "\n" not in err
    assert main(["simulate", str(traj), "--delta-p", "2", "0", "0", "0", "0", "0", "--runs", "2",
                 "--out", str(tmp_path / "r.npz")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "--delta-p: the true m reaches -0.887" in err and "\n" not in err
    assert not (tmp_path / "v.json").exists() and not (tmp_path / "r.npz").exists()


@pytest.mark.parametrize("command", ["tubes", "dataset"])
def test_tubes_and_dataset_refuse_a_delta_p_box_below_zero_mass(command, tmp_path, capsys):
    """Without a scene, `tubes` and `dataset` check the --delta-p box corner as `simulate` does:
    exit 2, one line naming the option, and nothing written."""
    traj = Path(__file__).parent.parent / "examples" / "maneuver.csv"
    args = {"tubes": ["tubes", str(traj), "--out", str(tmp_path / "o" / "t.csv")],
            "dataset": ["dataset", "--n", "2", "--out", str(tmp_path / "o")]}[command]
    capsys.readouterr()
    assert main([*args, "--delta-p", "2", "0", "0", "0", "0", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert f"sensiplan {command}: error: --delta-p: the true m reaches -0.887" in err, err
    assert "\n" not in err
    assert not (tmp_path / "o").exists()


def test_optimise_refuses_a_negative_mass_event(tmp_path, capsys):
    text = resources.files("sensiplan.scenes.builtin").joinpath("rings.toml").read_text()
    text += "\n[[events]]\nwhen = 0.5\ndelta_param = [-10, 0, 0, 0, 0, 0]\n"
    (tmp_path / "neg.toml").write_text(text)
    capsys.readouterr()
    assert main(["optimise", str(tmp_path / "neg.toml"), "--out", str(tmp_path / "o"),
                 "--iterations", "1", "--mc-runs", "2"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "neg.toml: events[1].delta_param: the true m reaches" in err and "\n" not in err


def test_huge_directions_quaternions_and_bounds_are_refused(tmp_path):
    """A quaternion or an axis of 1e308 overflowed its norm (an identity rotation, a zero
    axis, accepted), a speed bound of 1e308 made every steering duration inf (nothing ever
    connected): components are limited to MAX_COMPONENT."""
    from sensiplan.scenes.scene import MAX_COMPONENT

    data = _window()
    data["obstacles"][1]["quaternion"] = [1e308, 1e308, 0.0, 0.0]
    assert "obstacles[1].quaternion" in _refused(data, tmp_path)
    data = _window()
    data["obstacles"].append({"kind": "cylinder", "center": [2.0, 1.0, 1.0], "radius": 0.1,
                              "length": 0.5, "axis": [1e308, 1e308, 0.0]})  # fmt: skip
    assert f"obstacles[{len(data['obstacles']) - 1}].axis" in _refused(data, tmp_path)
    data = _window()
    data.setdefault("bounds", {})["v_max"] = [1e308] * 4
    assert "bounds.v_max" in _refused(data, tmp_path)
    data = _window()
    data["obstacles"][1]["quaternion"] = [MAX_COMPONENT, 0.0, 0.0, 0.0]
    scene_from_dict(data, "w.toml", tmp_path)  # the limit itself is allowed


def test_a_gltf_mesh_with_its_buffers_beside_it_loads(tmp_path):
    """glTF, PLY, GLB are read by trimesh from the path (a glTF's .bin buffers lie beside it;
    read from memory it failed with "'NoneType' object is not subscriptable")."""
    import trimesh

    box = trimesh.creation.box(extents=[0.2, 0.2, 0.2])
    for name, data in box.export(file_type="gltf").items():
        (tmp_path / name).write_bytes(data if isinstance(data, bytes) else data.encode())
    box.export(tmp_path / "box.ply")
    base = {"name": "gltf", "workspace": {"min": [0, 0, 0], "max": [5, 5, 3]},
            "start": {"position": [1, 1, 1]}, "goal": {"position": [4, 4, 1]}}  # fmt: skip
    for name in ("model.gltf", "box.ply"):
        obstacle = {"kind": "mesh", "path": name, "position": [2.5, 2.5, 1.0]}
        scene = scene_from_dict(dict(base, obstacles=[obstacle]), "x.toml", tmp_path)
        assert len(scene.obstacles[0].vertices) == 8, name


def test_plan_refuses_events_whose_widened_box_leaves_the_physical_range(tmp_path, capsys):
    """A +1.2 kg payload keeps the true mass positive (the scene check passes), but the planners
    cover the box widened by it on both sides (tubes and RandUP particles at 1.113 - 1.278 kg <
    0): refused with exit 2 and one line, before any planning."""
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    text += "\n[[events]]\nwhen = 0.5\ndelta_param = [1.2, 0, 0, 0, 0, 0]\n"
    (tmp_path / "heavy.toml").write_text(text)
    capsys.readouterr()
    code = main(["plan", str(tmp_path / "heavy.toml"), "--planner", "randup-rrt",
                 "--out", str(tmp_path / "o"), "--max-iterations", "1"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err, err
    assert "heavy.toml: events: the planners cover the scene's box widened by the events' " \
           "changes" in err and "the true m to -0.1" in err and "must stay above 0" in err
    assert not (tmp_path / "o").exists()


def test_a_ring_whose_opening_leaves_the_workspace_is_refused() -> None:
    import tomllib

    from sensiplan.scenes.scene import SceneError, scene_from_dict

    base = tomllib.loads(
        'name = "r"\n[workspace]\nmin = [-3, -2, 0]\nmax = [3, 2, 2.5]\n[start]\nposition = '
        "[-2, 0, 1]\n[goal]\nposition = [2, 0, 1]\n"
    )
    ring = {"center": [0.0, 0.0, 1.3], "yaw_deg": 0.0, "inner_radius": 0.2}
    scene_from_dict({**base, "rings": [ring]}, "ok.toml")
    for center in ([0.0, -5.0, 1.3], [0.0, 0.0, 2.4]):  # outside; its disc through the ceiling
        with pytest.raises(SceneError) as info:
            scene_from_dict({**base, "rings": [{**ring, "center": center}]}, "out.toml")
        assert str(info.value).startswith("out.toml: rings[0].center: the ring's opening"), info


# ------------------------------------------------- fuzz round of 2026-12-21: causes named
def test_mesh_faults_name_their_cause_in_one_line_without_library_warnings(tmp_path, recwarn):
    import struct

    (tmp_path / "nan.obj").write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    message = _refused(_mesh_scene(tmp_path, "nan.obj"), tmp_path)
    assert "mesh vertex 0 (0-based) is not finite" in message, message
    (tmp_path / "meshes").mkdir()
    message = _refused(_mesh_scene(tmp_path, "meshes"), tmp_path)
    assert "is a folder, not a mesh file" in message, message
    (tmp_path / "cut.stl").write_bytes(b"\0" * 80 + struct.pack("<I", 5) + b"\0" * 20)
    message = _refused(_mesh_scene(tmp_path, "cut.stl"), tmp_path)
    assert "truncated or padded binary STL: its header says 5 triangles (334 bytes), the " \
           "file has 104 bytes" in message, message
    # a huge vertex made numpy warn inside trimesh before the one-line refusal
    (tmp_path / "huge.obj").write_text("v 1e300 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    message = _refused(_mesh_scene(tmp_path, "huge.obj"), tmp_path)
    assert "magnitude at most" in message, message
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)], list(recwarn)


def test_an_event_beyond_a_day_is_refused(tmp_path):
    data = _window()
    data["events"] = [{"when": 1e300, "delta_param": [0.01, 0, 0, 0, 0, 0]}]
    message = _refused(data, tmp_path)
    assert message.startswith("w.toml: events[0].when: expected a time in s (a number from 0 "
                              "to 86400)"), message
    data["events"][0]["when"] = 86400.0
    assert scene_from_dict(data, "w.toml", tmp_path).events[0].when == 86400.0


def test_a_ring_whose_centre_is_inside_an_obstacle_is_refused(tmp_path):
    base = tomllib.loads(
        'name = "r"\n[workspace]\nmin = [-3, -2, 0]\nmax = [3, 2, 2.5]\n[start]\nposition = '
        "[-2, 0, 1]\n[goal]\nposition = [2, 0, 1]\n"
    )
    wall = {"kind": "box", "center": [0.0, 1.0, 1.3], "half_extents": [0.1, 0.5, 1.2],
            "name": "wall"}  # fmt: skip
    ring = {"center": [0.0, 1.0, 1.3], "yaw_deg": 0.0, "inner_radius": 0.2}
    message = _refused({**base, "obstacles": [wall], "rings": [ring]}, tmp_path)
    assert message == ("w.toml: rings[0].center: the ring's centre lies inside obstacles[0] "
                       "(wall), so it cannot be passed, got [0.0, 1.0, 1.3]"), message
    beside = {**ring, "center": [0.0, 0.3, 1.3]}  # 0.2 m from the wall's face: accepted
    scene_from_dict({**base, "obstacles": [wall], "rings": [beside]}, "w.toml", tmp_path)


def test_save_figure_atomic_is_silent_about_glyphs_the_font_lacks(tmp_path, recwarn):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sensiplan.atomic import save_figure_atomic

    fig, ax = plt.subplots()
    ax.set_title("fen\u00eatre-\u7a93")
    save_figure_atomic(fig, tmp_path / "f.png")
    plt.close(fig)
    assert (tmp_path / "f.png").stat().st_size > 0
    assert not [w for w in recwarn if "Glyph" in str(w.message)], [str(w.message) for w in recwarn]


def test_a_straight_pass_that_leaves_the_room_or_meets_an_obstacle_is_refused(tmp_path):
    """A review's 5 m pass through a ring waypoint ran out of the workspace and `optimise`
    said only "leg planning invalid_goal": the pass is flown as it is, so it is checked when
    the scene loads, every 1 cm along its line, naming the waypoint's pass_length."""
    data = _window()
    data["waypoints"] = [{"position": [-1.5, -1.0, 1.5], "velocity": [0.5, 0.0, 0.0],
                          "accuracy": True, "pass_length": 0.3}]
    assert scene_from_dict(data, "w.toml", tmp_path).waypoints[0].has_pass  # fits
    data["waypoints"][0]["pass_length"] = 1.5  # back to x = -3.0, out of the room
    message = _refused(data, tmp_path)
    assert "waypoints[0].pass_length: the straight pass of 1.5 m" in message, message
    assert "out of the workspace" in message and "got 1.5" in message
    data["waypoints"][0].update(position=[-1.0, -1.0, 1.5], pass_length=0.8)  # to x = -0.2:
    # the box's front at x = 0.05, in the dividing wall (x from -0.05)
    message = _refused(data, tmp_path)
    assert "waypoints[0].pass_length" in message and " meets " in message, message
    data["waypoints"][0].update(pass_length=0.0)  # no pass: the waypoint alone is checked
    assert not scene_from_dict(data, "w.toml", tmp_path).waypoints[0].has_pass


def test_a_ring_waypoint_that_flies_against_the_ring_is_refused(tmp_path):
    """A review's accuracy waypoint put the perch tip on a ring's centre flying against its
    axis: 0 catches (a catch crosses along the axis) and only a warning about another
    crossing. Refused at load, naming the waypoint's velocity; along the axis it loads."""
    text = (resources.files("sensiplan.scenes") / "builtin" / "rings.toml").read_text()
    data = tomllib.loads(text)
    assert len(scene_from_dict(data, "r.toml", tmp_path).rings) == 2
    data["waypoints"][1]["velocity"] = [0.0, -0.5, 0.0]  # ring 1's axis is +y (yaw 90 deg)
    message = _refused(data, tmp_path)
    assert "waypoints[1].velocity" in message and "rings[1]'s centre" in message, message
    assert "flies against its axis" in message and "velocity . axis = -0.5 m/s" in message
    data["waypoints"][1]["velocity"] = [0.5, 0.0, 0.0]  # along the ring's plane
    assert "flies across its axis" in _refused(data, tmp_path)
