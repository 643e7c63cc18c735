"""The uav_trajectories polynomial CSV of the Crazyflie high-level commander.

The desired trajectory the controller tracks is, between two samples, the degree-7 Hermite
polynomial through position, velocity, acceleration and jerk at both ends in x, y, z, and the
quintic through yaw, yaw rate and yaw acceleration in yaw (``trajectory.hermite7`` /
``hermite5``, the rollout's ``interpolate_reference``). Each sample interval is therefore one
piece of the Crazyflie's ``poly4d`` format exactly: 8 coefficients per axis (yaw's top two are
0), found here by solving the 8 (6 for yaw) end conditions in normalised time tau = s / h and
scaling the coefficient of s^k by h^-k.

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
``crazyflie_pieces`` reports the count; the CLI warns when a trajectory needs more.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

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


def crazyflie_pieces(traj: DesiredTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """(durations (P,) [s], coefficients (P, 4, 8)): piece i spans sample i to i + 1; axis
    order x, y, z, yaw; coefficient k multiplies s^k, s in [0, duration]."""
    h = np.diff(np.asarray(traj.t_s, float))
    if np.any(h <= 0):
        raise ValueError("sample times must increase strictly")
    scale = h[:, None] ** np.arange(8)[None, :]  # h^k
    coefficients = np.zeros((len(h), 4, 8))
    for axis in range(3):
        p, v = traj.position[:, axis], traj.velocity[:, axis]
        a, j = traj.acceleration[:, axis], traj.jerk[:, axis]
        ends = np.stack(
            [p[:-1], h * v[:-1], h**2 * a[:-1], h**3 * j[:-1],
             p[1:], h * v[1:], h**2 * a[1:], h**3 * j[1:]], axis=1,
        )  # fmt: skip  (derivatives in tau = s / h)
        coefficients[:, axis, :] = (ends @ _INVERSE_7.T) / scale
    yaw, rate, acc = traj.yaw, traj.yaw_rate, traj.yaw_acceleration
    ends = np.stack(
        [yaw[:-1], h * rate[:-1], h**2 * acc[:-1], yaw[1:], h * rate[1:], h**2 * acc[1:]], axis=1
    )
    coefficients[:, 3, :6] = (ends @ _INVERSE_5.T) / scale[:, :6]
    return h, coefficients


def write_crazyflie_csv(path: str | os.PathLike[str], traj: DesiredTrajectory) -> int:
    """Write the pieces as a uav_trajectories CSV, atomically; returns the number of pieces."""
    durations, coefficients = crazyflie_pieces(traj)
    with atomic_open(Path(path), "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(COLUMNS)
        for duration, piece in zip(durations, coefficients, strict=True):
            writer.writerow([repr(float(duration)), *(repr(float(c)) for c in piece.ravel())])
    return len(durations)
