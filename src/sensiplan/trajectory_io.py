"""CSV files of desired trajectories and of tubes.

Desired-trajectory CSV
----------------------
Comma-separated UTF-8 text (a leading byte-order mark, as Excel writes, is skipped; a header
separated by ';' or tabs is refused as not comma-separated). One header row, then one row per
sample. Required columns (any order)::

    t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az

with units s, m, m, m, rad, m/s, m/s, m/s, rad/s, m/s^2, m/s^2, m/s^2. Optional columns:
``jx,jy,jz`` (desired jerk, m/s^3; all three or none), ``sx,sy,sz`` (desired snap, m/s^4; all
three or none) and ``yaw_acc`` (desired yaw acceleration, rad/s^2). When they are absent they
are derived from the file:

* jerk from the reference interpolant: at each sample, the mean of the end jerks of the
  quintics through (p, v, a) of the two intervals beside it (one side at the first and last
  sample); exact when x, y, z are quintics over both intervals
  (``trajectory.interpolant_jerk_at_samples``);
* snap from the rollout's interpolant, the degree-7 Hermite through (p, v, a, jerk) (the jerk
  read or derived as above): at each sample the mean of the end snaps of the two intervals
  beside it (``trajectory.interpolant_snap_at_samples``);
* yaw_acc = finite differences of yaw_rate over t with ``numpy.gradient``: second-order
  central differences at interior samples (exact for quadratics even across the shorter last
  interval) and one-sided first-order differences at the first and last sample.

:func:`derivation_note` gives the line `sensiplan tubes` and `sensiplan simulate` print
when jerk or snap were derived (and one more when the yaw was unwrapped).

Rules a file must satisfy (each violation raises :class:`TrajectoryFileError` naming the file,
the row and the column; rows are counted as file lines, the header being row 1):

* no missing, unknown or duplicated column; every row has one cell per column;
* every cell is a finite number (no text, NaN or inf) of magnitude at most
  ``MAX_CELL_MAGNITUDE`` (1e9: a 1e308 cell passed and became inf or a 1e308 m setpoint);
* at least 2 samples;
* ``t`` starts at 0 and grows by one constant step dt = t[1] - t[0] > 0, to a relative
  tolerance of 1e-9. The LAST interval alone may be shorter than dt (but not zero): a
  steering segment ends on its exact end state, which rarely falls on the sample grid.

Blank lines and lines whose first character is ``#`` (comments) are skipped. A ``yaw`` column
that jumps by more than pi between two samples (a yaw wrapped to [-pi, pi), as atan2 gives it)
is not refused: it is unwrapped (``numpy.unwrap``) and :func:`derivation_note` says so.

Tubes CSV
---------
Header ``t``, the nominal state ``x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz`` (m, m/s, unit
quaternion scalar first, rad/s in the body frame), the nominal inputs ``u1..u4`` (squared rotor
speeds, (rad/s)^2), the position radii ``r_x,r_y,r_z`` (m), the input radii ``r_u1..r_u4``
((rad/s)^2), then the radii of the other states ``r_vx,r_vy,r_vz,r_qw,r_qx,r_qy,r_qz,
r_wx,r_wy,r_wz`` (same units as the state). For another system the state and input names
come from the system and the same pattern applies: ``t``, states, inputs, ``r_`` + the first
three (position) states, ``r_`` + inputs, ``r_`` + the remaining states. Tubes with an
orientation tube end with ``r_rot_x,r_rot_y,r_rot_z`` [rad]: the radii of the body-frame
rotation vector of the pose deviation (`sensiplan.sensitivity.pose_tube_radii`); they are
optional when reading.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from sensiplan.atomic import atomic_open
from sensiplan.trajectory import (
    DesiredTrajectory,
    interpolant_jerk_at_samples,
    interpolant_snap_at_samples,
)

REQUIRED_TRAJECTORY_COLUMNS: tuple[str, ...] = (
    "t", "x", "y", "z", "yaw", "vx", "vy", "vz", "yaw_rate", "ax", "ay", "az",
)
JERK_COLUMNS: tuple[str, ...] = ("jx", "jy", "jz")
YAW_ACCELERATION_COLUMN = "yaw_acc"
SNAP_COLUMNS: tuple[str, ...] = ("sx", "sy", "sz")
OPTIONAL_TRAJECTORY_COLUMNS: tuple[str, ...] = (
    *JERK_COLUMNS, YAW_ACCELERATION_COLUMN, *SNAP_COLUMNS,
)

QUADROTOR_STATE_COLUMNS: tuple[str, ...] = (
    "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
)
QUADROTOR_INPUT_COLUMNS: tuple[str, ...] = ("u1", "u2", "u3", "u4")

# Relative tolerance on the constant time step.
TIME_STEP_RTOL = 1e-9
#: The largest magnitude a CSV cell may have (any column; see the module docstring).
MAX_CELL_MAGNITUDE = 1e9


class TrajectoryFileError(ValueError):
    """A trajectory or tubes CSV file that cannot be used; the message names file, row, column."""


class TubesLike(Protocol):
    """What :func:`write_tubes_csv` needs: ``sensitivity.tubes.Tubes`` satisfies it."""

    t_s: np.ndarray
    q: np.ndarray
    u: np.ndarray
    r_q: np.ndarray
    r_u: np.ndarray


@dataclass(frozen=True)
class TubeTable:
    """Tubes as stored in a CSV file (no Pi / Theta).

    t_s (T,) [s]; q (T, nq) nominal state; u (T, nu) nominal input; r_q (T, nq) state radii
    (same units as q); r_u (T, nu) input radii (same units as u); state_names, input_names;
    r_rot (T, 3) [rad] body rotation-vector radii or None.
    """

    t_s: np.ndarray
    q: np.ndarray
    u: np.ndarray
    r_q: np.ndarray
    r_u: np.ndarray
    state_names: tuple[str, ...] = QUADROTOR_STATE_COLUMNS
    input_names: tuple[str, ...] = QUADROTOR_INPUT_COLUMNS
    r_rot: np.ndarray | None = None  # (T, 3) [rad] orientation radii, None when not in the file


# ----------------------------------------------------------------------------------------------
# Low-level CSV reading shared by both file kinds.


@dataclass(frozen=True)
class _CsvTable:
    header: list[str]
    header_line: int
    rows: list[list[float]]
    lines: list[int]  # file line number of each row


def _parse_numeric_csv(path: Path, required: Sequence[str] = ()) -> _CsvTable:
    """Read a CSV of numbers; every error names the file, the line and the column. A header
    that lacks some of the ``required`` columns and holds a ';' or a tab is refused at once
    (not cell by cell): the file is not comma-separated."""
    try:
        # utf-8-sig: a byte-order mark (as Excel writes one) is not part of the first name.
        handle = open(path, newline="", encoding="utf-8-sig")
    except FileNotFoundError as exc:
        raise TrajectoryFileError(f"{path}: file not found") from exc
    except OSError as exc:
        raise TrajectoryFileError(f"{path}: cannot be read ({exc.strerror})") from exc
    header: list[str] | None = None
    header_line = 0
    rows: list[list[float]] = []
    lines: list[int] = []
    with handle:
        reader = csv.reader(handle)
        try:
            for cells in reader:
                line = reader.line_num
                if not cells or all(not c.strip() for c in cells):
                    continue
                if cells[0].lstrip().startswith("#"):
                    continue
                if header is None:
                    header = [c.strip() for c in cells]
                    header_line = line
                    _check_delimiter(path, header, header_line, required)
                    continue
                if len(cells) != len(header):
                    raise TrajectoryFileError(
                        f"{path}: row {line} has {len(cells)} cells, the header (row "
                        f"{header_line}) has {len(header)} columns"
                    )
                values = []
                for name, cell in zip(header, cells, strict=True):
                    text = cell.strip()
                    try:
                        value = float(text)
                    except ValueError:
                        raise TrajectoryFileError(
                            f"{path}: row {line}, column '{name}': {text!r} is not a number"
                        ) from None
                    if not math.isfinite(value):
                        raise TrajectoryFileError(
                            f"{path}: row {line}, column '{name}': value {text!r} is not finite"
                        )
                    if abs(value) > MAX_CELL_MAGNITUDE:
                        raise TrajectoryFileError(
                            f"{path}: row {line}, column '{name}': value {text!r} is beyond "
                            f"+-{MAX_CELL_MAGNITUDE:g} (no quantity of a trajectory or its "
                            "tubes is that large)"
                        )
                    values.append(value)
                rows.append(values)
                lines.append(line)
        except UnicodeDecodeError as exc:
            raise TrajectoryFileError(f"{path}: not a UTF-8 text file ({exc.reason})") from exc
        except csv.Error as exc:
            raise TrajectoryFileError(f"{path}: row {reader.line_num}: bad CSV ({exc})") from exc
    if header is None:
        raise TrajectoryFileError(f"{path}: empty file (no header row, no samples)")
    return _CsvTable(header=header, header_line=header_line, rows=rows, lines=lines)


def _check_delimiter(path: Path, header: list[str], line: int, required: Sequence[str]) -> None:
    missing = [name for name in required if name not in header]
    text = ",".join(header)
    separator = next((name for char, name in ((";", "';'"), ("\t", "tabs")) if char in text),
                     None)
    if missing and separator is not None:
        raise TrajectoryFileError(
            f"{path}: row {line} (header): lacks the required columns {','.join(missing)}; "
            f"the file must be comma-separated (this header is separated by {separator})"
        )


def _check_columns(
    path: Path, table: _CsvTable, required: Sequence[str], optional: Sequence[str]
) -> None:
    seen: set[str] = set()
    allowed = set(required) | set(optional)
    for index, name in enumerate(table.header, start=1):
        if name in seen:
            raise TrajectoryFileError(
                f"{path}: row {table.header_line}, column {index}: duplicated column '{name}'"
            )
        seen.add(name)
        if name not in allowed:
            raise TrajectoryFileError(
                f"{path}: row {table.header_line}, column {index}: unknown column '{name}' "
                f"(expected {','.join(required)}"
                + (f" and optionally {','.join(optional)})" if optional else ")")
            )
    missing = [name for name in required if name not in seen]
    if missing:
        raise TrajectoryFileError(
            f"{path}: row {table.header_line} (header): missing column(s) {', '.join(missing)}"
        )


def _check_time_column(path: Path, t: np.ndarray, lines: list[int]) -> None:
    """t starts at 0, constant step, the last interval may be shorter (never zero)."""
    if len(t) < 2:
        raise TrajectoryFileError(
            f"{path}: {len(t)} sample row(s); a trajectory needs at least 2"
        )
    dt = t[1] - t[0]
    if not dt > 0.0:
        raise TrajectoryFileError(
            f"{path}: row {lines[1]}, column 't': value {float(t[1])!r} does not increase from "
            f"the previous row ({float(t[0])!r})"
        )
    tol = TIME_STEP_RTOL * dt
    if abs(t[0]) > tol:
        raise TrajectoryFileError(
            f"{path}: row {lines[0]}, column 't': value {float(t[0])!r}; time must start at 0"
        )
    last = len(t) - 1
    for i in range(1, len(t)):
        step = t[i] - t[i - 1]
        # Rounding of the printed times adds an absolute error proportional to |t|.
        tol_i = tol + 8.0 * np.finfo(float).eps * abs(t[i])
        if not step > 0.0:
            raise TrajectoryFileError(
                f"{path}: row {lines[i]}, column 't': value {float(t[i])!r} does not increase from "
                f"the previous row ({float(t[i - 1])!r})"
            )
        if i == last and step <= dt + tol_i:
            continue  # a shorter final interval is allowed (exact end state)
        if abs(step - dt) > tol_i:
            raise TrajectoryFileError(
                f"{path}: row {lines[i]}, column 't': value {float(t[i])!r} gives a step of "
                f"{step:.12g} s, the file's step is {dt:.12g} s (uneven time step; only the "
                f"last interval may be shorter)"
            )


# ----------------------------------------------------------------------------------------------
# Desired trajectories.


def _check_triplet(path: Path, table: _CsvTable, columns: Sequence[str], what: str) -> bool:
    """Whether the three columns are present; a partial set is refused (header row named)."""
    present = [c for c in columns if c in table.header]
    if present and len(present) != len(columns):
        missing = [c for c in columns if c not in table.header]
        raise TrajectoryFileError(
            f"{path}: row {table.header_line} (header): {what} columns must come as "
            f"{','.join(columns)} together; missing {', '.join(missing)}"
        )
    return bool(present)


def read_desired_trajectory_and_derived(
    path: str | os.PathLike[str],
) -> tuple[DesiredTrajectory, tuple[str, ...]]:
    """Read a desired-trajectory CSV (format in the module docstring) and name what was derived
    rather than read: a subset of ("jerk", "snap", "yaw_acc", "yaw_unwrapped"), in that order
    ("yaw_unwrapped": the yaw column jumped by more than pi between samples and was unwrapped).

    Raises TrajectoryFileError with the file, row and column of the first problem found.
    """
    path = Path(path)
    table = _parse_numeric_csv(path, REQUIRED_TRAJECTORY_COLUMNS)
    _check_columns(path, table, REQUIRED_TRAJECTORY_COLUMNS, OPTIONAL_TRAJECTORY_COLUMNS)
    has_jerk = _check_triplet(path, table, JERK_COLUMNS, "jerk")
    has_snap = _check_triplet(path, table, SNAP_COLUMNS, "snap")
    data = np.asarray(table.rows, dtype=float).reshape(len(table.rows), len(table.header))
    col = {name: data[:, i] for i, name in enumerate(table.header)}
    t = col["t"]
    _check_time_column(path, t, table.lines)
    t = t - t[0]  # exactly 0 at the start (within tolerance already)
    triplet = lambda names: np.stack([col[n] for n in names], axis=1)  # noqa: E731
    position, velocity = triplet(("x", "y", "z")), triplet(("vx", "vy", "vz"))
    acceleration = triplet(("ax", "ay", "az"))
    derived = []
    if has_jerk:
        jerk = triplet(JERK_COLUMNS)
    else:
        jerk = interpolant_jerk_at_samples(t, position, velocity, acceleration)
        derived.append("jerk")
    if has_snap:
        snap = triplet(SNAP_COLUMNS)
    else:
        snap = interpolant_snap_at_samples(t, position, velocity, acceleration, jerk)
        derived.append("snap")
    if YAW_ACCELERATION_COLUMN in col:
        yaw_acceleration = col[YAW_ACCELERATION_COLUMN]
    else:
        yaw_acceleration = np.gradient(col["yaw_rate"], t)
        derived.append("yaw_acc")
    yaw = col["yaw"]
    if np.any(np.abs(np.diff(yaw)) > math.pi):
        # wrapped to [-pi, pi) (an atan2): a jump of more than pi in one sample is no turn the
        # robot can make, and the feed-forward would chase it (tubes of metres)
        yaw = np.unwrap(yaw)
        derived.append("yaw_unwrapped")
    traj = DesiredTrajectory(
        t_s=t,
        position=position,
        velocity=velocity,
        acceleration=acceleration,
        jerk=jerk,
        yaw=yaw,
        yaw_rate=col["yaw_rate"],
        yaw_acceleration=yaw_acceleration,
        snap=snap,
    )
    return traj, tuple(derived)


def read_desired_trajectory(path: str | os.PathLike[str]) -> DesiredTrajectory:
    """Read a desired-trajectory CSV (format in the module docstring).

    Raises TrajectoryFileError with the file, row and column of the first problem found.
    """
    return read_desired_trajectory_and_derived(path)[0]


def derivation_note(path: str | os.PathLike[str]) -> str | None:
    """One line saying that the file gives no jerk and/or snap and where the feed-forward takes
    them from (the reference interpolant; module docstring), or None when both are in the file.
    The file must be readable (read it with read_desired_trajectory first)."""
    found = read_desired_trajectory_and_derived(path)[1]
    unwrapped = (
        f"note: {path}: the yaw column jumps by more than pi between samples (wrapped to "
        "[-pi, pi)?); it was unwrapped (numpy.unwrap) into a continuous yaw"
        if "yaw_unwrapped" in found else None
    )
    derived = [d for d in found if d in ("jerk", "snap")]
    if not derived:
        return unwrapped
    columns = " or ".join(
        ",".join(JERK_COLUMNS if d == "jerk" else SNAP_COLUMNS) for d in derived
    )
    how = {
        "jerk": "jerk: mean at each sample of the end jerks of the quintics through p, v, a "
        "of the two intervals beside it",
        "snap": "snap: the same mean of the end snaps of the degree-7 Hermite through p, v, a, "
        "jerk",
    }
    note = (
        f"note: {path} has no {columns} columns; the feed-forward takes "
        f"{' and '.join(derived)} from the reference interpolant "
        f"({'; '.join(how[d] for d in derived)})"
    )
    return note if unwrapped is None else f"{unwrapped}\n{note}"


def _write_rows_atomic(path: Path, header: Sequence[str], data: np.ndarray) -> None:
    """Write a header and float rows (shortest exact repr) via a temp file + os.replace."""
    with atomic_open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(header)
        for row in data:
            writer.writerow([repr(float(v)) for v in row])


def write_desired_trajectory(path: str | os.PathLike[str], traj: DesiredTrajectory) -> None:
    """Write ``traj`` as a desired-trajectory CSV with all optional columns
    (jx,jy,jz,yaw_acc,sx,sy,sz), so that reading it back gives the same trajectory exactly.
    Written atomically."""
    t = np.asarray(traj.t_s, dtype=float)
    if t.shape[0] < 1:
        raise ValueError("cannot write an empty trajectory")
    t = t - t[0]
    columns = [
        t,
        traj.position[:, 0], traj.position[:, 1], traj.position[:, 2],
        traj.yaw,
        traj.velocity[:, 0], traj.velocity[:, 1], traj.velocity[:, 2],
        traj.yaw_rate,
        traj.acceleration[:, 0], traj.acceleration[:, 1], traj.acceleration[:, 2],
        traj.jerk[:, 0], traj.jerk[:, 1], traj.jerk[:, 2],
        traj.yaw_acceleration,
        traj.snap[:, 0], traj.snap[:, 1], traj.snap[:, 2],
    ]
    header = [*REQUIRED_TRAJECTORY_COLUMNS, *JERK_COLUMNS, YAW_ACCELERATION_COLUMN, *SNAP_COLUMNS]
    _write_rows_atomic(Path(path), header, np.stack(columns, axis=1))


# ----------------------------------------------------------------------------------------------
# Tubes.


ORIENTATION_RADIUS_COLUMNS = ("r_rot_x", "r_rot_y", "r_rot_z")


def tubes_csv_columns(
    state_names: Sequence[str] = QUADROTOR_STATE_COLUMNS,
    input_names: Sequence[str] = QUADROTOR_INPUT_COLUMNS,
    num_position_states: int = 3,
) -> list[str]:
    """The TUBES.csv header for these state and input names (pattern in the module docstring)."""
    position = list(state_names[:num_position_states])
    others = list(state_names[num_position_states:])
    return (
        ["t", *state_names, *input_names]
        + [f"r_{n}" for n in position]
        + [f"r_{n}" for n in input_names]
        + [f"r_{n}" for n in others]
    )


def write_tubes_csv(
    path: str | os.PathLike[str],
    tubes: TubesLike,
    state_names: Sequence[str] = QUADROTOR_STATE_COLUMNS,
    input_names: Sequence[str] = QUADROTOR_INPUT_COLUMNS,
    r_rot: np.ndarray | None = None,
) -> None:
    """Write tubes (t_s, q, u, r_q, r_u) as TUBES.csv, atomically (columns: module docstring).

    The first three states are taken as the position (the quadrotor's x, y, z). r_rot (T, 3)
    [rad], when given, adds the orientation radii columns r_rot_x, r_rot_y, r_rot_z.
    """
    t = np.asarray(tubes.t_s, dtype=float)
    q = np.asarray(tubes.q, dtype=float)
    u = np.asarray(tubes.u, dtype=float)
    r_q = np.asarray(tubes.r_q, dtype=float)
    r_u = np.asarray(tubes.r_u, dtype=float)
    n = t.shape[0]
    nq, nu = len(state_names), len(input_names)
    for name, value, shape in (
        ("q", q, (n, nq)), ("u", u, (n, nu)), ("r_q", r_q, (n, nq)), ("r_u", r_u, (n, nu)),
    ):
        if value.shape != shape:
            raise ValueError(f"tubes.{name} has shape {value.shape}, expected {shape}")
    header = tubes_csv_columns(state_names, input_names)
    others = r_q[:, 3:]
    if others.size and np.all(np.isnan(others)):
        # An estimator that predicts only the position radii (the GRU): the further radius
        # columns are optional and left out rather than written as NaN.
        data = np.concatenate([t[:, None], q, u, r_q[:, :3], r_u], axis=1)
        header = header[: data.shape[1]]
    else:
        data = np.concatenate([t[:, None], q, u, r_q[:, :3], r_u, others], axis=1)
    if r_rot is not None:
        r_rot = np.asarray(r_rot, dtype=float)
        if r_rot.shape != (n, 3):
            raise ValueError(f"r_rot has shape {r_rot.shape}, expected {(n, 3)}")
        data = np.concatenate([data, r_rot], axis=1)
        header = [*header, *ORIENTATION_RADIUS_COLUMNS]
    _write_rows_atomic(Path(path), header, data)


def read_tubes_csv(
    path: str | os.PathLike[str],
    state_names: Sequence[str] = QUADROTOR_STATE_COLUMNS,
    input_names: Sequence[str] = QUADROTOR_INPUT_COLUMNS,
) -> TubeTable:
    """Read a TUBES.csv written by :func:`write_tubes_csv` (columns in any order; the radius
    columns beyond r_x, r_y, r_z may be absent, and are then NaN in ``r_q``).

    Checks the columns and that every cell is a finite number and t strictly increases;
    raises TrajectoryFileError naming file, row and column otherwise.
    """
    path = Path(path)
    expected = tubes_csv_columns(state_names, input_names)
    further = [f"r_{n}" for n in state_names[3:]]  # optional: absent for position-only tubes
    optional = further + list(ORIENTATION_RADIUS_COLUMNS)
    required = [c for c in expected if c not in further]
    table = _parse_numeric_csv(path, required)
    _check_columns(path, table, required, optional)
    if len(table.rows) < 1:
        raise TrajectoryFileError(f"{path}: no sample rows after the header")
    data = np.asarray(table.rows, dtype=float).reshape(len(table.rows), len(table.header))
    col = {name: data[:, i] for i, name in enumerate(table.header)}
    t = col["t"]
    for i in range(1, len(t)):
        if not t[i] > t[i - 1]:
            raise TrajectoryFileError(
                f"{path}: row {table.lines[i]}, column 't': value {float(t[i])!r} does not "
                f"increase from the previous row ({float(t[i - 1])!r})"
            )

    def stack(names: Sequence[str]) -> np.ndarray:
        nan = np.full(len(t), np.nan)
        return np.stack([col.get(n, nan) for n in names], axis=1)

    return TubeTable(
        t_s=t,
        q=stack(state_names),
        u=stack(input_names),
        r_q=stack([f"r_{n}" for n in state_names]),
        r_u=stack([f"r_{n}" for n in input_names]),
        state_names=tuple(state_names),
        input_names=tuple(input_names),
        r_rot=(
            stack(ORIENTATION_RADIUS_COLUMNS)
            if all(c in col for c in ORIENTATION_RADIUS_COLUMNS)
            else None
        ),
    )
