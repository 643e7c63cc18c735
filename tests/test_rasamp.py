"""RA-SAMP pieces: legs joined at the waypoints, ring-plane crossings, CLI refusals."""

import dataclasses

import numpy as np
from helpers import assert_close

from sensiplan.cli import main
from sensiplan.optimisation.rasamp import perch_crossings, plan_through_waypoints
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


def test_legs_are_joined_exactly_at_the_waypoints():
    scene = load_scene("rings")
    problem = PlanningProblem.from_scene(scene)
    calls = []

    def solve_leg(leg_problem, k):
        calls.append(k)
        return _Leg(leg_problem.steering.steer(leg_problem.start, leg_problem.goal))

    plan = plan_through_waypoints(scene, problem, solve_leg)
    assert calls == list(range(len(scene.waypoints) + 1))
    assert plan.status == "exact_solution"
    for index, waypoint in zip(plan.waypoint_indices, scene.waypoints, strict=True):
        assert_close(plan.trajectory.position[index], waypoint.state[0:3], atol=1e-12)
        assert_close(plan.trajectory.velocity[index], waypoint.state[4:7], atol=1e-12)
    assert plan.accuracy_indices == [
        i for i, w in zip(plan.waypoint_indices, scene.waypoints, strict=True) if w.accuracy
    ]
    assert_close(plan.trajectory.intervals_s(), 0.05, atol=1e-9, what="one uniform grid")


def test_a_failed_leg_stops_the_plan():
    scene = load_scene("rings")
    problem = PlanningProblem.from_scene(scene)

    def solve_leg(leg_problem, k):
        traj = leg_problem.steering.steer(leg_problem.start, leg_problem.goal)
        return _Leg(traj, status="timeout" if k == 1 else "exact_solution")

    plan = plan_through_waypoints(scene, problem, solve_leg)
    assert plan.trajectory is None and plan.status == "timeout" and len(plan.legs) == 2


def test_perch_crossing_miss_is_the_radial_offset_in_the_ring_plane():
    center = np.array([1.0, 2.0, 1.5])
    axis = np.array([0.0, 1.0, 0.0])
    offset = np.array([0.012, 0.0, -0.005])
    s = np.linspace(-0.5, 0.5, 41)
    tips = center + offset + s[:, None] * axis  # crosses the plane at s = 0
    away = tips + np.array([0.0, 5.0, 0.0])  # never crosses within the window
    misses = perch_crossings(np.stack([tips, away]), center, axis, (0, len(s)))
    assert_close(misses[0], np.hypot(0.012, 0.005), rtol=1e-12)
    assert misses[1] == np.inf


def test_optimise_refuses_a_scene_without_accuracy_waypoints(capsys, tmp_path):
    code = main(["optimise", "window", "--out", str(tmp_path / "out")])
    assert code == 2
    assert "no waypoint with accuracy = true" in capsys.readouterr().err


def _ring_scene(ring_y_m: float):
    from sensiplan.scenes import scene_from_dict

    return scene_from_dict(
        {
            "name": "one-ring",
            "workspace": {"min": [-3.0, -2.0, 0.0], "max": [3.0, 2.0, 3.0]},
            "robot": {
                "half_extents": [0.25, 0.25, 0.095],
                "center": [0.0, 0.0, -0.055],
                "perch_tip": [0.3, 0.0, 0.0],
            },
            "start": {"position": [-1.5, 0.0, 1.5]},
            "goal": {"position": [1.0, 0.0, 1.5]},
            "rings": [
                {"center": [0.0, ring_y_m, 1.5], "axis": [1.0, 0.0, 0.0], "inner_radius": 0.02}
            ],
        },
        "one-ring.toml",
    )


def test_ring_catches_without_uncertainty_equal_the_nominal_crossing():
    """delta_p = 0: every run is the nominal closed loop, so the miss equals the crossing of the
    perch tip computed independently from compute_tubes' nominal states."""
    from sensiplan.dynamics.quadrotor import make_quadrotor_system
    from sensiplan.dynamics.rotations import quaternion_to_rotation
    from sensiplan.optimisation.rasamp import ring_catches
    from sensiplan.sensitivity import compute_tubes

    system = make_quadrotor_system()
    centred, off = _ring_scene(0.0), _ring_scene(0.05)
    traj = PlanningProblem.from_scene(centred).steering.steer(centred.start, centred.goal)
    tubes = compute_tubes(system, traj)
    rot = np.stack([np.asarray(quaternion_to_rotation(q[6:10])) for q in tubes.q])
    tips = tubes.q[:, :3] + rot @ np.array([0.3, 0.0, 0.0])
    for scene in (centred, off):
        ring = scene.rings[0]
        expected = perch_crossings(tips[None], ring.center, ring.axis, (0, len(tips)))[0]
        report = ring_catches(system, scene, traj, runs=3, seed=0, delta_p=np.zeros(6))
        assert_close(report.miss_m[0], expected, rtol=1e-9, atol=1e-12)
        assert report.caught[0].all() == (expected <= 0.02)
    assert ring_catches(system, centred, traj, 3, 0, delta_p=np.zeros(6)).all_caught_rate == 1.0
    assert ring_catches(system, off, traj, 3, 0, delta_p=np.zeros(6)).all_caught_rate == 0.0
