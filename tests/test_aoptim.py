"""A-Optim: eq. 5 cost, shortcut splicing, and an optimisation that keeps its promises."""

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.dynamics.quadrotor import make_quadrotor_system
from sensiplan.optimisation import (
    AOptim,
    AOptimParameters,
    accuracy_cost,
    shifted_indices,
    splice_segment,
)
from sensiplan.scenes import CollisionChecker, scene_from_dict
from sensiplan.steering import FlatState, KinosplineSteering, SteeringBounds
from sensiplan.trajectory import DesiredTrajectory

# All tests of this module run in one pytest-xdist worker (`make test` uses --dist loadgroup), so
# its module fixtures are built and its jitted functions traced once, not once per worker.
pytestmark = pytest.mark.xdist_group("aoptim")

OPEN_SCENE = {
    "name": "open",
    "workspace": {"min": [-4.0, -4.0, 0.0], "max": [4.0, 4.0, 3.0]},
    "robot": {"half_extents": [0.25, 0.25, 0.095], "center": [0.0, 0.0, -0.055]},
    "start": {"position": [-1.5, -1.0, 1.5]},
    "goal": {"position": [1.5, 1.0, 1.5]},
}


def _three_leg_trajectory(steering):
    """start -> waypoint A -> waypoint B -> goal, with the waypoint sample indices."""
    states = [
        FlatState.from_position([-1.5, -1.0, 1.5]),
        FlatState.from_components([-0.3, 0.2, 1.2], 0.0, [0.8, 0.3, 0.0], 0.0, [0, 0, 0], 0.0),
        FlatState.from_components([0.8, 0.6, 1.6], 0.2, [0.5, 0.2, 0.0], 0.0, [0, 0, 0], 0.0),
        FlatState.from_position([1.5, 1.0, 1.5]),
    ]
    legs = [steering.steer(a, b) for a, b in zip(states[:-1], states[1:], strict=True)]
    assert all(leg is not None for leg in legs)
    traj = DesiredTrajectory.concatenate(legs)
    ends = np.cumsum([leg.num_samples - 1 for leg in legs])
    return traj, ends[:2]


def test_accuracy_cost_is_weighted_mean_plus_population_variance():
    lambdas = np.array([0.01, 0.03, 0.02])
    mean = (0.01 + 0.03 + 0.02) / 3
    var = ((0.01 - mean) ** 2 + (0.03 - mean) ** 2 + (0.02 - mean) ** 2) / 3
    assert_close(accuracy_cost(lambdas, 0.5, 0.5), 0.5 * mean + 0.5 * var, rtol=1e-14)
    assert_close(accuracy_cost(lambdas, 1.0, 0.0), mean, rtol=1e-14)


def test_splice_keeps_times_continuous_and_shifts_later_samples():
    steering = KinosplineSteering(SteeringBounds.default())
    traj, _ = _three_leg_trajectory(steering)
    i, j = 5, 40
    start = FlatState.from_trajectory_sample(traj, i)
    goal = FlatState.from_trajectory_sample(traj, j)
    segment = steering.steer(start, goal)
    spliced = splice_segment(traj, i, j, segment)
    assert spliced.num_samples == traj.num_samples - (j - i + 1) + segment.num_samples
    assert np.all(np.diff(spliced.t_s) > 0)
    assert_close(spliced.intervals_s(), 0.05, atol=1e-9, what="uniform grid kept")
    k = i + segment.num_samples - 1  # sample j of the original
    assert_close(spliced.position[k], traj.position[j], atol=1e-12)
    assert_close(spliced.position[k:], traj.position[j:], atol=1e-12)
    assert_close(
        spliced.duration_s - traj.duration_s, segment.duration_s - (traj.t_s[j] - traj.t_s[i])
    )


def test_optimisation_lowers_the_cost_stays_robust_and_keeps_the_waypoints():
    system = make_quadrotor_system()
    scene = scene_from_dict(OPEN_SCENE, "open.toml")
    steering = KinosplineSteering(scene.bounds)
    traj, waypoints = _three_leg_trajectory(steering)
    optimiser = AOptim(system, CollisionChecker(scene), steering, AOptimParameters(iterations=25))
    result = optimiser.optimise(traj, waypoints, seed=3)

    assert result.initial.robust
    assert result.final.robust
    assert result.final.cost <= result.initial.cost
    assert result.accepted >= 1, "25 random gain/shortcut draws should improve something"
    # The reported score is that of the returned trajectory under the returned gains
    # (candidates are scored with their own gains, not the previous ones).
    rescored = optimiser.score(result.trajectory, result.waypoint_indices, result.gains)
    assert_close(rescored.cost, result.final.cost, rtol=1e-9)
    assert_close(rescored.lambdas, result.final.lambdas, rtol=1e-9)
    # The accuracy waypoints are still samples of the optimised trajectory.
    assert_close(
        result.trajectory.position[result.waypoint_indices], traj.position[waypoints], atol=1e-12
    )
    assert_close(
        result.trajectory.velocity[result.waypoint_indices], traj.velocity[waypoints], atol=1e-12
    )
    assert np.all(np.diff(result.waypoint_indices) > 0)
    assert result.waypoint_indices.max() < result.trajectory.num_samples
    lo, hi = optimiser.parameters.gain_scale_range
    ratio = result.gains / system.default_gains
    assert np.all((ratio >= lo - 1e-12) & (ratio <= hi + 1e-12))
    # shortcuts join zero-jerk samples: the jerk stays continuous (steps <= s_max * dt)
    steps = np.abs(np.diff(result.trajectory.jerk, axis=0))
    assert np.all(steps <= scene.bounds.s_max[:3] * 0.05 + 1e-9), steps.max()


def test_lambda_is_the_p_norm_of_the_radii_of_interest_from_an_independent_tube_computation():
    from sensiplan.sensitivity import compute_tubes

    system = make_quadrotor_system()
    scene = scene_from_dict(OPEN_SCENE, "open.toml")
    steering = KinosplineSteering(scene.bounds)
    traj, waypoints = _three_leg_trajectory(steering)
    gains = system.default_gains * 1.2
    optimiser = AOptim(system, CollisionChecker(scene), steering)
    score = optimiser.score(traj, waypoints, gains)
    tubes = compute_tubes(system, traj, gains=gains)
    groups = system.state_groups
    idx = [i for g in ("position", "orientation", "angular_velocity") for i in groups[g]]
    expected = np.sum(tubes.r_q[waypoints][:, idx] ** 8, axis=1) ** (1 / 8)
    assert_close(score.lambdas, expected, rtol=1e-9)


def test_indices_follow_a_shortcut_that_ends_on_a_waypoint():
    """A detour (start -> side state -> waypoint) shortcut from its start to the waypoint
    removes samples; the waypoint's index must move with it (it is sample j itself)."""
    steering = KinosplineSteering(SteeringBounds.default())
    a = FlatState.from_position([-1.0, 0.0, 1.5])
    side = FlatState.from_position([0.0, 1.2, 1.5])
    waypoint = FlatState.from_position([1.0, 0.0, 1.5])
    after = FlatState.from_position([1.5, 0.5, 1.5])
    legs = [
        steering.steer(a, side),
        steering.steer(side, waypoint),
        steering.steer(waypoint, after),
    ]
    traj = DesiredTrajectory.concatenate(legs)
    j = legs[0].num_samples - 1 + legs[1].num_samples - 1  # the waypoint's sample
    segment = steering.steer(
        FlatState.from_trajectory_sample(traj, 0), FlatState.from_trajectory_sample(traj, j)
    )
    spliced = splice_segment(traj, 0, j, segment)
    removed = (j + 1) - segment.num_samples
    assert removed > 0, "the direct segment is shorter than the detour"
    fixed = np.array([0, j, traj.num_samples - 1])
    moved = shifted_indices(fixed, j, removed)
    assert moved.tolist() == [0, j - removed, spliced.num_samples - 1]
    assert_close(spliced.position[moved[1]], traj.position[j], atol=1e-12)
    assert_close(spliced.position[moved[2]], traj.position[-1], atol=1e-12)


def test_tip_cost_is_the_tube_radius_of_the_perch_tip_in_the_task_plane():
    from sensiplan.optimisation.catch import plane_basis, tip_sensitivity, tip_tube_radius
    from sensiplan.sensitivity import compute_tubes

    system = make_quadrotor_system()
    scene = scene_from_dict(OPEN_SCENE, "open.toml")
    steering = KinosplineSteering(scene.bounds)
    traj, waypoints = _three_leg_trajectory(steering)
    lever = np.array([0.35, 0.35, -0.09])
    normals = np.array([[0.8, 0.3, 0.0], [0.0, 1.0, 0.0]])
    optimiser = AOptim(
        system,
        CollisionChecker(scene),
        steering,
        AOptimParameters(accuracy_cost="tip"),
        task_point_m=lever,
        task_normals=normals,
    )
    gains = system.default_gains * 0.9
    score = optimiser.score(traj, waypoints, gains)
    tubes = compute_tubes(system, traj, gains=gains)
    for k, (index, normal) in enumerate(zip(waypoints, normals, strict=True)):
        sens = np.asarray(
            tip_sensitivity(system, tubes.q[index][None], tubes.Pi[index][None], lever)
        )
        plane = plane_basis(normal) @ sens[0]
        assert abs(plane_basis(normal) @ normal / np.linalg.norm(normal)).max() < 1e-12
        singular = np.linalg.svd(plane * system.delta_p, compute_uv=False)[0]
        assert_close(score.lambdas[k], singular, rtol=1e-8)
        assert_close(score.lambdas[k], float(tip_tube_radius(plane, system.delta_p)), rtol=1e-8)
    # one batched call scores several candidates exactly as one at a time
    other = system.default_gains * 1.3
    batch = optimiser.score_batch(
        [traj, traj], [waypoints, waypoints], [gains, other], traj.num_samples
    )
    assert_close(batch[0].lambdas, score.lambdas, rtol=1e-9)
    assert_close(batch[1].lambdas, optimiser.score(traj, waypoints, other).lambdas, rtol=1e-9)
    assert batch[0].robust == score.robust


def test_aoptim_returns_only_robust_results_and_never_shortcuts_a_frozen_pass():
    """Input bounds at the initial trajectory's robust maximum: many candidate gains
    break them. The returned trajectory and gains pass an independent robust check (tubes
    recomputed, robust_edge_check), and the frozen section is untouched."""
    from sensiplan.evaluation.robustness import input_margins, poses_from_states, robust_edge_check
    from sensiplan.optimisation.aoptim import AOptimNotRobust
    from sensiplan.sensitivity import compute_tubes

    system = make_quadrotor_system()
    scene = scene_from_dict(OPEN_SCENE, "open.toml")
    checker = CollisionChecker(scene)
    steering = KinosplineSteering(scene.bounds)
    traj, waypoints = _three_leg_trajectory(steering)
    # the bound the continuous check reaches on the initial trajectory (every substep, with
    # the input's motion margin); A-Optim checked the samples only before (a review)
    tubes0 = compute_tubes(system, traj, dense_inputs=True)
    reach = tubes0.r_u_dense + np.asarray(input_margins(tubes0.u_dense))
    input_max = np.full(4, (1 + 1e-9) * float(np.max(tubes0.u_dense + reach)))
    top_dense = np.max(tubes0.u_dense + tubes0.r_u_dense)
    assert top_dense > np.max(tubes0.u + tubes0.r_u)
    # a bound crossed only between the samples makes the trajectory not robust
    between = AOptim(system, checker, steering, AOptimParameters(batch_size=8),
                     input_max=np.full(4, 0.5 * (top_dense + np.max(tubes0.u + tubes0.r_u))))
    assert not between.score_batch([traj], [waypoints], [system.default_gains],
                                   traj.num_samples)[0].robust
    params = AOptimParameters(iterations=24, batch_size=8)
    optimiser = AOptim(system, checker, steering, params, input_max=input_max)
    draws = np.random.default_rng(0).uniform(0.5, 1.5, size=(8, 12)) * system.default_gains
    scores = optimiser.score_batch([traj] * 8, [waypoints] * 8, list(draws), traj.num_samples)
    assert not all(s.robust for s in scores), "the bound must reject some candidates"

    frozen = (int(waypoints[0]), int(waypoints[0]) + 8)
    result = optimiser.optimise(traj, waypoints, seed=2, frozen_ranges=[frozen])
    tubes = compute_tubes(system, result.trajectory, gains=result.gains, dense_inputs=True)
    positions, rotations = poses_from_states(system, tubes.q)
    check = robust_edge_check(
        checker, np.asarray(positions), np.asarray(rotations), tubes.r_q[:, :3],
        tubes.u, tubes.r_u, system.input_min, input_max,
    )  # fmt: skip
    assert check.valid, check.reason
    # and between the samples: every substep's input tube inside the bounds
    assert np.all(tubes.u_dense + tubes.r_u_dense <= input_max)
    assert np.all(tubes.u_dense - tubes.r_u_dense >= system.input_min)
    start = int(result.waypoint_indices[0])
    assert_close(
        result.trajectory.reference_samples()[start : start + 9],
        traj.reference_samples()[frozen[0] : frozen[1] + 1],
        atol=1e-12,
    )
    # Nothing is robust under bounds below the hover input: A-Optim refuses to return anything.
    # (Batches of 8 like the optimisation above: the compiled rollout is reused.)
    hopeless = AOptim(system, checker, steering, AOptimParameters(iterations=4, batch_size=8),
                      input_max=np.full(4, 0.5 * float(np.min(tubes0.u))))  # fmt: skip
    import pytest

    with pytest.raises(AOptimNotRobust, match="no robust candidate"):
        hopeless.optimise(traj, waypoints, seed=0)
