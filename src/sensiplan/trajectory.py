"""Desired trajectories: the flat outputs x, y, z, yaw and their derivatives, sampled in time.

This is what steering produces, what planners concatenate along a tree path, what the CSV
files hold and what the closed-loop rollout tracks. Samples are usually 0.05 s apart; the
last interval of a steering segment may be shorter (the exact end state is kept).
"""

from __future__ import annotations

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
            object.__setattr__(self, name, value)
        object.__setattr__(self, "t_s", np.asarray(self.t_s, dtype=float))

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

    def cut_index(self, limit_s: float, jerk_free: bool = False) -> int | None:
        """The sample to cut this trajectory at so that it lasts at most ``limit_s`` [s], or None
        when it is no longer than that (1e-9 s tolerance; at least one interval is kept).

        jerk_free (snap-bounded references, which start and end with jerk 0): the last sample
        within ``limit_s`` whose x, y, z jerk is 0, else the first such sample after it, else
        None; so that a reference continued from the cut keeps a continuous jerk.
        """
        relative = self.t_s - self.t_s[0]
        if relative[-1] <= limit_s + 1e-9:
            return None
        last = max(int(np.searchsorted(relative, limit_s + 1e-9, side="right")) - 1, 1)
        if not jerk_free:
            return last
        calm = np.flatnonzero(np.abs(self.jerk[1:-1]).max(axis=1) <= 1e-12) + 1
        before = calm[calm <= last]
        if len(before):
            return int(before[-1])
        after = calm[calm > last]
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
