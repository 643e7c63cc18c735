"""Ring catching: straight passes, the perch-tip tube, forward crossings and the ring event."""

import dataclasses

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.dynamics.quadrotor import make_quadrotor_system
from sensiplan.dynamics.rotations import quaternion_to_rotation
from sensiplan.optimisation.catch import (
    catch_monte_carlo,
    forward_crossings,
    plane_basis,
    resample,
    sample_distribution,
    tip_sensitivity,
    tip_tube_radius,
    wilson_interval,
)
from sensiplan.optimisation.rasamp import plan_through_waypoints
from sensiplan.planners import PlanningProblem
from sensiplan.scenes import load_scene, scene_from_dict
from sensiplan.sensitivity import compute_tubes
from sensiplan.sensitivity.montecarlo import monte_carlo_rollouts
from sensiplan.trajectory import straight_pass

# All tests of this module run in one pytest-xdist worker (`make test` uses --dist loadgroup), so
# its module fixtures are built and its jitted functions traced once, not once per worker.
pytestmark = pytest.mark.xdist_group("catch")

SYSTEM = make_quadrotor_system()
LEVER = np.array([0.3, 0.0, -0.05])


@dataclasses.dataclass
class _Leg:
    trajectory: object
    planning_time_s: float = 0.0
    status: str = "exact_solution"
    solved: bool = True

    def to_dict(self):
        return {"status": self.status}


def _steered_plan(scene):
    """Legs steered directly (no planner, no obstacle check): enough for the ring geometry."""
    problem = PlanningProblem.from_scene(scene)
    return plan_through_waypoints(
        scene, problem, lambda p, k: _Leg(p.steering.steer(p.start, p.goal))
    )


def _line_scene(ring0_offset_y_m=0.0, ring0_axis=(1.0, 0.0, 0.0), event_mass_kg=0.3):
    """Two rings 0.5 m apart on the line y = 0, z = 1.5 flown along +x, a ring-0 event."""
    return scene_from_dict(
        {
            "name": "line",
            "workspace": {"min": [-4.0, -2.0, 0.0], "max": [4.0, 2.0, 3.0]},
            "robot": {"perch_tip": LEVER.tolist()},
            "start": {"position": [-2.0, 0.0, 1.5]},
            "goal": {"position": [2.0, 0.0, 1.5]},
            "rings": [
                {
                    "center": [0.0, ring0_offset_y_m, 1.45],
                    "axis": list(ring0_axis),
                    "inner_radius": 0.02,
                },
                {"center": [0.5, 0.0, 1.45], "axis": [1.0, 0.0, 0.0], "inner_radius": 0.02},
            ],  # fmt: skip
            "events": [{"when": "ring:0", "delta_param": [event_mass_kg, 0, 0, 0, 0, 0]}],
        },
        "line.toml",
    )


def _line_trajectory():
    """Constant 0.5 m/s along +x through the body position (-0.3, 0, 1.5) (tip at x = 0)."""
    state = np.zeros(12)
    state[0:3] = [-0.3, 0.0, 1.5]
    state[4] = 0.5
    traj, middle = straight_pass(state, 1.0)
    return traj, middle


def test_straight_pass_is_a_constant_velocity_line_on_the_sample_grid():
    state = np.zeros(12)
    state[0:4] = [1.0, 2.0, 1.5, 0.4]
    state[4:7] = [0.3, 0.4, 0.0]  # 0.5 m/s
    traj, middle = straight_pass(state, 0.3)
    assert middle == 12 and traj.num_samples == 25  # 0.6 s each side, 0.05 s samples
    assert_close(traj.intervals_s(), 0.05, atol=1e-12)
    assert_close(traj.position[middle], state[0:3], atol=1e-15)
    assert_close(np.linalg.norm(traj.position[-1] - traj.position[middle]), 0.3, rtol=1e-12)
    assert np.all(traj.acceleration == 0) and np.all(traj.jerk == 0) and np.all(traj.snap == 0)
    assert np.all(traj.yaw == 0.4) and np.all(traj.yaw_rate == 0)
    with pytest.raises(ValueError, match="zero acceleration"):
        straight_pass(np.r_[state[:8], 0.1, 0.0, 0.0, 0.0], 0.3)


def test_on_the_straight_passes_the_nominal_tip_crosses_each_ring_within_10_mm():
    scene = load_scene("rings")
    plan = _steered_plan(scene)
    traj = plan.trajectory
    for (lo, hi), index in zip(plan.pass_ranges, plan.accuracy_indices, strict=True):
        assert lo < index < hi
        assert np.all(traj.acceleration[lo : hi + 1] == 0)
    nominal = np.repeat(SYSTEM.nominal_params[None], 2, axis=0)
    report = catch_monte_carlo(SYSTEM, scene, traj, nominal)
    assert np.all(report.miss_m < 0.010), report.miss_m
    assert report.caught.all()


def test_resampling_keeps_the_reference_of_the_rollout():
    traj = _steered_plan(load_scene("rings")).trajectory.slice(0, 40)
    fine = resample(traj, 5)
    assert fine.num_samples == 5 * 39 + 1
    assert_close(fine.position[::5], traj.position, atol=1e-12)
    coarse, _ = monte_carlo_rollouts(SYSTEM, traj, SYSTEM.nominal_params[None])
    dense, _ = monte_carlo_rollouts(SYSTEM, fine, SYSTEM.nominal_params[None], max_step_s=0.05)
    assert_close(dense[0, ::5], coarse[0], atol=1e-9, what="5 RK4 steps of 0.01 s either way")


def test_tip_sensitivity_is_the_small_angle_lever_formula():
    traj, _ = _line_trajectory()
    tubes = compute_tubes(SYSTEM, traj)  # the whole pass, as the next test: one compilation
    k = 25
    q, pi = tubes.q[k], tubes.Pi[k]
    w, x, y, z = q[6:10]
    e = np.array([[-x, -y, -z], [w, -z, y], [z, w, -x], [-y, x, w]])  # q (x) [0, v] = E v
    dtheta = 2.0 * e.T @ pi[6:10]  # body-frame rotation vector per parameter (3, np)
    rot = np.asarray(quaternion_to_rotation(q[6:10]))
    expected = pi[0:3] + rot @ np.cross(dtheta.T, LEVER).T
    got = np.asarray(tip_sensitivity(SYSTEM, tubes.q[k : k + 1], tubes.Pi[k : k + 1], LEVER))[0]
    assert_close(got, expected, rtol=1e-6, atol=1e-12)


def test_tip_tube_equals_the_monte_carlo_spread_at_the_ring_to_first_order():
    """delta_p 1e-3 of the default box: the in-plane crossing offsets of runs with one
    parameter at +-delta_j are S_j delta_j (central differences, 2 % of the column); the run on
    the ellipsoid's surface along its top singular direction lands at the tube radius (2 %),
    and 400 runs drawn on the surface stay inside it (2 %)."""
    scene = _line_scene()
    traj, middle = _line_trajectory()
    dp = SYSTEM.delta_p * 1e-3
    tubes = compute_tubes(SYSTEM, traj)
    basis = plane_basis(scene.rings[0].axis)
    sens = basis @ np.asarray(tip_sensitivity(SYSTEM, tubes.q[middle : middle + 1],
                                              tubes.Pi[middle : middle + 1], LEVER))[0]  # fmt: skip
    radius = float(tip_tube_radius(sens, dp))
    steps = np.concatenate([np.diag(dp), -np.diag(dp)])
    rng = np.random.default_rng(4)
    unit = rng.standard_normal((400, 6))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    top = np.linalg.svd(sens * dp)[2][0] * dp  # the parameter change of the largest offset
    params = SYSTEM.nominal_params + np.concatenate([steps, top[None], unit * dp])
    fine = resample(traj, 5)
    states, _ = monte_carlo_rollouts(SYSTEM, fine, params, max_step_s=0.05)
    positions, rotations = SYSTEM.poses(states)
    tips = np.asarray(positions) + np.asarray(rotations) @ LEVER
    ring = scene.rings[0]
    _, _, offsets = forward_crossings(fine.t_s, tips, ring.center, ring.axis,
                                      float(traj.t_s[middle]))  # fmt: skip
    in_plane = offsets @ basis.T  # (N, 2)
    columns = (in_plane[:6] - in_plane[6:12]).T / (2 * dp)
    for j in range(6):
        assert_close(columns[:, j], sens[:, j], atol=0.02 * np.linalg.norm(sens[:, j]) + 1e-12)
    assert radius > 1e-5
    assert_close(np.linalg.norm(in_plane[12]), radius, rtol=0.02)
    assert np.linalg.norm(in_plane[13:], axis=1).max() <= 1.02 * radius


def test_forward_crossings_ignore_backward_passes_and_far_ones():
    t = np.linspace(0.0, 2.0, 41)
    center, axis = np.array([1.0, 2.0, 1.5]), np.array([0.0, 1.0, 0.0])
    offset = np.array([0.012, 0.0, -0.005])
    line = center + offset + (t[:, None] - 1.0) * axis  # crosses forwards at t = 1
    backwards = line[::-1]
    late = line - 3.0 * axis  # crosses at t = 4: outside the +-1 s window of t = 1
    miss, when, radial = forward_crossings(t, np.stack([line, backwards, late]), center, axis, 1.0)
    assert_close(miss[0], np.hypot(0.012, 0.005), rtol=1e-12)
    assert_close(when[0], 1.0, atol=1e-12)
    assert_close(radial[0], offset, atol=1e-12)
    assert miss[1] == np.inf and miss[2] == np.inf


def test_the_ring_event_fires_only_after_a_forward_catch():
    """The 0.3 kg ring-0 event makes the robot sag before ring 1 only in runs that caught ring
    0: missing ring 0 (3 cm off) or crossing it backwards (axis reversed) leaves ring 1 on the
    nominal path."""
    traj, _ = _line_trajectory()
    params = np.repeat(SYSTEM.nominal_params[None], 2, axis=0)
    caught = catch_monte_carlo(SYSTEM, _line_scene(), traj, params)
    missed = catch_monte_carlo(SYSTEM, _line_scene(ring0_offset_y_m=0.03), traj, params)
    backward = catch_monte_carlo(SYSTEM, _line_scene(ring0_axis=(-1.0, 0.0, 0.0)), traj, params)
    no_event = catch_monte_carlo(SYSTEM, _line_scene(event_mass_kg=0.0), traj, params)
    assert caught.caught[0].all() and not missed.caught[0].any()
    assert np.all(backward.miss_m[0] == np.inf), "a backward crossing is no catch"
    assert np.all(no_event.miss_m[1] < 1e-6), "the nominal path goes through ring 1's centre"
    assert_close(missed.miss_m[1], no_event.miss_m[1], atol=1e-12)
    assert_close(backward.miss_m[1], no_event.miss_m[1], atol=1e-12)
    assert np.all(caught.miss_m[1] > 0.005), caught.miss_m[1]  # the unknown 0.3 kg pulls it down


def test_distributions_and_wilson_interval():
    dp = SYSTEM.delta_p
    box = sample_distribution(SYSTEM, 2000, 1, "box", dp) - SYSTEM.nominal_params
    gauss = sample_distribution(SYSTEM, 2000, 1, "gaussian", dp) - SYSTEM.nominal_params
    mass = sample_distribution(SYSTEM, 2000, 1, "mass-only", dp) - SYSTEM.nominal_params
    assert np.all(np.abs(box) <= dp + 1e-15) and np.all(np.abs(gauss) <= dp + 1e-15)
    assert_close(gauss.std(axis=0), dp / 3, rtol=0.06)
    assert_close(box.std(axis=0), dp / np.sqrt(3), rtol=0.06)
    assert np.all(mass[:, 1:] == 0) and np.abs(mass[:, 0]).max() > 0.9 * dp[0]
    lo, hi = wilson_interval(9, 10)
    assert_close([lo, hi], [0.5958, 0.9821], atol=1e-4)  # the textbook value for 9 / 10
    assert wilson_interval(0, 200)[0] == 0.0 and wilson_interval(200, 200)[1] == 1.0
