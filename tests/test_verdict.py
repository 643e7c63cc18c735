"""Monte Carlo verdict: the window passes in the middle, grazing fails for some runs, seeds,
parameter events inside the simulation, saturation counts and clearance."""

import copy
import tomllib
from importlib import resources

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.dynamics.quadrotor import make_quadrotor_system
from sensiplan.evaluation import event_start_samples, monte_carlo_verdict, parameter_schedule
from sensiplan.scenes import load_scene, scene_from_dict
from sensiplan.trajectory import DesiredTrajectory

RUNS = 12  # one batch shape (RUNS, 61 samples) for every rollout here: one compilation
DURATION_S = 3.0
HOVER_Z_OFFSET = 0.055  # body origin above the robot box centre


def quintic_line(start, end, duration_s=DURATION_S, dt=0.05) -> DesiredTrajectory:
    """Rest-to-rest straight line with a quintic time law s(t) = 10 s^3 - 15 s^4 + 6 s^5."""
    t = np.linspace(0.0, duration_s, int(round(duration_s / dt)) + 1)
    s = t / duration_s
    d = np.asarray(end, float) - np.asarray(start, float)
    pos = np.asarray(start, float) + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, d)
    vel = np.outer((30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s, d)
    acc = np.outer((60 * s - 180 * s**2 + 120 * s**3) / duration_s**2, d)
    jerk = np.outer((60 - 360 * s + 360 * s**2) / duration_s**3, d)
    zero = np.zeros(len(t))
    return DesiredTrajectory(t, pos, vel, acc, jerk, zero, zero, zero)


@pytest.fixture(scope="module")
def system():
    return make_quadrotor_system()


@pytest.fixture(scope="module")
def window():
    return load_scene("window")


def _window_dict():
    text = (resources.files("sensiplan.scenes") / "builtin" / "window.toml").read_text()
    return tomllib.loads(text)


def test_quintic_helper_is_consistent():
    traj = quintic_line([0, 0, 1], [3, 0, 1])
    assert_close(
        np.gradient(traj.position[:, 0], traj.t_s)[5:-5], traj.velocity[5:-5, 0], atol=2e-3
    )
    assert_close(
        np.gradient(traj.velocity[:, 0], traj.t_s)[5:-5], traj.acceleration[5:-5, 0], atol=5e-3
    )
    assert_close(traj.position[[0, -1]], [[0, 0, 1], [3, 0, 1]], atol=1e-12)


def test_middle_of_the_window_passes_and_grazing_the_frame_fails_some_runs(system, window):
    # Window opening y [0.05, 1.15], z [0.65, 1.35]; robot box 0.5 m wide (y), centre 0.055 m
    # below the body origin. Middle: y = 0.6, box centre z = 1.0.
    middle = quintic_line([-1.5, 0.6, 1.0 + HOVER_Z_OFFSET], [1.5, 0.6, 1.0 + HOVER_Z_OFFSET])
    nominal = monte_carlo_verdict(system, window, middle, runs=RUNS, seed=0, delta_p=np.zeros(6))
    assert nominal.success_rate == 1.0 and nominal.collisions == 0
    # The box leaves 0.3 m each side in y and 0.255 m above/below in z; pitch while
    # accelerating takes a little off: the clearance is positive and below 0.255.
    assert 0.2 < nominal.min_clearance_m < 0.255
    uncertain = monte_carlo_verdict(system, window, middle, runs=RUNS, seed=0)
    assert uncertain.success_rate == 1.0 and uncertain.saturated_samples == 0
    assert uncertain.to_dict()["success_rate"] == 1.0

    # Grazing: the box's -y side 1 cm from the window's left edge (y = 0.05).
    y = 0.05 + 0.25 + 0.01
    grazing = quintic_line([-1.5, y, 1.0 + HOVER_Z_OFFSET], [1.5, y, 1.0 + HOVER_Z_OFFSET])
    at_nominal = monte_carlo_verdict(
        system, window, grazing, runs=RUNS, seed=0, delta_p=np.zeros(6)
    )
    assert at_nominal.success_rate == 1.0
    assert 0.0 < at_nominal.min_clearance_m <= 0.01 + 1e-6
    verdict = monte_carlo_verdict(system, window, grazing, runs=RUNS, seed=0)
    assert 0 < verdict.successes < RUNS, verdict.to_dict()
    assert verdict.collisions == RUNS - verdict.successes
    assert verdict.min_clearance_m < 0
    times = [t for t in verdict.first_collision_time_s if t is not None]
    assert len(times) == verdict.collisions
    # The frame is at x [-0.05, 0.15]; the box front reaches it when the origin is at -0.3 m.
    t_reach = grazing.t_s[np.argmax(grazing.position[:, 0] >= -0.3)]
    assert all(t_reach - 0.1 <= t <= DURATION_S for t in times)

    # Same seed, same verdict; another seed, another draw.
    again = monte_carlo_verdict(system, window, grazing, runs=RUNS, seed=0)
    assert again.to_dict() == verdict.to_dict()
    other = monte_carlo_verdict(system, window, grazing, runs=RUNS, seed=5)
    assert other.first_collision_time_s != verdict.first_collision_time_s or (
        other.min_clearance_m != verdict.min_clearance_m
    )


def test_hover_clearance_and_saturation_counts(system, window):
    # Hover at rest at (-2, -1, 1.5): the nearest boundary is the workspace side y = -1.75,
    # 0.5 m from the box side (ceiling 0.96 m, back wall 0.75 m, floor 1.2 m, divider 1.7 m).
    hover = quintic_line([-2.0, -1.0, 1.5], [-2.0, -1.0, 1.5])
    verdict = monte_carlo_verdict(system, window, hover, runs=RUNS, seed=1, delta_p=np.zeros(6))
    assert verdict.success_rate == 1.0
    assert_close(verdict.min_clearance_m, 0.5, atol=1e-6)
    assert verdict.saturated_samples == 0 and verdict.saturated_runs == 0
    # Input limits below hover (u ~ 4,627 per rotor): every sample of every run saturates.
    data = _window_dict()
    data["overrides"] = {"input_min": [0.0] * 4, "input_max": [4000.0] * 4}
    low_limits = scene_from_dict(data, "low.toml")
    verdict = monte_carlo_verdict(system, low_limits, hover, runs=RUNS, seed=1, delta_p=np.zeros(6))
    assert verdict.saturated_runs == RUNS
    assert verdict.saturated_samples == RUNS * hover.num_samples


def test_mass_event_applies_inside_the_simulation(system):
    # Hover with the box bottom 5 cm above the floor slab (z = 0.15). +0.3 kg unknown to the
    # controller sags the hover by about dm g / Kx_z = 0.3 * 9.81 / 25 = 0.12 m: it must hit
    # the floor after the event at t = 1 s, and not without the event.
    z = 0.15 + 0.05 + 0.095 + HOVER_Z_OFFSET
    hover = quintic_line([-2.0, -1.0, z], [-2.0, -1.0, z])
    data = _window_dict()
    data["events"] = [{"when": 1.0, "delta_param": [0.3, 0, 0, 0, 0, 0]}]
    scene = scene_from_dict(data, "event.toml")
    plain = scene_from_dict(_window_dict(), "plain.toml")
    without = monte_carlo_verdict(system, plain, hover, runs=RUNS, seed=2, delta_p=np.zeros(6))
    assert without.success_rate == 1.0
    verdict = monte_carlo_verdict(system, scene, hover, runs=RUNS, seed=2, delta_p=np.zeros(6))
    assert verdict.event_samples == (20,)
    assert verdict.success_rate == 0.0
    assert all(1.0 < t < DURATION_S for t in verdict.first_collision_time_s)


def test_ring_event_starts_where_the_perch_tip_is_nearest_the_ring():
    scene = load_scene("rings")
    # Constant 0.5 m/s along +x at the first waypoint's height and yaw (-45 deg): the perch tip
    # (0.5 m ahead in x at zero acceleration) is on ring 0 when the body is at x = -0.5.
    t = np.arange(41) * 0.05
    x = -0.5 + 0.5 * (t - t[23])
    n = len(t)
    zero = np.zeros(n)
    pos = np.stack([x, np.full(n, -0.8), np.full(n, 1.3875)], -1)
    vel = np.tile([0.5, 0.0, 0.0], (n, 1))
    traj = DesiredTrajectory(
        t, pos, vel, np.zeros((n, 3)), np.zeros((n, 3)), np.full(n, -np.pi / 4), zero, zero
    )
    assert event_start_samples(make_quadrotor_system(), scene, traj) == [23]
    params = np.random.default_rng(0).normal(size=(3, 6))
    delta = scene.events[0].delta_param
    schedule = parameter_schedule(params, [delta], [23], n)
    assert schedule.shape == (3, n - 1, 6)
    assert_close(schedule[:, :23], np.repeat(params[:, None], 23, 1))
    assert_close(schedule[:, 23:], np.repeat((params + delta)[:, None], n - 1 - 23, 1))
    # A time event: from the first sample at or after the time.
    data = copy.deepcopy(_window_dict())
    data["events"] = [{"when": 0.52, "delta_param": [0.1] * 6}]
    timed = scene_from_dict(data, "t.toml")
    assert event_start_samples(make_quadrotor_system(), timed, traj) == [11]


def test_verdict_rejects_bad_arguments(system, window):
    traj = quintic_line([-2.0, -1.0, 1.5], [-2.0, -1.0, 1.5])
    with pytest.raises(ValueError, match="runs must be at least 1"):
        monte_carlo_verdict(system, window, traj, runs=0)
    with pytest.raises(ValueError, match="delta_p must be 6 non-negative numbers"):
        monte_carlo_verdict(system, window, traj, delta_p=-np.ones(6))


def test_tube_containment_counts_boxes_inside_the_grown_nominal_box() -> None:
    """tube_containment against a hand count: unrotated robot box, tube radii 1 cm in x only;
    runs at the nominal pose (inside), 1e-5 m off (inside the tube, outside a tube of zero
    radius: the slack is rounding only), 0.9 cm off in x (inside), 1.1 cm off (outside)."""
    from sensiplan.evaluation.verdict import CONTAINMENT_SLACK_M, tube_containment
    from sensiplan.scenes import load_scene
    from sensiplan.sensitivity import Tubes

    scene = load_scene("window")
    t = 4
    nominal = np.tile([0.0, 0.0, 1.0], (t, 1))
    tubes = Tubes(t_s=np.arange(t) * 0.05, q=np.zeros((t, 13)), u=np.zeros((t, 4)),
                  r_q=np.zeros((t, 13)), r_u=np.zeros((t, 4)), Pi=np.zeros((t, 13, 6)),
                  Theta=np.zeros((t, 4, 6)), positions=nominal,
                  rotations=np.tile(np.eye(3), (t, 1, 1)), r_pos=np.tile([0.01, 0, 0], (t, 1)),
                  r_rot=np.zeros((t, 3)))  # fmt: skip
    offsets = np.array([0.0, 1e-5, 0.009, 0.011])
    runs = nominal[None] + offsets[:, None, None] * np.array([1.0, 0.0, 0.0])
    rotations = np.tile(np.eye(3), (4, t, 1, 1))
    finite = np.ones((4, t), bool)
    assert 0.0 < CONTAINMENT_SLACK_M < 1e-6
    assert tube_containment(scene, tubes, runs, rotations, finite) == 0.75
    assert tube_containment(scene, tubes, runs[3:], rotations[3:], finite[3:]) == 0.0
    # zero radii: only the run on the nominal pose is inside
    zero = Tubes(**{**tubes.__dict__, "r_pos": np.zeros((t, 3))})
    assert tube_containment(scene, zero, runs, rotations, finite) == 0.25


def test_a_robot_without_uncertainty_stays_in_its_tube_on_a_fast_flight(system, window):
    """delta_p = 0: every run is the nominal loop, so the share inside the tubes is exactly 1,
    also on a fast flight (4.1 m in 2 s) where the planners' 0.025 s integration of the
    nominal loop, on which the tube was centred before, and the runs' 2.5 ms one differ by
    more than the 2e-5 m slack it had: 0.976 (a review read 0.98 on an 8.1 s plan); with the
    default box the same flight's runs mostly stay inside."""
    from sensiplan.sensitivity import compute_tubes

    traj = quintic_line([-2.8, -1.5, 0.5], [-0.5, 1.5, 2.2], duration_s=2.0)
    zero = np.zeros(system.param_dim)
    tubes = compute_tubes(system, traj, delta_p=zero, max_step_s=0.025)
    verdict = monte_carlo_verdict(system, window, traj, runs=4, delta_p=zero, tubes=tubes)
    assert verdict.tube_containment == 1.0
    boxed = compute_tubes(system, traj, max_step_s=0.025)
    verdict = monte_carlo_verdict(system, window, traj, runs=4, tubes=boxed)
    assert 0.8 < verdict.tube_containment <= 1.0
