"""Steering: flat states, bounds, jerk-limited (ruckig) steering, lower bound, state sampler."""

import math
import time

import numpy as np
import pytest
import ruckig
from helpers import assert_close

from sensiplan.steering import (
    FlatState,
    RuckigSteering,
    StateSampler,
    SteeringBounds,
    double_integrator_min_time,
    jerk_feasible,
    shortest_turn_goal_yaw,
    wrap_angle,
)

WORKSPACE_MIN = np.array([-3.0, -1.75, 0.0])
WORKSPACE_MAX = np.array([3.0, 1.75, 2.5])
BOUNDS = SteeringBounds.default()


def rest_to_rest_time(distance: float, v_max: float, a_max: float, j_max: float) -> float:
    """Closed-form time-optimal jerk-limited rest-to-rest duration over |distance| (1 DOF).

    Accelerating from rest to a peak velocity vp takes Ta(vp) = vp/a + a/j when the
    acceleration limit is reached (vp >= a^2/j), else 2 sqrt(vp/j); by symmetry it covers
    vp Ta / 2. Cruise at v_max if the distance allows, else solve vp Ta(vp) = distance.
    """
    d = abs(distance)
    a, j, v = a_max, j_max, v_max

    def accel_time(vp: float) -> float:
        return vp / a + a / j if vp >= a * a / j else 2.0 * math.sqrt(vp / j)

    d_cruise = v * accel_time(v)
    if d >= d_cruise:
        return 2.0 * accel_time(v) + (d - d_cruise) / v
    if d >= 2.0 * a**3 / j**2:  # peak acceleration reached: vp^2/a + vp a/j = d
        vp = 0.5 * a * (-a / j + math.sqrt((a / j) ** 2 + 4.0 * d / a))
    else:  # triangular acceleration: 2 vp^(3/2) / sqrt(j) = d
        vp = (0.5 * d * math.sqrt(j)) ** (2.0 / 3.0)
    return 2.0 * accel_time(vp)


def ruckig_reference(start: np.ndarray, goal: np.ndarray, bounds: SteeringBounds):
    """An independent ruckig call (own solver), goal yaw already unwrapped by the caller."""
    otg = ruckig.Ruckig(4)
    inp = ruckig.InputParameter(4)
    inp.current_position, inp.current_velocity, inp.current_acceleration = (
        start[0:4], start[4:8], start[8:12]
    )  # fmt: skip
    inp.target_position, inp.target_velocity, inp.target_acceleration = (
        goal[0:4], goal[4:8], goal[8:12]
    )  # fmt: skip
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = bounds.v_max, bounds.a_max, bounds.j_max
    inp.synchronization = ruckig.Synchronization.Time
    trajectory = ruckig.Trajectory(4)
    assert otg.calculate(inp, trajectory) == ruckig.Result.Working
    return trajectory


def sampled_dofs(traj):
    """(T, 4) position, velocity, acceleration of a DesiredTrajectory, DOF order x, y, z, yaw."""
    return (
        np.column_stack([traj.position, traj.yaw]),
        np.column_stack([traj.velocity, traj.yaw_rate]),
        np.column_stack([traj.acceleration, traj.yaw_acceleration]),
    )


# ---- bounds and states --------------------------------------------------------------------
def test_bounds_default_and_validation_messages():
    assert_close(BOUNDS.v_max, [5.0, 5.0, 5.0, 0.5], what="v_max")
    assert_close(BOUNDS.a_max, [1.5, 1.5, 1.5, 0.25], what="a_max")
    assert_close(BOUNDS.j_max, [15.0, 15.0, 15.0, 8.0], what="j_max")
    good = dict(v_max=[1, 1, 1, 1], a_max=[1, 1, 1, 1], j_max=[1, 1, 1, 1])
    with pytest.raises(ValueError, match=r"a_max\[z\] must be positive.*-2"):
        SteeringBounds(**{**good, "a_max": [1, 1, -2, 1]})
    with pytest.raises(ValueError, match=r"j_max\[yaw\].*inf"):
        SteeringBounds(**{**good, "j_max": [1, 1, 1, np.inf]})
    with pytest.raises(ValueError, match=r"v_max must have shape \(4,\)"):
        SteeringBounds(**{**good, "v_max": [1, 1, 1]})
    with pytest.raises(ValueError, match=r"v_max must be 4 numbers"):
        SteeringBounds(**{**good, "v_max": ["fast", 1, 1, 1]})
    with pytest.raises(ValueError):
        BOUNDS.v_max[0] = 9.0  # read-only
    assert SteeringBounds(**good) == SteeringBounds(**good)


def test_flat_state_constructors_and_accessors():
    state = FlatState.from_components(
        [1, 2, 3], yaw=0.5, velocity=[4, 5, 6], yaw_rate=0.1, acceleration=[7, 8, 9],
        yaw_acceleration=-0.2,
    )  # fmt: skip
    assert_close(state.vector, [1, 2, 3, 0.5, 4, 5, 6, 0.1, 7, 8, 9, -0.2], what="layout")
    assert_close(state.position, [1, 2, 3])
    assert_close(state.velocity, [4, 5, 6])
    assert_close(state.acceleration, [7, 8, 9])
    assert (state.yaw, state.yaw_rate, state.yaw_acceleration) == (0.5, 0.1, -0.2)
    assert_close(state.dof_velocity, [4, 5, 6, 0.1])
    rest = FlatState.from_position([1, 2, 3], yaw=0.3)
    assert rest.is_rest and not state.is_rest and rest.yaw == 0.3
    assert (
        FlatState.from_dofs(state.dof_position, state.dof_velocity, state.dof_acceleration) == state
    )
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        FlatState(np.zeros(11))
    with pytest.raises(ValueError, match="finite"):
        FlatState(np.full(12, np.nan))
    with pytest.raises(ValueError, match=r"velocity must have shape \(3,\)"):
        FlatState.from_components([0, 0, 0], velocity=[1, 2])


# ---- steering -----------------------------------------------------------------------------
def test_rest_to_rest_duration_equals_closed_form_time_optimum():
    rng = np.random.default_rng(3)
    steering = RuckigSteering(BOUNDS, snap_to_samples=False)
    # distances from tiny (pure jerk) to long (cruise at v_max) in every regime
    for scale in (0.002, 0.05, 0.5, 3.0, 40.0):
        for _ in range(20):
            start = np.zeros(12)
            goal = np.zeros(12)
            start[0:4] = rng.uniform(-1, 1, 4) * [scale, scale, scale, math.pi]
            goal[0:4] = rng.uniform(-1, 1, 4) * [scale, scale, scale, math.pi]
            gap = goal[0:4] - start[0:4]
            gap[3] = wrap_angle(gap[3])
            reference = max(
                rest_to_rest_time(gap[k], BOUNDS.v_max[k], BOUNDS.a_max[k], BOUNDS.j_max[k])
                for k in range(4)
            )
            assert abs(steering.duration(start, goal) - reference) <= 1e-6, (scale, gap)
            traj = steering.steer(start, goal)
            assert abs(traj.duration_s - reference) <= 1e-6


def test_closed_form_reference_is_a_feasible_profile():
    """The test's closed form rebuilt as a 7-phase constant-jerk profile and integrated
    exactly: it ends at rest at the distance without exceeding any limit."""
    cases = [(0.001, 5, 1.5, 15), (0.5, 5, 1.5, 15), (30, 5, 1.5, 15), (0.3, 0.5, 0.25, 8),
             (2.0, 0.5, 0.25, 8), (1.0, 1, 5, 2), (0.01, 1, 5, 2)]  # fmt: skip
    for distance, v, a, j in cases:
        total = rest_to_rest_time(distance, v, a, j)

        # peak velocity by bisection on the covered distance (independent of the closed form)
        def covered(vp, a=a, j=j):
            t_jerk = min(a / j, math.sqrt(vp / j))
            t_accel = vp / a + a / j if vp >= a * a / j else 2 * t_jerk
            return vp * t_accel, t_jerk, t_accel

        low, high = 0.0, v
        if covered(v)[0] <= distance:
            vp = v
        else:
            for _ in range(200):
                vp = 0.5 * (low + high)
                low, high = (vp, high) if covered(vp)[0] < distance else (low, vp)
        cover, t_jerk, t_accel = covered(vp)
        t_cruise = (distance - cover) / vp
        durations = [t_jerk, t_accel - 2 * t_jerk, t_jerk, t_cruise, t_jerk, t_accel - 2 * t_jerk,
                     t_jerk]  # fmt: skip
        jerks = [j, 0, -j, 0, -j, 0, j]
        p = v_now = a_now = 0.0
        peak_v = peak_a = 0.0
        for dt, jerk in zip(durations, jerks, strict=True):
            assert dt >= -1e-12
            p += dt * (v_now + dt * (a_now / 2 + dt * jerk / 6))
            v_now += dt * (a_now + dt * jerk / 2)
            a_now += dt * jerk
            peak_v, peak_a = max(peak_v, abs(v_now)), max(peak_a, abs(a_now))
        assert abs(sum(durations) - total) < 1e-9, (distance, v, a, j)
        assert abs(p - distance) < 1e-9 and abs(v_now) < 1e-9 and abs(a_now) < 1e-9
        assert peak_v <= v + 1e-9 and peak_a <= a + 1e-9


def _random_pairs(count: int, seed: int) -> np.ndarray:
    sampler = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=seed)
    return sampler.sample_many(count + 1)


def test_steer_reaches_goal_exactly_and_samples_on_the_grid():
    steering = RuckigSteering(BOUNDS, sample_time_s=0.05)
    states = _random_pairs(60, seed=11)
    for start, goal in zip(states[:-1], states[1:], strict=True):
        traj = steering.steer(FlatState(start), FlatState(goal))
        assert traj is not None
        position, velocity, acceleration = sampled_dofs(traj)
        expected_goal = goal.copy()
        expected_goal[3] = shortest_turn_goal_yaw(start[3], goal[3])
        assert_close(position[-1], expected_goal[0:4], atol=1e-9, what="end position")
        assert_close(velocity[-1], expected_goal[4:8], atol=1e-9, what="end velocity")
        assert_close(acceleration[-1], expected_goal[8:12], atol=1e-9, what="end acceleration")
        assert abs(wrap_angle(position[-1, 3] - goal[3])) < 1e-9
        assert_close(position[0], start[0:4], atol=1e-9, what="start position")
        assert_close(velocity[0], start[4:8], atol=1e-9, what="start velocity")
        assert_close(acceleration[0], start[8:12], atol=1e-9, what="start acceleration")
        # samples every 0.05 s from 0, plus the exact end (last interval in (1e-9, 0.05])
        intervals = traj.intervals_s()
        assert traj.t_s[0] == 0.0
        assert_close(intervals[:-1], 0.05, atol=1e-12, what="regular intervals")
        assert 1e-9 < intervals[-1] <= 0.05 + 1e-12
        assert abs(traj.t_s[-1] - steering.duration(start, goal)) < 1e-12


def test_every_sample_and_a_dense_grid_respect_the_bounds_and_match_ruckig():
    steering = RuckigSteering(BOUNDS, snap_to_samples=False)
    states = _random_pairs(25, seed=12)
    tol = 1e-6
    for start, goal in zip(states[:-1], states[1:], strict=True):
        traj = steering.steer(start, goal)
        position, velocity, acceleration = sampled_dofs(traj)
        assert np.all(np.abs(velocity) <= BOUNDS.v_max + tol)
        assert np.all(np.abs(acceleration) <= BOUNDS.a_max + tol)
        jerk = np.column_stack([traj.jerk, np.zeros(traj.num_samples)])[:, :3]
        assert np.all(np.abs(jerk) <= BOUNDS.j_max[:3] + tol)
        unwrapped_goal = goal.copy()
        unwrapped_goal[3] = shortest_turn_goal_yaw(start[3], goal[3])
        reference = ruckig_reference(start, unwrapped_goal, BOUNDS)
        # the samples are ruckig's trajectory at the sample times
        at_samples = np.array([np.array(reference.at_time(t)[:3]) for t in traj.t_s])  # (T,3,4)
        assert_close(position, at_samples[:, 0], atol=1e-9, what="position vs at_time")
        assert_close(velocity, at_samples[:, 1], atol=1e-9, what="velocity vs at_time")
        assert_close(acceleration, at_samples[:, 2], atol=1e-9, what="acceleration vs at_time")
        # jerk: right-sided difference quotient of ruckig's acceleration (exact for const jerk)
        h = 1e-6
        ahead = np.array([reference.at_time(t + h)[2] for t in traj.t_s[:-1]])
        jerk_fd = (ahead - at_samples[:-1, 2]) / h
        assert_close(traj.jerk[:-1], jerk_fd[:, :3], atol=1e-3, what="jerk vs finite difference")
        assert_close(traj.jerk[-1], 0.0, atol=0.0, what="jerk at the end")
        # dense grid: velocity, acceleration and the acceleration's slope stay within bounds
        grid = np.linspace(0.0, reference.duration, 2001)
        dense = np.array([np.array(reference.at_time(t)[:3]) for t in grid])
        assert np.all(np.abs(dense[:, 1]) <= BOUNDS.v_max + tol)
        assert np.all(np.abs(dense[:, 2]) <= BOUNDS.a_max + tol)
        slope = np.diff(dense[:, 2], axis=0) / np.diff(grid)[:, None]
        assert np.all(np.abs(slope) <= BOUNDS.j_max + tol)
        # the exact phase-table peaks agree with the dense grid (never smaller)
        spline = steering.solve(start, goal)
        v_peak, a_peak, j_peak, _ = spline.peak_magnitudes()
        assert np.all(v_peak >= np.abs(dense[:, 1]).max(axis=0) - 1e-9)
        assert np.all(a_peak >= np.abs(dense[:, 2]).max(axis=0) - 1e-9)
        assert np.all(v_peak <= BOUNDS.v_max + tol) and np.all(j_peak <= BOUNDS.j_max + tol)


def test_ten_thousand_sampler_draws_steer_to_each_other():
    sampler = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=2024)
    states = sampler.sample_many(10_000)
    steering = RuckigSteering(BOUNDS)
    began = time.perf_counter()
    trajectories = [steering.steer(states[i], states[i + 1]) for i in range(len(states) - 1)]
    elapsed = time.perf_counter() - began
    failures = [i for i, traj in enumerate(trajectories) if traj is None]
    assert failures == [], f"{len(failures)} pairs refused, first {failures[:5]}"
    ends = np.array([np.append(t.position[-1], t.velocity[-1]) for t in trajectories])
    assert_close(ends, np.column_stack([states[1:, 0:3], states[1:, 4:7]]), atol=1e-9)
    print(f"\n9999 steer calls in {elapsed:.2f} s ({elapsed / 9999 * 1e6:.0f} us each)")


def test_infeasible_pairs_return_none_and_infinite_duration():
    steering = RuckigSteering(BOUNDS)
    rest = FlatState.from_position([0.0, 0.0, 1.0])
    too_fast = FlatState.from_components([0, 0, 1], velocity=[5.5, 0, 0])
    too_hard = FlatState.from_components([0, 0, 1], acceleration=[0, 0, 1.6])
    yaw_too_fast = FlatState.from_components([0, 0, 1], yaw_rate=0.6)
    # v near v_max and accelerating: braking the acceleration overshoots v_max as a start...
    overshooting = FlatState.from_components([0, 0, 1], velocity=[4.99, 0, 0],
                                             acceleration=[1.4, 0, 0])  # fmt: skip
    for start, goal in [(too_fast, rest), (rest, too_fast), (too_hard, rest), (rest, too_hard),
                        (yaw_too_fast, rest), (overshooting, rest)]:  # fmt: skip
        assert steering.steer(start, goal) is None
        assert steering.duration(start, goal) == math.inf
    # ...but it is a valid goal (reached while still accelerating), and ruckig's own refusal
    # of the mirrored goal (it would have come from beyond -v_max) is caught, not raised
    assert steering.steer(rest, overshooting) is not None
    mirrored = FlatState.from_components([0, 0, 1], velocity=[-4.99, 0, 0],
                                         acceleration=[1.4, 0, 0])  # fmt: skip
    assert steering.steer(rest, mirrored) is None
    assert steering.steer(mirrored, rest) is not None
    not_finite = rest.vector.copy()
    for index in (0, 3, 6, 9):
        not_finite[index] = np.nan
        assert steering.steer(rest, not_finite) is None and steering.steer(not_finite, rest) is None
        assert steering.duration(rest, not_finite) == math.inf
        not_finite[index] = 0.0
    with pytest.raises(ValueError, match=r"goal must be a FlatState or a \(12,\) vector"):
        steering.steer(rest, np.zeros(5))
    with pytest.raises(ValueError, match="sample_time_s must be positive"):
        RuckigSteering(BOUNDS, sample_time_s=0.0)


def test_yaw_takes_the_shortest_turn():
    steering = RuckigSteering(BOUNDS, snap_to_samples=False)
    start = FlatState.from_position([0, 0, 1], yaw=3.0)
    goal = FlatState.from_position([0, 0, 1], yaw=-3.0)
    traj = steering.steer(start, goal)
    turn = 2 * math.pi - 6.0  # +0.283 rad through +-pi, not -6 rad
    assert_close(traj.yaw[-1], 3.0 + turn, atol=1e-12, what="end yaw (unwrapped)")
    assert np.all(np.diff(traj.yaw) >= -1e-12) and traj.yaw.max() <= 3.0 + turn + 1e-12
    expected = rest_to_rest_time(turn, BOUNDS.v_max[3], BOUNDS.a_max[3], BOUNDS.j_max[3])
    assert abs(traj.duration_s - expected) < 1e-6
    # the other way round turns negatively
    back = steering.steer(goal, start)
    assert_close(back.yaw[-1], -3.0 - turn, atol=1e-12)
    assert_close(shortest_turn_goal_yaw(0.1, 0.1 + 2 * math.pi * 3 + 0.2), 0.3, atol=1e-12)


def test_zero_length_motion_is_one_sample():
    steering = RuckigSteering(BOUNDS)
    state = FlatState.from_position([1, 2, 1])
    traj = steering.steer(state, state)
    assert traj.num_samples == 1 and traj.duration_s == 0.0
    assert steering.duration(state, state) == 0.0


def test_duration_lower_bound_is_below_the_real_duration():
    steering = RuckigSteering(BOUNDS)
    states = _random_pairs(1500, seed=13)
    rest_states = StateSampler(
        WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=14, rest=True
    ).sample_many(500)
    ratios = []
    for pool in (states, rest_states):
        for first in range(0, 500, 100):  # several starts against the whole pool
            start = pool[first]
            goals = np.delete(pool, first, axis=0)
            lower = steering.duration_lower_bound(start, goals)
            exact = steering.durations(start, goals)
            assert np.all(np.isfinite(exact))
            assert np.all(lower <= exact), float(np.max(lower - exact))
            ratios.append(float(np.median(lower / exact)))
    # and it is tight: the median ratio is 0.97 (moving states) and 0.99 (rest states)
    assert min(ratios) > 0.9, ratios
    # a FlatState start and a list of FlatStates work too
    as_states = [FlatState(g) for g in states[1:4]]
    assert_close(steering.duration_lower_bound(FlatState(states[0]), as_states),
                 steering.duration_lower_bound(states[0], states[1:4]))  # fmt: skip


def test_double_integrator_time_matches_closed_form_and_high_jerk_ruckig():
    # rest to rest closed form: 2 sqrt(d/a) without cruise, else d/v + v/a
    v, a = 2.0, 1.0
    distance = np.array([0.5, 4.0, -10.0])
    expected = np.array([2 * math.sqrt(0.5), 4.0, 10.0 / 2.0 + 2.0])
    assert_close(double_integrator_min_time(distance, 0.0, 0.0, v, a), expected, rtol=1e-12)
    # moving start and goal: ruckig with a huge jerk approaches the double integrator from above
    rng = np.random.default_rng(15)
    stiff = SteeringBounds(v_max=[2, 2, 2, 2], a_max=[1, 1, 1, 1], j_max=[1e5] * 4)
    steering = RuckigSteering(stiff, snap_to_samples=False)
    for _ in range(200):
        start = np.zeros(12)
        goal = np.zeros(12)
        start[0], goal[0] = rng.uniform(-3, 3, 2)
        start[4], goal[4] = rng.uniform(-2, 2, 2)
        t_di = double_integrator_min_time(goal[0] - start[0], start[4], goal[4], 2.0, 1.0)
        t_ruckig = steering.duration(start, goal)
        assert t_di <= t_ruckig + 1e-9
        assert t_ruckig - t_di < 2e-3, (start[[0, 4]], goal[[0, 4]], t_di, t_ruckig)


def test_steer_many_and_durations_agree_with_single_calls():
    steering = RuckigSteering(BOUNDS)
    states = _random_pairs(6, seed=16)
    pairs = list(zip(states[:-1], states[1:], strict=True))
    many = steering.steer_many(pairs)
    for (start, goal), traj in zip(pairs, many, strict=True):
        assert_close(traj.reference_samples(), steering.steer(start, goal).reference_samples())
    assert_close(steering.durations(states[0], states[1:]),
                 [steering.duration(states[0], g) for g in states[1:]])  # fmt: skip


# ---- sampler ------------------------------------------------------------------------------
def test_sampler_draws_inside_the_workspace_and_jerk_feasible():
    sampler = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=5)
    states = sampler.sample_many(20_000)
    assert np.all(states[:, 0:3] >= WORKSPACE_MIN) and np.all(states[:, 0:3] <= WORKSPACE_MAX)
    assert np.all(np.abs(states[:, 3]) <= math.pi)
    assert np.all(np.abs(states[:, 4:8]) <= BOUNDS.v_max)
    assert np.all(np.abs(states[:, 8:12]) <= BOUNDS.a_max)
    assert np.all(
        np.abs(states[:, 8:12])
        <= np.sqrt(2 * BOUNDS.j_max * (BOUNDS.v_max - np.abs(states[:, 4:8])))
    )
    # and snap-feasible: with the default bounds every acceleration change is a jerk
    # triangle, so the stop gain is |a|^1.5 / sqrt(s_max) (closed form, independent of the code)
    gain = np.abs(states[:, 8:12]) ** 1.5 / np.sqrt(BOUNDS.s_max)
    assert np.all(np.abs(states[:, 4:8]) + gain <= BOUNDS.v_max * (1 + 1e-12))
    # uniform over the feasible set {|v| <= v_max - |a|^1.5 / sqrt(s)}: spread from a dense grid
    for dof in range(4):
        a_grid = np.linspace(-BOUNDS.a_max[dof], BOUNDS.a_max[dof], 2001)
        half_width = BOUNDS.v_max[dof] - np.abs(a_grid) ** 1.5 / np.sqrt(BOUNDS.s_max[dof])
        v_var = np.sum(2 * half_width**3 / 3) / np.sum(2 * half_width)  # E[v^2] per slice
        a_var = np.sum(a_grid**2 * 2 * half_width) / np.sum(2 * half_width)
        assert_close(states[:, 4 + dof].std(), math.sqrt(v_var), rtol=0.03, what="v spread")
        assert_close(states[:, 8 + dof].std(), math.sqrt(a_var), rtol=0.03, what="a spread")
    assert_close(states[:, 0:3].mean(axis=0), (WORKSPACE_MIN + WORKSPACE_MAX) / 2, atol=0.05)
    # seeded: the same seed gives the same draws; a single draw is a FlatState
    again = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=5).sample_many(20_000)
    assert np.array_equal(states, again)
    assert isinstance(sampler.sample(), FlatState)
    rest = sampler.sample_many(50, rest=True)
    assert not np.any(rest[:, 4:]) and StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, seed=1,
                                                    rest=True).sample().is_rest  # fmt: skip


def test_sampler_rejects_infeasible_accelerations_near_the_velocity_limit():
    # tight bounds make the jerk-feasibility cut large: rejection must remove it entirely
    tight = SteeringBounds(v_max=[1, 1, 1, 1], a_max=[2, 2, 2, 2], j_max=[1, 1, 1, 1])
    states = StateSampler([0, 0, 0], [1, 1, 1], tight, seed=6).sample_many(5000)
    assert np.all(jerk_feasible(states[:, 4:8], states[:, 8:12], tight.v_max, tight.j_max))
    assert np.abs(states[:, 8:12]).max() > 1.3  # the box is still explored (sqrt(2) is the cap)
    steering = RuckigSteering(tight)
    assert all(steering.steer(states[i], states[i + 1]) is not None for i in range(300))


def test_sampler_input_errors_name_the_field():
    with pytest.raises(
        ValueError, match=r"workspace_min\[y\] = 2.0 must be below workspace_max\[y\]"
    ):
        StateSampler([0, 2, 0], [1, 1, 1])
    with pytest.raises(ValueError, match="workspace_max must be 3 finite numbers"):
        StateSampler([0, 0, 0], [1, 1])
    with pytest.raises(ValueError, match="n must be a non-negative integer"):
        StateSampler([0, 0, 0], [1, 1, 1]).sample_many(-1)


def test_phase_table_with_ruckig_brake_phases_matches_at_time():
    """Starts beyond the bounds make ruckig prepend brake phases; steer refuses them, but the
    phase table reader must still reproduce ruckig's trajectory (brake phases included)."""
    steering = RuckigSteering(BOUNDS)
    start = FlatState.from_components(
        [0, 0, 1], velocity=[4.99, -4.0, 0], acceleration=[1.4, -1.5, 0]
    )
    start = start.vector
    goal = FlatState.from_position([2, 1, 1]).vector
    inp = steering._input
    inp.current_position, inp.current_velocity, inp.current_acceleration = (
        start[0:4], start[4:8], start[8:12]
    )  # fmt: skip
    inp.target_position, inp.target_velocity, inp.target_acceleration = (
        goal[0:4], goal[4:8], goal[8:12]
    )  # fmt: skip
    assert steering._ruckig.calculate(inp, steering._trajectory) == ruckig.Result.Working
    assert steering._trajectory.profiles[0][0].brake.duration > 0
    spline = steering._read_profiles(start, goal)
    grid = np.linspace(0.0, spline.duration_s, 777)
    position, velocity, acceleration, _, _ = spline.evaluate(grid)
    reference = np.array([np.array(steering._trajectory.at_time(t)[:3]) for t in grid])
    assert_close(position, reference[:, 0], atol=1e-9, what="position with brake")
    assert_close(velocity, reference[:, 1], atol=1e-9, what="velocity with brake")
    assert_close(acceleration, reference[:, 2], atol=1e-9, what="acceleration with brake")
    assert not spline.within_bounds(BOUNDS)  # braking from there overshoots v_max
    assert steering.steer(start, goal) is None


def test_snapped_motions_lie_on_the_sample_grid_within_bounds():
    """Default steering rounds each duration up to whole samples: uniform 0.05 s intervals,
    exact end state, bounds kept, and at most one sample time longer than the optimum."""
    snapped = RuckigSteering(BOUNDS)
    exact = RuckigSteering(BOUNDS, snap_to_samples=False)
    sampler = StateSampler(np.array([-3.0, -2.0, 0.0]), np.array([3.0, 2.0, 2.5]), BOUNDS, seed=7)
    draws = sampler.sample_many(201)
    checked = 0
    for start, goal in zip(draws[:-1], draws[1:], strict=True):
        optimum = exact.duration(start, goal)
        traj = snapped.steer(start, goal)
        if not np.isfinite(optimum):
            continue
        assert traj is not None
        duration = traj.duration_s
        assert abs(duration / 0.05 - round(duration / 0.05)) < 1e-6
        assert optimum - 1e-9 <= duration <= optimum + 0.05 + 1e-9
        np.testing.assert_allclose(traj.intervals_s(), 0.05, atol=1e-9)
        end = np.concatenate(
            [
                traj.position[-1],
                [traj.yaw[-1]],
                traj.velocity[-1],
                [traj.yaw_rate[-1]],
                traj.acceleration[-1],
                [traj.yaw_acceleration[-1]],
            ]
        )
        goal_vec = np.asarray(goal, dtype=float).copy()
        goal_vec[3] = start[3] + np.mod(goal_vec[3] - start[3] + np.pi, 2 * np.pi) - np.pi
        np.testing.assert_allclose(end, goal_vec, atol=1e-9)
        spline = snapped.solve(start, goal)
        assert spline.within_bounds(BOUNDS, rtol=1e-6)
        checked += 1
    assert checked >= 150
