"""The guide bent onto wider arcs (``guide_path(widen_arcs=True)``, ``SamplingOptions.guide_arcs``):
it stays in the free space (coal, every centimetre), no point loses clearance below its floor, the
zig-zag corridor's turns get wider, its gaps stay about centred, and with the option off the
guide is the previous one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import assert_guide_free_on_coal

from sensiplan.planners import PlanningProblem
from sensiplan.planners.guide import (
    ARC_CLEARANCE_FLOOR_M,
    GUIDE_SPACING_M,
    _clearance_field,
    _resample,
    _solve_pentadiagonal,
    _widen_arcs,
    guide_path,
)
from sensiplan.planners.sampling import SamplingOptions, problem_guide
from sensiplan.scenes import load_scene
from sensiplan.scenes.scene import scene_from_dict

SCENES = Path(__file__).parent / "scenes"


def _scene(name: str):
    return load_scene("window") if name == "window" else load_scene(SCENES / f"{name}.toml")


def _max_curvature(guide) -> float:
    return float(np.max(np.linalg.norm(np.gradient(guide.tangents, guide.arc_length_m, axis=0),
                                       axis=1)))


@pytest.mark.parametrize("name", ("zigzag", "two_openings", "window"))
def test_widened_guide_stays_free(name: str) -> None:
    scene = _scene(name)
    guide = guide_path(scene, scene.start.position, scene.goal.position, (0.0,), widen_arcs=True)
    assert_guide_free_on_coal(scene, guide, name)  # independent check: coal every 1 cm


def test_widening_keeps_each_points_clearance_floor_and_turns_wider() -> None:
    scene = _scene("zigzag")
    before = guide_path(scene, scene.start.position, scene.goal.position, (0.0,))
    bent = _widen_arcs(scene, before.points, before.grid, GUIDE_SPACING_M)
    assert bent is not None and bent.shape == before.points.shape
    clearance = _clearance_field(before.grid, before.points)
    assert np.all(_clearance_field(before.grid, bent)
                  >= np.minimum(clearance, ARC_CLEARANCE_FLOOR_M) - 1e-9)
    # it moved, and the corridor's tightest turn is wider (measured: 1 / 4.6 -> 1 / 3.2 m)
    assert np.max(np.linalg.norm(bent - before.points, axis=1)) > 0.05
    after = guide_path(scene, scene.start.position, scene.goal.position, (0.0,), widen_arcs=True)
    assert _max_curvature(after) < 0.8 * _max_curvature(before)
    # the narrow openings stay about centred: at the partitions' gaps (x = -1.8, -0.6, 0.6, 1.8)
    # the guide keeps to the gap's middle y = +-1.375 within one voxel (the chamfer clearance is
    # flat there; measured: within 2.5 cm)
    for x, middle in ((-1.8, 1.375), (-0.6, -1.375), (0.6, 1.375), (1.8, -1.375)):
        point = after.points[np.argmin(np.abs(after.points[:, 0] - x))]
        assert abs(point[1] - middle) < after.grid.resolution_m, point


def test_straight_guide_is_left_alone() -> None:
    scene = _scene("zigzag")
    grid = guide_path(scene, scene.start.position, scene.goal.position, (0.0,)).grid
    line = np.stack([np.linspace(-2.9, -2.3, 13), np.zeros(13), np.full(13, 1.2)], 1)
    points, _ = _resample(line, GUIDE_SPACING_M)
    assert _widen_arcs(scene, points, grid, GUIDE_SPACING_M) is None  # nothing moved by 1 mm


def test_guide_arcs_off_is_the_centred_voxel_guide() -> None:
    scene = _scene("zigzag")
    off = PlanningProblem.from_scene(scene, sampling=SamplingOptions(guide_arcs=False))
    on = PlanningProblem.from_scene(scene, sampling=SamplingOptions(guide_arcs=True))
    previous = guide_path(scene, scene.start.position, scene.goal.position, (0.0,))
    assert SamplingOptions().guide_arcs is True  # the default bends it (guided-v4: off)
    assert np.array_equal(problem_guide(off).points, previous.points)
    assert np.array_equal(problem_guide(off).tangents, previous.tangents)
    assert not np.array_equal(problem_guide(on).points.shape, previous.points.shape) or not (
        np.allclose(problem_guide(on).points, previous.points)
    )


@pytest.mark.parametrize("k", (5, 6, 41))
def test_pentadiagonal_solve_equals_the_dense_one(k: int) -> None:
    rng = np.random.default_rng(k)
    lam = 37.0
    second = np.zeros((k - 2, k))
    rows = np.arange(k - 2)
    second[rows, rows], second[rows, rows + 1], second[rows, rows + 2] = 1.0, -2.0, 1.0
    weight = rng.uniform(0.5, 3.0, k)
    matrix = lam * second.T @ second + np.diag(weight)
    rhs = rng.normal(size=(k, 3))
    x = _solve_pentadiagonal(np.diag(matrix).copy(), np.diag(matrix, 1).copy(),
                             np.diag(matrix, 2).copy(), rhs)
    assert np.allclose(x, np.linalg.solve(matrix, rhs), rtol=0, atol=1e-12)


def test_openings_in_series_keep_the_guide_in_their_middle() -> None:
    """Three 6-7 cm openings in series (tests/scenes/three_holes.toml): the guide (centred, arcs
    widened, the defaults) passes each opening within 5 mm of the middle of the body origin's
    free window, which the scene file states (y, z): (-0.94, 0.615), (0.77, 1.92), (0.0, 1.21);
    and it stays free on coal. Before, an entrance point moved into a wall corner cost every
    opening its centring and the arcs bent the points 2-3 cm off the middle, where R-SARRT timed
    out on every seed."""
    scene = _scene("three_holes")
    guide = guide_path(scene, scene.start.position, scene.goal.position, (0.0,), widen_arcs=True)
    for wall_x, middle in ((-2.0, (-0.94, 0.615)), (0.0, (0.77, 1.92)), (2.0, (0.0, 1.21))):
        inside = np.abs(guide.points[:, 0] - wall_x) <= 0.075  # the walls are 0.15 m thick
        assert inside.sum() >= 2, wall_x
        off = np.abs(guide.points[inside][:, 1:] - np.array(middle))
        assert np.max(off) < 0.005, (wall_x, off)
    assert_guide_free_on_coal(scene, guide, "three_holes")


def test_a_low_wide_slot_keeps_its_arc_across_the_width() -> None:
    """Arc widening holds an opening's points only along its narrow axes: in a slot 5.5 cm
    higher than the robot per side but 35 cm wider per side, a guide bent across the width is
    still bent (the points inside the slot move in y) while they keep their height."""
    scene = scene_from_dict(SLOT_SCENE, "slot")
    before = guide_path(scene, scene.start.position, scene.goal.position, (0.0,))
    bent = _widen_arcs(scene, before.points, before.grid, GUIDE_SPACING_M)
    assert bent is not None
    inside = np.abs(before.points[:, 0]) <= 0.25  # the wall is 0.5 m thick
    assert inside.sum() >= 5
    assert np.max(np.abs(bent[inside, 2] - before.points[inside, 2])) < 1e-6, "height held"
    assert np.max(np.abs(bent[inside, 1] - before.points[inside, 1])) > 0.01, "width free"


#: A wall 0.5 m thick at x = 0 with a slot 1.2 m wide and 0.30 m tall (the robot is 0.19 m
#: tall); start low on one side and goal high on the other, off the slot's axis in y.
SLOT_SCENE = {
    "name": "wide_slot",
    "workspace": {"min": [-3.0, -2.0, 0.0], "max": [3.0, 2.0, 2.5]},
    "start": {"position": [-2.5, -1.2, 0.5], "yaw_deg": 0.0},
    "goal": {"position": [2.5, 1.2, 2.0], "yaw_deg": 0.0},
    "obstacles": [
        {"kind": "box", "center": [0.0, -1.3, 1.25], "half_extents": [0.25, 0.7, 1.25]},
        {"kind": "box", "center": [0.0, 1.3, 1.25], "half_extents": [0.25, 0.7, 1.25]},
        {"kind": "box", "center": [0.0, 0.0, 0.55], "half_extents": [0.25, 0.6, 0.55]},
        {"kind": "box", "center": [0.0, 0.0, 1.95], "half_extents": [0.25, 0.6, 0.55]},
    ],
}
