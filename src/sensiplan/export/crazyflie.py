"""The uav_trajectories polynomial CSV of the Crazyflie high-level commander.

The desired trajectory the controller tracks is, between two samples, the degree-7 Hermite
polynomial through position, velocity, acceleration and jerk at both ends in x, y, z, and the
quintic through yaw, yaw rate and yaw acceleration in yaw (``trajectory.hermite7`` /
``hermite5``, the rollout's ``interpolate_reference``). A piece of the Crazyflie's ``poly4d``
format is the same Hermite polynomial between two samples k samples apart: 8 coefficients per
axis (yaw's top two are 0), found here by solving the 8 (6 for yaw) end conditions in
normalised time tau = s / h and scaling the coefficient of s^k by h^-k. With k = 1 (and no
merged last piece, below) the pieces are the tracked trajectory; ``fit_crazyflie_pieces`` takes
the smallest k whose pieces fit the firmware (below) and measures how far they stray from it in
the firmware's float32 (the pieces meet at samples, with equal position, velocity,
acceleration and jerk).

CSV (as uav_trajectories' ``generate_trajectory`` writes it and Crazyswarm's / cflib's
uploaders read it): header ``Duration,x^0,...,x^7,y^0,...,y^7,z^0,...,z^7,yaw^0,...,yaw^7``,
one row per piece; the polynomial of a piece is evaluated in its local time s in [0, Duration]
[s]. The Crazyflie world frame is x forward, y left, z up with yaw counter-clockwise about z
[rad], the same as ours (ENU, FLU), so no axis is changed.

Firmware limit: the high-level commander keeps uploaded trajectories in
``trajectories_memory[TRAJECTORY_MEMORY_SIZE]`` with ``TRAJECTORY_MEMORY_SIZE 4096`` bytes
(crazyflie-firmware, src/modules/src/crtp_commander_high_level.c: "4k allows us to store 31
poly4d pieces"); a piece is 4 x 8 float32 coefficients plus a float32 duration = 132 bytes,
so at most ``CRAZYFLIE_MAX_PIECES`` = 4096 // 132 = 31 pieces (1.55 s of our 0.05 s samples).
A last piece shorter than half the others (a short last sample interval) is merged into the
one before it: divided by h^7, the rounding of a 1e-8 s piece overflowed float32, the
firmware's number type.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sensiplan.atomic import atomic_open
from sensiplan.trajectory import DesiredTrajectory

TRAJECTORY_MEMORY_BYTES = 4096
POLY4D_PIECE_BYTES = 4 * 8 * 4 + 4
CRAZYFLIE_MAX_PIECES = TRAJECTORY_MEMORY_BYTES // POLY4D_PIECE_BYTES
AXES = ("x", "y", "z", "yaw")
COLUMNS: tuple[str, ...] = ("Duration", *(f"{a}^{k}" for a in AXES for k in range(8)))


def _hermite_matrix(order: int) -> np.ndarray:
    """Rows: the derivatives 0..order-1 at tau = 0, then at tau = 1, of tau^k, k < 2 order."""
    n = 2 * order
    rows = []
    for at in (0.0, 1.0):
        for d in range(order):
            row = np.zeros(n)
            for k in range(d, n):
                row[k] = math.perm(k, d) * (at ** (k - d) if k > d else 1.0)
            rows.append(row)
    return np.array(rows)


_INVERSE_7 = np.linalg.inv(_hermite_matrix(4))
_INVERSE_5 = np.linalg.inv(_hermite_matrix(3))


#: Largest magnitude of a float32 (the firmware's poly4d coefficients).
FLOAT32_MAX = float(np.finfo(np.float32).max)


def piece_boundaries(t_s: np.ndarray, samples_per_piece: int = 1) -> np.ndarray:
    """Sample indices where pieces start and end: every ``samples_per_piece``-th sample and the
    last; a last piece shorter than half the one before it is merged into that one."""
    n = len(t_s)
    if n < 2:
        raise ValueError("a trajectory needs at least 2 samples")
    if samples_per_piece < 1:
        raise ValueError(f"samples_per_piece must be at least 1, got {samples_per_piece}")
    bounds = list(range(0, n - 1, samples_per_piece)) + [n - 1]
    if len(bounds) > 2:
        last = t_s[bounds[-1]] - t_s[bounds[-2]]
        before = t_s[bounds[-2]] - t_s[bounds[-3]]
        if last < 0.5 * before:
            del bounds[-2]
    return np.asarray(bounds)


def crazyflie_pieces(
    traj: DesiredTrajectory, samples_per_piece: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(durations (P,) [s], coefficients (P, 4, 8)): the pieces between the samples of
    ``piece_boundaries``; axis order x, y, z, yaw; coefficient k multiplies s^k, s in
    [0, duration]."""
    t = np.asarray(traj.t_s, float)
    if np.any(np.diff(t) <= 0):
        raise ValueError("sample times must increase strictly")
    at = piece_boundaries(t, samples_per_piece)
    return t[at[1:]] - t[at[:-1]], _pieces_between(traj, at[:-1], at[1:])


def _pieces_between(traj: DesiredTrajectory, first: np.ndarray, last: np.ndarray) -> np.ndarray:
    """Coefficients (P, 4, 8) of the Hermite pieces from sample first[i] to sample last[i]."""
    t = np.asarray(traj.t_s, float)
    h = t[last] - t[first]
    scale = h[:, None] ** np.arange(8)[None, :]  # h^k
    coefficients = np.zeros((len(h), 4, 8))
    for axis in range(3):
        p, v = traj.position[:, axis], traj.velocity[:, axis]
        a, j = traj.acceleration[:, axis], traj.jerk[:, axis]
        ends = np.stack(
            [p[first], h * v[first], h**2 * a[first], h**3 * j[first],
             p[last], h * v[last], h**2 * a[last], h**3 * j[last]], axis=1,
        )  # fmt: skip  (derivatives in tau = s / h)
        coefficients[:, axis, :] = (ends @ _INVERSE_7.T) / scale
    yaw, rate, acc = traj.yaw, traj.yaw_rate, traj.yaw_acceleration
    ends = np.stack(
        [yaw[first], h * rate[first], h**2 * acc[first],
         yaw[last], h * rate[last], h**2 * acc[last]], axis=1,
    )  # fmt: skip
    coefficients[:, 3, :6] = (ends @ _INVERSE_5.T) / scale[:, :6]
    return coefficients


def evaluate_pieces(
    durations: np.ndarray, coefficients: np.ndarray, t_s: np.ndarray, dtype: Any = np.float64
) -> np.ndarray:
    """(N, 4) x, y, z [m], yaw [rad] of the pieces at times t_s [s] from the start (clipped to
    the pieces' span), by Horner's rule in ``dtype`` (np.float32: as the firmware's polyval
    evaluates its float32 coefficients)."""
    ends = np.cumsum(durations)
    index = np.clip(np.searchsorted(ends, t_s, side="right"), 0, len(durations) - 1)
    local = np.clip(t_s - (ends[index] - durations[index]), 0.0, durations[index]).astype(dtype)
    c = coefficients[index].astype(dtype)
    value = c[:, :, 7]
    for k in range(6, -1, -1):
        value = value * local[:, None] + c[:, :, k]
    return value.astype(np.float64)


@dataclass(frozen=True)
class CrazyflieFit:
    """Pieces for the firmware and how far they stray from the tracked trajectory (the Hermite
    interpolant of every sample interval, in float64), evaluated as the firmware does (float32
    coefficients and arithmetic) on 20 points per sample interval: position [m] (Euclidean)
    and yaw [rad]. ``exact``: one piece per sample interval (the tracked interpolant, up to
    float32 rounding)."""

    durations: np.ndarray
    coefficients: np.ndarray
    samples_per_piece: int
    max_position_deviation_m: float
    max_yaw_deviation_rad: float
    exact: bool
    #: sample intervals the last piece spans (samples_per_piece, or more where a short
    #: remainder was merged into it, or fewer where the intervals ran out)
    last_piece_intervals: int

    @property
    def pieces(self) -> int:
        return len(self.durations)


def fit_crazyflie_pieces(
    traj: DesiredTrajectory, max_pieces: int = CRAZYFLIE_MAX_PIECES
) -> CrazyflieFit:
    """The pieces of the smallest samples-per-piece k whose count is at most ``max_pieces`` (k
    = 1, one piece per interval, when they fit; no sample interval is split), with their
    deviation from the tracked trajectory. Raises ValueError when a coefficient does not fit a
    float32."""
    if max_pieces < 1:
        raise ValueError(f"max_pieces must be at least 1, got {max_pieces}")
    t = np.asarray(traj.t_s, float)
    intervals = len(t) - 1
    k = 1
    while len(piece_boundaries(t, k)) - 1 > max_pieces and k < intervals:
        k += 1
    durations, coefficients = crazyflie_pieces(traj, k)
    worst = float(np.max(np.abs(coefficients)))
    if not worst <= FLOAT32_MAX:
        raise ValueError(
            f"a polynomial coefficient ({worst:.3g}) does not fit the firmware's float32 "
            f"(at most {FLOAT32_MAX:.3g}): a sample interval is too short for its pieces"
        )
    # the reference: one float64 Hermite piece per interval, whatever piece_boundaries merges
    h = np.diff(t)
    reference_pieces = _pieces_between(traj, np.arange(intervals), np.arange(1, intervals + 1))
    dense = (t[:-1, None] + h[:, None] * np.linspace(0.0, 1.0, 20)[None, :]).ravel()
    fitted = evaluate_pieces(durations, coefficients, dense - t[0], np.float32)
    reference = evaluate_pieces(h, reference_pieces, dense - t[0])
    return CrazyflieFit(
        durations,
        coefficients,
        k,
        float(np.max(np.linalg.norm(fitted[:, :3] - reference[:, :3], axis=1))),
        float(np.max(np.abs(fitted[:, 3] - reference[:, 3]))),
        exact=len(durations) == intervals,
        last_piece_intervals=int(np.diff(piece_boundaries(t, k))[-1]),
    )


def write_crazyflie_csv(
    path: str | os.PathLike[str], traj: DesiredTrajectory, max_pieces: int = CRAZYFLIE_MAX_PIECES
) -> CrazyflieFit:
    """Write ``fit_crazyflie_pieces(traj, max_pieces)`` as a uav_trajectories CSV, atomically;
    returns the fit."""
    fit = fit_crazyflie_pieces(traj, max_pieces)
    durations, coefficients = fit.durations, fit.coefficients
    with atomic_open(Path(path), "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(COLUMNS)
        for duration, piece in zip(durations, coefficients, strict=True):
            writer.writerow([repr(float(duration)), *(repr(float(c)) for c in piece.ravel())])
    return fit
