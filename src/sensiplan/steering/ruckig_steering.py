"""Jerk-limited steering with ruckig (offline, community version), for comparison.

``RuckigSteering.steer(start, goal)`` asks ruckig (``Ruckig(4)`` without a control cycle) for
the time-optimal motion of each of x, y, z, yaw under symmetric velocity, acceleration and jerk
bounds, all four stretched to one duration (``Synchronization.Time``). The result is piecewise
constant jerk, read back from ruckig's profiles into a :class:`Kinospline` phase table.
"""

from __future__ import annotations

import math

import numpy as np
import ruckig
from numpy.typing import ArrayLike

from sensiplan.steering.bounds import NUM_DOFS, SteeringBounds
from sensiplan.steering.kinospline import (
    BOUND_ATOL,
    BOUND_RTOL,
    Kinospline,
    SteeringMethod,
    goal_with_shortest_yaw,
)
from sensiplan.steering.state import FlatState, as_flat_vector
from sensiplan.trajectory import SAMPLE_TIME_S

#: What ruckig raises on invalid input (a RuntimeError subclass in its Python binding).
RuckigErrorType = getattr(ruckig, "RuckigError", RuntimeError)


def jerk_states_steerable(
    states: np.ndarray, bounds: SteeringBounds, as_goal: bool, rtol: float = BOUND_RTOL
) -> np.ndarray:
    """Per row of (N, 12) states: can a jerk-limited motion start (as_goal False) or end there?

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


class RuckigSteering(SteeringMethod):
    """Jerk-limited steering (ruckig): synchronised time-optimal third-order motions.

    Bounds velocity, acceleration and jerk only (``bounds.s_max`` is ignored): jerk switches
    instantly, so the flatness feed-forward of a Lee controller jumps at every switch. Kept for
    comparison with the snap-bounded ``KinosplineSteering`` (``--steering ruckig``).

    bounds: per-DOF v/a/j bounds (default ``SteeringBounds.default()``); snap_to_samples: round
    each duration up to a whole number of samples (ruckig's ``minimum_duration``), so that every
    motion, and every chain of motions along a tree path, lies on one uniform 0.05 s grid (CSV
    files, the GRU and the tubes all assume a constant sample time); the cost is under one
    sample time per motion. Off, durations are the exact time optimum; sample_time_s [s]:
    spacing of the desired-trajectory samples. One instance reuses one ruckig solver, so it is
    not thread-safe; make one per thread.
    """

    snap_bounded = False

    def __init__(
        self,
        bounds: SteeringBounds | None = None,
        sample_time_s: float = SAMPLE_TIME_S,
        snap_to_samples: bool = True,
    ):
        super().__init__(bounds, sample_time_s, snap_to_samples)
        bounds = self.bounds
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
            phase_snap=np.zeros_like(jerk),
            snap_bounded=False,
        )

    # ---- public API ---------------------------------------------------------------------
    def solve(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> Kinospline | None:
        """The synchronised motion from start to goal, or None when ruckig refuses the pair or
        a state lies outside the bounds (never raises for a well-shaped pair)."""
        start_vector = np.array(as_flat_vector(start, "start"), dtype=float)
        goal_vector = goal_with_shortest_yaw(start_vector, as_flat_vector(goal, "goal"))
        if not self._calculate(start_vector, goal_vector):
            return None
        spline = self._read_profiles(start_vector, goal_vector)
        if not spline.within_bounds(self.bounds):
            return None
        return spline

    def explain(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> str:
        """Why ``solve`` refuses the pair ("ok" when it does not)."""
        start_vector = np.array(as_flat_vector(start, "start"), dtype=float)
        goal_vector = goal_with_shortest_yaw(start_vector, as_flat_vector(goal, "goal"))
        if not np.all(np.isfinite(start_vector)) or not np.all(np.isfinite(goal_vector)):
            return "a state is not finite"
        if not self._steerable(start_vector, as_goal=False):
            return "the start cannot be braked within the bounds"
        if not self._steerable(goal_vector, as_goal=True):
            return "the goal cannot be reached within the bounds"
        return "ok" if self.solve(start_vector, goal_vector) is not None else "ruckig refused"

    def duration(self, start: FlatState | ArrayLike, goal: FlatState | ArrayLike) -> float:
        """Minimum synchronised duration from start to goal [s]; inf when infeasible.

        This is the steering distance for nearest-neighbour search.
        """
        start_vector = as_flat_vector(start, "start")
        goal_vector = goal_with_shortest_yaw(start_vector, as_flat_vector(goal, "goal"))
        if not self._calculate(start_vector, goal_vector):
            return math.inf
        return float(self._trajectory.duration)
