"""RA-SAMP pieces: legs joined at the waypoints through straight passes, CLI refusals."""

import dataclasses

import numpy as np
from helpers import assert_close

from sensiplan.cli import main
from sensiplan.optimisation.rasamp import plan_through_waypoints
from sensiplan.planners import PlanningProblem
from sensiplan.scenes import load_scene


@dataclasses.dataclass
class _Leg:
    trajectory: object
    planning_time_s: float = 0.01
    status: str = "exact_solution"

    @property
    def solved(self):
        return self.status == "exact_solution"

    def to_dict(self):
        return {"status": self.status, "duration_s": self.trajectory.duration_s}


def test_legs_are_joined_exactly_at_the_waypoints_through_straight_passes():
    scene = load_scene("rings")
    problem = PlanningProblem.from_scene(scene)
    calls, goals = [], []

    def solve_leg(leg_problem, k):
        calls.append(k)
        goals.append(leg_problem.goal)
        return _Leg(leg_problem.steering.steer(leg_problem.start, leg_problem.goal))

    plan = plan_through_waypoints(scene, problem, solve_leg)
    assert calls == list(range(len(scene.waypoints) + 1))
    assert plan.status == "exact_solution"
    traj = plan.trajectory
    assert len(plan.pass_ranges) == len(scene.waypoints)
    for index, waypoint, (lo, hi), goal in zip(
        plan.waypoint_indices, scene.waypoints, plan.pass_ranges, goals, strict=False
    ):
        assert_close(traj.position[index], waypoint.state[0:3], atol=1e-12)
        assert_close(traj.velocity[index], waypoint.state[4:7], atol=1e-12)
        # the leg ends where the pass starts, 0.3 m before the waypoint along its velocity
        assert_close(goal.position, traj.position[lo], atol=1e-12)
        direction = waypoint.state[4:7] / np.linalg.norm(waypoint.state[4:7])
        assert_close(traj.position[index] - traj.position[lo], 0.3 * direction, atol=1e-12)
        assert_close(traj.position[hi] - traj.position[index], 0.3 * direction, atol=1e-12)
        assert np.all(traj.velocity[lo : hi + 1] == waypoint.state[4:7])
        assert np.all(traj.acceleration[lo : hi + 1] == 0) and np.all(traj.jerk[lo : hi + 1] == 0)
    assert plan.accuracy_indices == [
        i for i, w in zip(plan.waypoint_indices, scene.waypoints, strict=True) if w.accuracy
    ]
    assert plan.section_indices == sorted(
        set(plan.waypoint_indices) | {i for r in plan.pass_ranges for i in r}
    )
    assert_close(traj.intervals_s(), 0.05, atol=1e-9, what="one uniform grid")


def test_a_waypoint_without_pass_is_met_at_one_instant():
    scene = load_scene("rings")
    scene = dataclasses.replace(
        scene, waypoints=(dataclasses.replace(scene.waypoints[0], pass_length_m=0.0),)
    )
    problem = PlanningProblem.from_scene(scene)
    plan = plan_through_waypoints(
        scene, problem, lambda p, k: _Leg(p.steering.steer(p.start, p.goal))
    )
    assert plan.pass_ranges == [] and len(plan.legs) == 2
    assert_close(plan.trajectory.position[plan.waypoint_indices[0]], scene.waypoints[0].state[:3])


def test_a_failed_leg_stops_the_plan():
    scene = load_scene("rings")
    problem = PlanningProblem.from_scene(scene)

    def solve_leg(leg_problem, k):
        traj = leg_problem.steering.steer(leg_problem.start, leg_problem.goal)
        return _Leg(traj, status="timeout" if k == 1 else "exact_solution")

    plan = plan_through_waypoints(scene, problem, solve_leg)
    assert plan.trajectory is None and plan.status == "timeout" and len(plan.legs) == 2


def test_optimise_refuses_a_scene_without_accuracy_waypoints(capsys, tmp_path):
    code = main(["optimise", "window", "--out", str(tmp_path / "out")])
    assert code == 2
    assert "no waypoint with accuracy = true" in capsys.readouterr().err


def test_a_straight_pass_refuses_an_accelerating_accuracy_waypoint():
    import pytest

    from sensiplan.scenes import SceneError, scene_from_dict

    spec = {
        "name": "w",
        "workspace": {"min": [-3.0, -2.0, 0.0], "max": [3.0, 2.0, 3.0]},
        "start": {"position": [-1.5, 0.0, 1.5]},
        "goal": {"position": [1.0, 0.0, 1.5]},
        "waypoints": [
            {"position": [0.0, 0.0, 1.5], "velocity": [0.5, 0, 0], "acceleration": [0.2, 0, 0],
             "accuracy": True}
        ],
    }  # fmt: skip
    with pytest.raises(SceneError, match=r"w.toml: waypoints\[0\]: an accuracy waypoint with a"):
        scene_from_dict(spec, "w.toml")
    spec["waypoints"][0]["pass_length"] = 0.0  # no pass: the acceleration is allowed
    assert scene_from_dict(spec, "w.toml").waypoints[0].pass_length_m == 0.0
    spec["waypoints"][0]["pass_length"] = -1.0
    with pytest.raises(SceneError,
                       match=r"pass_length: expected a non-negative finite number, got -1"):
        scene_from_dict(spec, "w.toml")


def test_optimise_refuses_bad_curve_radii_in_one_line(capsys, tmp_path):
    code = main(["optimise", "rings", "--curve-radii", "0.02,-1", "--out", str(tmp_path / "o")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--curve-radii" in err and "'0.02,-1'" in err


def test_optimise_writes_catch_rates_of_both_arms(monkeypatch, tmp_path):
    """The CLI end to end with the leg planner replaced by direct steering (seconds instead of
    minutes): result.json holds catch = {arm: {before|after: rates}} with Wilson intervals, the
    radius curve, the distribution, the run count, the gains and the cost history."""
    import json

    import sensiplan.experiments.benchmark as benchmark

    def plan_once(name, scene, leg_problem, context, **kwargs):
        return _Leg(leg_problem.steering.steer(leg_problem.start, leg_problem.goal)), None

    monkeypatch.setattr(benchmark, "plan_once", plan_once)
    monkeypatch.setattr(benchmark, "warm_up", lambda estimators, **options: 0.0)
    out = tmp_path / "o"
    code = main(["optimise", "rings", "--iterations", "8", "--mc-runs", "6", "--seed", "3",
                 "--curve-radii", "0.02,0.05", "--out", str(out)])  # fmt: skip
    assert code == 0
    result = json.loads((out / "result.json").read_text())
    assert result["distribution"] == "gaussian" and result["runs"] == 6
    assert set(result["catch"]) == {"rrt-star", "ra-samp"}
    assert set(result["catch"]["rrt-star"]) == {"before"}
    assert set(result["catch"]["ra-samp"]) == {"before", "after"}
    for phases in result["catch"].values():
        for rates in phases.values():
            assert {"ring_0", "ring_1", "both", "both_ci95"} <= set(rates)
            assert rates["both"] <= min(rates["ring_0"], rates["ring_1"])
            lo, hi = rates["both_ci95"]
            assert 0.0 <= lo <= rates["both"] <= hi <= 1.0
    curve = result["catch_vs_radius"]["ra-samp"]["after"]
    assert [c["radius_m"] for c in curve] == [0.02, 0.05]
    assert curve[0]["both"] == result["catch"]["ra-samp"]["after"]["both"]
    assert curve[1]["both"] >= curve[0]["both"]
    assert len(result["gains_final"]) == 12 and result["aoptim"]["history"][0][0] == 0
    assert result["aoptim"]["accuracy_cost"] == "tip"
    assert (out / "catch.png").stat().st_size > 0 and (out / "trajectory_baseline.csv").exists()


def test_rings_the_optimised_pass_misses_are_named_and_the_wording_counts_rings() -> None:
    from types import SimpleNamespace

    from sensiplan.cli.optimise import _missed_ring_warnings, _rings_caught

    rings = [SimpleNamespace(inner_radius=0.1), SimpleNamespace(inner_radius=0.1),
             SimpleNamespace(inner_radius=0.1)]  # fmt: skip
    after = {"nominal_miss_m": [0.02, 0.3, None], "ring_0": 0.9, "ring_1": 0.0, "ring_2": 0.0}
    found = _missed_ring_warnings(SimpleNamespace(rings=rings), {"ra-samp": {"after": after}})
    assert len(found) == 2
    assert found[0].startswith("rings[1]: the optimised trajectory's planned tip passes 0.3 m")
    assert found[1].startswith("rings[2]: the optimised trajectory's planned tip never crosses")
    assert [_rings_caught(n) for n in (1, 2, 3)] == [
        "the ring caught", "both rings caught", "all 3 rings caught"]
