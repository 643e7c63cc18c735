"""Issue 11: hard test scenes (solvable, checked by an independent grid search), the guide path
(avoids obstacles, checked with coal), the yaw modes (drawn states, the corridor, no plan winds
the yaw), a two-opening scene solved by R-SARRT with a real tree search, and the planning-time
parts of guided sampling (frontier draws, guide connections, narrow speed, fitted guide
connections, screened goal connections, long chains) and their switch."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_guide_free_on_coal

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.planners import (
    EstimatorContext,
    PlanningProblem,
    build_planner,
    make_estimator,
    planner_parameters,
)
from sensiplan.planners.core import Tree
from sensiplan.planners.guide import GUIDE_SPACING_M, guide_path, robot_blocked
from sensiplan.planners.sampling import (
    CONNECT_SPEED_FRACTION,
    NARROW_TIGHT_M,
    ModeSampler,
    SamplingOptions,
    YawCorridor,
    yaw_corridor,
)
from sensiplan.scenes import Box, Cylinder, Sphere, load_scene, scene_from_dict
from sensiplan.steering import states_steerable
from sensiplan.trajectory import DesiredTrajectory

SCENES = Path(__file__).parent / "scenes"
HARD = ("two_openings", "slalom", "slot", "clutter", "three_openings", "zigzag", "slalom_reverse",
        "two_tight_openings", "three_tight_openings", "close_openings")


def _scene(name: str):
    return load_scene(SCENES / f"{name}.toml")


# ----------------------------------------------------------------------------- solvability
def _independent_free_grid(scene, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Free voxel centres of the robot box at yaw 0 grown by h / 2 (so 6-neighbour steps between
    free centres are free), from closed-form Minkowski sums: axis-aligned boxes, spheres (point
    to box distance), vertical cylinders (disc to rectangle, z overlap). Independent of
    planners/guide.py; returns (free mask, origin)."""
    lo, hi = scene.workspace_min, scene.workspace_max
    shape = tuple(int(n) for n in np.floor((hi - lo) / h))
    axes = [lo[d] + (np.arange(shape[d]) + 0.5) * h for d in range(3)]
    cx, cy, cz = np.meshgrid(*axes, indexing="ij", sparse=True)
    e = scene.robot.half_extents + h / 2
    off = scene.robot.center
    bx, by, bz = cx + off[0], cy + off[1], cz + off[2]  # robot box centres
    free = (
        (bx - e[0] >= lo[0]) & (bx + e[0] <= hi[0]) & (by - e[1] >= lo[1]) & (by + e[1] <= hi[1])
        & (bz - e[2] >= lo[2]) & (bz + e[2] <= hi[2])
    )
    for obstacle in scene.obstacles:
        if isinstance(obstacle, Box):
            assert np.allclose(obstacle.rotation, np.eye(3)), "test scenes use axis-aligned boxes"
            c, he = obstacle.center, obstacle.half_extents
            hit = (
                (np.abs(bx - c[0]) <= he[0] + e[0]) & (np.abs(by - c[1]) <= he[1] + e[1])
                & (np.abs(bz - c[2]) <= he[2] + e[2])
            )
        elif isinstance(obstacle, Sphere):
            c = obstacle.center
            dx = np.maximum(np.abs(bx - c[0]) - e[0], 0.0)
            dy = np.maximum(np.abs(by - c[1]) - e[1], 0.0)
            dz = np.maximum(np.abs(bz - c[2]) - e[2], 0.0)
            hit = dx**2 + dy**2 + dz**2 <= obstacle.radius**2
        else:
            assert isinstance(obstacle, Cylinder) and np.allclose(obstacle.axis, [0, 0, 1])
            c = obstacle.center
            dx = np.maximum(np.abs(bx - c[0]) - e[0], 0.0)
            dy = np.maximum(np.abs(by - c[1]) - e[1], 0.0)
            hit = (dx**2 + dy**2 <= obstacle.radius**2) & (
                np.abs(bz - c[2]) <= obstacle.half_length + e[2]
            )
        free = free & ~hit
    return np.broadcast_to(free, shape).copy(), lo


@pytest.mark.parametrize("name", HARD)
def test_hard_scene_is_solvable_by_an_independent_grid_search(name: str) -> None:
    from scipy import ndimage

    scene = _scene(name)
    h = 0.03
    free, origin = _independent_free_grid(scene, h)
    labels, _ = ndimage.label(free)  # 6-connectivity: axis steps of h between free centres
    start, goal = (
        tuple(np.floor((np.asarray(p) - origin) / h).astype(int))
        for p in (scene.start.position, scene.goal.position)
    )

    def nearest_free_label(index):
        window = tuple(slice(max(i - 2, 0), i + 3) for i in index)
        values = labels[window]
        return set(values[values > 0].tolist())

    assert nearest_free_label(start) & nearest_free_label(goal), f"{name}: start and goal apart"
    # ... and hard: the straight start-goal segment is not free for the nominal robot
    segment = np.linspace(scene.start.position, scene.goal.position, 400)
    assert robot_blocked(scene, segment).any() or name == "slot"


def test_hard_scenes_have_the_issue_geometry() -> None:
    # two openings 0.72 x 0.45 and 0.66 x 0.40 m; the slot 0.60 x 0.29 m on the start-goal axis
    scene = _scene("two_openings")
    walls = [o for o in scene.obstacles if o.name.startswith("wall")]
    assert len(walls) == 8
    slot = _scene("slot")
    y = np.linspace(-0.3 + 1e-6, 0.3 - 1e-6, 7)
    probe = np.stack([np.full_like(y, -0.9), y, np.full_like(y, 1.0)], 1)
    inside = [any(np.all(np.abs(p - o.center) <= o.half_extents) for o in slot.obstacles)
              for p in probe]
    assert not any(inside)
    assert np.allclose(slot.start.position[1:], slot.goal.position[1:])
    columns = [o for o in _scene("slalom").obstacles if isinstance(o, Cylinder)]
    assert len(columns) == 5 and all(c.half_length * 2 == 2.5 for c in columns)
    clutter = _scene("clutter")
    assert len(clutter.obstacles) == 17
    assert {type(o) for o in clutter.obstacles} == {Box, Sphere}
    assert np.allclose(clutter.workspace_max - clutter.workspace_min, [6, 6, 3])


# ----------------------------------------------------------------------------- guide path
@pytest.mark.parametrize("name", (*HARD, "window"))
def test_guide_path_avoids_obstacles(name: str) -> None:
    scene = load_scene("window") if name == "window" else _scene(name)
    guide = guide_path(scene, scene.start.position, scene.goal.position, (0.0,))
    assert_guide_free_on_coal(scene, guide, name)  # independent check: coal every 1 cm


def test_guide_is_centred_in_the_openings() -> None:
    scene = _scene("two_openings")
    guide = guide_path(scene, scene.start.position, scene.goal.position, (0.0,))
    for x, middle in ((-1.0, (-0.94, 0.83)), (1.0, (0.93, 1.555))):
        point = guide.points[np.argmin(np.abs(guide.points[:, 0] - x))]
        assert np.allclose(point[1:], middle, atol=0.006), point


def _opening_middle(scene, wall: str) -> tuple[np.ndarray, float, float]:
    """(body-origin (y, z) of the middle of the opening, wall x, wall half thickness) of the
    wall named ``wall`` ("w1", "w2") of a tight-openings scene, from its four boxes "-y", "+y",
    "below", "above" (independent of the guide)."""
    box = {o.name.split(" ", 1)[1]: o for o in scene.obstacles if o.name.startswith(wall + " ")}
    top = lambda b, d: b.center[d] + b.half_extents[d]  # noqa: E731
    bottom = lambda b, d: b.center[d] - b.half_extents[d]  # noqa: E731
    middle = 0.5 * np.array([top(box["-y"], 1) + bottom(box["+y"], 1),
                             top(box["below"], 2) + bottom(box["above"], 2)])
    return middle - scene.robot.center[1:], box["-y"].center[0], box["-y"].half_extents[0]


def test_the_guide_enters_tight_openings_along_their_axis() -> None:
    """A review's scene: the second opening (6 cm per side) is reached by a diagonal climb. The
    guide was centred in the wall only; where the robot box's front had entered the opening
    the guide was still 1.2-3.3 cm off its middle (the centring's intervals, measured across
    the skewed tangent there, had been dropped), and R-SARRT timed out at 60 s on 2 of 3
    seeds. It now runs along the opening's axis over the robot's reach on both sides."""
    # and with the walls 0.8 m apart face to face (a second review: the guide left the first
    # opening's axis with the box still 12 cm inside the wall, and no seed planned in 150 s)
    for name in ("two_tight_openings", "close_openings"):
        scene = _scene(name)
        guide = guide_path(scene, scene.start.position, scene.goal.position, (0.0,))
        reach = float(scene.robot.half_extents[0] + abs(scene.robot.center[0]))  # along x
        for wall in ("w1", "w2"):
            middle, wall_x, half_thickness = _opening_middle(scene, wall)
            near = np.abs(guide.points[:, 0] - wall_x) <= half_thickness + reach
            assert near.sum() >= 8
            off = np.abs(guide.points[near][:, 1:] - middle)
            assert off.max() < 0.002, (name, wall, middle, off.max())


def _r_sarrt_within_40_iterations(name: str, seeds: int) -> tuple:
    """(problem, exact estimator, [result per seed]) of R-SARRT with the defaults, at most 40
    iterations per seed (the time limit only guards a stuck run)."""
    scene = _scene(name)
    problem = PlanningProblem.from_scene(scene)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    estimators = {"nominal": make_estimator("nominal", context),
                  "exact": make_estimator("exact", context)}
    results = []
    for seed in range(seeds):
        planner = build_planner("r-sarrt", problem, context, estimators=estimators,
                                parameters=planner_parameters("r-sarrt", seed=seed))
        results.append(planner.solve(time_limit_s=600.0, max_iterations=40))
    return problem, estimators["exact"], results


@pytest.mark.parametrize("name", ["two_tight_openings", "close_openings"])
def test_r_sarrt_solves_tight_openings_in_series_within_a_small_budget(name: str) -> None:
    problem, exact, results = _r_sarrt_within_40_iterations(name, 2)
    for seed, result in enumerate(results):
        assert result.solved, (seed, result.reason)
        assert result.iterations >= 1 and len(result.path) >= 8  # a chain, not one edge
        verdict = exact.evaluate([exact.root(problem.start)], [result.trajectory])[0]
        assert verdict.valid, verdict.reason
        x = result.trajectory.position[:, 0]
        assert x.min() < -1.2 and x.max() > 1.2


def test_no_guide_through_a_closed_wall() -> None:
    data = {
        "name": "closed",
        "workspace": {"min": [-1.5, -1.0, 0.0], "max": [1.5, 1.0, 2.0]},
        "start": {"position": [-1.0, 0.0, 1.0]},
        "goal": {"position": [1.0, 0.0, 1.0]},
        "obstacles": [{"kind": "box", "center": [0, 0, 1], "half_extents": [0.05, 1.0, 1.0]}],
    }
    scene = scene_from_dict(data, "closed.toml")
    assert guide_path(scene, scene.start.position, scene.goal.position, fallback=False) is None


# ----------------------------------------------------------------------------- yaw modes
def _yaw_trajectory(yaw: np.ndarray, rate: np.ndarray | None = None) -> DesiredTrajectory:
    n = len(yaw)
    zeros = np.zeros((n, 3))
    rate = np.gradient(yaw, 0.05) if rate is None else rate
    return DesiredTrajectory(np.arange(n) * 0.05, zeros, zeros, zeros, zeros, yaw, rate,
                             np.zeros(n))


def test_yaw_corridor_of_each_mode() -> None:
    start = np.zeros(12)
    start[3] = math.radians(170)
    goal = np.zeros(12)
    goal[3] = math.radians(-170)  # wrapped difference +20 deg
    assert yaw_corridor("free", start, goal) is None
    corridor = yaw_corridor("goal", start, goal)
    assert corridor.direction == 1
    assert corridor.low == pytest.approx(start[3])
    assert corridor.high == pytest.approx(math.radians(190))
    forward = np.linspace(corridor.low, corridor.high, 30)
    assert corridor.admits(_yaw_trajectory(forward))
    assert not corridor.admits(_yaw_trajectory(forward[::-1]))  # against the turn
    assert not corridor.admits(_yaw_trajectory(forward - 0.01))  # outside
    bump = np.concatenate([forward[:15], forward[14:5:-1], forward[5:]])
    assert not corridor.admits(_yaw_trajectory(bump))
    fixed = yaw_corridor("fixed", start, start)
    assert fixed.direction == 0
    assert fixed.admits(_yaw_trajectory(np.full(5, start[3]), np.zeros(5)))
    assert not fixed.admits(_yaw_trajectory(np.full(5, start[3] + 1e-3), np.zeros(5)))
    velocity = yaw_corridor("velocity", start, goal)
    assert velocity.direction is None
    assert velocity.high - velocity.low < 2 * math.pi
    assert velocity.admits(_yaw_trajectory(start[3] + np.linspace(-2.5, 2.8, 40)))
    assert not velocity.admits(_yaw_trajectory(start[3] + np.linspace(0, 2 * math.pi, 40)))
    assert isinstance(velocity, YawCorridor)


@pytest.mark.parametrize("mode", ["fixed", "goal", "velocity", "free"])
@pytest.mark.parametrize("guided", [True, False])
def test_drawn_states_follow_the_yaw_mode(mode: str, guided: bool) -> None:
    scene = _scene("clutter")
    sampling = "guided" if guided else "uniform"
    problem = PlanningProblem.from_scene(scene, yaw=mode, sampling=sampling)
    problem.goal = problem.goal.with_yaw(math.radians(60))
    sampler = ModeSampler(problem, seed=3)
    states = np.stack([sampler.sample().vector for _ in range(600)])
    assert states_steerable(states, problem.bounds, as_goal=False).all()
    assert states_steerable(states, problem.bounds, as_goal=True).all()
    states = states[~np.all(states == problem.goal.vector, axis=1)]  # goal draws are the goal
    yaw, rate = states[:, 3], states[:, 7]
    if mode == "fixed":
        assert np.all(yaw == 0.0) and np.all(rate == 0.0)
    elif mode == "goal":
        assert np.all((yaw >= -1e-12) & (yaw <= math.radians(60) + 1e-12))
        assert np.all(rate >= 0.0) and np.any(rate > 0.0)
        assert np.all(states[:, 11] == 0.0)
    elif mode == "velocity":
        moving = np.hypot(states[:, 4], states[:, 5]) >= 0.3
        heading = np.arctan2(states[moving, 5], states[moving, 4])
        corridor = yaw_corridor("velocity", problem.start, problem.goal)
        assert np.all((yaw >= corridor.low) & (yaw <= corridor.high))
        facing = np.abs(np.remainder(yaw[moving] - heading + math.pi, 2 * math.pi) - math.pi)
        assert np.mean(facing < 1e-9) > 0.9  # the rest: clipped at the corridor's ends
    else:
        assert yaw.min() < -2.5 and yaw.max() > 2.5  # the paper's uniform yaw
    if guided:
        assert sampler.stats["guide_found"] and sampler.stats["draws_guided"] > 300
        assert sampler.stats["draws_goal"] > 20


def _small_window_scene(start_yaw_deg: float, goal_yaw_deg: float):
    """A 3.2 x 2.4 x 2.2 m room with a wall and a 0.9 x 0.9 m window (cheap nominal plans)."""
    wall = [
        {"kind": "box", "center": [0.0, -0.825, 1.1], "half_extents": [0.05, 0.375, 1.1]},
        {"kind": "box", "center": [0.0, 0.825, 1.1], "half_extents": [0.05, 0.375, 1.1]},
        {"kind": "box", "center": [0.0, 0.0, 0.3], "half_extents": [0.05, 0.45, 0.3]},
        {"kind": "box", "center": [0.0, 0.0, 1.85], "half_extents": [0.05, 0.45, 0.35]},
    ]
    data = {
        "name": "small-window",
        "workspace": {"min": [-1.6, -1.2, 0.0], "max": [1.6, 1.2, 2.2]},
        "start": {"position": [-1.0, 0.6, 1.0], "yaw_deg": start_yaw_deg},
        "goal": {"position": [1.0, -0.6, 1.1], "yaw_deg": goal_yaw_deg},
        "obstacles": wall,
    }
    return scene_from_dict(data, "small-window.toml")


@pytest.mark.parametrize(
    "mode, start_deg, goal_deg",
    [("goal", 170.0, -170.0), ("goal", 0.0, 90.0), ("fixed", -150.0, 160.0),
     ("velocity", 0.0, 0.0), ("goal", 30.0, 30.0)],
)
def test_no_plan_winds_the_yaw(mode: str, start_deg: float, goal_deg: float) -> None:
    scene = _small_window_scene(start_deg, goal_deg)
    problem = PlanningProblem.from_scene(scene, yaw=mode)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    wrapped = abs(math.remainder(math.radians(goal_deg - start_deg), 2 * math.pi))
    for seed in range(3):
        estimators = {"nominal": make_estimator("nominal", context)}
        planner = build_planner("rrt", problem, context, estimators=estimators,
                                parameters=planner_parameters("rrt", seed=seed))
        result = planner.solve(time_limit_s=600.0, max_iterations=3000)
        assert result.solved, result.reason
        yaw = result.trajectory.yaw
        total = float(np.sum(np.abs(np.diff(yaw))))
        assert yaw.max() - yaw.min() < 2 * math.pi - 0.1, "never a full turn"
        if mode in ("goal", "fixed"):
            assert total <= wrapped + 1e-5, (total, wrapped)
            assert math.isclose(yaw[-1] - yaw[0], math.copysign(wrapped, yaw[-1] - yaw[0]),
                                abs_tol=1e-9)


# ----------------------------------------------------------------------------- R-SARRT
def test_r_sarrt_solves_two_openings_with_a_tree_search() -> None:
    scene = _scene("two_openings")
    problem = PlanningProblem.from_scene(scene)  # defaults: yaw goal, guided sampling
    assert problem.yaw == "goal" and isinstance(problem.sampling, SamplingOptions)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    estimators = {"nominal": make_estimator("nominal", context),
                  "exact": make_estimator("exact", context)}
    planner = build_planner("r-sarrt", problem, context, estimators=estimators,
                            parameters=planner_parameters("r-sarrt", seed=1))
    # the iteration limit binds (deterministic); the time limit only guards a stuck run
    result = planner.solve(time_limit_s=600.0, max_iterations=600)
    assert result.solved, result.reason
    # a tree search, not one edge (the iterations are few: guide connections chain the edges)
    assert result.iterations >= 2 and len(result.path) >= 8 and result.tree_size >= 8
    assert np.all(result.trajectory.yaw == 0.0)
    exact = estimators["exact"]
    verdict = exact.evaluate([exact.root(problem.start)], [result.trajectory])[0]
    assert verdict.valid, verdict.reason
    # the plan passes both openings: x crosses both walls
    x = result.trajectory.position[:, 0]
    assert x.min() < -1.2 and x.max() > 1.2


def test_r_sarrt_solves_two_openings_within_a_small_budget() -> None:
    """The planning-time target's test: with the defaults R-SARRT passes both openings within 40
    iterations on every seed tried (the guided sampling without the frontier draws, guide
    connections and narrow speed needed 150-260 iterations, docs/results.md); the chain of guide
    connections makes a tree that follows the guide, not one edge."""
    problem, exact, results = _r_sarrt_within_40_iterations("two_openings", 3)
    for seed, result in enumerate(results):
        assert result.solved, (seed, result.reason)
        assert result.stats["guide_connections_valid"] >= 5
        assert len(result.path) >= 8
        yaw = result.trajectory.yaw
        assert np.all(yaw == 0.0), "yaw goal 0 -> 0: the yaw never turns"
        verdict = exact.evaluate([exact.root(problem.start)], [result.trajectory])[0]
        assert verdict.valid, verdict.reason
        x = result.trajectory.position[:, 0]
        assert x.min() < -1.2 and x.max() > 1.2


def _fake_tree(states: np.ndarray) -> Tree:
    tree = Tree()
    for i, state in enumerate(states):
        tree.add(state, i - 1, None if i == 0 else _state_edge(), None)
    return tree


def _state_edge() -> DesiredTrajectory:
    t = np.array([0.0, 0.05])
    zeros = np.zeros((2, 3))
    return DesiredTrajectory(t_s=t, position=zeros, velocity=zeros, acceleration=zeros,
                             jerk=zeros, yaw=np.zeros(2), yaw_rate=np.zeros(2),
                             yaw_acceleration=np.zeros(2))


def test_frontier_draws_and_guide_connections() -> None:
    scene = _scene("two_openings")
    problem = PlanningProblem.from_scene(scene)
    sampler = ModeSampler(problem, seed=5)
    guide = sampler.guide
    # a node on the guide at 2 m; one in front of the first wall, 0.45 m beside the opening
    # (nearer to the guide than the guide's clearance there would allow: off the guide's tube)
    on_guide = np.zeros(12)
    on_guide[:3] = guide.at(np.array([2.0]))[0][0]
    behind_wall = np.zeros(12)
    behind_wall[:3] = [-1.4, -0.5, 0.83]
    tree = _fake_tree(np.stack([problem.start.vector, on_guide, behind_wall]))
    sampler.observe(tree)
    assert math.isclose(sampler.stats["frontier_m"], 2.0, abs_tol=0.03)
    ahead = sampler._look_ahead_m(sampler._frontier)
    arcs = [sampler._frontier_arc() for _ in range(5)]  # back to 0.25 + 4 / 10 look-aheads
    assert all(2.0 - 0.65 * ahead - 0.03 <= a <= 2.0 + ahead + 0.03 for a in arcs)
    # connection target: on the guide, one look-ahead further, velocity along the tangent
    target = sampler.connection_target(on_guide)
    arc, distance, _ = (a[0] for a in guide.locate(target[None, :3]))
    assert distance < 0.005  # on the guide (between two of its points 5 cm apart)
    assert math.isclose(arc, 2.0 + sampler._look_ahead_m(2.0), abs_tol=0.06)
    tangent = guide.at(np.array([arc]))[1][0]
    assert float(target[4:7] @ tangent) > 0.99 * np.linalg.norm(target[4:7]) > 0
    assert states_steerable(target[None], problem.bounds, as_goal=True).all()
    assert sampler.connection_target(behind_wall) is None, "off the guide: no connection"
    # the profile keeps one narrow speed where the clearance nearby is tight
    tight = sampler._window_clearance <= NARROW_TIGHT_M
    assert tight.any() and np.all(sampler._profile[tight] <= 0.5 + 1e-9)


def test_planning_time_parts_can_be_switched_off() -> None:
    """frontier_fraction=0, guide_connections=0, narrow_speed=None: the guided sampling before
    them (no frontier draws, no connection attempts, no narrow cap), and draws independent of
    the tree; --sampling uniform still gives the paper's StateSampler."""
    from sensiplan.steering import StateSampler

    scene = _scene("two_openings")
    off = SamplingOptions(frontier_fraction=0.0, guide_connections=0, narrow_speed=None)
    problem = PlanningProblem.from_scene(scene, sampling=off)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    estimators = {"nominal": make_estimator("nominal", context)}
    planner = build_planner("rrt", problem, context, estimators=estimators,
                            parameters=planner_parameters("rrt", seed=0))
    result = planner.solve(time_limit_s=600.0, max_iterations=30)
    assert result.stats["guide_connections"] == 0
    assert result.stats["sampler"]["draws_frontier"] == 0
    assert result.stats["sampler"]["connection_targets"] == 0
    # draws do not depend on the tree when the frontier is off
    a, b = ModeSampler(problem, seed=2), ModeSampler(problem, seed=2)
    b.observe(_fake_tree(np.stack([problem.start.vector] * 3)))
    assert np.array_equal(np.stack([a.sample().vector for _ in range(50)]),
                          np.stack([b.sample().vector for _ in range(50)]))
    on = ModeSampler(PlanningProblem.from_scene(scene), seed=2)
    assert np.max(a._profile) >= np.max(on._profile)
    assert np.any(a._profile > on._profile + 0.05), "no narrow cap when switched off"
    paper = PlanningProblem.from_scene(scene, yaw="free", sampling="uniform")
    assert isinstance(paper.make_sampler(0), StateSampler)


def _rollout_chunks(edges) -> int:
    """Chunks of the exact estimator's rollout that a plan's edges take (21 samples each, one
    per started second of every edge; estimators.ROLLOUT_CHUNK_SAMPLES)."""
    return sum(max(1, math.ceil((edge.num_samples - 1) / 20)) for edge in edges)


@pytest.mark.parametrize("widen", [False, True])
def test_fitted_guide_connection_reaches_its_waypoint_within_the_range(widen: bool) -> None:
    """A fitted guide connection (the default) ends on its guide waypoint within the 1 s range
    (one 21-sample rollout chunk); unfitted (fit_connections=False) the waypoint is one
    look-ahead ahead, whose steered edge here is longer than the range (cut, or two chunks).
    On the centred voxel guide every fit of this chain is within the range; on the default
    guide bent onto wider arcs, whose speed profile changes faster in the turns, 13 of the first
    16 are (the others take 1.1-1.55 s, two chunks), so 6 of these 8 must be, all within 2 s."""
    scene = _scene("zigzag")
    problem = PlanningProblem.from_scene(scene, sampling=SamplingOptions(guide_arcs=widen))
    assert problem.sampling.fit_connections and problem.sampling.guide_connections == 32
    sampler = ModeSampler(problem, seed=5)
    unfitted = ModeSampler(  # the same guide (replace keeps the problem's cache)
        dataclasses.replace(
            problem, sampling=SamplingOptions(fit_connections=False, guide_arcs=widen)
        ),
        seed=5,
    )
    steering = problem.steering
    guide = sampler.guide
    flat = sampler._waypoints(np.array([3.5]), problem.start.vector)[0]  # a guide state
    arcs, within = [], 0
    for _ in range(8):  # a chain of fitted waypoints along the guide
        target = sampler.connection_target(flat, 1.0)
        duration = steering.duration(flat, target)
        assert duration <= 2.0 + 1e-9
        if duration <= 1.0 + 1e-9:
            within += 1
            assert steering.steer(flat, target).num_samples <= 21, "one rollout chunk"
        arc, distance, _ = (a[0] for a in guide.locate(target[None, :3]))
        assert distance <= GUIDE_SPACING_M / 2 + 1e-9  # on the guide, between two points
        arcs.append(arc)
        far = unfitted.connection_target(flat)
        assert np.allclose(far, unfitted.connection_target(flat, 1.0))  # the range is ignored
        far_arc = guide.locate(far[None, :3])[0][0]
        assert math.isclose(far_arc, guide.locate(flat[None, :3])[0][0]
                            + unfitted._look_ahead_m(guide.locate(flat[None, :3])[0][0]),
                            abs_tol=0.06)
        tangent = guide.at(np.array([arc]))[1][0]
        assert float(target[4:7] @ tangent) > 0.95 * np.linalg.norm(target[4:7]) > 0
        top = np.max(sampler._profile[np.abs(guide.arc_length_m - arc) <= 0.05])
        assert np.linalg.norm(target[4:7]) <= CONNECT_SPEED_FRACTION * top + 1e-9
        flat = target
    assert np.all(np.diff(arcs) > 0.2), "the chain advances along the guide"
    assert within == 8 if not widen else within >= 6, within
    assert sampler.stats["connections_fitted"] == within


def test_rrt_zigzag_chain_counts() -> None:
    """The zig-zag corridor with the defaults against the same three parts switched off
    (``guided-v2``: at most 8 chained guide connections, unfitted waypoints, unscreened goal
    connections): counts, not times (nominal RRT, so no rollout is compiled). Seeds 0-2 here:
    the defaults solve in <= 3 iterations with <= 5 goal connections attempted (25-27 screened
    out on the guide's grid) and plans whose edges take at most ceil(duration) + 8 rollout
    chunks (1-7 more measured; the guide moved by up to 1.25 mm at a few centring ties took seed
    2 from +6 to +7); guided-v2 needs 8-15 iterations, 27-41 goal connection attempts and
    42-52 % more chunks than seconds (cut edges end before the range, uncut ones run past it)."""
    scene = _scene("zigzag")
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    estimators = {"nominal": make_estimator("nominal", context)}
    off = SamplingOptions(guide_connections=8, fit_connections=False,
                          screen_goal_connections=False)
    problems = {"new": PlanningProblem.from_scene(scene)}
    problems["v2"] = dataclasses.replace(problems["new"], sampling=off)  # one guide search
    for seed in range(3):
        results = {}
        for label, problem in problems.items():
            planner = build_planner("rrt", problem, context, estimators=estimators,
                                    parameters=planner_parameters("rrt", seed=seed))
            result = planner.solve(time_limit_s=600.0, max_iterations=200)
            assert result.solved, (label, seed, result.reason)
            results[label] = result
        new, v2 = results["new"], results["v2"]
        assert new.iterations <= 3 < 8 <= v2.iterations, (seed, new.iterations, v2.iterations)
        assert new.stats["goal_attempts"] <= 5 and new.stats["goal_screened"] >= 20
        assert v2.stats["goal_attempts"] >= 27 and v2.stats["goal_screened"] == 0
        assert new.stats["sampler"]["connections_fitted"] >= 15
        assert v2.stats["sampler"]["connections_fitted"] == 0
        assert _rollout_chunks(new.edges) <= math.ceil(new.cost_s) + 8
        assert _rollout_chunks(v2.edges) > math.ceil(v2.cost_s) + 8


def test_goal_segment_screen() -> None:
    """screen_goal_segments (the default): the goal edge of a guide-connection node is steered
    only where the straight segment to the goal lies in free voxels of the guide's grid. In the
    zig-zag corridor the partitions block it from the start and from the middle of the guide,
    not from the guide's last 0.5 m; switched off (or with the goal screen off) nothing is
    refused."""
    scene = _scene("zigzag")
    problem = PlanningProblem.from_scene(scene)
    assert problem.sampling.screen_goal_segments
    sampler = ModeSampler(problem, seed=0)
    guide = sampler.guide
    on = [sampler._waypoints(np.array([s]), problem.start.vector)[0]
          for s in (0.0, guide.length_m / 2, guide.length_m - 0.5)]
    assert [sampler.goal_segment_free(flat) for flat in on] == [False, False, True]
    assert sampler.stats["goal_segments_screened_out"] == 2
    for off in (SamplingOptions(screen_goal_segments=False),
                SamplingOptions(screen_goal_connections=False)):
        other = ModeSampler(dataclasses.replace(problem, sampling=off), seed=0)
        assert all(other.goal_segment_free(flat) for flat in on)
        assert other.stats["goal_segments_screened_out"] == 0


def test_prescreen_ahead_keeps_the_tree() -> None:
    """prescreen_ahead = 4 (the default) steers and prescreens the next guide connections in
    one nominal call: R-SARRT on two_openings grows node for node the tree of prescreen_ahead
    = 1 (seeds 0-1), with fewer nominal prescreen calls."""
    scene = _scene("two_openings")
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    estimators = {"nominal": make_estimator("nominal", context),
                  "exact": make_estimator("exact", context)}
    nominal_calls = [0]
    evaluate = estimators["nominal"].evaluate

    def counted(parents, edges):
        nominal_calls[0] += 1
        return evaluate(parents, edges)

    estimators["nominal"].evaluate = counted
    ahead = PlanningProblem.from_scene(scene)
    assert ahead.sampling.prescreen_ahead == 4
    one = dataclasses.replace(ahead, sampling=SamplingOptions(prescreen_ahead=1))
    for seed in range(2):
        runs = {}
        for label, problem in (("ahead", ahead), ("one", one)):
            nominal_calls[0] = 0
            planner = build_planner("r-sarrt", problem, context, estimators=estimators,
                                    parameters=planner_parameters("r-sarrt", seed=seed))
            result = planner.solve(time_limit_s=600.0, max_iterations=40)
            assert result.solved, (label, seed, result.reason)
            runs[label] = (planner, result, nominal_calls[0])
        (p4, r4, calls4), (p1, r1, calls1) = runs["ahead"], runs["one"]
        assert len(p4.tree.nodes) == len(p1.tree.nodes)
        for a, b in zip(p4.tree.nodes, p1.tree.nodes, strict=True):
            assert a.parent == b.parent and np.array_equal(a.flat, b.flat)
        assert r4.path == r1.path and r4.cost_s == r1.cost_s
        for key in ("guide_connections", "guide_connections_valid", "prescreen_rejections",
                    "edge_evaluations", "goal_attempts"):
            assert r4.stats[key] == r1.stats[key], key
        assert r4.stats["guide_prescreen_batches"] >= 2
        assert "guide_prescreen_batches" not in r1.stats
        assert calls4 + 5 <= calls1, (seed, calls4, calls1)


def test_guide_chain_prescreens_each_edge_as_alone() -> None:
    """``_guide_chain`` (prescreen_ahead): the edges steered ahead (each from the end of the
    previous one, cut at the range) get, in one batched call, the prescreen verdict each would
    get alone; here the third target lies behind the first zig-zag partition (the edge
    collides at sample 17) and the fourth edge starts in it (sample 0)."""
    scene = _scene("zigzag")
    problem = PlanningProblem.from_scene(scene)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    nominal = make_estimator("nominal", context)
    planner = build_planner("r-sarrt", problem, context, estimators={"nominal": nominal},
                            parameters=planner_parameters("r-sarrt", seed=0))

    def state(position):
        flat = np.zeros(12)
        flat[:3] = position
        return flat

    points = [[-2.6, 0.3, 1.2], [-2.4, 0.6, 1.2], [-1.8, 0.6, 1.2], [-1.5, 0.6, 1.2]]
    targets = iter(state(p) for p in points)
    start = state([-2.9, 0.0, 1.2])
    chain, ended = planner._guide_chain(start, 4, lambda flat, range_s: next(targets))
    assert len(chain) == 4 and not ended
    flat = start
    for edge, end, verdict in chain:
        alone = nominal.evaluate([None], [edge])[0]
        assert (verdict.valid, verdict.first_invalid_sample) == (
            alone.valid, alone.first_invalid_sample)
        assert np.array_equal(edge.position[0], flat[:3]) and edge.duration_s <= 1.35 + 1e-9
        flat = end
    assert [v.valid for _, _, v in chain] == [True, True, False, False]
    assert [v.first_invalid_sample for _, _, v in chain][2:] == [17, 0]
    # no target: the chain ends (and a single edge is left to _evaluate's own prescreen)
    chain, ended = planner._guide_chain(start, 4, lambda flat, range_s: None)
    assert chain == [] and ended
    one = iter([state(points[0]), None])
    chain, ended = planner._guide_chain(start, 4, lambda flat, range_s: next(one))
    assert len(chain) == 1 and chain[0][2] is None and ended


def test_frontier_draws_of_a_long_stall_do_not_pile_onto_the_start() -> None:
    """A review's three openings: after a long stall the frontier window reached back past the
    start and clipped draws piled onto it (41 % of a 1,678-node tree at rest within 10 cm of
    the start). The draws are uniform over the part of the window on the guide."""
    scene = _scene("two_openings")
    problem = PlanningProblem.from_scene(scene)
    sampler = ModeSampler(problem, 0)
    assert sampler.guide is not None
    sampler._frontier = 0.5  # the frontier half a metre along, stalled for 2,000 draws
    sampler._stall = 2000
    arcs = np.array([sampler._frontier_arc() for _ in range(400)])
    assert np.all((arcs >= 0.0) & (arcs <= sampler.guide.length_m))
    assert np.mean(arcs < 1e-9) == 0.0  # clipped draws would put about 93 % here
    high = min(0.5 + sampler._look_ahead_m(0.5), sampler.guide.length_m)
    assert np.max(arcs) <= high  # uniform over [0, frontier + look-ahead]
    assert abs(np.mean(arcs < 0.25) - 0.25 / high) < 0.07


def test_a_slow_robot_flies_its_guide_near_its_speed_bound() -> None:
    """`slow_hall` (v_max 1 m/s): the guided speeds' cap is min(2.5 m/s, 0.9 v_max) instead of
    half of v_max (a review's 18 m hall at 1 m/s took 36.3 s, 25.7 s with this), the profile
    reaches it on the straight, and R-SARRT's plan passes the exact check at a mean speed
    above 0.65 m/s (0.57 m/s with half of v_max); the default bounds keep 2.5 m/s."""
    from sensiplan.planners.sampling import guide_speed_cap

    assert guide_speed_cap(5.0, 0.5) == pytest.approx(2.5)
    assert guide_speed_cap(1.0, 0.5) == pytest.approx(0.9)
    assert guide_speed_cap(3.0, 0.5) == pytest.approx(2.5)
    assert guide_speed_cap(10.0, 0.5) == pytest.approx(5.0)
    assert guide_speed_cap(5.0, 0.2) == pytest.approx(2.5)  # the floor
    assert guide_speed_cap(5.0, 0.2, floor_mps=0.0) == pytest.approx(1.0)  # the fraction alone
    problem, exact, (result,) = _r_sarrt_within_40_iterations("slow_hall", 1)
    sampler = ModeSampler(problem, seed=0)
    assert np.max(sampler._profile) == pytest.approx(0.9, abs=1e-9)
    assert result.solved, result.reason
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    position = result.trajectory.position
    length = float(np.sum(np.linalg.norm(np.diff(position, axis=0), axis=1)))
    assert np.max(np.abs(result.trajectory.velocity)) <= 1.0 + 1e-6  # per axis
    assert length / result.trajectory.t_s[-1] > 0.65
