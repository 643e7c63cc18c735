"""Kinospline steering: per-DOF time-optimal, jerk-limited motions from ruckig, synchronised.

``KinosplineSteering.steer(start, goal)`` asks ruckig (offline: ``Ruckig(4)`` without a control
cycle) for the time-optimal motion of each of x, y, z, yaw under symmetric velocity,
acceleration and jerk bounds, with all four DOFs stretched to one common duration
(``Synchronization.Time``). The result is piecewise constant jerk; it is read back from
ruckig's profiles into a phase table (:class:`Kinospline`) and sampled in one vectorised numpy
pass every ``sample_time_s`` from t = 0, plus the exact end state.

Yaw is an angle: the goal yaw is replaced by the yaw reached with the shortest turn from the
start yaw (``start_yaw + wrap(goal_yaw - start_yaw)``), so a trajectory may leave [-pi, pi].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ruckig
from numpy.typing import ArrayLike

from sensiplan.steering.bounds import NUM_DOFS, SteeringBounds
from sensiplan.steering.state import FlatState, as_flat_vector, as_flat_vectors
from sensiplan.trajectory import SAMPLE_TIME_S, DesiredTrajectory

#: A final sample closer than this to the previous regular sample is dropped [s].
MIN_LAST_INTERVAL_S = 1e-9
#: Relative and absolute slack on the bounds when checking states and profiles.
BOUND_RTOL = 1e-9
BOUND_ATOL = 1e-12
_YAW = 3
#: What ruckig raises on invalid input (a RuntimeError subclass in its Python binding).
RuckigErrorType = getattr(ruckig, "RuckigError", RuntimeError)


def wrap_angle(angle: ArrayLike) -> np.ndarray:
    """Angle(s) wrapped to [-pi, pi) [rad]."""
    return np.mod(np.asarray(angle, dtype=float) + math.pi, 2.0 * math.pi) - math.pi


def shortest_turn_goal_yaw(start_yaw: float, goal_yaw: float) -> float:
    """The goal yaw unwrapped next to the start yaw: start + wrap(goal - start) [rad]."""
    return float(start_yaw + wrap_angle(goal_yaw - start_yaw))


def _integrate(dt, position, velocity, acceleration, jerk):
    """Constant-jerk motion over dt from the given phase-start values (ruckig's formula)."""
    return (
        position + dt * (velocity + dt * (acceleration / 2.0 + dt * jerk / 6.0)),
        velocity + dt * (acceleration + dt * jerk / 2.0),
        acceleration + dt * jerk,
    )


@dataclass(frozen=True)
class Kinospline:
    """A synchronised piecewise-constant-jerk motion of the four DOFs x, y, z, yaw.

    start, goal (12,) flat-state vectors (goal yaw unwrapped to the shortest turn);
    duration_s [s]; phase tables of shape (4, P) per DOF: phase_start_s [s] (non-decreasing),
    phase_duration_s [s], and the position, velocity, acceleration and (constant) jerk at the
    start of each phase (units m.. or rad.., per DOF).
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

    def evaluate(self, times_s: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity, acceleration, jerk at times (T,) in [0, duration_s], each (T, 4).

        Jerk is right-continuous (the jerk of the phase that starts at or before t), like
        ruckig's ``at_time``; at and beyond the end the motion continues with zero jerk.
        """
        times = np.asarray(times_s, dtype=float).reshape(-1)
        n_phases = self.phase_start_s.shape[1]
        # One searchsorted over all DOFs: DOF d's phase starts are shifted by d * offset, with
        # offset larger than the whole motion, so the flattened keys stay sorted.
        offset = 2.0 * (self.duration_s + 1.0) + float(np.max(np.abs(times), initial=0.0))
        shifts = offset * np.arange(NUM_DOFS)
        keys = (self.phase_start_s + shifts[:, None]).ravel()
        flat = np.searchsorted(keys, times[:, None] + shifts[None, :], side="right") - 1
        # last phase starting at or before t (zero-length phases are skipped); clip to the DOF
        lowest = np.arange(NUM_DOFS) * n_phases
        flat = np.clip(flat, lowest, lowest + n_phases - 1)
        table = np.stack(
            (
                self.phase_start_s,
                self.phase_position,
                self.phase_velocity,
                self.phase_acceleration,
                self.phase_jerk,
            )
        ).reshape(5, -1)[:, flat]  # one gather: (5, T, 4)
        dt = times[:, None] - table[0]
        jerk = table[4]
        position, velocity, acceleration = _integrate(dt, table[1], table[2], table[3], jerk)
        jerk[times >= self.duration_s] = 0.0
        return position, velocity, acceleration, jerk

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
        """The desired trajectory at ``sample_times``; the last sample is the goal exactly."""
        times = self.sample_times(sample_time_s)
        position, velocity, acceleration, jerk = self.evaluate(times)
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
        )

    def peak_magnitudes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact per-DOF maxima over the motion of |v|, |a|, |j|, each (4,).

        Checked at every phase boundary and at the interior velocity extremum of each phase.
        """
        used = self.phase_duration_s > 0
        velocity, acceleration, jerk = (
            self.phase_velocity,
            self.phase_acceleration,
            self.phase_jerk,
        )
        # each phase ends where the next one starts; the last one ends at the goal
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = -acceleration / jerk  # where the acceleration crosses zero inside a phase
            interior = used & (tau > 0) & (tau < self.phase_duration_s)
            v_interior = np.where(interior, velocity + 0.5 * tau * acceleration, 0.0)
        v_peak = np.maximum(
            np.maximum(np.abs(velocity).max(axis=1), np.abs(v_interior).max(axis=1)),
            np.abs(self.goal[4:8]),
        )
        a_peak = np.maximum(np.abs(acceleration).max(axis=1), np.abs(self.goal[8:12]))
        j_peak = np.where(used, np.abs(jerk), 0.0).max(axis=1)
        return v_peak, a_peak, j_peak

    def within_bounds(self, bounds: SteeringBounds, rtol: float = BOUND_RTOL) -> bool:
        """Whether |v|, |a|, |j| stay within the bounds (times 1 + rtol) over the whole motion."""
        v_peak, a_peak, j_peak = self.peak_magnitudes()
        slack = 1.0 + rtol
        return bool(
            np.all(v_peak <= bounds.v_max * slack + BOUND_ATOL)
            and np.all(a_peak <= bounds.a_max * slack + BOUND_ATOL)
            and np.all(j_peak <= bounds.j_max * slack + BOUND_ATOL)
        )


def states_steerable(
    states: np.ndarray, bounds: SteeringBounds, as_goal: bool, rtol: float = BOUND_RTOL
) -> np.ndarray:
    """Per row of (N, 12) states: can a bounded motion start (as_goal False) or end there?

    |v| <= v_max, |a| <= a_max and the velocity reached when the acceleration is braked to
    zero at full jerk, v + a|a| / (2 j_max) (start) or v - a|a| / (2 j_max) (goal), within
    +-v_max; all per DOF with slack rtol. Returns bool (N,).
    """
    velocity = states[:, 4:8]
    acceleration = states[:, 8:12]
    v_lim = bounds.v_max * (1.0 + rtol) + BOUND_ATOL
    a_lim = bounds.a_max * (1.0 + rtol) + BOUND_ATOL
    sign = -1.0 if as_goal else 1.0
    braked = velocity + sign * acceleration * np.abs(acceleration) / (2.0 * bounds.j_max)
    ok = (np.abs(velocity) <= v_lim) & (np.abs(acceleration) <= a_lim) & (np.abs(braked) <= v_lim)
    return np.all(ok & np.all(np.isfinite(states), axis=1, keepdims=True), axis=1)


class KinosplineSteering:
    """Steering between flat states with synchronised time-optimal jerk-limited motions.

    bounds: per-DOF v/a/j bounds (default ``SteeringBounds.default()``); snap_to_samples: round
    each duration up to a whole number of samples (ruckig's ``minimum_duration``), so that every
    motion, and every chain of motions along a tree path, lies on one uniform 0.05 s grid (CSV
    files, the GRU and the tubes all assume a constant sample time); the cost is under one
    sample time per motion. Off, durations are the exact time optimum; sample_time_s [s]:
    spacing of the desired-trajectory samples. One instance reuses one ruckig solver, so it is
    not thread-safe; make one per thread.
    """

    def __init__(
        self,
        bounds: SteeringBounds | None = None,
        sample_time_s: float = SAMPLE_TIME_S,
        snap_to_samples: bool = True,
    ):
        if bounds is None:
            bounds = SteeringBounds.default()
        if not isinstance(bounds, SteeringBounds):
            raise TypeError(
                f"KinosplineSteering bounds must be a SteeringBounds, got {type(bounds).__name__}"
            )
        sample_time_s = float(sample_time_s)
        if not math.isfinite(sample_time_s) or sample_time_s <= 0.0:
            raise ValueError(
                "KinosplineSteering sample_time_s must be positive and finite, "
                f"got {sample_time_s!r}"
            )
        self.bounds = bounds
        self.sample_time_s = sample_time_s
        self.snap_to_samples = bool(snap_to_samples)
        self._v_limit = (bounds.v_max * (1.0 + BOUND_RTOL) + BOUND_ATOL).tolist()
        self._a_limit = (bounds.a_max * (1.0 + BOUND_RTOL) + BOUND_ATOL).tolist()
        self._half_inv_jerk = (0.5 / bounds.j_max).tolist()
        self._ruckig = ruckig.Ruckig(NUM_DOFS)
        self._trajectory = ruckig.Trajectory(NUM_DOFS)
        self._input = ruckig.InputParameter(NUM_DOFS)
        self._input.max_velocity = bounds.v_max.tolist()
        self._input.max_acceleration = bounds.a_max.tolist()
        self._input.max_jerk = bounds.j_max.tolist()
        self._input.synchronization = ruckig.Synchronization.Time

    # ---- core ---------------------------------------------------------------------------
    def _goal_with_shortest_yaw(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        goal = goal.copy()
        goal[_YAW] = shortest_turn_goal_yaw(start[_YAW], goal[_YAW])
        return goal

    def _steerable(self, state: np.ndarray, as_goal: bool) -> bool:
        """Scalar (fast) version of ``states_steerable`` for one state."""
        values = state.tolist()
        sign = -1.0 if as_goal else 1.0
        for dof in range(NUM_DOFS):
            position, velocity, acceleration = values[dof], values[4 + dof], values[8 + dof]
            if not (math.isfinite(position) and math.isfinite(velocity)):
                return False
            v_lim = self._v_limit[dof]
            braked = velocity + sign * acceleration * abs(acceleration) * self._half_inv_jerk[dof]
            if not (
                abs(velocity) <= v_lim
                and abs(acceleration) <= self._a_limit[dof]
                and abs(braked) <= v_lim
            ):
                return False
        return True

    def _calculate(self, start: np.ndarray, goal: np.ndarray) -> bool:
        """Run ruckig on (start, goal); True when it produced a trajectory (in self._trajectory)."""
        if not (self._steerable(start, as_goal=False) and self._steerable(goal, as_goal=True)):
            return False
        inp = self._input
        inp.current_position = start[0:4]
        inp.current_velocity = start[4:8]
        inp.current_acceleration = start[8:12]
        inp.target_position = goal[0:4]
        inp.target_velocity = goal[4:8]
        inp.target_acceleration = goal[8:12]
        try:
            result = self._ruckig.calculate(inp, self._trajectory)
        except (RuckigErrorType, RuntimeError, ValueError):
            return False
        if result != ruckig.Result.Working or not math.isfinite(self._trajectory.duration):
            return False
        if self.snap_to_samples:
            return self._snap_duration()
        return True

    def _snap_duration(self) -> bool:
        """Stretch the motion in self._trajectory to the next whole number of samples.

        ruckig synchronises every DOF to ``minimum_duration``; where that duration falls into a
        blocked interval of some DOF it returns a longer one, so the next multiples are tried.
        """
        step = self.sample_time_s
        duration = self._trajectory.duration
        samples = math.ceil(duration / step - 1e-9)
        if abs(samples * step - duration) <= 1e-9:
            return True
        try:
            for extra in range(8):
                self._input.minimum_duration = (samples + extra) * step
                try:
                    result = self._ruckig.calculate(self._input, self._trajectory)
                except (RuckigErrorType, RuntimeError, ValueError):
                    return False
                if result != ruckig.Result.Working:
                    return False
                snapped = self._trajectory.duration
                if abs(snapped - round(snapped / step) * step) <= 1e-9:
                    return True
            return False
        finally:
            self._input.minimum_duration = None

    def _read_profiles(self, start: np.ndarray, goal: np.ndarray) -> Kinospline:
        """Copy ruckig's per-DOF profiles (brake pre-phases + 7 phases) into a phase table."""
        profiles = self._trajectory.profiles[0]
        # per DOF: 2 brake pre-phases (zero length unless ruckig had to brake) + 7 phases
        rows = []
        for profile in profiles:
            brake = profile.brake
            if brake.duration > 0.0:
                rows.append(
                    brake.t + profile.t + brake.j + profile.j + brake.p + profile.p[:7]
                    + brake.v + profile.v[:7] + brake.a + profile.a[:7]
                )  # fmt: skip
            else:
                p, v, a = profile.p, profile.v, profile.a
                rows.append(
                    [0.0, 0.0] + profile.t + [0.0, 0.0] + profile.j + [p[0], p[0]] + p[:7]
                    + [v[0], v[0]] + v[:7] + [a[0], a[0]] + a[:7]
                )  # fmt: skip
        table = np.array(rows).reshape(NUM_DOFS, 5, 9)
        duration, jerk, position, velocity, acceleration = (table[:, k] for k in range(5))
        start_times = np.cumsum(duration, axis=1) - duration
        return Kinospline(
            start=start,
            goal=goal,
            duration_s=float(self._trajectory.duration),
            phase_start_s=start_times,
            phase_duration_s=duration,
            phase_position=position,
            phase_velocity=velocity,
            phase_acceleration=acceleration,
            phase_jerk=jerk,
        )

    # ---- public API ---------------------------------------------------------------------
    def solve(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> Kinospline | None:
        """The synchronised motion from start to goal, or None when ruckig refuses the pair or
        a state lies outside the bounds (never raises for a well-shaped pair)."""
        start_vector = np.array(as_flat_vector(start, "start"), dtype=float)
        goal_vector = self._goal_with_shortest_yaw(start_vector, as_flat_vector(goal, "goal"))
        if not self._calculate(start_vector, goal_vector):
            return None
        spline = self._read_profiles(start_vector, goal_vector)
        if not spline.within_bounds(self.bounds):
            return None
        return spline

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

    def duration(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> float:
        """Minimum synchronised duration from start to goal [s]; inf when infeasible.

        This is the steering distance for nearest-neighbour search.
        """
        start_vector = as_flat_vector(start, "start")
        goal_vector = self._goal_with_shortest_yaw(start_vector, as_flat_vector(goal, "goal"))
        if not self._calculate(start_vector, goal_vector):
            return math.inf
        return float(self._trajectory.duration)

    def durations(self, start: FlatState | ArrayLike, goals: ArrayLike) -> np.ndarray:
        """``duration`` from one start to each of goals (N, 12) [s], (N,)."""
        goal_vectors = as_flat_vectors(goals, "goals")
        return np.array([self.duration(start, goal) for goal in goal_vectors])

    def duration_lower_bound(self, start: FlatState | ArrayLike, goals: ArrayLike) -> np.ndarray:
        """A provable lower bound on ``duration(start, goal)`` for each of goals (N, 12) [s], (N,).

        Per DOF it is the larger of |a_goal - a_start| / j_max and the exact minimum time of the
        double integrator (|v| <= v_max, |a| <= a_max, jerk unbounded), which relaxes the
        jerk-limited problem; the synchronised duration is at least the largest over DOFs.
        Vectorised numpy, no ruckig call.
        """
        start_vector = as_flat_vector(start, "start")
        goal_vectors = as_flat_vectors(goals, "goals")
        return flat_state_duration_lower_bound(start_vector, goal_vectors, self.bounds)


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
    start: np.ndarray, goals: np.ndarray, bounds: SteeringBounds
) -> np.ndarray:
    """Lower bound on the synchronised steering duration from start (12,) to goals (N, 12) [s].

    See ``KinosplineSteering.duration_lower_bound``. Yaw distance is the shortest turn.
    """
    distance = goals[:, 0:4] - start[None, 0:4]
    distance[:, _YAW] = wrap_angle(distance[:, _YAW])
    t_double_integrator = double_integrator_min_time(
        distance, start[None, 4:8], goals[:, 4:8], bounds.v_max, bounds.a_max
    )
    t_jerk = np.abs(goals[:, 8:12] - start[None, 8:12]) / bounds.j_max
    per_dof = np.maximum(t_double_integrator, t_jerk)
    return per_dof.max(axis=1) * (1.0 - 1e-9)
