"""Snap-bounded Kinosplines (Boeuf et al., IROS 2015), written from the published algorithm.

Per degree of freedom the motion is a fourth-order profile: snap is piecewise +s_max, 0 or
-s_max, jerk is zero at both ends, and |v| <= v_max, |a| <= a_max, |j| <= j_max hold throughout.
It has the Kinospline structure (at most 15 constant-snap phases):

    velocity block 1: (v0, a0) -> (vc, 0)   acceleration a0 -> a_p, plateau at a_p, a_p -> 0
    cruise at vc for tc >= 0 s
    velocity block 2: (vc, 0) -> (v1, a1)   acceleration 0 -> a_q, plateau at a_q, a_q -> a1

Every acceleration change x -> y is the time-optimal jerk-and-snap-limited transition (a jerk
triangle, or a trapezoid at +-j_max), whose duration is closed form and whose velocity gain is
duration * (x + y) / 2 by symmetry. A velocity block is the time-optimal third-order problem one
derivative up (acceleration plays velocity, jerk plays acceleration): its peak acceleration a_p
solves a monotone scalar equation (safeguarded Newton), or sits at +-a_max with a plateau.

The cruise velocity vc is searched as in the authors' kdtp: on a grid over [-v_max, v_max]
(plus the two velocities where a block changes direction) the covered distance is evaluated and
each sign change of the residual is refined by the Illinois method. The minimum time of a DOF is
the best of: cruising at +-v_max, and every no-cruise profile (residual zero, tc = 0). The four
DOFs are synchronised to one duration T (the slowest DOF's, rounded up to whole samples when
asked) by solving, per DOF, position(T; vc) = goal for vc with tc = T - blocks(vc) >= 0; a DOF
whose durations have a gap (a "blocked interval": e.g. it must stop and reverse) moves T on by
one sample until every DOF fits.

What is optimal: each acceleration transition and each velocity block. What is not: the
structure forces zero acceleration (and jerk) at vc, so profiles without a cruise are slower
than the true fourth-order optimum by the time that pause costs; the vc grid can miss a pair of
roots inside one cell (then a slower candidate is used). Durations are never below the
jerk-limited optimum of the same pair (a relaxation), which the tests check.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit as _numba_njit


def njit(cache: bool = True):
    """numba's njit, with the compiled code cached on disk (next to this file, or in
    NUMBA_CACHE_DIR / the user's cache folder) where one of them is writable; without a
    writable place the kernels are compiled in memory, once per process."""

    def decorate(function):
        try:
            return _numba_njit(cache=cache)(function)
        except RuntimeError:  # numba: "cannot cache function ...: no locator available"
            return _numba_njit(cache=False)(function)

    return decorate

#: Constant-snap phases per DOF: 7 (block 1) + 1 (cruise) + 7 (block 2).
PHASES_PER_DOF = 15
#: Uniform cruise-velocity grid points over [-v_max, v_max] (odd, so 0 is on it).
UNIFORM_GRID = 17
GRID_SIZE = UNIFORM_GRID + 2
#: Durations tried after the first when a DOF has a blocked interval (times the step).
MAX_DURATION_STEPS = 400
#: Residual tolerance of the cruise search, relative to max(1, |distance|) [m or rad].
POSITION_RTOL = 1e-13

STATUS_OK = 0
STATUS_NOT_FINITE = 1
STATUS_START_NOT_STEERABLE = 2
STATUS_GOAL_NOT_STEERABLE = 3
STATUS_NO_COMMON_DURATION = 4
STATUS_MESSAGES = {
    STATUS_OK: "ok",
    STATUS_NOT_FINITE: "a state is not finite",
    STATUS_START_NOT_STEERABLE: "the start cannot be braked within the bounds",
    STATUS_GOAL_NOT_STEERABLE: "the goal cannot be reached within the bounds",
    STATUS_NO_COMMON_DURATION: "no common duration found for the four DOFs",
}


@njit(cache=True)
def transition_duration(change: float, j_max: float, s_max: float) -> float:
    """Time-optimal duration [s] of an acceleration change of size ``change`` >= 0 (jerk 0 at
    both ends, |jerk| <= j_max, |snap| <= s_max)."""
    if change <= 0.0:
        return 0.0
    if change * s_max >= j_max * j_max:
        return change / j_max + j_max / s_max
    return 2.0 * math.sqrt(change / s_max)


@njit(cache=True)
def _transition_duration_slope(change: float, j_max: float, s_max: float) -> float:
    if change * s_max >= j_max * j_max:
        return 1.0 / j_max
    if change <= 0.0:
        return math.inf
    return 1.0 / math.sqrt(change * s_max)


@njit(cache=True)
def stop_velocity_change(acceleration: float, j_max: float, s_max: float) -> float:
    """Velocity gained [m/s] while the acceleration is brought to 0 as fast as possible."""
    return 0.5 * transition_duration(abs(acceleration), j_max, s_max) * acceleration


@njit(cache=True)
def _block_gain(peak: float, a_n: float, j_max: float, s_max: float) -> float:
    """Velocity change of a_n -> peak -> 0 (sigma-normalised, peak >= max(a_n, 0))."""
    t1 = transition_duration(peak - a_n, j_max, s_max)
    t2 = transition_duration(peak, j_max, s_max)
    return 0.5 * (t1 * (a_n + peak) + t2 * peak)


@njit(cache=True)
def _block_gain_slope(peak: float, a_n: float, j_max: float, s_max: float) -> float:
    d1 = peak - a_n
    slope1 = _transition_duration_slope(d1, j_max, s_max) * (a_n + peak)
    slope2 = _transition_duration_slope(peak, j_max, s_max) * peak
    return 0.5 * (
        slope1
        + transition_duration(d1, j_max, s_max)
        + slope2
        + transition_duration(peak, j_max, s_max)
    )


@njit(cache=True)
def velocity_block(
    v_start: float, a_start: float, v_end: float, a_max: float, j_max: float, s_max: float
) -> tuple[float, float]:
    """Time-optimal (v_start, a_start, jerk 0) -> (v_end, 0, 0) under the a, j, s bounds.

    Returns (peak acceleration a_p, plateau duration [s]); the acceleration runs a_start -> a_p
    (held for the plateau) -> 0. sigma = sign(v_end - v_start - stop gain) picks the side; in
    sigma-normalised units the gain g(x) of a_n -> x -> 0 increases with x >= max(a_n, 0), and
    g(max(a_n, 0)) is the stop gain, so the equation g(x) = target has one root.
    """
    d_stop = stop_velocity_change(a_start, j_max, s_max)
    sigma = 1.0 if v_end - v_start >= d_stop else -1.0
    a_n = min(sigma * a_start, a_max)
    target = sigma * (v_end - v_start)
    low = max(a_n, 0.0)
    high = a_max
    gain_high = _block_gain(high, a_n, j_max, s_max)
    if target >= gain_high:
        return sigma * a_max, (target - gain_high) / a_max
    tolerance = 1e-15 * max(1.0, abs(target))
    if a_n == 0.0:
        # both transitions triangular from zero acceleration: g = 2 x^1.5 / sqrt(s_max)
        x = (0.5 * target * math.sqrt(s_max)) ** (2.0 / 3.0)
        if x * s_max <= j_max * j_max:
            return sigma * min(max(x, low), high), 0.0
    x = high if a_n > 0.0 else 0.5 * (low + high)
    for _ in range(100):
        residual = _block_gain(x, a_n, j_max, s_max) - target
        if abs(residual) <= tolerance:
            break
        if residual < 0.0:
            low = x
        else:
            high = x
        if high - low <= 1e-15 * a_max:
            break
        slope = _block_gain_slope(x, a_n, j_max, s_max)
        step = x - residual / slope if slope > 0.0 and math.isfinite(slope) else -1.0
        x = step if low < step < high else 0.5 * (low + high)
    return sigma * x, 0.0


@njit(cache=True)
def _ramp_times(change: float, j_max: float, s_max: float) -> tuple[float, float]:
    """(snap ramp duration, constant-jerk duration) of an acceleration change >= 0."""
    if change <= 0.0:
        return 0.0, 0.0
    if change * s_max >= j_max * j_max:
        return j_max / s_max, change / j_max - j_max / s_max
    return math.sqrt(change / s_max), 0.0


@njit(cache=True)
def _write_block(a_start, peak, plateau, j_max, s_max, durations, snaps, offset, reverse):
    """The 7 phases of a velocity block (a_start -> peak -> 0) at durations[offset:offset+7].
    reverse=True writes the time-reversed block (order reversed, snap negated)."""
    change1 = peak - a_start
    sign1 = 1.0 if change1 > 0.0 else -1.0
    ramp1, flat1 = _ramp_times(abs(change1), j_max, s_max)
    sign2 = -1.0 if peak > 0.0 else 1.0
    ramp2, flat2 = _ramp_times(abs(peak), j_max, s_max)
    local_t = (ramp1, flat1, ramp1, plateau, ramp2, flat2, ramp2)
    local_s = (sign1 * s_max, 0.0, -sign1 * s_max, 0.0, sign2 * s_max, 0.0, -sign2 * s_max)
    for k in range(7):
        if reverse:
            durations[offset + 6 - k] = local_t[k]
            snaps[offset + 6 - k] = -local_s[k]
        else:
            durations[offset + k] = local_t[k]
            snaps[offset + k] = local_s[k]


@njit(cache=True)
def _advance(p, v, a, j, s, t):
    """State after t seconds of constant snap s."""
    return (
        p + t * (v + t * (a / 2.0 + t * (j / 6.0 + t * s / 24.0))),
        v + t * (a + t * (j / 2.0 + t * s / 6.0)),
        a + t * (j + t * s / 2.0),
        j + t * s,
    )


@njit(cache=True)
def block_duration_distance(
    v_start: float, a_start: float, v_end: float, a_max: float, j_max: float, s_max: float
) -> tuple[float, float]:
    """(duration [s], covered distance) of the velocity block (v_start, a_start) -> (v_end, 0).

    By time reversal the block (v_end, 0) -> (v_start, -a_start) has the same two numbers."""
    peak, plateau = velocity_block(v_start, a_start, v_end, a_max, j_max, s_max)
    change1 = peak - a_start
    sign1 = 1.0 if change1 > 0.0 else -1.0
    ramp1, flat1 = _ramp_times(abs(change1), j_max, s_max)
    sign2 = -1.0 if peak > 0.0 else 1.0
    ramp2, flat2 = _ramp_times(abs(peak), j_max, s_max)
    p, v, a, j = 0.0, v_start, a_start, 0.0
    p, v, a, j = _advance(p, v, a, j, sign1 * s_max, ramp1)
    p, v, a, j = _advance(p, v, a, j, 0.0, flat1)
    p, v, a, j = _advance(p, v, a, j, -sign1 * s_max, ramp1)
    p, v, a, j = _advance(p, v, a, j, 0.0, plateau)
    p, v, a, j = _advance(p, v, a, j, sign2 * s_max, ramp2)
    p, v, a, j = _advance(p, v, a, j, 0.0, flat2)
    p, v, a, j = _advance(p, v, a, j, -sign2 * s_max, ramp2)
    return 2.0 * ramp1 + flat1 + plateau + 2.0 * ramp2 + flat2, p


@njit(cache=True)
def _blocks(vc, v0, a0, v1, a1, a_max, j_max, s_max):
    d1, x1 = block_duration_distance(v0, a0, vc, a_max, j_max, s_max)
    d2, x2 = block_duration_distance(v1, -a1, vc, a_max, j_max, s_max)
    return d1 + d2, x1 + x2


@njit(cache=True)
def _residual(vc, total_s, cruise, distance, v0, a0, v1, a1, a_max, j_max, s_max):
    """Position error at the end: blocks + (cruise: vc * (total_s - blocks)) - distance."""
    duration, covered = _blocks(vc, v0, a0, v1, a1, a_max, j_max, s_max)
    if cruise:
        covered += vc * (total_s - duration)
    return covered - distance


@njit(cache=True)
def _refine(lo, f_lo, hi, f_hi, total_s, cruise, distance, v0, a0, v1, a1, a_max, j_max, s_max):
    """Illinois (modified regula falsi) root of _residual in [lo, hi] with a sign change."""
    tolerance = POSITION_RTOL * max(1.0, abs(distance))
    a, fa, b, fb = lo, f_lo, hi, f_hi
    if abs(fa) <= tolerance:
        return a
    if abs(fb) <= tolerance:
        return b
    side = 0
    for _ in range(200):
        c = (a * fb - b * fa) / (fb - fa)
        if not (min(a, b) < c < max(a, b)):
            c = 0.5 * (a + b)
        fc = _residual(c, total_s, cruise, distance, v0, a0, v1, a1, a_max, j_max, s_max)
        if abs(fc) <= tolerance or abs(b - a) <= 1e-15 * max(1.0, abs(c)):
            return c
        if (fc > 0.0) == (fb > 0.0):
            b, fb = c, fc
            if side == -1:
                fa *= 0.5
            side = -1
        else:
            a, fa = c, fc
            if side == 1:
                fb *= 0.5
            side = 1
    return 0.5 * (a + b)


@njit(cache=True)
def _dof_grid(v0, a0, v1, a1, v_max, a_max, j_max, s_max, grid_v, grid_d, grid_x):
    """Cruise-velocity grid (sorted) with the block durations and distances at each point."""
    pivot1 = v0 + stop_velocity_change(a0, j_max, s_max)
    pivot2 = v1 - stop_velocity_change(a1, j_max, s_max)
    for k in range(UNIFORM_GRID):
        grid_v[k] = -v_max + 2.0 * v_max * k / (UNIFORM_GRID - 1)
    grid_v[UNIFORM_GRID // 2] = 0.0
    grid_v[UNIFORM_GRID] = min(max(pivot1, -v_max), v_max)
    grid_v[UNIFORM_GRID + 1] = min(max(pivot2, -v_max), v_max)
    n = GRID_SIZE
    for i in range(UNIFORM_GRID, n):  # insert the two pivots in order
        value = grid_v[i]
        k = i - 1
        while k >= 0 and grid_v[k] > value:
            grid_v[k + 1] = grid_v[k]
            k -= 1
        grid_v[k + 1] = value
    for i in range(n):
        grid_d[i], grid_x[i] = _blocks(grid_v[i], v0, a0, v1, a1, a_max, j_max, s_max)


@njit(cache=True)
def _dof_min_time(distance, v0, a0, v1, a1, v_max, a_max, j_max, s_max, grid_v, grid_d, grid_x):
    """(minimum duration [s], its cruise velocity) of one DOF within the Kinospline structure."""
    best, best_vc = math.inf, 0.0
    tolerance = POSITION_RTOL * max(1.0, abs(distance))
    n = GRID_SIZE
    for i in range(n):
        vc = grid_v[i]
        rest = distance - grid_x[i]  # distance left for the cruise
        if abs(rest) <= tolerance:
            if grid_d[i] < best:
                best, best_vc = grid_d[i], vc
        elif vc != 0.0 and rest / vc >= 0.0:
            total = grid_d[i] + rest / vc
            if total < best:
                best, best_vc = total, vc
    for i in range(n - 1):
        f_lo = grid_x[i] - distance
        f_hi = grid_x[i + 1] - distance
        if (f_lo < 0.0) != (f_hi < 0.0) and grid_v[i] < grid_v[i + 1]:
            vc = _refine(grid_v[i], f_lo, grid_v[i + 1], f_hi, 0.0, False, distance,
                         v0, a0, v1, a1, a_max, j_max, s_max)  # fmt: skip
            total, _ = _blocks(vc, v0, a0, v1, a1, a_max, j_max, s_max)
            if total < best:
                best, best_vc = total, vc
    return best, best_vc


@njit(cache=True)
def _dof_at_duration(total_s, distance, v0, a0, v1, a1, a_max, j_max, s_max,
                     grid_v, grid_d, grid_x, preferred_vc):  # fmt: skip
    """Cruise velocity that ends one DOF at the goal after exactly total_s, or nan.

    Among valid roots (cruise >= 0) the one nearest preferred_vc is returned."""
    tolerance = POSITION_RTOL * max(1.0, abs(distance))
    best_vc, best_gap = math.nan, math.inf
    n = GRID_SIZE
    previous = grid_x[0] + grid_v[0] * (total_s - grid_d[0]) - distance
    for i in range(n):
        f_i = grid_x[i] + grid_v[i] * (total_s - grid_d[i]) - distance
        candidate = math.nan
        if abs(f_i) <= tolerance:
            candidate = grid_v[i]
        elif i > 0 and (previous < 0.0) != (f_i < 0.0) and grid_v[i - 1] < grid_v[i]:
            candidate = _refine(grid_v[i - 1], previous, grid_v[i], f_i, total_s, True,
                                distance, v0, a0, v1, a1, a_max, j_max, s_max)  # fmt: skip
        previous = f_i
        if math.isnan(candidate):
            continue
        duration, _ = _blocks(candidate, v0, a0, v1, a1, a_max, j_max, s_max)
        if total_s - duration < -1e-12:
            continue
        gap = abs(candidate - preferred_vc)
        if gap < best_gap:
            best_vc, best_gap = candidate, gap
    return best_vc


@njit(cache=True)
def _steerable(v, a, v_max, a_max, j_max, s_max, sign):
    limit = v_max * (1.0 + 1e-9) + 1e-12
    if not (abs(v) <= limit and abs(a) <= a_max * (1.0 + 1e-9) + 1e-12):
        return False
    return abs(v + sign * stop_velocity_change(a, j_max, s_max)) <= limit


@njit(cache=True)
def solve_synchronised(start, goal, v_max, a_max, j_max, s_max, step_s, snap_to_samples):
    """Synchronised snap-bounded motion from start (12,) to goal (12,) (goal yaw unwrapped).

    Returns (status, dof, duration [s], cruise velocities (4,), phase durations (4, 15),
    phase snaps (4, 15)); status STATUS_OK when solved, dof the offending DOF otherwise (-1)."""
    durations = np.zeros((4, PHASES_PER_DOF))
    snaps = np.zeros((4, PHASES_PER_DOF))
    cruise = np.zeros(4)
    for k in range(12):
        if not (math.isfinite(start[k]) and math.isfinite(goal[k])):
            return STATUS_NOT_FINITE, -1, math.inf, cruise, durations, snaps
    for dof in range(4):
        if not _steerable(start[4 + dof], start[8 + dof], v_max[dof], a_max[dof], j_max[dof],
                          s_max[dof], 1.0):  # fmt: skip
            return STATUS_START_NOT_STEERABLE, dof, math.inf, cruise, durations, snaps
        if not _steerable(goal[4 + dof], goal[8 + dof], v_max[dof], a_max[dof], j_max[dof],
                          s_max[dof], -1.0):  # fmt: skip
            return STATUS_GOAL_NOT_STEERABLE, dof, math.inf, cruise, durations, snaps
    grid_v = np.zeros((4, GRID_SIZE))
    grid_d = np.zeros((4, GRID_SIZE))
    grid_x = np.zeros((4, GRID_SIZE))
    min_time = np.zeros(4)
    min_vc = np.zeros(4)
    longest = 0.0
    for dof in range(4):
        v0, a0, v1, a1 = start[4 + dof], start[8 + dof], goal[4 + dof], goal[8 + dof]
        _dof_grid(v0, a0, v1, a1, v_max[dof], a_max[dof], j_max[dof], s_max[dof],
                  grid_v[dof], grid_d[dof], grid_x[dof])  # fmt: skip
        min_time[dof], min_vc[dof] = _dof_min_time(
            goal[dof] - start[dof], v0, a0, v1, a1, v_max[dof], a_max[dof], j_max[dof],
            s_max[dof], grid_v[dof], grid_d[dof], grid_x[dof],
        )  # fmt: skip
        longest = max(longest, min_time[dof])
    if not math.isfinite(longest):
        return STATUS_NO_COMMON_DURATION, -1, math.inf, cruise, durations, snaps
    total = longest
    if snap_to_samples:
        total = math.ceil(longest / step_s - 1e-9) * step_s
    for _ in range(MAX_DURATION_STEPS):
        ok = True
        for dof in range(4):
            v0, a0, v1, a1 = start[4 + dof], start[8 + dof], goal[4 + dof], goal[8 + dof]
            vc = _dof_at_duration(total, goal[dof] - start[dof], v0, a0, v1, a1, a_max[dof],
                                  j_max[dof], s_max[dof], grid_v[dof], grid_d[dof],
                                  grid_x[dof], min_vc[dof])  # fmt: skip
            if math.isnan(vc):
                ok = False
                break
            cruise[dof] = vc
        if ok:
            break
        total += step_s
    else:
        return STATUS_NO_COMMON_DURATION, -1, math.inf, cruise, durations, snaps
    for dof in range(4):
        v0, a0, v1, a1 = start[4 + dof], start[8 + dof], goal[4 + dof], goal[8 + dof]
        vc = cruise[dof]
        peak1, plateau1 = velocity_block(v0, a0, vc, a_max[dof], j_max[dof], s_max[dof])
        peak2, plateau2 = velocity_block(v1, -a1, vc, a_max[dof], j_max[dof], s_max[dof])
        _write_block(a0, peak1, plateau1, j_max[dof], s_max[dof], durations[dof], snaps[dof],
                     0, False)  # fmt: skip
        _write_block(-a1, peak2, plateau2, j_max[dof], s_max[dof], durations[dof], snaps[dof],
                     8, True)  # fmt: skip
        blocks = 0.0
        for k in range(PHASES_PER_DOF):
            if k != 7:
                blocks += durations[dof, k]
        durations[dof, 7] = max(total - blocks, 0.0)
    return STATUS_OK, -1, total, cruise, durations, snaps


@njit(cache=True)
def phase_table(start, durations, snaps):
    """Phase start times and the p, v, a, j at each phase start, each (4, P), from the start
    state (12,) (jerk 0) and the phase durations and snaps (4, P); plus the end state (4, 4):
    rows p, v, a, j."""
    n_dof, n_phase = durations.shape
    t0 = np.zeros((n_dof, n_phase))
    p = np.zeros((n_dof, n_phase))
    v = np.zeros((n_dof, n_phase))
    a = np.zeros((n_dof, n_phase))
    j = np.zeros((n_dof, n_phase))
    end = np.zeros((4, n_dof))
    for d in range(n_dof):
        time, pos, vel, acc, jerk = 0.0, start[d], start[4 + d], start[8 + d], 0.0
        for k in range(n_phase):
            t0[d, k], p[d, k], v[d, k], a[d, k], j[d, k] = time, pos, vel, acc, jerk
            pos, vel, acc, jerk = _advance(pos, vel, acc, jerk, snaps[d, k], durations[d, k])
            time += durations[d, k]
        end[0, d], end[1, d], end[2, d], end[3, d] = pos, vel, acc, jerk
    return t0, p, v, a, j, end


@njit(cache=True)
def evaluate_phases(times, t0, durations, p, v, a, j, snaps, total_s):
    """Position, velocity, acceleration, jerk, snap at sorted times (T,), each (T, 4).

    Jerk and snap are right-continuous (the phase starting at or before t); at and after
    total_s jerk and snap are 0 (the motion continues at constant acceleration)."""
    n_t = times.shape[0]
    n_dof, n_phase = durations.shape
    out = np.zeros((5, n_t, n_dof))
    for d in range(n_dof):
        k = 0
        for i in range(n_t):
            t = times[i]
            while k + 1 < n_phase and t >= t0[d, k + 1]:
                k += 1
            dt = t - t0[d, k]
            s = snaps[d, k]
            pos, vel, acc, jerk = _advance(p[d, k], v[d, k], a[d, k], j[d, k], s, dt)
            out[0, i, d], out[1, i, d], out[2, i, d] = pos, vel, acc
            if t >= total_s:
                out[3, i, d], out[4, i, d] = 0.0, 0.0
            else:
                out[3, i, d], out[4, i, d] = jerk, s
    return out


@njit(cache=True)
def peak_magnitudes(durations, v, a, j, snaps):
    """Exact per-DOF maxima of |v|, |a|, |j|, |s| over the phases (4,) each.

    Velocity extrema sit at phase ends or where the acceleration (quadratic in a phase) is 0;
    acceleration extrema at phase ends or where the jerk (linear) is 0; jerk extrema at ends."""
    n_dof, n_phase = durations.shape
    peaks = np.zeros((4, n_dof))
    for d in range(n_dof):
        for k in range(n_phase):
            h = durations[d, k]
            if h <= 0.0:
                continue
            s = snaps[d, k]
            v0, a0, j0 = v[d, k], a[d, k], j[d, k]
            _, v1, a1, j1 = _advance(0.0, v0, a0, j0, s, h)
            peaks[0, d] = max(peaks[0, d], abs(v0), abs(v1))
            peaks[1, d] = max(peaks[1, d], abs(a0), abs(a1))
            peaks[2, d] = max(peaks[2, d], abs(j0), abs(j1))
            peaks[3, d] = max(peaks[3, d], abs(s))
            if s != 0.0:
                tau = -j0 / s
                if 0.0 < tau < h:
                    _, _, a_mid, _ = _advance(0.0, v0, a0, j0, s, tau)
                    peaks[1, d] = max(peaks[1, d], abs(a_mid))
                # a(t) = a0 + j0 t + s t^2 / 2 = 0
                disc = j0 * j0 - 2.0 * s * a0
                if disc >= 0.0:
                    root = math.sqrt(disc)
                    for tau in ((-j0 + root) / s, (-j0 - root) / s):
                        if 0.0 < tau < h:
                            _, v_mid, _, _ = _advance(0.0, v0, a0, j0, s, tau)
                            peaks[0, d] = max(peaks[0, d], abs(v_mid))
            elif j0 != 0.0:
                tau = -a0 / j0
                if 0.0 < tau < h:
                    _, v_mid, _, _ = _advance(0.0, v0, a0, j0, 0.0, tau)
                    peaks[0, d] = max(peaks[0, d], abs(v_mid))
    return peaks


@njit(cache=True)
def dof_min_time(p0, v0, a0, p1, v1, a1, v_max, a_max, j_max, s_max):
    """Minimum duration [s] of one DOF from (p0, v0, a0) to (p1, v1, a1) within the Kinospline
    structure (jerk 0 at both ends); inf when a state cannot be braked within the bounds."""
    if not (_steerable(v0, a0, v_max, a_max, j_max, s_max, 1.0)
            and _steerable(v1, a1, v_max, a_max, j_max, s_max, -1.0)):  # fmt: skip
        return math.inf
    grid_v = np.zeros(GRID_SIZE)
    grid_d = np.zeros(GRID_SIZE)
    grid_x = np.zeros(GRID_SIZE)
    _dof_grid(v0, a0, v1, a1, v_max, a_max, j_max, s_max, grid_v, grid_d, grid_x)
    best, _ = _dof_min_time(p1 - p0, v0, a0, v1, a1, v_max, a_max, j_max, s_max,
                            grid_v, grid_d, grid_x)  # fmt: skip
    return best


@njit(cache=True)
def prepare_pair(start, goal, v_max, a_max, rtol, atol):
    """Copies of start and goal (12,) for a steering call: the goal yaw unwrapped next to the
    start's (shortest turn), and velocities / accelerations that exceed a bound by no more than
    its rounding slack (rtol, atol) clipped onto it (a plateau sample at -1.5000000000000004
    would otherwise be planned from -1.5 but integrated from itself)."""
    s = start.copy()
    g = goal.copy()
    two_pi = 2.0 * math.pi
    g[3] = s[3] + ((g[3] - s[3] + math.pi) % two_pi) - math.pi
    for vector in (s, g):
        for d in range(4):
            for k, limit in ((4 + d, v_max[d]), (8 + d, a_max[d])):
                value = vector[k]
                if abs(value) <= limit * (1.0 + rtol) + atol:
                    vector[k] = min(max(value, -limit), limit)
    return s, g
