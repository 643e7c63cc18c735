"""R-SARRT with the defaults on three scenes written as a user would write them and not tuned
for the planner: a vertical shaft (a 0.8 m hole in a ceiling slab), a wall turned 40 deg about z
with a window and a slot wall behind it (rotated boxes, a -150 deg goal-mode yaw turn), three
walls with doors alternating sides and heights around a pillar, and three walls with openings
that leave 6-7 cm per side (a review's scene, which R-SARRT never solved while the guide lost its
centring in the openings), and two scenes where the goal-mode turn fits only in the open (a
0.62 m door before a 180 deg turn; start and goal in 0.62 m pockets with a 90 deg turn): the
guide at every yaw of the turn does not exist there and the turn is placed along the guide at
the start yaw (sampling.turn_schedule); and one where it must come before a door that only the
goal yaw passes (turn_door: the guide at the start yaw does not exist either, so the turn is
placed along the guide at the goal yaw). Each plan needs a tree (not the
direct goal connection), passes the exact robust check from the start state as one trajectory,
and never turns the yaw beyond the wrapped start-to-goal difference."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.planners import (
    EstimatorContext,
    PlanningProblem,
    build_planner,
    make_estimator,
    planner_parameters,
)
from sensiplan.scenes import load_scene

SCENES = Path(__file__).parent / "scenes"


#: Iteration budgets (30 unless named): three_holes took 16-49 iterations on seeds 0-2, nooks
#: 12-49; tight_hatch 3 and 1 on seeds 0-1 (94 on seed 0 before steep passages were entered
#: upright, ``guide.ALIGN_STEEP_MARGIN_M``).
BUDGET = {"three_holes": 150, "nooks": 150}


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@pytest.mark.parametrize("name", ["shaft", "slanted", "doors", "three_holes", "nooks",
                                  "door_turn", "turn_door", "tight_hatch"])
def test_r_sarrt_solves_an_untuned_scene_robustly(name) -> None:
    scene = load_scene(SCENES / f"{name}.toml")
    problem = PlanningProblem.from_scene(scene)
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    estimators = {"nominal": make_estimator("nominal", context),
                  "exact": make_estimator("exact", context)}
    start_yaw, goal_yaw = problem.start.vector[3], problem.goal.vector[3]
    turn = _wrap(goal_yaw - start_yaw)
    for seed in range(2):
        planner = build_planner("r-sarrt", problem, context, estimators=estimators,
                                parameters=planner_parameters("r-sarrt", seed=seed))
        result = planner.solve(time_limit_s=600.0, max_iterations=BUDGET.get(name, 30))
        assert result.solved, (name, seed, result.reason)
        assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
        exact = estimators["exact"]
        verdict = exact.evaluate([exact.root(problem.start)], [result.trajectory])[0]
        assert verdict.valid, (name, seed, verdict.reason)
        # The yaw moves monotonically from the start yaw by at most the wrapped difference.
        progress = (result.trajectory.yaw - start_yaw) * (1.0 if turn >= 0 else -1.0)
        assert np.all(np.diff(progress) >= -1e-9) and progress[-1] == pytest.approx(abs(turn))
        assert np.all(progress <= abs(turn) + 1e-9)


@pytest.mark.parametrize("name", ["door_turn", "nooks", "turn_door"])
def test_a_turn_that_fits_only_in_the_open_is_placed_there(name) -> None:
    """The guide grid at every yaw of the turn connects nothing (the door / the pockets pass
    only the start and goal yaws of the square robot), so the turn is placed on the guide
    found at the start yaw (turn_door: at the goal yaw, since its door passes only that):
    where the robot box is free at every yaw of the turn, with every
    guide point before it free at the start yaw and every point after it at the goal yaw
    (checked here with the pointwise test), and the sampler's yaw follows it."""
    from sensiplan.planners.guide import robot_blocked
    from sensiplan.planners.sampling import (
        ModeSampler,
        _cached_guide,
        guide_yaws,
        turn_schedule,
    )

    scene = load_scene(SCENES / f"{name}.toml")
    problem = PlanningProblem.from_scene(scene)
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    yaws = guide_yaws(problem.yaw, start[3], goal[3])
    assert len(yaws) > 1 and _cached_guide(problem, start, goal, yaws) is None
    schedule = turn_schedule(problem)
    assert schedule is not None
    at, fraction = schedule
    at_start = _cached_guide(problem, start, goal, yaws[:1])
    assert (at_start is None) == (name == "turn_door")
    guide = at_start if at_start is not None else _cached_guide(problem, start, goal, yaws[-1:])
    progress = guide.arc_length_m / guide.length_m
    turning = (progress > at[1]) & (progress < at[2])
    assert turning.sum() >= 3
    for yaw in yaws:
        assert not np.any(robot_blocked(scene, guide.points[turning], yaw)), yaw
    assert not np.any(robot_blocked(scene, guide.points[progress <= at[1]], yaws[0]))
    assert not np.any(robot_blocked(scene, guide.points[progress >= at[2]], yaws[-1]))
    sampler = ModeSampler(problem, seed=0)
    assert sampler.stats["turn_placed"] and sampler.guide is not None
    state = np.zeros(12)
    sampler._set_yaw(state, float(at[1]) * 0.5, 0.0)
    assert state[3] == pytest.approx(start[3]), "no turn before the stretch"
    sampler._set_yaw(state, 0.5 * float(at[2] + 1.0), 0.0)
    assert state[3] == pytest.approx(start[3] + _wrap(goal[3] - start[3])), "turned after it"


def _r_sarrt(scene, problem, seed: int, iterations: int):
    """(r-sarrt's result on the problem within ``iterations``, its exact estimator)."""
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    estimators = {"nominal": make_estimator("nominal", context),
                  "exact": make_estimator("exact", context)}
    planner = build_planner("r-sarrt", problem, context, estimators=estimators,
                            parameters=planner_parameters("r-sarrt", seed=seed))
    return planner.solve(time_limit_s=600.0, max_iterations=iterations), estimators["exact"]


def test_free_yaw_finds_the_yaw_a_slot_needs_and_turns_back() -> None:
    """`long_slot`: no guide exists at the start yaw (90 deg); free mode searches the guide at
    other yaws, finds one (the box fits the slot only near yaw 0 or 180 deg), places the turns
    where the box is free at every yaw of them, and r-sarrt's plan passes the slot at that
    yaw, robustly, turning no more than a half turn away from the start yaw."""
    from sensiplan.planners.guide import robot_blocked
    from sensiplan.planners.sampling import (
        ModeSampler,
        _cached_guide,
        _free_yaw_guide,
        free_yaw_schedule,
    )

    scene = load_scene(SCENES / "long_slot.toml")
    problem = PlanningProblem.from_scene(scene)
    assert problem.yaw == "free"
    start = np.asarray(problem.start.vector)
    assert _cached_guide(problem, start, np.asarray(problem.goal.vector), (start[3],)) is None
    guide, (at, offset) = _free_yaw_guide(problem)
    assert np.allclose(free_yaw_schedule(problem)[1], offset)
    slot_yaw = start[3] + offset[np.argmax(np.abs(offset))]
    assert abs(math.cos(slot_yaw)) > math.cos(math.radians(5.0)), "along the slot"
    # every guide point is free at the yaw the schedule gives there
    progress = guide.arc_length_m / guide.length_m
    yaws = start[3] + np.interp(progress, at, offset)
    for point, yaw in zip(guide.points, yaws, strict=True):
        assert not robot_blocked(scene, point[None], float(yaw))[0]
    assert offset[-1] == pytest.approx(0.0) and np.max(np.abs(offset)) <= math.pi + 1e-9
    assert ModeSampler(problem, seed=0).stats["turn_placed"]
    result, exact = _r_sarrt(scene, problem, seed=1, iterations=60)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    wall = np.argmin(np.abs(result.trajectory.position[:, 0]))
    assert abs(math.cos(result.trajectory.yaw[wall])) > math.cos(math.radians(10.0))
    assert np.max(np.abs(result.trajectory.yaw - start[3])) <= math.pi + 1e-6


def test_goal_yaw_passes_a_slot_at_a_yaw_inside_the_turn() -> None:
    """`half_turn_slot` (default `goal` mode, start yaw 0, goal yaw 180 deg): neither the start
    nor the goal yaw passes the slot, nor a grid free at every yaw of the turn; the guide is
    found at -90 deg (a yaw inside the turn) with the turn in two parts, every guide point is
    free at the yaw the schedule gives there, and r-sarrt's plan passes the slot near +-90 deg
    with a yaw that runs from 0 to the goal yaw without turning back (180 deg in all)."""
    from sensiplan.planners.guide import robot_blocked
    from sensiplan.planners.sampling import (
        _cached_guide,
        _intermediate_yaw_guide,
        guide_yaws,
        problem_guide,
        turn_schedule,
    )

    scene = load_scene(SCENES / "half_turn_slot.toml")
    problem = PlanningProblem.from_scene(scene)
    assert problem.yaw == "goal"
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    for yaws in ((start[3],), (goal[3],), guide_yaws("goal", start[3], goal[3])):
        assert _cached_guide(problem, start, goal, yaws) is None
    guide, (at, offset) = _intermediate_yaw_guide(problem)
    assert problem_guide(problem) is guide
    turn = -math.pi  # wrap(180 deg - 0): the half turn is taken through -90 deg
    at_turn, fraction = turn_schedule(problem)
    assert np.allclose(at_turn, at) and np.allclose(fraction * turn, offset)
    assert np.all(np.diff(fraction) >= 0) and fraction[0] == 0 and fraction[-1] == 1
    progress = guide.arc_length_m / guide.length_m
    for point, yaw in zip(guide.points, start[3] + np.interp(progress, at, offset), strict=True):
        assert not robot_blocked(scene, point[None], float(yaw))[0]
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=40)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    yaw = result.trajectory.yaw
    wall = np.argmin(np.abs(result.trajectory.position[:, 1]))
    assert abs(math.sin(yaw[wall])) > math.cos(math.radians(5.0)), "across the slot"
    assert np.all(np.diff(yaw) <= 1e-6), "the yaw never turns back"
    assert np.sum(np.abs(np.diff(yaw))) == pytest.approx(math.pi, abs=1e-4)


def test_velocity_yaw_takes_the_guide_found_at_another_yaw() -> None:
    """`long_slot` in `velocity` mode: the guide found at another yaw gives the positions, the
    yaw follows the travel direction (along the slot there), and r-sarrt's plan passes."""
    scene = load_scene(SCENES / "long_slot.toml")
    problem = PlanningProblem.from_scene(scene, yaw="velocity")
    assert problem.yaw == "velocity"
    from sensiplan.planners.sampling import ModeSampler, problem_guide

    assert problem_guide(problem) is not None
    assert ModeSampler(problem, seed=0)._yaw_plan is None, "the yaw follows the velocity"
    result, _ = _r_sarrt(scene, problem, seed=1, iterations=80)
    assert result.solved, result.reason
    wall = np.argmin(np.abs(result.trajectory.position[:, 0]))
    assert abs(math.cos(result.trajectory.yaw[wall])) > math.cos(math.radians(10.0))


def test_a_scene_closed_at_every_yaw_is_known_before_the_yaw_search(tmp_path) -> None:
    """`long_slot` with the slot walled up: the square inside the box at every yaw finds no
    path, so free mode does not search the guide at 16 yaws (a closed scene took 24 s)."""
    from sensiplan.planners.sampling import _connected_at_some_yaw, _free_yaw_guide

    text = (SCENES / "long_slot.toml").read_text().replace(
        "center = [0.0, 0.0, 1.9]\nhalf_extents = [0.1, 0.1, 0.6]",
        "center = [0.0, 0.0, 1.8]\nhalf_extents = [0.1, 0.1, 0.71]")  # fmt: skip
    assert text != (SCENES / "long_slot.toml").read_text()
    (tmp_path / "closed.toml").write_text(text)
    for path, open_ in ((SCENES / "long_slot.toml", True), (tmp_path / "closed.toml", False)):
        problem = PlanningProblem.from_scene(load_scene(path))
        start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
        assert _connected_at_some_yaw(problem, start, goal) == open_
    assert _free_yaw_guide(problem) is None


def test_free_yaw_searches_the_guide_at_the_yaw_of_a_rotated_wall() -> None:
    """`rotated_wall` (free mode, start and goal at yaw 0): a wall yawed -30 deg whose opening
    the robot box passes with 10 cm per side square to the wall, 0.85 cm at yaw 0 and 6.2 cm at
    -45 deg. The guide search tries the wall's yaw (``aligned_yaws``: 60 deg modulo a quarter
    turn, nearest to the start yaw -30 deg) before the 22.5 deg steps, and r-sarrt's plan
    passes the wall at that yaw, robustly. Before, the guide was found at -45 deg and R-SARRT
    timed out at 60 s on seeds 0 and 1."""
    from sensiplan.planners.sampling import aligned_yaws, free_mode_yaw_plan

    scene = load_scene(SCENES / "rotated_wall.toml")
    (wall_yaw,) = aligned_yaws(scene)
    assert math.degrees(wall_yaw) == pytest.approx(60.0, abs=1e-9)
    problem = PlanningProblem.from_scene(scene)
    assert problem.yaw == "free"
    passing, per_passage = free_mode_yaw_plan(problem)
    assert math.degrees(passing) == pytest.approx(-30.0, abs=0.5) and not per_passage
    # the goal mode holds yaw 0, which does not pass: `plan` names the yaw free mode's does
    held = PlanningProblem.from_scene(scene, yaw="goal")
    from sensiplan.planners.sampling import problem_guide

    assert problem_guide(held) is None
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=40)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    position = result.trajectory.position
    normal = np.array([math.cos(math.radians(-30.0)), math.sin(math.radians(-30.0))])
    crossing = np.argmin(np.abs(position[:, :2] @ normal))
    assert abs(math.degrees(_wrap(result.trajectory.yaw[crossing] + math.radians(30.0)))) < 5.0
    assert np.max(np.abs(result.trajectory.yaw)) <= math.radians(30.0 + 10.0)  # steering overshoot


def test_aligned_yaws_of_boxes_drawn_along_other_axes() -> None:
    """Rotated boxes give the azimuths of their horizontal axes modulo a quarter turn, most
    shared first; axis-aligned boxes, tilted axes and other obstacle kinds give none."""
    from sensiplan.planners.sampling import aligned_yaws
    from sensiplan.scenes import scene_from_dict

    def box(yaw_pitch_roll):
        return {"kind": "box", "center": [0.0, 0.0, 1.0], "half_extents": [0.1, 0.5, 0.5],
                "yaw_pitch_roll_deg": yaw_pitch_roll}

    data = {
        "name": "aligned",
        "workspace": {"min": [-3.0, -3.0, 0.0], "max": [3.0, 3.0, 3.0]},
        "start": {"position": [-2.0, -2.0, 1.0]},
        "goal": {"position": [2.0, 2.0, 1.0]},
        "obstacles": [box([20.0, 0.0, 0.0]), box([110.0, 0.0, 0.0]), box([-70.0, 0.0, 0.0]),
                      box([0.0, 0.0, 0.0]), box([90.0, 0.0, 0.0]), box([40.0, 30.0, 0.0]),
                      {"kind": "cylinder", "center": [1.0, 1.0, 1.0], "radius": 0.1,
                       "length": 1.0, "axis": [1.0, 1.0, 0.0]}],
    }
    yaws = [math.degrees(y) for y in aligned_yaws(scene_from_dict(data, "aligned.toml"))]
    # 20, 110 and -70 deg are one alignment (three boxes); the pitched box keeps one horizontal
    # axis (its y axis, at 40 + 90 deg), tilted ones give nothing
    assert yaws == pytest.approx([20.0, 40.0])


def test_free_yaw_searches_another_yaw_where_a_gap_is_square_to_no_axis() -> None:
    """`pillar_door` (no obstacle rotated, so no aligned yaw): the start yaw's guide leaves the
    box little room between the pillar and the door's jamb and no yaw per passage along it has
    more, so free mode searches guides at the 22.5 deg steps (the narrowest points touch the
    pillar, which is square to no yaw) and keeps the one held at 22.5 deg, with at least 1 cm
    more room. Checked independently: coal finds the robot box free at the scheduled yaw every
    1 cm along that guide, and r-sarrt's plan from it passes the gap turned, robustly. Where
    only boxes square to the start yaw bound the narrowest points (`slot`), no other yaw is
    searched."""
    from sensiplan.planners.guide import robot_blocked
    from sensiplan.planners.sampling import (
        _cached_guide,
        _free_mode_guide,
        _guide_room_m,
        _probed_offsets,
        _scheduled_room_m,
        _unsquare_scene,
    )
    from sensiplan.scenes import CollisionChecker
    from sensiplan.scenes.geometry import rotation_z

    scene = load_scene(SCENES / "pillar_door.toml")
    problem = PlanningProblem.from_scene(scene, yaw="free")
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    at_start = _cached_guide(problem, start, goal, (0.0,))
    start_room = _guide_room_m(scene, at_start.points, np.zeros(len(at_start.points)))
    assert start_room < 0.05
    offsets = _probed_offsets(scene, at_start, np.zeros(len(at_start.points)), start_room, 0.0,
                              [0.0])  # fmt: skip
    assert any(abs(math.degrees(o) - 22.5) < 1e-6 for o in offsets), np.degrees(offsets)
    guide, schedule = _free_mode_guide(problem)
    assert schedule is not None
    room = _scheduled_room_m(scene, guide, 0.0, schedule)
    assert room >= start_room + 0.01
    at, offset = schedule
    s = np.linspace(0.0, guide.length_m, int(guide.length_m / 0.01) + 2)
    dense = np.stack([np.interp(s, guide.arc_length_m, guide.points[:, d]) for d in range(3)], 1)
    yaws = np.interp(s / guide.length_m, at, offset)
    checker = CollisionChecker(scene, backend="coal")
    assert checker.collision_free(dense, np.stack([rotation_z(y) for y in yaws])).all()
    narrowest = np.argmin(np.linalg.norm(dense[:, :2] - [0.3, 0.3], axis=1))  # pillar and jamb
    assert abs(math.degrees(yaws[narrowest]) - 22.5) < 1.0
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=20)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    flown = np.degrees(result.trajectory.yaw)
    position = result.trajectory.position
    assert abs(flown[np.argmin(np.linalg.norm(position[:, :2] - [0.3, 0.3], axis=1))]) > 10.0
    assert np.max(np.abs(flown)) <= 45.0
    # an axis-aligned slot: the start yaw's narrowest points touch only square boxes
    slot = load_scene(SCENES / "slot.toml")
    assert _unsquare_scene(slot, 0.0) is None
    slot_problem = PlanningProblem.from_scene(slot, yaw="free")
    slot_start, slot_goal = np.asarray(slot_problem.start.vector), np.asarray(
        slot_problem.goal.vector)  # fmt: skip
    slot_guide = _cached_guide(slot_problem, slot_start, slot_goal, (float(slot_start[3]),))
    yaw0 = float(slot_start[3])
    slot_room = _guide_room_m(slot, slot_guide.points, np.full(len(slot_guide.points), yaw0))
    assert _probed_offsets(slot, slot_guide, np.full(len(slot_guide.points), yaw0), slot_room,
                           yaw0, [0.0]) == []  # fmt: skip
    # the screen keeps what is square to no yaw: the pillar, not the walls
    unsquare = _unsquare_scene(scene, 0.0)
    assert [o.kind for o in unsquare.obstacles] == ["cylinder"]
    inside_wall, at_pillar, past_workspace = [0.0, -1.0, 1.2], [0.45, -0.27, 1.2], [-2.9, 0.2, 1.2]
    probes = np.array([inside_wall, at_pillar, past_workspace])
    assert robot_blocked(scene, probes, 0.0, 0.0).tolist() == [True, True, True]
    assert robot_blocked(unsquare, probes, 0.0, 0.0).tolist() == [False, True, False]


def test_goal_mode_turns_where_its_turn_leaves_the_slot_the_most_room() -> None:
    """`slot_turn_175`: a rectangular box passes a 0.5 m slot only near yaw 0 or 180 deg and
    the goal yaw is -175 deg. The turn fits in the open before the slot and after it; done
    before, the slot is passed 5 deg off its axis (1.7 cm of room, every seed of a review timed
    out), so goal mode takes the stretch whose turn leaves the most room: after the slot.
    Checked independently: coal finds the box free at the scheduled yaw every 1 cm along the
    guide; r-sarrt's plan passes the slot within 1 deg of yaw 0 and turns 175 deg, no more."""
    from sensiplan.planners.sampling import guide_room_m, problem_guide, turn_schedule
    from sensiplan.scenes import CollisionChecker
    from sensiplan.scenes.geometry import rotation_z

    scene = load_scene(SCENES / "slot_turn_175.toml")
    problem = PlanningProblem.from_scene(scene)
    assert problem.yaw == "goal"
    guide = problem_guide(problem)
    at, fraction = turn_schedule(problem)
    slot = np.argmin(np.abs(guide.points[:, 0]))
    assert np.interp(guide.arc_length_m[slot] / guide.length_m, at, fraction) == 0.0
    assert guide_room_m(problem) >= 0.045
    s = np.linspace(0.0, guide.length_m, int(guide.length_m / 0.01) + 2)
    dense = np.stack([np.interp(s, guide.arc_length_m, guide.points[:, d]) for d in range(3)], 1)
    yaws = math.radians(-175.0) * np.interp(s / guide.length_m, at, fraction)
    checker = CollisionChecker(scene, backend="coal")
    assert checker.collision_free(dense, np.stack([rotation_z(y) for y in yaws])).all()
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=30)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    flown = np.degrees(np.asarray(result.trajectory.yaw))
    position = result.trajectory.position
    assert abs(flown[np.argmin(np.abs(position[:, 0]))]) < 1.0
    assert np.sum(np.abs(np.diff(flown))) == pytest.approx(175.0, abs=1e-6)


def test_free_mode_holds_the_yaw_its_tight_guide_was_measured_at() -> None:
    """`slot_turn_175` with the goal yaw at 180 deg, in free mode: the guide at the start yaw
    leaves the rectangular box 4.9 cm in the slot, which it passes only near yaw 0 or 180 deg,
    and no plan has 1 cm more, so its draws took the paper's uniform yaw (about the half turn's
    middle: nearly every yaw puts the box across the slot; every seed of a review timed out).
    The yaw per passage along that same guide now replaces it with no more room than it: it
    holds a yaw the slot passes, and r-sarrt's plan passes the slot within 1 deg of its axis."""
    import dataclasses

    from sensiplan.planners.sampling import _free_mode_guide, _scheduled_yaws
    from sensiplan.steering.state import FlatState

    scene = load_scene(SCENES / "slot_turn_175.toml")
    goal = np.array(scene.goal.vector, float)
    goal[3] = math.pi
    scene = dataclasses.replace(scene, goal=FlatState(goal))
    problem = PlanningProblem.from_scene(scene, yaw="free")
    guide, schedule = _free_mode_guide(problem)
    assert schedule is not None
    yaws = np.degrees(_scheduled_yaws(guide, 0.0, schedule))
    slot = np.abs(guide.points[:, 0]) <= 0.35  # the box's half length either side of the wall
    assert np.all(np.abs((yaws[slot] + 90.0) % 180.0 - 90.0) < 1e-6), yaws[slot]
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=30)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    flown = np.degrees(np.asarray(result.trajectory.yaw))
    at_slot = flown[np.argmin(np.abs(result.trajectory.position[:, 0]))]
    assert abs((at_slot + 90.0) % 180.0 - 90.0) < 1.0, at_slot


def test_free_yaw_without_a_guide_at_the_start_yaw_takes_the_roomiest_held_yaw() -> None:
    """`pillar_before_door`: no guide passes at yaw 0, and the first held yaw whose guide exists
    (quarter and eighth turns first: 45 deg) left the box 1.6 cm between the pillar and the
    jamb, whose gap is square to about -26 deg. Free mode now also searches the other 22.5 deg
    steps and turns the best of them along its guide, and holds a yaw within 5 deg of -26 with
    at least 1 cm more room than at 45 deg. Checked independently: coal finds the box free at
    the scheduled yaw every 1 cm along the guide."""
    from sensiplan.planners.sampling import _free_mode_guide, _scheduled_room_m, _two_turn_guide
    from sensiplan.scenes import CollisionChecker
    from sensiplan.scenes.geometry import rotation_z

    scene = load_scene(SCENES / "pillar_before_door.toml")
    problem = PlanningProblem.from_scene(scene, yaw="free")
    guide, schedule = _free_mode_guide(problem)
    at, offset = schedule
    held = offset[np.argmax(np.abs(offset))]
    assert abs((math.degrees(held) + 26.0 + 45.0) % 90.0 - 45.0) < 5.0, math.degrees(held)
    room = _scheduled_room_m(scene, guide, 0.0, schedule)
    quarter = _two_turn_guide(problem, "forty-five", [math.pi / 4])
    assert room >= _scheduled_room_m(scene, quarter[0], 0.0, quarter[1]) + 0.01
    s = np.linspace(0.0, guide.length_m, int(guide.length_m / 0.01) + 2)
    dense = np.stack([np.interp(s, guide.arc_length_m, guide.points[:, d]) for d in range(3)], 1)
    yaws = np.interp(s / guide.length_m, at, offset)
    checker = CollisionChecker(scene, backend="coal")
    assert checker.collision_free(dense, np.stack([rotation_z(y) for y in yaws])).all()


def test_free_yaw_prefers_a_rotated_walls_yaw_to_a_tight_guide_at_the_start_yaw() -> None:
    """`slightly_rotated_wall` (free mode, a wall at 12 deg): a guide exists at the start yaw 0
    with 3.7 cm of room per side in the opening, 6.5 cm square to the wall. The guide at the
    wall's yaw is taken (its narrowest point has more room, measured by ``_guide_room_m`` to
    1 mm, which the 4 cm voxel grid's clearance does not resolve) and r-sarrt's plan passes
    the wall near 12 deg, robustly. Before, the guide at yaw 0 was kept and R-SARRT timed out
    at 60 s on seeds 0 and 1."""
    from sensiplan.planners.sampling import (
        _cached_guide,
        _free_mode_guide,
        _guide_room_m,
        free_yaw_schedule,
    )

    scene = load_scene(SCENES / "slightly_rotated_wall.toml")
    problem = PlanningProblem.from_scene(scene)
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    at_start = _cached_guide(problem, start, goal, (start[3],))
    assert at_start is not None
    guide, schedule = _free_mode_guide(problem)
    assert schedule is not None and guide is not at_start
    at, offset = schedule
    assert np.allclose(free_yaw_schedule(problem)[1], offset)
    yaws = start[3] + np.interp(guide.arc_length_m / guide.length_m, at, offset)
    room_aligned = _guide_room_m(scene, guide.points, yaws)
    room_start = _guide_room_m(scene, at_start.points, np.zeros(len(at_start.points)))
    assert room_aligned >= room_start + 0.01
    # the room is what the box check says: free at it, blocked 2 mm beyond it
    from sensiplan.planners.guide import robot_blocked

    assert not np.any(robot_blocked(scene, at_start.points, 0.0, room_start))
    assert np.any(robot_blocked(scene, at_start.points, 0.0, room_start + 0.002))
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=40)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    position = result.trajectory.position
    normal = np.array([math.cos(math.radians(12.0)), math.sin(math.radians(12.0))])
    crossing = np.argmin(np.abs(position[:, :2] @ normal))
    assert abs(math.degrees(_wrap(result.trajectory.yaw[crossing] - math.radians(12.0)))) < 5.0
    # velocity mode holds no yaw: it keeps the start yaw's guide (positions only)
    from sensiplan.planners.sampling import problem_guide

    moving = PlanningProblem.from_scene(scene, yaw="velocity")
    assert problem_guide(moving) is _cached_guide(moving, start, goal, (start[3],))
    assert problem_guide(moving) is not None


def test_aligned_yaws_of_a_mesh_come_from_its_upright_faces(tmp_path) -> None:
    """A mesh (a cube's OBJ placed at yaw 25 deg) gives the azimuth of its upright faces,
    25 deg; the same cube unrotated gives nothing (its faces are axis-aligned), and the top and
    bottom faces never count."""
    from sensiplan.planners.sampling import aligned_yaws
    from sensiplan.scenes import scene_from_dict

    corners = [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)]
    faces = [(1, 2, 4), (1, 4, 3), (5, 7, 8), (5, 8, 6), (1, 5, 6), (1, 6, 2),
             (3, 4, 8), (3, 8, 7), (1, 3, 7), (1, 7, 5), (2, 6, 8), (2, 8, 4)]
    (tmp_path / "cube.obj").write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in corners)
        + "".join(f"f {a} {b} {c}\n" for a, b, c in faces))
    data = {
        "name": "mesh",
        "workspace": {"min": [-3.0, -3.0, 0.0], "max": [3.0, 3.0, 3.0]},
        "start": {"position": [-2.0, -2.0, 1.0]},
        "goal": {"position": [2.0, 2.0, 1.0]},
        "obstacles": [{"kind": "mesh", "path": "cube.obj", "position": [0.0, 0.0, 1.0],
                       "yaw_pitch_roll_deg": [25.0, 0.0, 0.0]},
                      {"kind": "mesh", "path": "cube.obj", "position": [1.5, 1.5, 0.3],
                       "scale": 0.5}],
    }
    scene = scene_from_dict(data, str(tmp_path / "mesh.toml"), base_dir=tmp_path)
    assert [math.degrees(y) for y in aligned_yaws(scene)] == pytest.approx([25.0])


def _brute_force_passage_plans(level, offsets, first, last, turn_level, top, direction=0.0):
    """Every plan of ``passage_yaw_path``'s kind, enumerated: (best bottleneck, least cost
    among the plans with it), or None; the same rules, written out plan by plan. ``last``: one
    end, or a tuple of ends any plan may take."""
    import itertools

    from sensiplan.planners.sampling import PASSAGE_TIGHT_COST_RAD

    level = np.minimum(level, top)
    n_yaws, n_points = level.shape

    def turn_room(a, b, k):
        return min(level[min(a, b):max(a, b) + 1, k])

    for needed in (turn_level, 0):
        plans = []
        ends = last if isinstance(last, tuple) else (last,)
        for *inner, end in itertools.product(range(n_yaws), repeat=n_points - 1):
            if end not in ends:
                continue
            plan = (first, *inner, end)
            rooms = [level[j, k] for k, j in enumerate(plan)]
            ok = min(rooms) >= 0
            for k in range(1, n_points):
                a, b = plan[k - 1], plan[k]
                if a != b:
                    step = min(turn_room(a, b, k - 1), turn_room(a, b, k))
                    ok &= step >= needed and (offsets[b] - offsets[a]) * direction >= 0
                    rooms.append(step)
            if ok:
                cost = sum(abs(offsets[plan[k]] - offsets[plan[k - 1]])
                           for k in range(1, n_points))
                cost += sum(PASSAGE_TIGHT_COST_RAD * ((top - level[j, k]) / top) ** 2
                            for k, j in enumerate(plan))
                plans.append((min(rooms), cost))
        if plans:
            bottleneck = max(p[0] for p in plans)
            return bottleneck, min(p[1] for p in plans if p[0] == bottleneck)
    return None


def test_passage_yaw_plan_is_the_best_of_all_plans_enumerated() -> None:
    """``passage_yaw_path``'s two dynamic programmes against every plan enumerated, on random
    rooms (4 yaws, 6 points, blocked places and tight turns among them), free to turn either
    way or (``goal`` mode's turn) only one way: the same largest bottleneck, the same least
    cost, and the plan it returns has both."""
    from sensiplan.planners.sampling import PASSAGE_TIGHT_COST_RAD, passage_yaw_path

    rng = np.random.default_rng(7)
    found = infeasible = rule_matters = direction_binds = 0
    for trial in range(240):
        direction = (0.0, 1.0, -1.0)[trial % 3]
        offsets = np.sort(rng.uniform(-math.pi, math.pi, 4))
        if trial < 90:  # uniform rooms: many blocked places, many infeasible draws
            level = rng.integers(-1, 6, size=(4, 6))
        else:  # mostly free and roomy: the turn-room rule and the direction decide
            level = rng.choice([-1, 0, 1, 2, 3, 4, 5], p=[.05, .1, .15, .15, .2, .15, .2],
                               size=(4, 6))  # fmt: skip
        first, last = (int(x) for x in rng.integers(0, 4, 2))
        expected = _brute_force_passage_plans(level, offsets, first, last, 3, 5, direction)
        got = passage_yaw_path(level, offsets, first, last, 3, 5, direction)
        if expected is None:
            assert got is None
            infeasible += 1
            continue
        found += 1
        rule_matters += expected != _brute_force_passage_plans(level, offsets, first, last, 0,
                                                               5, direction)  # fmt: skip
        direction_binds += bool(direction) and expected != _brute_force_passage_plans(
            level, offsets, first, last, 3, 5, 0.0)
        path, bottleneck, _ = got
        assert path[0] == first and path[-1] == last
        assert bottleneck == expected[0]
        assert np.all(np.diff(offsets[path]) * direction >= 0)
        capped = np.minimum(level, 5)
        rooms = capped[path, np.arange(6)]
        steps = [min(capped[min(a, b):max(a, b) + 1, k - 1].min(),
                     capped[min(a, b):max(a, b) + 1, k].min())
                 for k, (a, b) in enumerate(zip(path[:-1], path[1:], strict=True), 1) if a != b]
        cost = float(np.sum(np.abs(np.diff(offsets[path]))))
        cost += float(np.sum(PASSAGE_TIGHT_COST_RAD * ((5 - rooms) / 5.0) ** 2))
        assert rooms.min() >= bottleneck and min(steps, default=5) >= bottleneck
        assert cost == pytest.approx(expected[1], abs=1e-9)
    assert found >= 100 and infeasible >= 10, (found, infeasible)
    assert rule_matters >= 5 and direction_binds >= 5, (rule_matters, direction_binds)


def test_a_half_turn_plan_ends_at_whichever_of_plus_and_minus_180_deg_is_best() -> None:
    """A goal yaw half a turn from the start is the candidate at -180 deg and the one at +180:
    ``passage_yaw_path`` given both ends returns the best plan over either (bottleneck, then
    cost), as enumeration finds it, on random rooms; and on a passage that only +90 deg passes,
    it ends at +180 (travel 180 deg), where the -180 end alone turns back through 0 (360)."""
    from sensiplan.planners.sampling import PASSAGE_TIGHT_COST_RAD, passage_yaw_path

    offsets = np.radians([-180.0, -90.0, 0.0, 90.0, 180.0])
    level = np.full((5, 5), 5)
    level[:, 2] = np.where(np.arange(5) == 3, 5, -1)  # the middle point: only +90 deg is free
    both = passage_yaw_path(level, offsets, 2, [0, 4], 3, 5)
    minus = passage_yaw_path(level, offsets, 2, 0, 3, 5)
    assert both[0][-1] == 4 and minus[0][-1] == 0
    assert np.sum(np.abs(np.diff(offsets[both[0]]))) == pytest.approx(math.pi)
    assert np.sum(np.abs(np.diff(offsets[minus[0]]))) == pytest.approx(2 * math.pi)

    rng = np.random.default_rng(11)
    differ = 0
    for _ in range(120):
        offsets = np.sort(np.concatenate([[-math.pi, math.pi], rng.uniform(-math.pi, math.pi,
                                                                          3)]))  # fmt: skip
        level = rng.choice([-1, 0, 1, 2, 3, 4, 5], p=[.1, .1, .15, .15, .2, .1, .2], size=(5, 5))
        first = int(rng.integers(1, 4))
        expected = _brute_force_passage_plans(level, offsets, first, (0, 4), 3, 5)
        got = passage_yaw_path(level, offsets, first, [0, 4], 3, 5)
        if expected is None:
            assert got is None
            continue
        path, bottleneck, _ = got
        assert path[0] == first and path[-1] in (0, 4) and bottleneck == expected[0]
        rooms = np.minimum(level, 5)[path, np.arange(5)]
        cost = float(np.sum(np.abs(np.diff(offsets[path]))))
        cost += float(np.sum(PASSAGE_TIGHT_COST_RAD * ((5 - rooms) / 5.0) ** 2))
        assert cost == pytest.approx(expected[1], abs=1e-9)
        differ += expected != _brute_force_passage_plans(level, offsets, first, 0, 3, 5)
    assert differ >= 10, differ


def test_a_yaw_plan_ends_on_a_goal_yaw_that_is_no_candidate() -> None:
    """A goal yaw within 0.5 deg of a candidate (0.3 deg, next to 0) is left out of the
    candidates; the yaw per passage then ends on the candidates nearest it and the schedule on
    the goal yaw itself (a review: no end was left, and the plan raised on `pillar_window`)."""
    import dataclasses

    from sensiplan.planners.sampling import _free_mode_guide
    from sensiplan.steering.state import FlatState

    scene = load_scene(SCENES / "pillar_window.toml")
    goal = np.array(scene.goal.vector, float)
    goal[3] = math.radians(0.3)
    scene = dataclasses.replace(scene, goal=FlatState(goal))
    guide, schedule = _free_mode_guide(PlanningProblem.from_scene(scene, yaw="free"))
    assert schedule is not None
    assert schedule[1][-1] == pytest.approx(math.radians(0.3), abs=1e-12)


def test_free_yaw_plans_a_yaw_per_wall_for_rotated_walls_in_series() -> None:
    """`rotated_walls_in_series` (walls at +25 and -35 deg): no one yaw passes both openings
    with room, so free mode plans a yaw per passage. Checked independently of the planner's
    box test: coal finds the robot box free, at the scheduled yaw, every 1 cm along the guide
    (turns included); the yaw held at each wall is within 5 deg of that wall's own yaw, modulo
    a quarter turn; the yaw travels no farther than turning to each wall's yaw and back
    requires, plus 10 deg; the plan has more room than the guide at any single yaw."""
    from sensiplan.planners.sampling import (
        _free_mode_guide,
        _free_yaw_guide,
        _scheduled_room_m,
        free_yaw_schedule,
    )
    from sensiplan.scenes import CollisionChecker
    from sensiplan.scenes.geometry import rotation_z

    scene = load_scene(SCENES / "rotated_walls_in_series.toml")
    problem = PlanningProblem.from_scene(scene)
    assert problem.yaw == "free"
    guide, schedule = _free_mode_guide(problem)
    assert schedule is not None and np.allclose(free_yaw_schedule(problem)[1], schedule[1])
    at, offset = schedule
    start_yaw = float(problem.start.vector[3])
    s = np.linspace(0.0, guide.length_m, int(guide.length_m / 0.01) + 2)
    dense = np.stack([np.interp(s, guide.arc_length_m, guide.points[:, d]) for d in range(3)], 1)
    yaws = start_yaw + np.interp(s / guide.length_m, at, offset)
    checker = CollisionChecker(scene, backend="coal")
    free = checker.collision_free(dense, np.stack([rotation_z(y) for y in yaws]))
    assert free.all(), f"blocked at {dense[~free][:3]}"
    for wall_x, wall_yaw in ((-1.4, 25.0), (1.4, -35.0)):
        held = math.degrees(yaws[np.argmin(np.abs(dense[:, 0] - wall_x))])
        assert abs((held - wall_yaw + 45.0) % 90.0 - 45.0) < 5.0, (wall_x, held)
    assert np.sum(np.abs(np.diff(offset))) <= math.radians(2 * 25 + 2 * 35 + 10)
    one_yaw = _free_yaw_guide(problem)
    room = _scheduled_room_m(scene, guide, start_yaw, schedule)
    if one_yaw is not None:
        assert room >= _scheduled_room_m(scene, one_yaw[0], start_yaw, one_yaw[1]) + 0.01
    # and r-sarrt's plan passes both walls at their yaws, robustly, from this guide
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=30)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    position, flown = result.trajectory.position, np.degrees(result.trajectory.yaw)
    for wall_x, wall_yaw in ((-1.4, 25.0), (1.4, -35.0)):
        held = flown[np.argmin(np.abs(position[:, 0] - wall_x))]
        assert abs((held - wall_yaw + 45.0) % 90.0 - 45.0) < 5.0, (wall_x, held)


def test_goal_mode_turns_where_the_corridor_has_room() -> None:
    """`corridor_turn` (0.8 m L corridor, yaw 0 -> 90 deg): the guide at every yaw of the turn
    exists, but the turn spread along it would leave 4.6 cm per side; the turn is placed at the
    corner instead. Checked with coal: the box at the planned yaw is free every 1 cm along the
    guide with 3 cm to spare per axis; the whole turn happens within 0.5 m of the corner; and
    r-sarrt's plan, robust from the start, turns the robot there."""
    from sensiplan.planners.sampling import _cached_guide, guide_yaws, turn_schedule
    from sensiplan.scenes import CollisionChecker
    from sensiplan.scenes.geometry import rotation_z

    scene = load_scene(SCENES / "corridor_turn.toml")
    problem = PlanningProblem.from_scene(scene)
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    guide = _cached_guide(problem, start, goal, guide_yaws("goal", start[3], goal[3]))
    assert guide is not None
    at, fraction = turn_schedule(problem)
    assert np.all(np.diff(fraction) >= 0) and fraction[0] == 0.0 and fraction[-1] == 1.0
    s = np.linspace(0.0, guide.length_m, int(guide.length_m / 0.01) + 2)
    dense = np.stack([np.interp(s, guide.arc_length_m, guide.points[:, d]) for d in range(3)], 1)
    yaws = start[3] + math.radians(90.0) * np.interp(s / guide.length_m, at, fraction)
    rotations = np.stack([rotation_z(y) for y in yaws])
    checker = CollisionChecker(scene, backend="coal")
    assert checker.collision_free(dense, rotations, radii=np.full((len(dense), 3), 0.03)).all()
    turning = (yaws > start[3] + 1e-6) & (yaws < goal[3] - 1e-6)
    corner = np.array([0.9, 0.0])
    assert np.max(np.linalg.norm(dense[turning, :2] - corner, axis=1)) < 0.5
    # spread along the guide instead, the box would touch with that margin somewhere
    spread = start[3] + math.radians(90.0) * s / guide.length_m
    assert not checker.collision_free(dense, np.stack([rotation_z(y) for y in spread]),
                                      radii=np.full((len(dense), 3), 0.03)).all()
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=30)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    flown = result.trajectory.yaw
    assert np.all(flown >= start[3] - 1e-6) and np.all(flown <= goal[3] + 1e-6)
    moving = (flown > start[3] + math.radians(5.0)) & (flown < goal[3] - math.radians(5.0))
    where = result.trajectory.position[moving, :2]
    assert np.max(np.linalg.norm(where - corner, axis=1)) < 0.6


def test_velocity_mode_turns_the_way_the_course_turns() -> None:
    """`radial_uturn` (goal yaw 180 deg, a U-turn course flown anticlockwise through three
    radial walls' openings): the wrapped turn is -180 deg, whose velocity corridor (its middle
    +- 170 deg) leaves out the +90 deg heading through the middle wall's opening (two review
    seeds timed out with thousands of yaw refusals); ``velocity_turn`` takes the turn the way
    the guide turns (+180 deg), and r-sarrt's plan flies through the middle opening facing its
    travel direction, robustly."""
    from sensiplan.planners.sampling import velocity_turn
    from sensiplan.steering import wrap_angle

    scene = load_scene(SCENES / "radial_uturn.toml")
    problem = PlanningProblem.from_scene(scene, yaw="velocity")
    assert velocity_turn(problem) == pytest.approx(math.pi)
    corridor = problem.yaw_corridor()
    assert corridor.low < math.pi / 2 - math.radians(10) and math.pi < corridor.high
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=30)
    assert result.solved, result.reason
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    traj = result.trajectory
    middle = np.argmin(np.abs(traj.position[:, 1]) + 10.0 * (traj.position[:, 0] < 0))
    assert traj.position[middle, 0] > 2.0  # through the opening at (3, 0), not around
    heading = math.atan2(traj.velocity[middle, 1], traj.velocity[middle, 0])
    assert abs(float(wrap_angle(traj.yaw[middle] - heading))) < math.radians(15.0)
    assert abs(traj.yaw[middle] - math.pi / 2) < math.radians(15.0)
    # a full turn more is never taken where its corridor would leave out the start yaw: window
    # with start and goal yaw at -140 deg, whose guide heads across the start's reverse (48
    # -> 27 deg), had every edge refused
    import tomllib
    from importlib import resources

    from sensiplan.scenes.scene import scene_from_dict

    data = tomllib.loads((resources.files("sensiplan.scenes") / "builtin" / "window.toml")
                         .read_text())  # fmt: skip
    data["start"]["yaw_deg"] = data["goal"]["yaw_deg"] = -140.0
    back = PlanningProblem.from_scene(scene_from_dict(data, "back.toml"), yaw="velocity")
    assert velocity_turn(back) == 0.0
    corridor = back.yaw_corridor()
    assert corridor.low < back.start.vector[3] < corridor.high


def test_a_half_turn_in_goal_mode_turns_the_way_the_path_does() -> None:
    """A goal yaw half a turn from the start is as short both ways; goal mode turns the way the
    guide's heading turns (``goal_mode_turn``): +180 deg round the anticlockwise U corridors,
    -180 deg round the same corridor flown the other way, the wrapped -180 deg where the path
    goes straight (`window` with its goal turned round), and any other turn the short way. The
    yaw corridor and the sampler turn the same way, and r-sarrt plans the 0.8 m U corridor
    (turned the wrapped way, its seeds timed out or took 3-10 s) with the yaw rising from 0 to
    180 deg and no further."""
    import dataclasses

    from sensiplan.planners.sampling import ModeSampler, goal_mode_turn
    from sensiplan.steering.state import FlatState

    def at_yaw(state: FlatState, yaw_rad: float) -> FlatState:
        vector = np.array(state.vector, float)
        vector[3] = yaw_rad
        return FlatState(vector)

    for name in ("u_corridor.toml", "u_corridor_08.toml"):
        scene = load_scene(SCENES / name)
        problem = PlanningProblem.from_scene(scene)
        assert problem.yaw == "goal"
        assert goal_mode_turn(problem) == pytest.approx(math.pi)
        corridor = problem.yaw_corridor()
        assert (corridor.low, corridor.high, corridor.direction) == pytest.approx(
            (0.0, math.pi, 1))  # fmt: skip
        assert ModeSampler(problem, seed=0).turn == pytest.approx(math.pi)
        back = dataclasses.replace(scene, start=at_yaw(scene.goal, 0.0),
                                   goal=at_yaw(scene.start, math.pi))  # fmt: skip
        assert goal_mode_turn(PlanningProblem.from_scene(back)) == pytest.approx(-math.pi)
    window = load_scene("window")
    turned = dataclasses.replace(window, goal=at_yaw(window.goal, math.pi))
    assert goal_mode_turn(PlanningProblem.from_scene(turned)) == pytest.approx(-math.pi)
    u08 = load_scene(SCENES / "u_corridor_08.toml")
    short = dataclasses.replace(u08, goal=at_yaw(u08.goal, math.radians(-170)))
    assert goal_mode_turn(PlanningProblem.from_scene(short)) == pytest.approx(math.radians(-170))
    problem = PlanningProblem.from_scene(u08)
    result, exact = _r_sarrt(u08, problem, seed=1, iterations=60)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    yaw = np.asarray(result.trajectory.yaw)
    assert np.all(np.diff(yaw) >= -1e-6) and yaw[-1] == pytest.approx(math.pi, abs=1e-6)


def test_a_turn_placed_on_a_few_centimetres_is_turned_at_rest() -> None:
    """`u_corridor` (0.9 m wide, yaw 0 -> 180 deg): goal mode places the turn at a
    corner, on under 10 cm of guide, which at the 0.5 rad/s yaw bound takes seconds. Those
    pieces are turn stations: a draw or a guide waypoint there is the piece's middle point at
    rest, at the schedule's yaw (drawn on the move, they asked for yaw rates the robot cannot
    fly; a review's seed stalled there for 40 s). r-sarrt's plan turns there nearly at rest
    and passes the exact check."""
    from sensiplan.planners.sampling import (
        STATION_HALF_M,
        STATION_SPEED_MPS,
        TURN_RATE_FRACTION,
        ModeSampler,
    )

    scene = load_scene(SCENES / "u_corridor.toml")
    problem = PlanningProblem.from_scene(scene)
    sampler = ModeSampler(problem, seed=0)
    assert sampler.stats["turn_stations"] == len(sampler._stations) >= 1
    at, offset = sampler._schedule_offsets()
    length = sampler.guide.length_m
    rate = TURN_RATE_FRACTION * problem.bounds.v_max[3]
    for arc_lo, arc_hi, point in sampler._stations:
        ends = np.interp(np.array([arc_lo, arc_hi]) / length, at, offset)
        change = abs(ends[1] - ends[0])
        assert (arc_hi - arc_lo) * rate < STATION_SPEED_MPS * change  # too steep to fly through
        for s in np.linspace(arc_lo, arc_hi, 5):
            for state in (sampler._guided(float(s)),
                          sampler._waypoints(np.array([s]), np.zeros(12))[0]):
                assert np.array_equal(state[0:3], point) and not np.any(state[4:])
                yaw = problem.start.vector[3] + np.interp(s / length, at, offset)
                assert state[3] == pytest.approx(yaw, abs=1e-12)
    # a step of the schedule (free mode's yaw plans make them: a piece of 1e-9 of the guide)
    # is a station too, reached by the draws within STATION_HALF_M of it, at the yaw before
    # or after the step
    stepped = ModeSampler(problem, seed=1)
    stepped._turn = (np.array([0.0, 0.4, 0.4 + 1e-9, 1.0]), np.array([0.0, 0.0, 1.0, 1.0]))
    stepped._stations = stepped._turn_stations()
    (arc_lo, arc_hi, point), = stepped._stations
    assert arc_hi - arc_lo == pytest.approx(2 * STATION_HALF_M, abs=1e-6)
    before = stepped._guided(0.4 * length - 0.01)
    after = stepped._guided(0.4 * length + 0.01)
    assert np.array_equal(before[0:3], point) and np.array_equal(after[0:3], point)
    assert before[3] == problem.start.vector[3] and not np.any(before[4:])
    assert after[3] == pytest.approx(problem.start.vector[3] + sampler.turn)
    assert stepped._station_state(0.4 * length + 2 * STATION_HALF_M) is None
    result, exact = _r_sarrt(scene, problem, seed=0, iterations=400)
    assert result.solved, result.reason
    assert result.iterations >= 1 and len(result.path) >= 4, "a tree, not one edge"
    assert exact.evaluate([exact.root(problem.start)], [result.trajectory])[0].valid
    traj = result.trajectory
    station = sampler._stations[-1][2]
    near = np.linalg.norm(traj.position - station, axis=1) < 0.1
    assert near.any() and np.min(np.linalg.norm(traj.velocity[near], axis=1)) < 0.05


def _prism_obj(sides: int, radius_m: float, half_height_m: float) -> str:
    """An OBJ of an upright regular prism about the origin (its faces every 360 / sides deg)."""
    angles = 2.0 * math.pi * np.arange(sides) / sides
    lines = [f"v {radius_m * math.cos(a):.6f} {radius_m * math.sin(a):.6f} {z}"
             for z in (-half_height_m, half_height_m) for a in angles]  # fmt: skip
    for i in range(sides):
        j = (i + 1) % sides
        lines += [f"f {i + 1} {j + 1} {j + sides + 1}",
                  f"f {i + 1} {j + sides + 1} {i + sides + 1}"]
    for i in range(1, sides - 1):
        lines += [f"f 1 {i + 2} {i + 1}", f"f {sides + 1} {sides + i + 1} {sides + i + 2}"]
    return "\n".join(lines) + "\n"


def test_a_square_box_turns_the_short_way_round_a_many_sided_pillar(tmp_path) -> None:
    """A review: `pillar_window` with the pillar as a 16-sided mesh prism (its faces every 22.5
    deg from 11.25 deg, which ``aligned_yaws`` listed): free mode's yaw per passage turned the
    square robot box 0 -> 180 -> 157.5 -> 180 -> 0 deg (405 deg of yaw travel, a 23.6 s plan),
    through a gap in its candidate yaws (168.75 deg, -11.25's equivalent, was missing, so the turn
    from 157.5 to 180 deg skipped the yaw with no room). Every candidate now comes with its
    equivalents a quarter turn apart (here for a box turned 11.25 deg), which share their rooms;
    a round mesh gives no aligned yaws (its faces are no walls to be square to); and the plan
    keeps within 45 deg of the start and goal yaw 0 (the default mode's plan of
    `pillar_window`: tests/test_cli_plan.py)."""
    import dataclasses

    from sensiplan.planners.sampling import (
        _free_mode_guide,
        _passage_candidates,
        aligned_yaws,
        robot_yaw_period,
    )
    from sensiplan.scenes.geometry import rotation_z
    from sensiplan.scenes.scene import Box

    text = (SCENES / "pillar_window.toml").read_text()
    pillar = text.index('[[obstacles]]\nkind="cylinder"')
    (tmp_path / "pillar.obj").write_text(_prism_obj(16, 0.3, 1.25))
    text = text[:pillar] + ('[[obstacles]]\nkind="mesh"\npath="pillar.obj"\n'
                            'position=[-1.0, 0.0, 1.25]\n')  # fmt: skip
    (tmp_path / "mesh_pillar.toml").write_text(text)
    scene = load_scene(tmp_path / "mesh_pillar.toml")
    assert robot_yaw_period(scene.robot) == pytest.approx(math.pi / 2)
    assert aligned_yaws(scene) == ()
    boxed = load_scene(SCENES / "pillar_window.toml")
    pillar = Box(center=np.array([-1.0, 0.0, 1.25]), rotation=rotation_z(math.radians(11.25)),
                 half_extents=np.array([0.25, 0.25, 1.25]))  # fmt: skip
    boxed = dataclasses.replace(boxed, obstacles=(*boxed.obstacles[:-1], pillar))
    assert [round(math.degrees(y), 2) for y in aligned_yaws(boxed)] == [11.25]
    candidates = _passage_candidates(boxed, 0.0, 0.0)
    assert np.min(np.abs(candidates - math.radians(-168.75))) < 1e-9
    for c in candidates:
        for other in (c - math.pi / 2, c + math.pi / 2):
            if abs(other) <= math.pi:
                assert np.min(np.abs(candidates - other)) < 1e-9, math.degrees(other)
    rectangle = dataclasses.replace(boxed, robot=dataclasses.replace(
        boxed.robot, half_extents=np.array([0.3, 0.2, 0.1])))  # fmt: skip
    assert robot_yaw_period(rectangle.robot) == pytest.approx(math.pi)
    candidates = _passage_candidates(rectangle, 0.0, 0.0)
    assert np.min(np.abs(candidates - math.radians(11.25 - 180.0))) < 1e-9
    problem = PlanningProblem.from_scene(scene, yaw="free")
    guide, schedule = _free_mode_guide(problem)
    assert schedule is not None
    assert np.max(np.abs(np.degrees(schedule[1]))) <= 45.0, np.degrees(schedule[1])


@pytest.mark.parametrize("half_extents,centre,period_deg", [
    ((0.25, 0.25, 0.095), (0.0, 0.0, -0.055), 90.0),
    ((0.35, 0.2, 0.1), (0.0, 0.0, 0.0), 180.0),
    ((0.35, 0.2, 0.1), (0.05, 0.0, 0.0), 360.0),
])
def test_free_mode_draws_the_yaw_nearest_goal_modes_among_the_same_box(
    half_extents, centre, period_deg
) -> None:
    """A review: free mode's uniform yaw turned a square box to -73 deg where +17 deg is the
    same box (150 deg of yaw travel). Its guided draws (no yaw plan: `window` has room) now take,
    of the yaws that put the box on the same space, the one nearest goal mode's yaw there: within
    half the box's symmetry period of it, and still spread over that whole period (the paper's
    uniform draw of the footprint); a box with an x-y centre offset keeps the full turn."""
    import dataclasses

    from sensiplan.planners.sampling import ModeSampler
    from sensiplan.steering.kinospline import wrap_angle

    scene = load_scene("window")
    robot = dataclasses.replace(scene.robot, half_extents=np.array(half_extents),
                                center=np.array(centre))  # fmt: skip
    scene = dataclasses.replace(scene, robot=robot)
    problem = PlanningProblem.from_scene(scene, yaw="free")
    sampler = ModeSampler(problem, seed=3)
    assert sampler.guide is not None and sampler._yaw_plan is None
    start_yaw = float(problem.start.vector[3])
    turn = float(wrap_angle(float(problem.goal.vector[3]) - start_yaw))
    offsets = []
    for s in np.linspace(0.0, sampler.guide.length_m, 400):
        state = sampler._guided(float(s))
        reference = start_yaw + turn * float(s) / sampler.guide.length_m
        offsets.append(math.degrees(float(state[3]) - reference))
    offsets = np.array(offsets)
    assert np.all(np.abs(offsets) <= period_deg / 2.0 + 1e-9)
    assert np.ptp(offsets) > 0.9 * period_deg  # the whole period, not a narrower spread
