"""Kinospline steering: synchronised snap-bounded motions (paper ref. [25]) and the shared
phase table.

``KinosplineSteering.steer(start, goal)`` builds, per DOF x, y, z, yaw, a fourth-order profile
whose snap is piecewise +-s_max or 0 (``snap_profile``: velocity blocks, cruise, velocity
blocks), all four ending together after one duration, rounded up to whole samples by default.
The result is a :class:`Kinospline` phase table (constant snap per phase), sampled in one
compiled pass every ``sample_time_s`` from t = 0, plus the exact end state.

Yaw is an angle: the goal yaw is replaced by the yaw reached with the shortest turn from the
start yaw (``start_yaw + wrap(goal_yaw - start_yaw)``), so a trajectory may leave [-pi, pi].
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sensiplan.steering import snap_profile
from sensiplan.steering.bounds import (
    NUM_DOFS,
    SteeringBounds,
    stop_velocity_change,
    transition_duration,
)
from sensiplan.steering.state import FlatState, as_flat_vector, as_flat_vectors
from sensiplan.trajectory import SAMPLE_TIME_S, DesiredTrajectory

#: A final sample closer than this to the previous regular sample is dropped [s].
MIN_LAST_INTERVAL_S = 1e-9
#: Relative and absolute slack on the bounds when checking states and profiles.
BOUND_RTOL = 1e-9
BOUND_ATOL = 1e-12
#: Largest end-state error of a solved profile before the exact goal is written [m, m/s, ...].
END_STATE_TOLERANCE = 1e-9
_YAW = 3


def wrap_angle(angle: ArrayLike) -> np.ndarray:
    """Angle(s) wrapped to [-pi, pi) [rad]."""
    return np.mod(np.asarray(angle, dtype=float) + math.pi, 2.0 * math.pi) - math.pi


def shortest_turn_goal_yaw(start_yaw: float, goal_yaw: float) -> float:
    """The goal yaw unwrapped next to the start yaw: start + wrap(goal - start) [rad]."""
    return float(start_yaw + wrap_angle(goal_yaw - start_yaw))


def goal_with_shortest_yaw(start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """A copy of goal (12,) whose yaw is unwrapped next to the start's (shortest turn)."""
    goal = np.array(goal, dtype=float)
    goal[_YAW] = shortest_turn_goal_yaw(start[_YAW], goal[_YAW])
    return goal


@dataclass(frozen=True)
class Kinospline:
    """A synchronised piecewise-constant-snap motion of the four DOFs x, y, z, yaw.

    start, goal (12,) flat-state vectors (goal yaw unwrapped to the shortest turn);
    duration_s [s]; phase tables of shape (4, P) per DOF: phase_start_s [s] (non-decreasing),
    phase_duration_s [s], and the position, velocity, acceleration, jerk at the start of each
    phase and its (constant) snap (units m.. or rad.., per DOF). snap_bounded: False for
    jerk-limited motions (ruckig), whose jerk steps between phases (snap 0 within them).
    """

    start: np.ndarray
    goal: np.ndarray
    duration_s: float
    phase_start_s: np.ndarray
    phase_duration_s: np.ndarray
    phase_position: np.ndarray
    phase_velocity: np.ndarray
    phase_acceleration: np.ndarray
    phase_jerk: np.ndarray
    phase_snap: np.ndarray
    snap_bounded: bool = True

    def evaluate(
        self, times_s: ArrayLike
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration, jerk, snap at times (T,), each (T, 4).

        Jerk and snap are right-continuous (the phase that starts at or before t); at and
        beyond the end the motion continues with zero jerk and snap.
        """
        times = np.asarray(times_s, dtype=float).reshape(-1)
        order = np.argsort(times, kind="stable")
        values = snap_profile.evaluate_phases(
            np.ascontiguousarray(times[order]),
            self.phase_start_s,
            self.phase_duration_s,
            self.phase_position,
            self.phase_velocity,
            self.phase_acceleration,
            self.phase_jerk,
            self.phase_snap,
            float(self.duration_s),
        )
        out = np.empty_like(values)
        out[:, order] = values
        return out[0], out[1], out[2], out[3], out[4]

    def sample_times(self, sample_time_s: float = SAMPLE_TIME_S) -> np.ndarray:
        """0, dt, 2 dt, ... below the duration, then the duration itself (T,) [s].

        A regular sample within MIN_LAST_INTERVAL_S of the end is replaced by the end.
        """
        count = int(math.floor(self.duration_s / sample_time_s)) + 1
        regular = np.arange(count) * sample_time_s
        keep = regular < self.duration_s - MIN_LAST_INTERVAL_S
        keep[0] = True
        regular = regular[keep]
        if self.duration_s - regular[-1] <= MIN_LAST_INTERVAL_S:
            return regular  # a motion shorter than MIN_LAST_INTERVAL_S: the single sample t = 0
        return np.append(regular, self.duration_s)

    def sample(self, sample_time_s: float = SAMPLE_TIME_S) -> DesiredTrajectory:
        """The desired trajectory at ``sample_times``; the last sample is the goal exactly
        (jerk and snap 0 there)."""
        times = self.sample_times(sample_time_s)
        position, velocity, acceleration, jerk, snap = self.evaluate(times)
        position[-1] = self.goal[0:4]
        velocity[-1] = self.goal[4:8]
        acceleration[-1] = self.goal[8:12]
        return DesiredTrajectory(
            t_s=times,
            position=position[:, 0:3],
            velocity=velocity[:, 0:3],
            acceleration=acceleration[:, 0:3],
            jerk=jerk[:, 0:3],
            yaw=position[:, _YAW],
            yaw_rate=velocity[:, _YAW],
            yaw_acceleration=acceleration[:, _YAW],
            snap=snap[:, 0:3],
        )

    def peak_magnitudes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact per-DOF maxima over the motion of |v|, |a|, |j|, |s|, each (4,).

        Velocity extrema are taken at phase boundaries and where the acceleration crosses zero
        inside a phase, acceleration extrema at boundaries and where the jerk does.
        """
        peaks = snap_profile.peak_magnitudes(
            self.phase_duration_s,
            self.phase_velocity,
            self.phase_acceleration,
            self.phase_jerk,
            self.phase_snap,
        )
        v_peak = np.maximum(peaks[0], np.abs(self.goal[4:8]))
        a_peak = np.maximum(peaks[1], np.abs(self.goal[8:12]))
        return v_peak, a_peak, peaks[2], peaks[3]

    def within_bounds(self, bounds: SteeringBounds, rtol: float = BOUND_RTOL) -> bool:
        """Whether |v|, |a|, |j| (and |s| for a snap-bounded motion) stay within the bounds
        (times 1 + rtol) over the whole motion."""
        v_peak, a_peak, j_peak, s_peak = self.peak_magnitudes()
        slack = 1.0 + rtol
        ok = (
            np.all(v_peak <= bounds.v_max * slack + BOUND_ATOL)
            and np.all(a_peak <= bounds.a_max * slack + BOUND_ATOL)
            and np.all(j_peak <= bounds.j_max * slack + BOUND_ATOL)
        )
        if self.snap_bounded:
            ok = ok and np.all(s_peak <= bounds.s_max * slack + BOUND_ATOL)
        return bool(ok)


def states_steerable(
    states: np.ndarray, bounds: SteeringBounds, as_goal: bool, rtol: float = BOUND_RTOL
) -> np.ndarray:
    """Per row of (N, 12) states: can a snap-bounded motion start (as_goal False) or end there?

    |v| <= v_max, |a| <= a_max and the velocity reached when the acceleration is brought to
    zero as fast as the jerk and snap bounds allow, v + dv_stop(a) (start) or v - dv_stop(a)
    (goal), within +-v_max; all per DOF with slack rtol. Returns bool (N,).
    """
    states = np.asarray(states, dtype=float)
    velocity = states[:, 4:8]
    acceleration = states[:, 8:12]
    v_lim = bounds.v_max * (1.0 + rtol) + BOUND_ATOL
    a_lim = bounds.a_max * (1.0 + rtol) + BOUND_ATOL
    sign = -1.0 if as_goal else 1.0
    braked = velocity + sign * stop_velocity_change(acceleration, bounds.j_max, bounds.s_max)
    ok = (np.abs(velocity) <= v_lim) & (np.abs(acceleration) <= a_lim) & (np.abs(braked) <= v_lim)
    return np.all(ok & np.all(np.isfinite(states), axis=1, keepdims=True), axis=1)


class SteeringMethod(abc.ABC):
    """A steering function between flat states: ``solve`` gives the synchronised motion.

    bounds: per-DOF bounds (default ``SteeringBounds.default()``); sample_time_s [s]: spacing
    of the desired-trajectory samples; snap_to_samples: round each duration up to a whole
    number of samples, so that every motion, and every chain of motions along a tree path,
    lies on one uniform grid (CSV files, the GRU and the tubes assume a constant sample time).
    """

    #: Whether the motions bound snap (and so have continuous jerk).
    snap_bounded: bool = True

    def __init__(
        self,
        bounds: SteeringBounds | None = None,
        sample_time_s: float = SAMPLE_TIME_S,
        snap_to_samples: bool = True,
    ):
        name = type(self).__name__
        if bounds is None:
            bounds = SteeringBounds.default()
        if not isinstance(bounds, SteeringBounds):
            raise TypeError(f"{name} bounds must be a SteeringBounds, got {type(bounds).__name__}")
        sample_time_s = float(sample_time_s)
        if not math.isfinite(sample_time_s) or sample_time_s <= 0.0:
            raise ValueError(
                f"{name} sample_time_s must be positive and finite, got {sample_time_s!r}"
            )
        self.bounds = bounds
        self.sample_time_s = sample_time_s
        self.snap_to_samples = bool(snap_to_samples)

    @abc.abstractmethod
    def solve(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> Kinospline | None:
        """The synchronised motion from start to goal, or None when infeasible (never raises
        for a well-shaped pair)."""

    @abc.abstractmethod
    def duration(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> float:
        """Synchronised duration of ``solve(start, goal)`` [s]; inf when infeasible. This is
        the steering distance for nearest-neighbour search."""

    @abc.abstractmethod
    def explain(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> str:
        """Why ``solve`` refuses the pair, one phrase ("ok" when it does not)."""

    def cut_points(self, trajectory: DesiredTrajectory, as_goal: bool = False) -> np.ndarray:
        """(T,) bool: samples of a trajectory made by this steering where it may be cut so that
        a new motion starts there (as_goal=False) or ends there (as_goal=True) seamlessly.

        Every sample for jerk-limited steering (jerk steps anyway). For snap-bounded steering,
        whose motions start and end with jerk 0: samples where the x, y, z jerk is 0 and the
        state can start (end) a motion within the bounds from (to) jerk 0 (``states_steerable``,
        which also covers yaw, whose jerk the samples do not carry).
        """
        if not self.snap_bounded:
            return np.ones(trajectory.num_samples, dtype=bool)
        calm = np.abs(trajectory.jerk).max(axis=1) <= 1e-12
        return calm & states_steerable(trajectory.flat_states(), self.bounds, as_goal=as_goal)

    def steer(
        self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike
    ) -> DesiredTrajectory | None:
        """Desired trajectory from start to goal sampled every sample_time_s plus the exact end
        state (goal yaw unwrapped to the shortest turn), or None when infeasible."""
        spline = self.solve(start, goal)
        if spline is None:
            return None
        return spline.sample(self.sample_time_s)

    def steer_many(
        self, pairs: list[tuple[FlatState | ArrayLike, FlatState | ArrayLike]]
    ) -> list[DesiredTrajectory | None]:
        """``steer`` for each (start, goal) pair."""
        return [self.steer(start, goal) for start, goal in pairs]

    def durations(self, start: FlatState | ArrayLike, goals: ArrayLike) -> np.ndarray:
        """``duration`` from one start to each of goals (N, 12) [s], (N,)."""
        goal_vectors = as_flat_vectors(goals, "goals")
        return np.array([self.duration(start, goal) for goal in goal_vectors])

    def duration_lower_bound(self, start: FlatState | ArrayLike, goals: ArrayLike) -> np.ndarray:
        """A provable lower bound on ``duration(start, goal)`` for each of goals (N, 12) [s], (N,).

        Per DOF it is the larger of the time to change the acceleration (jerk- and, for
        snap-bounded steering, snap-limited) and the exact minimum time of the double
        integrator (|v| <= v_max, |a| <= a_max, jerk unbounded), which relaxes the problem;
        the synchronised duration is at least the largest over DOFs. Vectorised numpy.
        """
        start_vector = as_flat_vector(start, "start")
        goal_vectors = as_flat_vectors(goals, "goals")
        return flat_state_duration_lower_bound(
            start_vector, goal_vectors, self.bounds, snap_bounded=self.snap_bounded
        )


class KinosplineSteering(SteeringMethod):
    """Snap-bounded Kinospline steering (paper ref. [25]), synchronised over x, y, z, yaw.

    Each DOF runs the Kinospline structure of ``snap_profile`` (velocity block, cruise,
    velocity block, snap in {+s_max, 0, -s_max}, jerk 0 at both ends); the slowest DOF sets the
    duration (rounded up to whole samples by default) and the others lower their cruise speed
    to end with it exactly. Compiled with numba (``cache=True``: the first call in a fresh
    install compiles for a few seconds, later processes load the cache). Stateless and
    thread-safe.
    """

    snap_bounded = True

    def __init__(
        self,
        bounds: SteeringBounds | None = None,
        sample_time_s: float = SAMPLE_TIME_S,
        snap_to_samples: bool = True,
    ):
        super().__init__(bounds, sample_time_s, snap_to_samples)
        self._limits = tuple(
            np.ascontiguousarray(array, dtype=float)
            for array in (self.bounds.v_max, self.bounds.a_max, self.bounds.j_max,
                          self.bounds.s_max)
        )  # fmt: skip

    def _run(self, start: np.ndarray, goal: np.ndarray):
        v_max, a_max, j_max, s_max = self._limits
        return snap_profile.solve_synchronised(
            start, goal, v_max, a_max, j_max, s_max, self.sample_time_s, self.snap_to_samples
        )

    def _vectors(self, start, goal) -> tuple[np.ndarray, np.ndarray]:
        """(start, goal) vectors: the goal yaw unwrapped to the shortest turn, and values within
        a bound's rounding slack clipped onto it (``snap_profile.prepare_pair``)."""
        v_max, a_max, _, _ = self._limits
        return snap_profile.prepare_pair(
            np.asarray(as_flat_vector(start, "start"), dtype=float),
            np.asarray(as_flat_vector(goal, "goal"), dtype=float),
            v_max, a_max, BOUND_RTOL, BOUND_ATOL,
        )  # fmt: skip

    def solve(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> Kinospline | None:
        """The synchronised motion from start to goal, or None when a state lies outside the
        bounds or is not finite (``explain`` says which); never raises for a well-shaped pair."""
        start_vector, goal_vector = self._vectors(start, goal)
        status, _, duration, _, durations, snaps = self._run(start_vector, goal_vector)
        if status != snap_profile.STATUS_OK:
            return None
        t0, position, velocity, acceleration, jerk, end = snap_profile.phase_table(
            start_vector, durations, snaps
        )
        target = (goal_vector[0:4], goal_vector[4:8], goal_vector[8:12], np.zeros(NUM_DOFS))
        scale = np.maximum(1.0, np.abs(goal_vector[0:4] - start_vector[0:4]))
        errors = [np.abs(end[0] - target[0]) / scale] + [
            np.abs(end[k] - target[k]) for k in range(1, 4)
        ]
        if max(float(np.max(error)) for error in errors) > END_STATE_TOLERANCE:
            return None
        spline = Kinospline(
            start=start_vector,
            goal=goal_vector,
            duration_s=float(duration),
            phase_start_s=t0,
            phase_duration_s=durations,
            phase_position=position,
            phase_velocity=velocity,
            phase_acceleration=acceleration,
            phase_jerk=jerk,
            phase_snap=snaps,
            snap_bounded=True,
        )
        if not spline.within_bounds(self.bounds):
            return None
        return spline

    def duration(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> float:
        """Synchronised duration from start to goal [s] (the one ``solve`` gives); inf when
        infeasible. This is the steering distance for nearest-neighbour search."""
        start_vector, goal_vector = self._vectors(start, goal)
        status, _, duration, _, _, _ = self._run(start_vector, goal_vector)
        return float(duration) if status == snap_profile.STATUS_OK else math.inf

    def explain(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> str:
        """Why ``solve`` refuses the pair, naming the DOF ("ok" when it does not)."""
        start_vector, goal_vector = self._vectors(start, goal)
        status, dof, _, _, _, _ = self._run(start_vector, goal_vector)
        message = snap_profile.STATUS_MESSAGES[int(status)]
        if dof >= 0:
            message += f" on {('x', 'y', 'z', 'yaw')[dof]}"
        if status == snap_profile.STATUS_OK and self.solve(start_vector, goal_vector) is None:
            return "the profile missed the goal or a bound (numerical)"
        return message


def double_integrator_min_time(
    distance: np.ndarray,
    v_start: np.ndarray,
    v_goal: np.ndarray,
    v_max: ArrayLike,
    a_max: ArrayLike,
) -> np.ndarray:
    """Exact minimum time [s] of x'' = u, |u| <= a_max, |v| <= v_max from (0, v_start) to
    (distance, v_goal), elementwise (broadcasting). Velocities are clipped to +-v_max.

    The optimum is bang-bang with one switch and possibly a cruise at +-v_max; the minimum over
    both switch orders (+a then -a, and its mirror) and both roots of the peak velocity is
    taken over the candidates that are consistent.
    """
    v_max = np.asarray(v_max, dtype=float)
    a_max = np.asarray(a_max, dtype=float)
    v0 = np.clip(v_start, -v_max, v_max)
    v1 = np.clip(v_goal, -v_max, v_max)

    def accelerate_then_brake(d, va, vb):
        # peak velocity vp of "+a until vp, then -a until vb": vp^2 = a d + (va^2 + vb^2) / 2
        squared = a_max * d + 0.5 * (va**2 + vb**2)
        root = np.sqrt(np.maximum(squared, 0.0))
        exists = squared >= 0.0
        best = np.full(np.broadcast(d, va, vb).shape, np.inf)
        for peak in (root, -root):
            valid = exists & (peak >= np.maximum(va, vb) - 1e-12 * v_max)
            time_free = (2.0 * peak - va - vb) / a_max
            cruise_distance = d - (2.0 * v_max**2 - va**2 - vb**2) / (2.0 * a_max)
            time_cruise = (2.0 * v_max - va - vb) / a_max + cruise_distance / v_max
            time = np.where(peak > v_max, time_cruise, time_free)
            best = np.where(valid, np.minimum(best, time), best)
        return best

    up = accelerate_then_brake(distance, v0, v1)
    down = accelerate_then_brake(-distance, -v0, -v1)
    best = np.minimum(up, down)
    return np.where(np.isfinite(best), np.maximum(best, 0.0), 0.0)


def flat_state_duration_lower_bound(
    start: np.ndarray, goals: np.ndarray, bounds: SteeringBounds, snap_bounded: bool = True
) -> np.ndarray:
    """Lower bound on the synchronised steering duration from start (12,) to goals (N, 12) [s].

    See ``SteeringMethod.duration_lower_bound``. Yaw distance is the shortest turn.
    """
    distance = goals[:, 0:4] - start[None, 0:4]
    distance[:, _YAW] = wrap_angle(distance[:, _YAW])
    t_double_integrator = double_integrator_min_time(
        distance, start[None, 4:8], goals[:, 4:8], bounds.v_max, bounds.a_max
    )
    change = np.abs(goals[:, 8:12] - start[None, 8:12])
    if snap_bounded:
        t_acceleration = transition_duration(change, bounds.j_max, bounds.s_max)
    else:
        t_acceleration = change / bounds.j_max
    per_dof = np.maximum(t_double_integrator, t_acceleration)
    return per_dof.max(axis=1) * (1.0 - 1e-9)
