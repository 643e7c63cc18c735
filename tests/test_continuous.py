"""Continuous-time safety (issue 12): a wall crossed between two samples is caught by the verdict
and by the robust edge check (and missed by a sample-only check); the posed-box growth encloses
every pose within the tubes; the orientation tube equals finite differences; the verdict agrees
with an independent dense re-check; the verdict's memory does not grow with the runs."""

import json
import os
import subprocess
import sys
import textwrap
import tomllib
from importlib import resources

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sensiplan.dynamics.quadrotor import make_quadrotor_system
from sensiplan.evaluation import monte_carlo_verdict, motion_margins, rotation_growth
from sensiplan.planners import EstimatorContext, make_estimator
from sensiplan.scenes import CollisionChecker, load_scene, scene_from_dict
from sensiplan.sensitivity import (
    closed_loop_rollout,
    compute_tubes,
    initial_rollout_state,
    monte_carlo_rollouts,
    pose_sensitivities,
)
from sensiplan.trajectory import DesiredTrajectory

# All tests of this module run in one pytest-xdist worker (`make test` uses --dist loadgroup), so
# its module fixtures are built and its jitted functions traced once, not once per worker.
pytestmark = pytest.mark.xdist_group("continuous")

SPEED_M_S = 4.0


@pytest.fixture(scope="module")
def system():
    return make_quadrotor_system()


def _window_dict():
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    return tomllib.loads(text)


def thin_wall_scene():
    """A 4 cm wall at x in [-0.92, -0.88] and a 10 cm robot box: at 4 m/s the box moves 0.2 m per
    0.05 s sample, so the samples at x = -1.0 and -0.8 (box [-1.05, -0.95], [-0.85, -0.75])
    straddle the wall without touching it."""
    data = _window_dict()
    data["name"] = "thin-wall"
    data["workspace"] = {"min": [-3.0, -2.0, 0.0], "max": [3.0, 2.0, 2.5]}
    data["robot"] = {"half_extents": [0.05, 0.05, 0.02], "center": [0.0, 0.0, 0.0]}
    data["start"] = {"position": [-2.0, 0.0, 1.0], "yaw_deg": 0.0}
    data["goal"] = {"position": [2.0, 0.0, 1.0], "yaw_deg": 0.0}
    data["obstacles"] = [
        {"kind": "box", "name": "thin wall", "center": [-0.9, 0.0, 1.0],
         "half_extents": [0.02, 1.0, 1.0]},
    ]  # fmt: skip
    return scene_from_dict(data, "thin-wall.toml")


def constant_speed_line(n: int = 21) -> DesiredTrajectory:
    """x = -2 + 4 t at y = 0, z = 1, zero acceleration (t = 0, 0.05, ..., 1 s)."""
    t = np.arange(n) * 0.05
    zero3 = np.zeros((n, 3))
    position = np.stack([-2.0 + SPEED_M_S * t, np.zeros(n), np.ones(n)], axis=1)
    velocity = np.tile([SPEED_M_S, 0.0, 0.0], (n, 1))
    zero = np.zeros(n)
    return DesiredTrajectory(t, position, velocity, zero3, zero3, zero, zero, zero)


def test_wall_between_samples_is_caught_by_verdict_and_robust_check(system):
    scene = thin_wall_scene()
    traj = constant_speed_line()
    # A sample-only check of the flown run sees nothing.
    states, _ = monte_carlo_rollouts(system, traj, system.nominal_params[None])
    positions = states[0, :, 0:3]
    rotations = Rotation.from_quat(states[0, :, [7, 8, 9, 6]].T).as_matrix()
    assert CollisionChecker(scene, "coal").collision_free(positions, rotations).all()
    assert np.all(np.abs(positions[:, 0] + 0.9) > 0.05 + 0.02)

    verdict = monte_carlo_verdict(system, scene, traj, runs=2, seed=0, delta_p=np.zeros(6))
    assert verdict.success_rate == 0.0 and verdict.collisions == 2
    # The box front reaches the wall at x = -0.97 (t = 0.2575 s); the back leaves at x = -0.83.
    assert all(0.25 <= t <= 0.3 for t in verdict.first_collision_time_s)
    assert verdict.check_step_s <= 0.0025 + 1e-12

    start = np.zeros(12)
    start[0:3] = traj.position[0]
    start[4:7] = traj.velocity[0]
    # With 0.01 s substeps the wall is found in the interval from x = -1.0 to -0.8 (sample 6);
    # the planners' coarser default step grows the motion margins (0.1 m between substeps at
    # 4 m/s), which may flag it one sample earlier, never later.
    for max_step_s, first in ((0.01, (6,)), (None, (5, 6))):
        step = {} if max_step_s is None else {"max_step_s": max_step_s}
        exact = make_estimator("exact", EstimatorContext.from_scene(scene, system=system, **step))
        result = exact.evaluate([exact.root(start)], [traj])[0]
        assert not result.valid and result.reason == "collision"
        assert result.first_invalid_sample in first, (max_step_s, result.first_invalid_sample)

    # The same edge beside the wall (y = 1.2, the wall ends at y = 1.0) is valid.
    beside = DesiredTrajectory(
        traj.t_s, traj.position + [0.0, 1.2, 0.0], traj.velocity, traj.acceleration,
        traj.jerk, traj.yaw, traj.yaw_rate, traj.yaw_acceleration,
    )  # fmt: skip
    start[1] = 1.2
    assert exact.evaluate([exact.root(start)], [beside])[0].valid


def test_growth_encloses_every_posed_box_within_the_tubes():
    rng = np.random.default_rng(7)
    half = np.array([0.25, 0.25, 0.095])
    centre = np.array([0.0, 0.0, -0.055])
    signs = np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)], float)
    corners = centre + signs * half  # body frame, relative to the body origin
    n = 100_000
    nominal = Rotation.random(n, random_state=11).as_matrix()
    p_nominal = rng.uniform(-1, 1, (n, 3))
    r_pos = rng.uniform(0.0, 0.05, (n, 3))
    r_rot = rng.uniform(0.0, 0.15, (n, 3))  # up to 8.6 deg per axis
    dp = rng.uniform(-1, 1, (n, 3)) * r_pos
    dtheta = rng.uniform(-1, 1, (n, 3)) * r_rot
    # Put most draws on the corners of the tubes, where escapes would happen.
    on_edge = rng.uniform(size=(n, 3)) < 0.5
    dp = np.where(on_edge, np.sign(dp) * r_pos, dp)
    dtheta = np.where(on_edge, np.sign(dtheta) * r_rot, dtheta)
    real = nominal @ Rotation.from_rotvec(dtheta).as_matrix()
    real_corners = (p_nominal + dp)[:, None, :] + np.einsum("nij,kj->nki", real, corners)
    grown = (
        half
        + np.einsum("nji,nj->ni", np.abs(nominal), r_pos)
        + rotation_growth(r_rot, half, centre)
    )
    box_centre = p_nominal + nominal @ centre
    # Independent point-in-box test: project each corner on the grown box's three axes.
    for axis in range(3):
        direction = nominal[:, :, axis]
        offset = np.einsum("nki,ni->nk", real_corners - box_centre[:, None, :], direction)
        assert np.all(np.abs(offset) <= grown[:, axis, None] + 1e-12)
    # The JAX path gives the same growth.
    assert np.allclose(np.asarray(rotation_growth(jnp.asarray(r_rot[:100]), half, centre)),
                       rotation_growth(r_rot[:100], half, centre), rtol=1e-15)  # fmt: skip
    # Without the rotation term the rotated box escapes (the bound is needed).
    without = half + np.einsum("nji,nj->ni", np.abs(nominal), r_pos)
    local = np.einsum("nji,nkj->nki", nominal, real_corners - box_centre[:, None, :])
    assert np.mean(np.any(np.abs(local) > without[:, None, :] + 1e-12, axis=(1, 2))) > 0.5


def lateral_sine(n: int = 41) -> DesiredTrajectory:
    """y = 0.4 sin(2 pi t / 2): accelerations up to 3.9 m/s^2, the attitude tilts ~22 deg."""
    t = np.arange(n) * 0.05
    w = np.pi
    y = 0.4 * np.sin(w * t)
    position = np.stack([np.zeros(n), y, np.ones(n)], axis=1)
    velocity = np.stack([np.zeros(n), 0.4 * w * np.cos(w * t), np.zeros(n)], axis=1)
    acceleration = np.stack([np.zeros(n), -0.4 * w**2 * np.sin(w * t), np.zeros(n)], axis=1)
    jerk = np.stack([np.zeros(n), -0.4 * w**3 * np.cos(w * t), np.zeros(n)], axis=1)
    zero = np.zeros(n)
    return DesiredTrajectory(t, position, velocity, acceleration, jerk, zero, zero, zero)


def test_orientation_tube_matches_finite_differences_of_the_attitude(system):
    traj = lateral_sine()
    tubes = compute_tubes(system, traj)
    s_pos, s_rot = (np.asarray(a) for a in pose_sensitivities(system, tubes.q, tubes.Pi))
    ref = traj.reference_samples()
    init = initial_rollout_state(system, ref[0])
    p0 = np.asarray(system.nominal_params, float)
    nominal_rot = Rotation.from_quat(tubes.q[:, [7, 8, 9, 6]])
    for j in range(6):
        eps = 1e-4 * max(abs(p0[j]), 0.01)
        rows = []
        for sign in (1, -1):
            p = p0.copy()
            p[j] += sign * eps
            q = np.asarray(closed_loop_rollout(system, ref, traj.intervals_s(), init, p=p,
                                               with_sensitivity=False).q)  # fmt: skip
            rows.append((nominal_rot.inv() * Rotation.from_quat(q[:, [7, 8, 9, 6]])).as_rotvec())
        fd = (rows[0] - rows[1]) / (2 * eps)
        scale = np.max(np.abs(fd)) + 1e-12
        assert np.max(np.abs(fd - s_rot[:, :, j])) <= 1e-5 * scale + 1e-9, j
        assert np.max(np.abs(s_pos[:, :, j] - tubes.Pi[:, 0:3, j])) == 0.0
    # The tube radii are the ellipsoid norms of these sensitivities.
    assert np.allclose(tubes.r_rot, np.sqrt(np.sum((s_rot * system.delta_p) ** 2, -1)))
    assert tubes.r_rot.max() > 1e-3  # the tilt makes the attitude uncertain


def test_motion_margins_cover_the_motion_between_checks():
    # A curved, turning motion sampled coarsely; the true poses in between (fine grid) must lie
    # within the margins of the nearest checked pose.
    fine_t = np.linspace(0.0, 1.0, 4001)
    coarse = np.arange(0, 4001, 100)
    pos = np.stack([2.0 * fine_t + 0.5 * fine_t**2, np.sin(3 * fine_t), 0.3 * fine_t**3], -1)
    rot = Rotation.from_rotvec(np.stack([0.4 * fine_t, np.sin(2 * fine_t), 1.5 * fine_t], -1))
    mats = rot.as_matrix()
    translation, angle = (np.asarray(a) for a in motion_margins(pos[coarse], mats[coarse]))
    nearest = np.clip(np.round(np.arange(4001) / 100).astype(int), 0, len(coarse) - 1)
    offset = np.abs(pos - pos[coarse][nearest])
    assert np.all(offset <= translation[nearest] + 1e-12)
    between = (rot[coarse[nearest]].inv() * rot).magnitude()
    assert np.all(between <= angle[nearest] + 1e-12)
    assert translation.max() < 0.04  # half a 0.025 s chord at up to 3 m/s, plus curvature


def test_a_rotation_the_checks_do_not_resolve_gets_a_margin_covering_every_attitude():
    # A spin at 0.9 pi per check (the estimate from chords and second differences assumes the
    # checks resolve the motion): between two checks the body passes attitudes the estimate of
    # a resolved motion misses; the margin is pi there (every attitude), and only there.
    from sensiplan.evaluation.continuous import MAX_RESOLVED_ROTATION_RAD

    fine = np.linspace(0.0, 1.0, 1001)
    rate = 0.9 * np.pi * 10  # rad per unit time: 0.9 pi between checks 0.1 apart
    turn = np.where(fine < 0.5, 0.0, (fine - 0.5) * rate)
    rot = Rotation.from_rotvec(np.stack([turn, 0.3 * turn, 0 * turn], -1))
    coarse = np.arange(0, 1001, 100)
    pos = np.zeros((len(coarse), 3))
    _, angle = (np.asarray(a) for a in motion_margins(pos, rot[coarse].as_matrix()))
    steps = (rot[coarse[:-1]].inv() * rot[coarse[1:]]).magnitude()
    fast = np.concatenate([[False], steps > MAX_RESOLVED_ROTATION_RAD]) | np.concatenate(
        [steps > MAX_RESOLVED_ROTATION_RAD, [False]])
    assert fast.any() and (~fast).any()
    assert np.all(angle[fast] == np.pi) and np.all(angle[~fast] < MAX_RESOLVED_ROTATION_RAD)


def test_verdict_agrees_with_an_independent_dense_recheck(system):
    # Grazing the window frame: about half of the runs touch it.
    window = load_scene("window")
    from test_verdict import HOVER_Z_OFFSET, quintic_line

    y = 0.05 + 0.25 + 0.01
    traj = quintic_line([-1.5, y, 1.0 + HOVER_Z_OFFSET], [1.5, y, 1.0 + HOVER_Z_OFFSET])
    runs = 8
    verdict = monte_carlo_verdict(system, window, traj, runs=runs, seed=0)
    assert 0 < verdict.successes < runs
    # Independent: 1 ms RK4 steps, every state checked with coal's exact signed distance.
    from sensiplan.sensitivity import sample_parameters

    params = sample_parameters(system, runs, 0, "box")
    states, _ = monte_carlo_rollouts(system, traj, params, substeps=50)
    near = np.abs(states[0, :, 0] - 0.05) < 0.6  # the frame is at x [-0.05, 0.15]
    checker = CollisionChecker(window, "coal")
    for run in range(runs):
        q = states[run, near]
        rotations = Rotation.from_quat(q[:, [7, 8, 9, 6]]).as_matrix()
        dense_min = float(checker.clearance(q[:, 0:3], rotations).min())
        judged_safe = verdict.first_collision_time_s[run] is None
        if judged_safe:
            assert dense_min > 0.0, run
        else:  # a collision, or closer than the margin covering the motion between substeps
            assert dense_min < verdict.max_motion_margin_m, run
        assert abs(verdict.run_min_clearance_m[run] - dense_min) < 2e-4, run


MEMORY_SCRIPT = textwrap.dedent(
    """
    import json, resource, sys
    import numpy as np
    import sensiplan
    sensiplan.configure_jax()
    from sensiplan.dynamics.quadrotor import make_quadrotor_system
    from sensiplan.evaluation import monte_carlo_verdict
    from sensiplan.scenes import load_scene
    from sensiplan.trajectory import DesiredTrajectory
    n = 161  # 8 s hover: 3,201 checked substeps per run
    t = np.arange(n) * 0.05
    pos = np.tile([-2.0, -1.0, 1.5], (n, 1)); z3 = np.zeros((n, 3)); z = np.zeros(n)
    traj = DesiredTrajectory(t, pos, z3, z3, z3, z, z, z)
    system = make_quadrotor_system()
    scene = load_scene("window")
    monte_carlo_verdict(system, scene, traj, runs=8, seed=0)  # compile
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    v = monte_carlo_verdict(system, scene, traj, runs=int(sys.argv[1]), seed=0)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"growth_kb": after - before, "runs": v.runs}))
    """
)


def test_verdict_memory_does_not_grow_with_the_runs(tmp_path):
    # 96 runs in one chunk (run_chunk=96) raised the peak by 403 MB over an 8-run verdict
    # (states, poses, margins and the check's work arrays); in chunks of 8 it rose by 20-42 MB
    # (allocator noise). 120 MB separates the two.
    script = tmp_path / "memory.py"
    script.write_text(MEMORY_SCRIPT)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run(
        [sys.executable, str(script), "96"], capture_output=True, text=True, env=env, check=True
    )
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["runs"] == 96
    assert report["growth_kb"] < 120_000, report


def test_verdict_keeps_the_runs_it_judged_events_included(system):
    # The figure draws the verdict's own runs: with a +0.3 kg event at 1 s they sag, unlike a
    # rerun without the event (the bug of re-simulating for the figure).
    from test_verdict import quintic_line

    from sensiplan.evaluation import parameter_schedule
    from sensiplan.sensitivity import sample_parameters

    data = _window_dict()
    data["events"] = [{"when": 1.0, "delta_param": [0.3, 0, 0, 0, 0, 0]}]
    scene = scene_from_dict(data, "event.toml")
    hover = quintic_line([-2.0, -1.0, 1.5], [-2.0, -1.0, 1.5])
    verdict = monte_carlo_verdict(system, scene, hover, runs=3, seed=4, keep_positions=True)
    assert verdict.sample_positions.shape == (3, hover.num_samples, 3)
    assert "sample_positions" not in verdict.to_dict()
    params = sample_parameters(system, 3, 4, "box")
    schedule = parameter_schedule(params, [np.array([0.3, 0, 0, 0, 0, 0])], [20], 61)
    with_event, _ = monte_carlo_rollouts(system, hover, schedule, substeps=20)
    without, _ = monte_carlo_rollouts(system, hover, params, substeps=20)
    np.testing.assert_allclose(verdict.sample_positions, with_event[:, ::20, 0:3], atol=1e-12)
    assert np.max(np.abs(verdict.sample_positions - without[:, ::20, 0:3])) > 0.05
