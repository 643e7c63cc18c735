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
    bent = _widen_arcs(before.points, before.grid, GUIDE_SPACING_M)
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
    assert _widen_arcs(points, grid, GUIDE_SPACING_M) is None  # nothing moved by a millimetre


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
