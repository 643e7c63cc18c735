"""PX4 ``TrajectorySetpoint`` rows (px4_msgs/msg/TrajectorySetpoint) of a desired trajectory.

PX4's local frame is NED (x north, y east, z down) with the body frame FRD (x forward, y right,
z down); ours is ENU with FLU. A world vector v_enu becomes v_ned = T v_enu with
T = [[0, 1, 0], [1, 0, 0], [0, 0, -1]] (T is its own inverse); the body frames differ by a half
turn about the forward axis, R_ned_frd = T R_enu_flu diag(1, -1, -1). For our yaw-only heading
psi (R_enu_flu = Rz(psi)) that gives PX4's yaw (about down, from north) = pi/2 - psi, wrapped
to [-pi, pi), and yawspeed = -yaw_rate (a turn about up is the opposite turn about down).

Columns of the CSV (the message's field names, array elements as ``name[i]``): ``timestamp``
[us] from the trajectory start (PX4 stamps messages in us), ``position[0..2]`` [m],
``velocity[0..2]`` [m/s], ``acceleration[0..2]`` [m/s^2], ``jerk[0..2]`` [m/s^3], ``yaw``
[rad], ``yawspeed`` [rad/s]: one row per sample, every value a float64 printed exactly (the
message holds float32).
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from sensiplan.atomic import atomic_open
from sensiplan.trajectory import DesiredTrajectory

#: ENU -> NED for world vectors (and NED -> ENU: T @ T = I).
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

COLUMNS: tuple[str, ...] = (
    "timestamp",
    *(f"{field}[{i}]" for field in ("position", "velocity", "acceleration", "jerk")
      for i in range(3)),
    "yaw",
    "yawspeed",
)  # fmt: skip


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle, float) + np.pi) % (2.0 * np.pi) - np.pi


def px4_yaw(yaw_enu: np.ndarray) -> np.ndarray:
    """PX4 yaw (from north, about down) of our yaw (from east, about up), in [-pi, pi)."""
    return wrap_angle(0.5 * np.pi - np.asarray(yaw_enu, float))


def trajectory_setpoints(traj: DesiredTrajectory) -> dict[str, np.ndarray]:
    """The TrajectorySetpoint fields at every sample: timestamp (T,) int us from the start,
    position, velocity, acceleration, jerk (T, 3) in NED, yaw, yawspeed (T,)."""
    t = np.asarray(traj.t_s, float) - float(traj.t_s[0])
    timestamp = np.round(t * 1e6).astype(np.int64)
    same = np.flatnonzero(np.diff(timestamp) <= 0)
    if len(same):
        k = int(same[0])
        raise ValueError(
            f"samples {k} and {k + 1} are {t[k + 1] - t[k]:.3g} s apart: PX4 timestamps count "
            "whole microseconds, so both would have the same one"
        )
    return {
        "timestamp": timestamp,
        "position": traj.position @ ENU_TO_NED.T,
        "velocity": traj.velocity @ ENU_TO_NED.T,
        "acceleration": traj.acceleration @ ENU_TO_NED.T,
        "jerk": traj.jerk @ ENU_TO_NED.T,
        "yaw": px4_yaw(traj.yaw),
        "yawspeed": -np.asarray(traj.yaw_rate, float),
    }


def write_px4_csv(path: str | os.PathLike[str], traj: DesiredTrajectory) -> Path:
    """Write the setpoints as CSV (columns in the module docstring), atomically."""
    path = Path(path)
    fields = trajectory_setpoints(traj)
    with atomic_open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(COLUMNS)
        for k in range(len(fields["timestamp"])):
            row = [str(int(fields["timestamp"][k]))]
            for name in ("position", "velocity", "acceleration", "jerk"):
                row += [repr(float(v)) for v in fields[name][k]]
            row += [repr(float(fields["yaw"][k])), repr(float(fields["yawspeed"][k]))]
            writer.writerow(row)
    return path
