"""Snap-bounded Kinospline steering: bounds checked densely, exact ends, synchronisation,
durations against ruckig (a lower bound) and against an independent LP optimum."""

import math

import numpy as np
import pytest
from helpers import assert_close
from scipy.optimize import linprog

from sensiplan.steering import (
    FlatState,
    KinosplineSteering,
    RuckigSteering,
    StateSampler,
    SteeringBounds,
    make_steering,
    shortest_turn_goal_yaw,
    snap_profile,
)

WORKSPACE_MIN = np.array([-3.0, -1.75, 0.0])
WORKSPACE_MAX = np.array([3.0, 1.75, 2.5])
BOUNDS = SteeringBounds.default()
#: Slack on the bounds in the dense checks (relative, plus absolute rounding).
SLACK = 1e-9


def _within(values: np.ndarray, limit: np.ndarray) -> bool:
    return bool(np.all(np.abs(values) <= limit * (1 + SLACK) + 1e-12))


def test_bounds_carry_snap_and_validate_it():
    assert_close(BOUNDS.s_max, [30.0, 30.0, 30.0, 16.0], what="authors' snap bounds")
    plain = SteeringBounds([1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 1])
    assert_close(plain.s_max, BOUNDS.s_max, what="default s_max")
    with pytest.raises(ValueError, match=r"s_max\[y\] must be positive.*-1"):
        SteeringBounds([1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 1], [1, -1, 1, 1])
    with pytest.raises(ValueError, match=r"s_max must have shape \(4,\)"):
        SteeringBounds([1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 1], [1, 1])
    assert plain != SteeringBounds([1, 1, 1, 1], [1, 1, 1, 1], [1, 1, 1, 1], [2, 2, 2, 2])
    assert BOUNDS.to_dict()["s_max"] == [30.0, 30.0, 30.0, 16.0]


@pytest.mark.parametrize(
    "pairs", [2_000, pytest.param(10_000, marks=pytest.mark.slow)], ids=["2k", "10k"]
)
def test_pairs_bounded_densely_exact_ends_and_synchronised(pairs: int):
    """2,000 pairs in `make test`; the 10,000 of the steering issue with `make test-all`."""
    steering = KinosplineSteering(BOUNDS)
    states = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=2026).sample_many(pairs + 1)
    limits = (BOUNDS.v_max, BOUNDS.a_max, BOUNDS.j_max, BOUNDS.s_max)
    worst_end = 0.0
    for i in range(pairs):
        start, goal = states[i], states[i + 1]
        spline = steering.solve(start, goal)
        assert spline is not None, (i, steering.explain(start, goal))
        # the four DOFs end together, exactly at a whole number of samples
        assert_close(spline.phase_duration_s.sum(axis=1), spline.duration_s, atol=1e-9)
        assert abs(spline.duration_s / 0.05 - round(spline.duration_s / 0.05)) < 1e-9
        # dense check (1 ms) of the polynomial pieces themselves (no goal overwrite)
        grid = np.arange(0.0, spline.duration_s + 1e-12, 1e-3)
        position, velocity, acceleration, jerk, snap = spline.evaluate(grid)
        for values, limit in zip((velocity, acceleration, jerk, snap), limits, strict=True):
            assert _within(values, limit), i
        # end state of the pieces (before the goal is written) equals the goal
        end = spline.evaluate([spline.duration_s])
        expected = goal.copy()
        expected[3] = shortest_turn_goal_yaw(start[3], goal[3])
        error = max(
            np.abs(end[0][0] - expected[0:4]).max(),
            np.abs(end[1][0] - expected[4:8]).max(),
            np.abs(end[2][0] - expected[8:12]).max(),
        )
        worst_end = max(worst_end, error)
        # jerk is continuous: between two 1 ms samples it moves by at most s_max * 1 ms
        assert np.all(np.abs(np.diff(jerk[:-1], axis=0)) <= BOUNDS.s_max * 1e-3 * (1 + 1e-6))
        # jerk 0 at both ends: at t = 0, and the pieces' jerk just before the end is within
        # one 1 ms snap step of 0 (the motion ends with zero jerk)
        assert np.all(np.abs(jerk[0]) < 1e-12)
        assert np.all(np.abs(jerk[-1]) <= BOUNDS.s_max * 1e-3 * (1 + 1e-6) + 1e-9)
    assert worst_end <= 1e-9, worst_end
    print(f"\nworst end-state error over {pairs:,} pairs: {worst_end:.2e}")


def test_sampled_trajectory_carries_snap_and_a_continuous_jerk():
    steering = KinosplineSteering(BOUNDS)
    states = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=4).sample_many(21)
    for start, goal in zip(states[:-1], states[1:], strict=True):
        traj = steering.steer(start, goal)
        assert traj.t_s[0] == 0.0 and np.allclose(np.diff(traj.t_s), 0.05, atol=1e-12)
        assert np.all(np.abs(np.diff(traj.jerk, axis=0)) <= BOUNDS.s_max[:3] * 0.05 * (1 + 1e-9))
        assert _within(traj.snap, BOUNDS.s_max[:3]) and np.any(traj.snap != 0.0)
        assert_close(traj.position[-1], goal[0:3], atol=1e-12, what="goal written exactly")


def test_durations_never_below_ruckig_and_rest_to_rest_one_dof_closed_form():
    snap = KinosplineSteering(BOUNDS, snap_to_samples=False)
    jerk = RuckigSteering(BOUNDS, snap_to_samples=False)
    states = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=7).sample_many(2001)
    ratios = np.array(
        [snap.duration(states[i], states[i + 1]) / jerk.duration(states[i], states[i + 1])
         for i in range(2000)]
    )  # fmt: skip
    assert np.all(ratios >= 1.0 - 1e-9), ratios.min()
    print(f"\nsnap / jerk-limited duration: median {np.median(ratios):.3f}, max {ratios.max():.3f}")
    # Rest to rest, one DOF, short distances (no acceleration plateau, no cruise; the jerk bound
    # is never reached with the authors' bounds): each velocity block is two jerk triangles of
    # 2 sqrt(a_p / s), and accelerating plus braking covers v_peak * block duration, with
    # v_peak = a_p * block / 2. Solve that for a_p by bisection, independently of the code.
    s, a_max = BOUNDS.s_max[0], BOUNDS.a_max[0]
    for distance in (1e-3, 0.02, 0.3):
        def covered(a_p):
            block = 4.0 * math.sqrt(a_p / s)  # two transitions of 2 sqrt(a_p / s)
            return (a_p * block / 2.0) * block  # v_peak * block (symmetric accel + decel)
        low, high = 0.0, a_max
        for _ in range(200):
            mid = 0.5 * (low + high)
            low, high = (mid, high) if covered(mid) < distance else (low, mid)
        a_p = 0.5 * (low + high)
        assert covered(a_max) > distance  # indeed no plateau
        expected = 2.0 * 4.0 * math.sqrt(a_p / s)
        got = snap_profile.dof_min_time(0.0, 0.0, 0.0, distance, 0.0, 0.0, *[
            float(b[0]) for b in (BOUNDS.v_max, BOUNDS.a_max, BOUNDS.j_max, BOUNDS.s_max)])
        assert_close(got, expected, rtol=1e-9, what=f"rest-to-rest {distance} m")


def _lp_min_time(p0, v0, a0, p1, v1, a1, limits, upper, intervals=60):
    """Shortest T for which piecewise-constant snap on `intervals` equal steps reaches the goal
    with |v|, |a|, |j|, |s| within limits at every step (an LP per T, bisection on T)."""
    v_max, a_max, j_max, s_max = limits

    def feasible(total):
        h = total / intervals
        phi = np.array([[1, h, h**2 / 2, h**3 / 6], [0, 1, h, h**2 / 2], [0, 0, 1, h],
                        [0, 0, 0, 1]])  # fmt: skip
        gamma = np.array([h**4 / 24, h**3 / 6, h**2 / 2, h])
        x0 = np.array([p0, v0, a0, 0.0])
        # x_k = phi^k x0 + sum_i phi^(k-1-i) gamma s_i
        free = [x0]
        gains = [np.zeros((4, intervals))]
        for k in range(intervals):
            free.append(phi @ free[-1])
            g = phi @ gains[-1]
            g[:, k] += gamma
            gains.append(g)
        rows, rhs = [], []
        for k in range(1, intervals):
            for comp, limit in ((1, v_max), (2, a_max), (3, j_max)):
                rows += [gains[k][comp], -gains[k][comp]]
                rhs += [limit - free[k][comp], limit + free[k][comp]]
        a_eq = gains[-1]
        b_eq = np.array([p1, v1, a1, 0.0]) - free[-1]
        result = linprog(np.zeros(intervals), A_ub=np.array(rows), b_ub=np.array(rhs),
                         A_eq=a_eq, b_eq=b_eq, bounds=[(-s_max, s_max)] * intervals,
                         method="highs")  # fmt: skip
        return result.status == 0

    low, high = 0.0, upper * 1.5
    assert feasible(high)
    for _ in range(30):
        mid = 0.5 * (low + high)
        low, high = (low, mid) if feasible(mid) else (mid, high)
    return high


def test_one_dof_durations_within_a_stated_factor_of_an_lp_optimum():
    """Our per-DOF time (the Kinospline structure) against the LP optimum: never more than
    25 % above it, and no more than 0.5 % below (the LP discretises time)."""
    limits = tuple(float(b[0]) for b in (BOUNDS.v_max, BOUNDS.a_max, BOUNDS.j_max,
                                         BOUNDS.s_max))  # fmt: skip
    sampler = StateSampler([-1.5] * 3, [1.5] * 3, BOUNDS, seed=3)
    states = sampler.sample_many(13)
    factors = []
    for k in range(12):
        p0, v0, a0 = states[k, 0], states[k, 4] * 0.4, states[k, 8]
        p1, v1, a1 = states[k + 1, 0], states[k + 1, 4] * 0.4, states[k + 1, 8]
        if k % 3 == 0:  # some rest-to-rest pairs too
            v0 = a0 = v1 = a1 = 0.0
        ours = snap_profile.dof_min_time(p0, v0, a0, p1, v1, a1, *limits)
        optimum = _lp_min_time(p0, v0, a0, p1, v1, a1, limits, upper=ours)
        factors.append(ours / optimum)
    factors = np.array(factors)
    print(f"\nKinospline / LP optimum, one DOF: {np.round(np.sort(factors), 3)}")
    assert factors.min() >= 0.995 and factors.max() <= 1.25, factors


def test_infeasible_pairs_are_refused_with_a_reason():
    steering = KinosplineSteering(BOUNDS)
    rest = FlatState.from_position([0.0, 0.0, 1.0])
    # v near v_max and accelerating: bringing the acceleration to 0 overshoots v_max
    overshooting = FlatState.from_components([0, 0, 1], velocity=[4.9, 0, 0],
                                             acceleration=[1.4, 0, 0])  # fmt: skip
    assert steering.solve(overshooting, rest) is None
    assert steering.duration(overshooting, rest) == math.inf
    reason = steering.explain(overshooting, rest)
    assert reason == "the start cannot be braked within the bounds on x"
    assert steering.steer(rest, overshooting) is not None  # a valid goal: reached accelerating
    mirrored = FlatState.from_components([0, 0, 1], velocity=[-4.9, 0, 0],
                                         acceleration=[1.4, 0, 0])  # fmt: skip
    assert steering.steer(rest, mirrored) is None
    assert steering.explain(rest, mirrored) == "the goal cannot be reached within the bounds on x"
    too_hard = FlatState.from_components([0, 0, 1], acceleration=[0, 1.6, 0])
    assert steering.explain(too_hard, rest).endswith("on y")
    not_finite = rest.vector.copy()
    not_finite[6] = np.nan
    assert steering.steer(rest, not_finite) is None
    assert steering.duration(not_finite, rest) == math.inf
    assert steering.explain(rest, not_finite) == "a state is not finite"
    with pytest.raises(ValueError, match=r"goal must be a FlatState or a \(12,\) vector"):
        steering.steer(rest, np.zeros(5))


def test_duration_lower_bound_holds_and_make_steering_names_both_methods():
    steering = make_steering("kinospline", BOUNDS)
    assert isinstance(steering, KinosplineSteering)
    assert isinstance(make_steering("ruckig", BOUNDS), RuckigSteering)
    with pytest.raises(ValueError, match="steering must be one of kinospline, ruckig"):
        make_steering("bezier", BOUNDS)
    states = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, BOUNDS, seed=9).sample_many(400)
    lower = steering.duration_lower_bound(states[0], states[1:])
    exact = steering.durations(states[0], states[1:])
    assert np.all(lower <= exact) and np.median(lower / exact) > 0.7


def test_rest_states_and_zero_motion():
    steering = KinosplineSteering(BOUNDS)
    state = FlatState.from_position([0.5, 0.5, 1.0], yaw=0.2)
    traj = steering.steer(state, state)
    assert traj.num_samples == 1 and steering.duration(state, state) == 0.0
    # yaw takes the shortest turn, through +-pi
    start = FlatState.from_position([0, 0, 1], yaw=3.0)
    goal = FlatState.from_position([0, 0, 1], yaw=-3.0)
    traj = steering.steer(start, goal)
    assert_close(traj.yaw[-1], 3.0 + (2 * math.pi - 6.0), atol=1e-12)
    assert np.all(np.diff(traj.yaw) >= -1e-12)
