"""The guide's free-space tests (planners/guide.py): upright cylinders exactly, so they agree with
the jax checker's exact cylinder test on every pose; the voxel grid (numba, voxel by voxel)
equals the pointwise test (numpy) on every voxel, exact contacts of boxes included."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_guide_free_on_coal

from sensiplan.planners.guide import free_space_grid, robot_blocked
from sensiplan.scenes import CollisionChecker, load_scene
from sensiplan.scenes.geometry import rotation_z
from sensiplan.scenes.scene import scene_from_dict

SCENES = Path(__file__).parent / "scenes"


def _scene(tmp_path, axis):
    data = {
        "name": "columns",
        "workspace": {"min": [-2.0, -2.0, 0.0], "max": [2.0, 2.0, 2.5]},
        "start": {"position": [-1.5, -1.5, 1.0]},
        "goal": {"position": [1.5, 1.5, 1.0]},
        "obstacles": [
            {"kind": "cylinder", "center": [0.2, -0.1, 1.0], "radius": 0.3, "length": 1.2,
             "axis": axis},
            {"kind": "cylinder", "center": [-0.9, 0.8, 1.25], "radius": 0.15, "length": 2.5,
             "axis": axis},
        ],
    }
    return scene_from_dict(data, "columns.toml", tmp_path)


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0, 90.0, -135.0])
def test_upright_cylinders_agree_with_the_exact_checker(tmp_path, yaw_deg) -> None:
    scene = _scene(tmp_path, [0.0, 0.0, -1.0])  # upright either way up
    rng = np.random.default_rng(int(yaw_deg) % 97)
    yaw = np.deg2rad(yaw_deg)
    checker = CollisionChecker(scene, "jax")

    def free(positions):
        rotations = np.repeat(rotation_z(yaw)[None], len(positions), axis=0)
        return checker.collision_free(positions, rotations)

    # Poses 0.1 mm either side of contact with the big cylinder (found by bisection on the
    # exact checker along rays from its axis; the circumscribed prism is 0.36 mm wider), and
    # poses anywhere near both cylinders.
    angle = rng.uniform(0.0, 2.0 * np.pi, 1500)
    rays = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1)
    base = np.array([0.2, -0.1, 0.0]) + np.outer(rng.uniform(0.5, 1.5, 1500), [0.0, 0.0, 1.0])
    inside, outside = np.zeros(1500), np.full(1500, 1.0)
    for _ in range(40):
        middle = 0.5 * (inside + outside)
        hit = ~free(base + middle[:, None] * rays)
        inside, outside = np.where(hit, middle, inside), np.where(hit, outside, middle)
    contact = 0.5 * (inside + outside)[:, None]
    near = np.concatenate([base + (contact - 1e-4) * rays, base + (contact + 1e-4) * rays])
    anywhere = rng.uniform([-1.4, -1.4, 0.3], [1.4, 1.4, 2.2], size=(3000, 3))
    positions = np.concatenate([near, anywhere])
    blocked = robot_blocked(scene, positions, yaw)
    assert np.array_equal(blocked, ~free(positions))
    assert blocked[:1500].all() and not blocked[1500:3000].any(), "both sides of the contact"
    assert 0.1 < blocked[3000:].mean() < 0.9


def test_grid_of_upright_cylinders_equals_the_pointwise_test(tmp_path) -> None:
    scene = _scene(tmp_path, [0.0, 0.0, 1.0])
    grid = free_space_grid(scene, resolution_m=0.08, yaws=(0.4,), margin_m=0.0)
    h = grid.resolution_m
    index = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), -1)
    centres = grid.origin + (index.reshape(-1, 3) + 0.5) * h
    expected = ~robot_blocked(scene, centres, 0.4)
    assert np.array_equal(grid.free.reshape(-1), expected)
    assert 0.1 < expected.mean() < 0.95


def test_a_tilted_cylinder_stays_conservative(tmp_path) -> None:
    # Not upright: the circumscribed prism, never free where the exact checker hits.
    scene = _scene(tmp_path, [0.3, 0.0, 1.0])
    rng = np.random.default_rng(5)
    positions = rng.uniform([-1.4, -1.4, 0.3], [1.4, 1.4, 2.2], size=(4000, 3))
    rotations = np.repeat(rotation_z(0.7)[None], len(positions), axis=0)
    free = CollisionChecker(scene, "jax").collision_free(positions, rotations)
    blocked = robot_blocked(scene, positions, 0.7)
    assert not np.any(~free & ~blocked)
    assert np.mean(blocked != ~free) < 0.01


@pytest.mark.parametrize("name", ["clutter", "two_openings"])
def test_grid_equals_the_pointwise_test_on_box_scenes(name) -> None:
    # Box faces at 2-decimal coordinates put many voxel centres exactly on a contact, where the
    # two implementations round differently: both must call those poses blocked.
    scene = load_scene(SCENES / f"{name}.toml")
    yaws = (0.0, 0.7)
    grid = free_space_grid(scene, resolution_m=0.08, yaws=yaws, margin_m=0.04)
    index = np.stack(np.meshgrid(*[np.arange(n) for n in grid.shape], indexing="ij"), -1)
    centres = grid.origin + (index.reshape(-1, 3) + 0.5) * grid.resolution_m
    blocked = robot_blocked(scene, centres, yaws[0], 0.04) | robot_blocked(
        scene, centres, yaws[1], 0.04
    )
    assert np.array_equal(grid.free.reshape(-1), ~blocked)
    assert 0.2 < blocked.mean() < 0.9


def test_a_big_hall_is_searched_on_the_coarser_grid_first(tmp_path) -> None:
    # 12 x 10 x 3.6 m: 6.75 million voxels of 0.04 m, so the first grid has MAX_FIRST_VOXELS of
    # a coarser resolution (more cautious); its path is free for the robot box itself.
    from sensiplan.planners.guide import MAX_FIRST_VOXELS, guide_path

    data = {
        "name": "hall",
        "workspace": {"min": [-6.0, -5.0, 0.0], "max": [6.0, 5.0, 3.6]},
        "start": {"position": [-5.0, -4.0, 1.2]},
        "goal": {"position": [5.0, 4.0, 1.5]},
        "obstacles": [  # a wall across the hall with a 1.2 m door at y in [2.0, 3.2]
            {"kind": "box", "center": [0.0, -1.5, 1.8], "half_extents": [0.1, 3.5, 1.8]},
            {"kind": "box", "center": [0.0, 4.1, 1.8], "half_extents": [0.1, 0.9, 1.8]},
        ],
    }
    scene = scene_from_dict(data, "hall.toml", tmp_path)
    guide = guide_path(scene, scene.start.position, scene.goal.position)
    assert guide is not None
    volume = float(np.prod(scene.workspace_max - scene.workspace_min))
    assert guide.grid.resolution_m == pytest.approx((volume / MAX_FIRST_VOXELS) ** (1 / 3))
    assert np.prod(guide.grid.shape) <= MAX_FIRST_VOXELS < volume / 0.04**3
    dense = np.concatenate([
        a + np.linspace(0.0, 1.0, 10, endpoint=False)[:, None] * (b - a)
        for a, b in zip(guide.points[:-1], guide.points[1:], strict=True)
    ])
    assert not robot_blocked(scene, dense, 0.0).any()
    door = np.abs(dense[:, 0]) < 0.1
    assert door.any() and np.all((dense[door, 1] > 2.0) & (dense[door, 1] < 3.2))


@pytest.mark.parametrize("detour_factor,grid_voxels", [(1.5, 12_000_000), (math.inf, 12_000_000),
                                                       (1.5, 400_000)])
def test_a_coarse_detour_is_searched_again_at_the_requested_resolution(
    tmp_path, monkeypatch, detour_factor, grid_voxels
) -> None:
    # A 0.55 m slot on the start-goal line: free for the 0.50 m robot grown by the 0.02 m margin
    # of 0.04 m voxels, closed by the larger margin of the coarse grid (MAX_FIRST_VOXELS made
    # small here), which then finds the far door only: a detour of twice the start-goal distance.
    # With MAX_GRID_VOXELS below the 0.04 m grid's 625,000 voxels the second search is made at
    # the finest resolution with that many (memory stays bounded in a big site).
    from sensiplan.planners import guide as guide_module

    monkeypatch.setattr(guide_module, "MAX_FIRST_VOXELS", 100_000)
    monkeypatch.setattr(guide_module, "COARSE_DETOUR_FACTOR", detour_factor)
    monkeypatch.setattr(guide_module, "MAX_GRID_VOXELS", grid_voxels)
    slot = (-0.955, -0.405)  # centred on a row of 0.04 m voxel centres (y = -0.68)
    data = {
        "name": "slot-and-door",
        "workspace": {"min": [-2.0, -1.5, 0.0], "max": [2.0, 2.5, 2.5]},
        "start": {"position": [-1.5, -0.68, 1.2]},
        "goal": {"position": [1.5, -0.68, 1.2]},
        "obstacles": [  # a wall at x = 0: the slot, then a 0.8 m door at y in [1.6, 2.4]
            {"kind": "box", "center": [0.0, (slot[0] - 1.5) / 2, 1.25],
             "half_extents": [0.05, (slot[0] + 1.5) / 2, 1.25]},
            {"kind": "box", "center": [0.0, (slot[1] + 1.6) / 2, 1.25],
             "half_extents": [0.05, (1.6 - slot[1]) / 2, 1.25]},
            {"kind": "box", "center": [0.0, 2.45, 1.25], "half_extents": [0.05, 0.05, 1.25]},
        ],
    }
    scene = scene_from_dict(data, "slot.toml", tmp_path)
    guide = guide_module.guide_path(scene, scene.start.position, scene.goal.position)
    assert_guide_free_on_coal(scene, guide, "slot-and-door")
    crossing = guide.points[np.argmin(np.abs(guide.points[:, 0]))]
    if grid_voxels < 625_000:  # searched again, on the capped grid
        assert np.prod(guide.grid.shape) <= grid_voxels
        assert guide.grid.resolution_m == pytest.approx((40.0 / grid_voxels) ** (1 / 3))
    elif math.isfinite(detour_factor):  # the requested 0.04 m grid finds the slot
        assert guide.grid.resolution_m == 0.04 and abs(crossing[1] + 0.68) < 0.05
        assert guide.length_m < 3.2
    else:  # the coarse path is kept whatever its length: through the far door
        assert guide.grid.resolution_m > 0.06 and crossing[1] > 1.6
        assert guide.length_m > 6.0


def test_the_flood_fill_refuses_exactly_the_grids_where_a_star_finds_no_path() -> None:
    """guide._connected (the breadth-first flood that skips hopeless searches) agrees with the A*
    search on random grids: reachable exactly when A* returns a path, which then runs from the
    start to the goal over free 26-neighbours."""
    from sensiplan.planners.guide import _NEIGHBOURS, _connected, _search

    rng = np.random.default_rng(5)
    reachable = 0
    for trial in range(60):
        free = rng.random((9, 7, 5)) > rng.uniform(0.7, 0.9)
        cells = np.flatnonzero(free.reshape(-1))
        if len(cells) < 2:
            continue
        start, goal = (int(c) for c in rng.choice(cells, 2, replace=False))
        path = _search(free, np.ones(free.shape), start, goal, _NEIGHBOURS)
        connected = bool(_connected(free, start, goal, _NEIGHBOURS))
        assert connected == (len(path) > 0), trial
        if connected:
            reachable += 1
            index = np.stack(np.unravel_index(path, free.shape), axis=1)
            assert path[0] == start and path[-1] == goal
            assert np.all(free[tuple(index.T)])
            assert np.all(np.abs(np.diff(index, axis=0)) <= 1)
    assert 10 < reachable < 50, reachable  # both outcomes tested


def _path_cost(weight: np.ndarray, path: np.ndarray) -> float:
    index = np.stack(np.unravel_index(path, weight.shape), axis=1)
    step = np.linalg.norm(np.diff(index, axis=0), axis=1)
    w = weight[tuple(index.T)]
    return float(np.sum(step * 0.5 * (w[1:] + w[:-1])))


def test_the_banded_search_costs_what_the_full_search_costs_through_a_tight_door(
    tmp_path, monkeypatch
) -> None:
    """Two rooms joined by a door 0.62 m wide for the 0.5 m robot, on the 0.02 m grid (2.4
    million voxels): the search in the band about the block path (guide._banded_search) finds a
    path of the full A*'s least cost, through free 26-neighbours and the door, searching a band
    of a fifth of the free voxels."""
    from sensiplan.planners import guide as guide_module

    data = {
        "name": "rooms",
        "workspace": {"min": [-2.0, -1.2, 0.0], "max": [2.0, 1.2, 2.0]},
        "start": {"position": [-1.4, -0.5, 0.75]},
        "goal": {"position": [1.4, 0.6, 0.75]},
        "obstacles": [
            {"kind": "box", "center": [0.0, -0.72, 1.0], "half_extents": [0.05, 0.48, 1.0]},
            {"kind": "box", "center": [0.0, 0.79, 1.0], "half_extents": [0.05, 0.41, 1.0]},
        ],
    }
    scene = scene_from_dict(data, "rooms.toml", tmp_path)
    grid = free_space_grid(scene, (0.0,), 0.02)
    assert grid.free.size >= guide_module.SEARCH_BAND_MIN_VOXELS
    weight = 1.0 + 4.0 * np.maximum(0.0, 1.0 - grid.clearance_m / 0.4)
    start, goal = (int(np.ravel_multi_index(tuple(grid.nearest_index(p[None])[0]),
                                            grid.shape))
                   for p in (scene.start.position, scene.goal.position))  # fmt: skip
    full = guide_module._search(grid.free, weight, start, goal, guide_module._NEIGHBOURS)
    calls = []
    search = guide_module._search
    monkeypatch.setattr(guide_module, "_search",
                        lambda *a: calls.append(a[0].sum()) or search(*a))  # fmt: skip
    banded = guide_module._banded_search(grid.free, weight, start, goal, 0.02)
    assert len(calls) == 2 and calls[1] < 0.25 * grid.free.sum()  # blocks, then a band
    assert len(full) > 0 and banded[0] == start and banded[-1] == goal
    index = np.stack(np.unravel_index(banded, grid.shape), axis=1)
    assert np.all(grid.free[tuple(index.T)]) and np.all(np.abs(np.diff(index, axis=0)) <= 1)
    assert _path_cost(weight, banded) == pytest.approx(_path_cost(weight, full), rel=1e-12)
    door = np.abs(grid.centres(index)[:, 0]) < 0.05
    assert door.any() and np.all(np.abs(grid.centres(index)[door, 1] - 0.07) < 0.06)


def test_the_banded_search_falls_back_where_blocks_connect_and_voxels_do_not(
    monkeypatch,
) -> None:
    """A wall two voxels thick with a free voxel on each face at different places: the blocks of
    2^3 voxels connect through it, the voxels do not. The band about the block path holds no
    path, so the search runs again over the whole grid and finds the real hole far away."""
    from sensiplan.planners import guide as guide_module

    monkeypatch.setattr(guide_module, "SEARCH_BAND_MIN_VOXELS", 0)
    calls = []
    search = guide_module._search
    monkeypatch.setattr(guide_module, "_search",
                        lambda *a: calls.append(a[0].sum()) or search(*a))  # fmt: skip
    free = np.ones((24, 40, 2), dtype=bool)
    free[10:12] = False
    free[10, 4, :] = True  # a leak of the blocks: (10, 4) and (11, 7) lie in neighbouring
    free[11, 7, :] = True  # blocks, and are not neighbours
    free[10:12, 36, :] = True  # the hole
    start = int(np.ravel_multi_index((2, 4, 0), free.shape))
    goal = int(np.ravel_multi_index((21, 4, 0), free.shape))
    path = guide_module._banded_search(free, np.ones(free.shape), start, goal, 0.04)
    index = np.stack(np.unravel_index(path, free.shape), axis=1)
    assert len(calls) == 3  # blocks, band, whole grid
    assert path[0] == start and path[-1] == goal and np.all(free[tuple(index.T)])
    assert np.all(index[(index[:, 0] >= 10) & (index[:, 0] <= 11), 1] == 36)


def test_a_caged_goal_is_proven_unreachable_and_an_open_cage_is_not() -> None:
    """`caged_goal` (the goal inside a closed cage): ``proven_closed`` holds and r-sarrt stops
    before its first iteration with status infeasible. With the cage's +x side removed, nothing
    is proven, and coal finds the robot box free every 1 cm along a path into the cage (over
    it, down beside it, in through the missing side): the proof is not one that always says
    closed."""
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import (
        EstimatorContext,
        PlannerStatus,
        PlanningProblem,
        build_planner,
        make_estimator,
        planner_parameters,
    )
    from sensiplan.planners.sampling import CLOSED_REASON, problem_guide, proven_closed

    text = (SCENES / "caged_goal.toml").read_text()
    scene = scene_from_dict(tomllib.loads(text), "caged_goal.toml", SCENES)
    problem = PlanningProblem.from_scene(scene)
    assert problem_guide(problem) is None and proven_closed(problem)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    planner = build_planner("r-sarrt", problem, context,
                            estimators={"nominal": make_estimator("nominal", context),
                                        "exact": make_estimator("exact", context)},
                            parameters=planner_parameters("r-sarrt", seed=0))  # fmt: skip
    result = planner.solve(time_limit_s=60.0)
    assert result.status == PlannerStatus.INFEASIBLE and result.reason == CLOSED_REASON
    assert result.iterations == 0 and not result.solved
    # a start that moves without accelerating is level too: the same ball, the same proof
    moving = tomllib.loads(text)
    moving["start"]["velocity"] = [0.5, 0.0, 0.0]
    assert proven_closed(PlanningProblem.from_scene(
        scene_from_dict(moving, "moving.toml", SCENES)))

    data = tomllib.loads(text)
    data["obstacles"] = [o for o in data["obstacles"] if o["name"] != "cage +x"]
    opened = scene_from_dict(data, "open_cage.toml", SCENES)
    assert not proven_closed(PlanningProblem.from_scene(opened))
    corners = np.array([opened.start.position, [-1.2, 0.0, 2.1], [1.7, 0.0, 2.1],
                        [1.7, 0.0, 1.1], opened.goal.position])  # fmt: skip
    dense = np.concatenate([np.linspace(a, b, int(np.linalg.norm(b - a) / 0.01) + 2)
                            for a, b in zip(corners[:-1], corners[1:], strict=True)])
    free = CollisionChecker(opened, backend="coal").collision_free(
        dense, np.repeat(rotation_z(0.0)[None], len(dense), 0))
    assert free.all(), dense[~free][:3]
    closed_free = CollisionChecker(scene, backend="coal").collision_free(
        dense, np.repeat(rotation_z(0.0)[None], len(dense), 0))
    assert not closed_free.all(), "the same path hits the closed cage"


def _three_ways(monkeypatch, guide_module, scene, points, yaw, margin, block_elements):
    """``robot_blocked`` with every obstacle of a kind in one block, in blocks of
    ``block_elements`` pair numbers (a few obstacles), and obstacle by obstacle."""
    out = []
    for many, elements in ((10**9, 10**12), (10**9, block_elements), (0, 10**12)):
        monkeypatch.setattr(guide_module, "ROBOT_TEST_MANY_POINTS", many)
        monkeypatch.setattr(guide_module, "ROBOT_TEST_BLOCK_ELEMENTS", elements)
        out.append(robot_blocked(scene, points, yaw, margin))
    monkeypatch.undo()
    return out


def test_mesh_triangles_tested_at_once_agree_with_one_by_one_and_with_coal(
    tmp_path, monkeypatch
) -> None:
    """``robot_blocked`` tests a mesh's triangles in stacked blocks (``_robot_tests``): on
    random poses near a tilted, rotated cube mesh (and a degenerate, zero-area triangle) it
    equals the separating-axis test triangle by triangle, with blocks of a few triangles as with
    one block, and coal agrees wherever the box is more than 1 mm from contact."""
    import sensiplan.planners.guide as guide_module

    corners = [(x, y, z) for x in (-0.4, 0.4) for y in (-0.3, 0.3) for z in (-0.5, 0.5)]
    faces = [(1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2),
             (3, 4, 8), (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4), (1, 1, 2)]
    (tmp_path / "box.obj").write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in corners)
        + "".join(f"f {a} {b} {c}\n" for a, b, c in faces))
    data = {
        "name": "mesh", "workspace": {"min": [-3.0, -3.0, 0.0], "max": [3.0, 3.0, 3.0]},
        "start": {"position": [-2.0, -2.0, 1.0]}, "goal": {"position": [2.0, 2.0, 1.0]},
        "obstacles": [{"kind": "mesh", "path": "box.obj", "position": [0.0, 0.0, 1.5],
                       "yaw_pitch_roll_deg": [25.0, 10.0, -5.0]}],
    }
    scene = scene_from_dict(data, str(tmp_path / "mesh.toml"), base_dir=tmp_path)
    mesh = scene.obstacles[0]
    rng = np.random.default_rng(3)
    checker = CollisionChecker(scene, backend="coal")
    compared = hits = 0
    for _ in range(24):
        yaw, margin = float(rng.uniform(-math.pi, math.pi)), float(rng.choice([0.0, 0.02]))
        points = rng.uniform([-1.2, -1.2, 0.6], [1.2, 1.2, 2.4], (300, 3))
        rotation = rotation_z(yaw)
        half = guide_module.grown_half_extents(
            np.asarray(scene.robot.half_extents, float), rotation[None], np.full((1, 3), margin)
        )[0]
        centres = points + rotation @ np.asarray(scene.robot.center, float)
        extent = np.abs(rotation) @ half
        one_by_one = np.zeros(len(points), dtype=bool)
        for low, high, axes, sat_low, sat_high in guide_module._polytope_tests(
                scene, 0, mesh, yaw, margin, rotation, half, extent):
            near = np.all((centres >= low) & (centres <= high), axis=1)
            one_by_one[np.flatnonzero(near)[
                guide_module._sat_blocked(centres[near], axes, sat_low, sat_high)]] = True
        at_once, in_blocks, singly = _three_ways(monkeypatch, guide_module, scene, points, yaw,
                                                 margin, 3 * 13 * 3 * len(points))
        assert np.array_equal(in_blocks, one_by_one) and np.array_equal(at_once, one_by_one)
        assert np.array_equal(singly, one_by_one)
        hits += int(one_by_one.sum())
        if margin == 0.0:
            rotations = np.repeat(rotation[None], len(points), 0)
            free = checker.collision_free(points, rotations)
            grown = checker.collision_free(points, rotations, radii=np.full((len(points), 3),
                                                                            0.001))
            shrunk_blocked = ~checker.collision_free(
                points, rotations, body_growth=np.full((len(points), 3), -0.001))
            sure = grown | shrunk_blocked  # more than 1 mm from contact
            assert np.array_equal(at_once[sure], ~free[sure])
            compared += int(sure.sum())
    assert hits > 500 and compared > 2000, (hits, compared)


def test_every_kind_tested_at_once_agrees_with_coal_and_in_blocks(tmp_path, monkeypatch) -> None:
    """``robot_blocked`` tests all obstacles of a kind at once: on a scene of rotated boxes,
    spheres, upright and tilted cylinders, random poses, yaws and margins, splitting the
    (position, obstacle) pairs into blocks of a few obstacles gives the same answer, and coal
    agrees wherever the grown box is more than 1 mm from contact (the tilted cylinder's prism is
    at most 0.3 mm wider here)."""
    import sensiplan.planners.guide as guide_module

    rng = np.random.default_rng(11)
    obstacles = []
    for k in range(12):
        centre = rng.uniform([-1.5, -1.5, 0.4], [1.5, 1.5, 2.0]).tolist()
        if k % 4 == 0:
            obstacles.append({"kind": "box", "center": centre,
                              "half_extents": rng.uniform(0.05, 0.3, 3).tolist(),
                              "yaw_pitch_roll_deg": rng.uniform([-90, -20, -20],
                                                                [90, 20, 20]).tolist()})
        elif k % 4 == 1:
            obstacles.append({"kind": "sphere", "center": centre,
                              "radius": float(rng.uniform(0.05, 0.3))})
        else:
            obstacles.append({"kind": "cylinder", "center": centre,
                              "radius": float(rng.uniform(0.05, 0.25)),
                              "length": float(rng.uniform(0.3, 1.2)),
                              "axis": [0.0, 0.0, 1.0] if k % 4 == 2 else [0.3, 0.2, 1.0]})
    data = {"name": "mixed", "workspace": {"min": [-2.0, -2.0, 0.0], "max": [2.0, 2.0, 2.5]},
            "start": {"position": [-1.6, -1.6, 1.0]}, "goal": {"position": [1.6, 1.6, 1.0]},
            "obstacles": obstacles}
    scene = scene_from_dict(data, str(tmp_path / "mixed.toml"), base_dir=tmp_path)
    checker = CollisionChecker(scene, backend="coal")
    compared = hits = 0
    for _ in range(16):
        yaw, margin = float(rng.uniform(-math.pi, math.pi)), float(rng.choice([0.0, 0.03]))
        points = rng.uniform([-1.7, -1.7, 0.2], [1.7, 1.7, 2.3], (400, 3))
        at_once, in_blocks, singly = _three_ways(monkeypatch, guide_module, scene, points, yaw,
                                                 margin, 2 * 15 * 3 * len(points))
        assert np.array_equal(in_blocks, at_once) and np.array_equal(singly, at_once)
        hits += int(at_once.sum())
        rotations = np.repeat(rotation_z(yaw)[None], len(points), 0)
        growth = np.full((len(points), 3), margin)
        sure_free = checker.collision_free(points, rotations, radii=growth + 0.001)
        sure_blocked = ~checker.collision_free(points, rotations, radii=growth,
                                               body_growth=np.full((len(points), 3), -0.001))
        assert not np.any(at_once & sure_free)
        assert not np.any(~at_once & sure_blocked)
        compared += int((sure_free | sure_blocked).sum())
    assert hits > 1000 and compared > 5000, (hits, compared)


def test_a_rotated_hole_in_a_slab_is_passed_through_its_middle(tmp_path) -> None:
    """A 0.62 m square hole turned 45 deg in a horizontal slab, start below and goal above,
    both off its axis: the guide at yaw 45 deg passes the slab on the hole's axis (6 cm of room
    per side there). Its entrance point's free interval is open on one side (the path is still
    tilted there); centring it blocked the path, and dropping every shift around it had left
    the guide 2-3 cm off the axis (a review's R-SARRT then timed out)."""
    from sensiplan.planners.guide import guide_path

    c = 2.6941  # slab pieces around the hole, in the frame turned by 45 deg
    pieces = [((-c, -c), (3.5, 7.0)), ((c, c), (3.5, 7.0)), ((c, -c), (0.31, 3.5)),
              ((-c, c), (0.31, 3.5))]
    data = {
        "name": "rotated-hole", "workspace": {"min": [-2.0, -2.0, 0.0], "max": [2.0, 2.0, 4.0]},
        "start": {"position": [-1.2, -1.2, 0.8]}, "goal": {"position": [1.2, 1.2, 3.2]},
        "obstacles": [{"kind": "box", "center": [x, y, 2.0], "half_extents": [hx, hy, 0.1],
                       "yaw_pitch_roll_deg": [45.0, 0.0, 0.0]} for (x, y), (hx, hy) in pieces],
    }
    scene = scene_from_dict(data, str(tmp_path / "hole.toml"), base_dir=tmp_path)
    yaw = math.radians(45.0)
    guide = guide_path(scene, scene.start.position, scene.goal.position, (yaw,))
    in_slab = (guide.points[:, 2] > 1.86) & (guide.points[:, 2] < 2.25)  # body z -0.15..0.04
    assert in_slab.sum() >= 6
    assert np.max(np.abs(guide.points[in_slab, :2])) < 0.005
    assert not robot_blocked(scene, guide.points[in_slab], yaw, 0.035).any()
    assert robot_blocked(scene, guide.points[in_slab] + [0.047, 0.047, 0.0], yaw).all()  # 6.6 cm


@pytest.mark.parametrize("beam_bottom", [None, 2.2])
def test_a_hatch_is_entered_upright_and_a_blocked_long_line_falls_back(beam_bottom) -> None:
    """tests/scenes/tight_hatch.toml (a 0.60 m hatch, axis x = 0.3, y = -0.2, the body origin in
    the slab for z in (1.56, 1.95)): the guide runs on the hatch's axis through the slab and
    ALIGN_STEEP_MARGIN_M below it, so the robot climbs into it upright. With a beam 0.4 m above
    the slab the long line is blocked, and a shorter one is kept (a review: the whole alignment
    had been dropped, 14 mm off the axis in the hatch)."""
    import tomllib

    from sensiplan.planners.guide import ALIGN_STEEP_MARGIN_M, guide_path

    data = tomllib.loads((SCENES / "tight_hatch.toml").read_text())
    if beam_bottom is not None:
        data["obstacles"].append({"kind": "box", "name": "beam",
                                  "center": [0.3, -0.1, beam_bottom + 0.1],
                                  "half_extents": [0.6, 0.6, 0.1]})
    scene = scene_from_dict(data, "hatch.toml", base_dir=SCENES)
    guide = guide_path(scene, scene.start.position, scene.goal.position, (0.0,))
    off = np.linalg.norm(guide.points[:, :2] - [0.3, -0.2], axis=1)
    z = guide.points[:, 2]
    assert np.max(off[(z > 1.56) & (z < 1.95)]) < 1e-3
    approach = (z > 1.56 - ALIGN_STEEP_MARGIN_M + 0.05) & (z <= 1.56)
    if beam_bottom is None:  # straight up from 0.3 m below the box's first contact
        assert approach.sum() >= 4 and np.max(off[approach]) < 1e-3
    else:  # a shorter line (ALIGN_STEEP_FALLBACK_M) fits under the beam
        assert not robot_blocked(scene, guide.points, 0.0).any()
        top = z[(off < 1e-3) & (z > 1.95)]
        assert len(top) and top.max() < beam_bottom - 0.04 + 1e-9  # the box top below the beam
