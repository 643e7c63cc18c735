"""Desired trajectories: the flat outputs x, y, z, yaw and their derivatives, sampled in time.

This is what steering produces, what planners concatenate along a tree path, what the CSV
files hold and what the closed-loop rollout tracks. Samples are usually 0.05 s apart; the
last interval of a steering segment may be shorter (the exact end state is kept).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sensiplan.dynamics.system import (
    REF_ACCELERATION,
    REF_DIM,
    REF_JERK,
    REF_POSITION,
    REF_SNAP,
    REF_VELOCITY,
    REF_YAW,
    REF_YAW_ACC,
    REF_YAW_RATE,
)

SAMPLE_TIME_S = 0.05


def hermite7(p0, v0, a0, j0, p1, v1, a1, j1, h, s):
    """(p, v, a, jerk, snap) at s in [0, h] of the degree-7 polynomial through position,
    velocity, acceleration and jerk at s = 0 and s = h (elementwise; numpy or jax arrays).

    p(s) = p0 + v0 s + a0 s^2/2 + j0 s^3/6 + sum_{k=4..7} C_k (s/h)^k, with C_4..C_7 the solution
    of the four end conditions (the inverse of [[1,1,1,1],[4,5,6,7],[12,20,30,42],
    [24,60,120,210]] written out). h must be > 0. The rollout's interpolant in x, y, z."""
    big_p = p1 - p0 - h * (v0 + h * (0.5 * a0 + h * j0 / 6.0))
    big_v = h * (v1 - v0 - h * (a0 + 0.5 * h * j0))
    big_a = h * h * (a1 - a0 - h * j0)
    big_j = h**3 * (j1 - j0)
    c4 = 35.0 * big_p - 15.0 * big_v + 2.5 * big_a - big_j / 6.0
    c5 = -84.0 * big_p + 39.0 * big_v - 7.0 * big_a + 0.5 * big_j
    c6 = 70.0 * big_p - 34.0 * big_v + 6.5 * big_a - 0.5 * big_j
    c7 = -20.0 * big_p + 10.0 * big_v - 2.0 * big_a + big_j / 6.0
    tau = s / h
    pos = p0 + s * (v0 + s * (0.5 * a0 + s * j0 / 6.0)) + tau**4 * (
        c4 + tau * (c5 + tau * (c6 + tau * c7))
    )
    vel = v0 + s * (a0 + 0.5 * s * j0) + tau**3 * (
        4.0 * c4 + tau * (5.0 * c5 + tau * (6.0 * c6 + tau * 7.0 * c7))
    ) / h
    acc = a0 + s * j0 + tau**2 * (
        12.0 * c4 + tau * (20.0 * c5 + tau * (30.0 * c6 + tau * 42.0 * c7))
    ) / h**2
    jerk = j0 + tau * (24.0 * c4 + tau * (60.0 * c5 + tau * (120.0 * c6 + tau * 210.0 * c7))) / h**3
    snap = (24.0 * c4 + tau * (120.0 * c5 + tau * (360.0 * c6 + tau * 840.0 * c7))) / h**4
    return pos, vel, acc, jerk, snap


def hermite5(p0, v0, a0, p1, v1, a1, h, s):
    """(p, v, a, jerk) at s in [0, h] of the quintic through position, velocity and
    acceleration at s = 0 and s = h (elementwise; numpy or jax arrays; h > 0). The rollout's
    interpolant in yaw."""
    d_p = p1 - p0 - v0 * h - 0.5 * a0 * h * h
    d_v = v1 - v0 - a0 * h
    d_a = a1 - a0
    c3 = (10.0 * d_p - 4.0 * d_v * h + 0.5 * d_a * h * h) / h**3
    c4 = (-15.0 * d_p + 7.0 * d_v * h - d_a * h * h) / h**4
    c5 = (6.0 * d_p - 3.0 * d_v * h + 0.5 * d_a * h * h) / h**5
    pos = p0 + s * (v0 + s * (0.5 * a0 + s * (c3 + s * (c4 + s * c5))))
    vel = v0 + s * (a0 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5)))
    acc = a0 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5))
    jerk = 6.0 * c3 + s * (24.0 * c4 + s * 60.0 * c5)
    return pos, vel, acc, jerk


def _mean_of_sides(at_start: np.ndarray, at_end: np.ndarray) -> np.ndarray:
    """Per sample: the mean of the value at the end of the interval before it (at_end[k - 1])
    and at the start of the interval after it (at_start[k]); the one side at the first and
    last sample. at_start, at_end (T-1, ...) -> (T, ...)."""
    out = np.zeros((at_start.shape[0] + 1, *at_start.shape[1:]))
    out[:-1] += at_start
    out[1:] += at_end
    out[1:-1] *= 0.5
    return out


def interpolant_jerk_at_samples(
    t_s: np.ndarray, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray
) -> np.ndarray:
    """Jerk (T, 3) [m/s^3] at the samples of a trajectory given without it: at each sample the
    mean of the end jerks of the quintics through p, v, a of the two intervals beside it (one
    side at the ends). Exact when x, y, z are quintics over both intervals."""
    h = np.diff(np.asarray(t_s, float))[:, None]
    p, v, a = (np.asarray(x, float) for x in (position, velocity, acceleration))
    ends = (p[:-1], v[:-1], a[:-1], p[1:], v[1:], a[1:], h)
    return _mean_of_sides(hermite5(*ends, 0.0)[3], hermite5(*ends, h)[3])


def interpolant_snap_at_samples(
    t_s: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    acceleration: np.ndarray,
    jerk: np.ndarray,
) -> np.ndarray:
    """Snap (T, 3) [m/s^4] at the samples of a trajectory given without it: at each sample the
    mean of the end snaps of the rollout's interpolant (the degree-7 Hermite through p, v, a,
    jerk) on the two intervals beside it (one side at the ends). Exact when x, y, z are
    degree-7 polynomials over both intervals and the jerk is exact."""
    h = np.diff(np.asarray(t_s, float))[:, None]
    p, v, a, j = (np.asarray(x, float) for x in (position, velocity, acceleration, jerk))
    ends = (p[:-1], v[:-1], a[:-1], j[:-1], p[1:], v[1:], a[1:], j[1:], h)
    return _mean_of_sides(hermite7(*ends, 0.0)[4], hermite7(*ends, h)[4])


@dataclass(frozen=True)
class DesiredTrajectory:
    """Desired flat outputs at T sample times.

    t_s (T,) strictly increasing [s]; position (T, 3) [m]; velocity (T, 3) [m/s];
    acceleration (T, 3) [m/s^2]; jerk (T, 3) [m/s^3]; yaw (T,) [rad]; yaw_rate (T,) [rad/s];
    yaw_acceleration (T,) [rad/s^2]; snap (T, 3) [m/s^4] (optional, last so that positional
    callers keep working; None -> zeros).
    """

    t_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    yaw_acceleration: np.ndarray
    snap: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t_s)
        if self.snap is None:
            object.__setattr__(self, "snap", np.zeros((n, 3)))
        for name, shape in (
            ("position", (n, 3)),
            ("velocity", (n, 3)),
            ("acceleration", (n, 3)),
            ("jerk", (n, 3)),
            ("yaw", (n,)),
            ("yaw_rate", (n,)),
            ("yaw_acceleration", (n,)),
            ("snap", (n, 3)),
        ):
            value = np.asarray(getattr(self, name), dtype=float)
            if value.shape != shape:
                raise ValueError(
                    f"DesiredTrajectory.{name} has shape {value.shape}, expected {shape}"
                )
            if not np.all(np.isfinite(value)):
                row = int(np.flatnonzero(~np.all(np.isfinite(value.reshape(n, -1)), axis=1))[0])
                raise ValueError(f"DesiredTrajectory.{name} must be finite, got "
                                 f"{value[row].tolist()} at sample {row}")
            object.__setattr__(self, name, value)
        t_s = np.asarray(self.t_s, dtype=float)
        if t_s.ndim != 1 or not np.all(np.isfinite(t_s)) or np.any(np.diff(t_s) <= 0.0):
            bad = np.flatnonzero(np.diff(t_s) <= 0.0) if t_s.ndim == 1 else []
            where = (f" (t_s[{bad[0] + 1}] = {float(t_s[bad[0] + 1])!r} after "
                     f"{float(t_s[bad[0]])!r})" if len(bad) else "")
            raise ValueError(f"DesiredTrajectory.t_s must be finite and strictly increasing"
                             f"{where}")
        object.__setattr__(self, "t_s", t_s)

    @property
    def num_samples(self) -> int:
        return len(self.t_s)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1] - self.t_s[0])

    def intervals_s(self) -> np.ndarray:
        """Durations between consecutive samples, shape (T-1,)."""
        return np.diff(self.t_s)

    def reference_samples(self) -> np.ndarray:
        """Packed reference vectors at the samples, shape (T, REF_DIM) (layout in system.py)."""
        ref = np.zeros((self.num_samples, REF_DIM))
        ref[:, REF_POSITION] = self.position
        ref[:, REF_VELOCITY] = self.velocity
        ref[:, REF_ACCELERATION] = self.acceleration
        ref[:, REF_JERK] = self.jerk
        ref[:, REF_YAW] = self.yaw
        ref[:, REF_YAW_RATE] = self.yaw_rate
        ref[:, REF_YAW_ACC] = self.yaw_acceleration
        ref[:, REF_SNAP] = self.snap
        return ref

    @classmethod
    def from_reference_samples(cls, t_s: np.ndarray, ref: np.ndarray) -> DesiredTrajectory:
        ref = np.asarray(ref, dtype=float)
        return cls(
            t_s=np.asarray(t_s, dtype=float),
            position=ref[:, REF_POSITION],
            velocity=ref[:, REF_VELOCITY],
            acceleration=ref[:, REF_ACCELERATION],
            jerk=ref[:, REF_JERK],
            yaw=ref[:, REF_YAW],
            yaw_rate=ref[:, REF_YAW_RATE],
            yaw_acceleration=ref[:, REF_YAW_ACC],
            snap=ref[:, REF_SNAP],
        )

    def flat_states(self) -> np.ndarray:
        """The samples as flat-state vectors (T, 12): [x, y, z, yaw, velocities, accelerations]
        (DOF order x, y, z, yaw, as ``sensiplan.steering.FlatState``)."""
        return np.concatenate(
            [
                self.position, self.yaw[:, None], self.velocity, self.yaw_rate[:, None],
                self.acceleration, self.yaw_acceleration[:, None],
            ],
            axis=1,
        )  # fmt: skip

    def cut_index(self, limit_s: float, allowed: np.ndarray | None = None) -> int | None:
        """The sample to cut this trajectory at so that it lasts at most ``limit_s`` [s], or None
        when it is no longer than that (1e-9 s tolerance; at least one interval is kept).

        allowed (T,) bool: samples where a cut may be made (e.g. ``SteeringMethod.cut_points``:
        for snap-bounded steering, where the jerk is 0 and a new motion can start); the cut is
        then the last allowed sample within ``limit_s``, else the first allowed one after it,
        else None.
        """
        relative = self.t_s - self.t_s[0]
        if relative[-1] <= limit_s + 1e-9:
            return None
        last = max(int(np.searchsorted(relative, limit_s + 1e-9, side="right")) - 1, 1)
        if allowed is None:
            return last
        candidates = np.flatnonzero(np.asarray(allowed, dtype=bool)[1:-1]) + 1
        before = candidates[candidates <= last]
        if len(before):
            return int(before[-1])
        after = candidates[candidates > last]
        return int(after[0]) if len(after) else None

    def slice(self, start: int, stop: int) -> DesiredTrajectory:
        """Samples start..stop-1, times kept as they are."""
        ref = self.reference_samples()[start:stop]
        return DesiredTrajectory.from_reference_samples(self.t_s[start:stop], ref)

    @staticmethod
    def concatenate(parts: list[DesiredTrajectory]) -> DesiredTrajectory:
        """Join segments end to start; each later segment's first sample (equal to the previous
        segment's last) is dropped and its times are shifted to continue the clock."""
        if not parts:
            raise ValueError("cannot concatenate an empty list of trajectories")
        times = [parts[0].t_s - parts[0].t_s[0]]
        refs = [parts[0].reference_samples()]
        for part in parts[1:]:
            offset = times[-1][-1]
            times.append(part.t_s[1:] - part.t_s[0] + offset)
            refs.append(part.reference_samples()[1:])
        return DesiredTrajectory.from_reference_samples(np.concatenate(times), np.concatenate(refs))


def straight_pass(
    state: np.ndarray, half_length_m: float, sample_s: float = SAMPLE_TIME_S
) -> tuple[DesiredTrajectory, int]:
    """The constant-velocity pass through the flat state ``state`` (12,) (its position at the
    pass's middle sample): velocity state[4:7] [m/s], zero acceleration, jerk and snap, constant
    yaw. Each side lasts a whole number of ``sample_s`` samples, at least ``half_length_m`` [m]
    long. Returns (pass, index of the middle sample)."""
    state = np.asarray(state, dtype=float)
    velocity = state[4:7]
    speed = float(np.linalg.norm(velocity))
    if speed <= 0 or half_length_m <= 0:
        raise ValueError(
            f"straight_pass needs a moving state and a positive length, got speed {speed} m/s "
            f"and half length {half_length_m} m"
        )
    if np.any(state[8:12] != 0) or state[7] != 0:
        raise ValueError(
            "straight_pass needs zero acceleration, yaw rate and yaw acceleration, got "
            f"{state[7:12].tolist()}"
        )
    n = max(1, math.ceil(half_length_m / speed / sample_s - 1e-9))
    rel = np.arange(-n, n + 1) * sample_s
    count = rel.size
    zeros = np.zeros((count, 3))
    traj = DesiredTrajectory(
        t_s=rel - rel[0],
        position=state[0:3] + rel[:, None] * velocity,
        velocity=np.repeat(velocity[None], count, axis=0),
        acceleration=zeros,
        jerk=zeros,
        yaw=np.full(count, state[3]),
        yaw_rate=np.zeros(count),
        yaw_acceleration=np.zeros(count),
        snap=zeros,
    )
    return traj, n
