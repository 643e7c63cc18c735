"""Desired-trajectory and tubes CSV files: round trips and every refusal (issue 2 item 7)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.trajectory import DesiredTrajectory
from sensiplan.trajectory_io import (
    REQUIRED_TRAJECTORY_COLUMNS,
    TrajectoryFileError,
    TubeTable,
    read_desired_trajectory,
    read_tubes_csv,
    tubes_csv_columns,
    write_desired_trajectory,
    write_tubes_csv,
)


def _random_trajectory(seed: int, num_samples: int = 9, last_interval_s: float = 0.05):
    rng = np.random.default_rng(seed)
    t = np.arange(num_samples) * 0.05
    t[-1] = t[-2] + last_interval_s
    return DesiredTrajectory(
        t_s=t,
        position=rng.normal(size=(num_samples, 3)),
        velocity=rng.normal(size=(num_samples, 3)),
        acceleration=rng.normal(size=(num_samples, 3)),
        jerk=rng.normal(size=(num_samples, 3)),
        yaw=rng.normal(size=num_samples),
        yaw_rate=rng.normal(size=num_samples),
        yaw_acceleration=rng.normal(size=num_samples),
        snap=rng.normal(size=(num_samples, 3)),
    )


def _assert_same_trajectory(a: DesiredTrajectory, b: DesiredTrajectory) -> None:
    for name in ("t_s", "position", "velocity", "acceleration", "jerk", "yaw", "yaw_rate",
                 "yaw_acceleration", "snap"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_desired_trajectory_round_trip_is_exact(tmp_path: Path) -> None:
    traj = _random_trajectory(seed=1, last_interval_s=0.0173)
    path = tmp_path / "traj.csv"
    write_desired_trajectory(path, traj)
    assert path.read_text().splitlines()[0] == (
        "t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az,jx,jy,jz,yaw_acc,sx,sy,sz"
    )
    _assert_same_trajectory(read_desired_trajectory(path), traj)
    # Writing what was read gives the same bytes.
    again = tmp_path / "again.csv"
    write_desired_trajectory(again, read_desired_trajectory(path))
    assert again.read_bytes() == path.read_bytes()


def _write_minimal_csv(path: Path, t: np.ndarray, columns: dict[str, np.ndarray]) -> None:
    header = list(REQUIRED_TRAJECTORY_COLUMNS)
    lines = [",".join(header)]
    for i, ti in enumerate(t):
        lines.append(",".join([f"{ti:.6f}"] + [repr(float(columns[c][i])) for c in header[1:]]))
    path.write_text("\n".join(lines) + "\n")


def _polynomial_columns(t: np.ndarray, coeffs: np.ndarray) -> dict[str, np.ndarray]:
    """x, y, z (polynomials, coefficients highest first, one column each) and their v, a, j, s
    at t, under the CSV's column names (jerk and snap as jx..jz, sx..sz)."""
    names = (("x", "y", "z"), ("vx", "vy", "vz"), ("ax", "ay", "az"), ("jx", "jy", "jz"),
             ("sx", "sy", "sz"))
    cols = {}
    for axis in range(3):
        c = coeffs[:, axis]
        for group in names:
            cols[group[axis]] = np.polyval(c, t)
            c = np.polyder(c)
    return cols


def test_missing_jerk_and_snap_come_from_the_interpolant(tmp_path: Path) -> None:
    """Without jx..jz and sx..sz: jerk from the quintics through p, v, a of the intervals
    beside each sample, snap from the degree-7 Hermite through p, v, a, jerk: both exact for a
    quintic (every sample, the ends and the shorter last interval included); with the jerk in
    the file, the snap is exact for a degree-7 polynomial. yaw_acc still comes from finite
    differences of yaw_rate (exact at interior samples for a quadratic yaw rate)."""
    from sensiplan.trajectory_io import derivation_note, read_desired_trajectory_and_derived

    rng = np.random.default_rng(2)
    t = np.array([0.0, 0.05, 0.10, 0.15, 0.20, 0.23])
    quintic = np.concatenate([np.zeros((2, 3)), rng.normal(size=(6, 3))])
    cols = _polynomial_columns(t, quintic)
    cols.update(yaw=np.zeros_like(t), yaw_rate=0.2 - 0.7 * t**2)
    path = tmp_path / "minimal.csv"
    _write_minimal_csv(path, t, cols)
    traj, derived = read_desired_trajectory_and_derived(path)
    assert derived == ("jerk", "snap", "yaw_acc")
    for name, got, group in (("jerk", traj.jerk, "j"), ("snap", traj.snap, "s")):
        want = np.stack([cols[f"{group}{c}"] for c in "xyz"], axis=1)
        assert_close(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max(), what=name)
    assert_close(traj.yaw_acceleration[1:-1], -1.4 * t[1:-1], rtol=1e-9, what="interior yaw acc")
    assert_close(traj.t_s, t, rtol=0, atol=1e-15, what="t")
    note = derivation_note(path)
    assert note is not None and "\n" not in note
    assert str(path) in note and "jx,jy,jz or sx,sy,sz" in note
    assert "jerk and snap from the reference interpolant" in note

    # degree 7 with its jerk in the file: the snap is the interpolant's, exact
    septic = rng.normal(size=(8, 3))
    cols = _polynomial_columns(t, septic)
    cols.update(yaw=np.zeros_like(t), yaw_rate=np.zeros_like(t))
    header = [*REQUIRED_TRAJECTORY_COLUMNS, "jx", "jy", "jz", "yaw_acc"]
    cols["yaw_acc"] = np.zeros_like(t)
    lines = [",".join(header)] + [",".join([f"{ti:.6f}"] + [repr(float(cols[c][i]))
                                                          for c in header[1:]])
                                  for i, ti in enumerate(t)]
    path = tmp_path / "with_jerk.csv"
    path.write_text("\n".join(lines) + "\n")
    traj, derived = read_desired_trajectory_and_derived(path)
    assert derived == ("snap",)
    want = np.stack([cols[f"s{c}"] for c in "xyz"], axis=1)
    assert_close(traj.snap, want, rtol=1e-8, atol=1e-8 * np.abs(want).max(), what="snap")
    note = derivation_note(path)
    assert "has no sx,sy,sz columns" in note and "takes snap from the reference" in note
    # a file with every column needs no note
    full = tmp_path / "full.csv"
    write_desired_trajectory(full, traj)
    assert derivation_note(full) is None


def test_derived_jerk_and_snap_converge_on_a_smooth_trajectory(tmp_path: Path) -> None:
    """On sines (not polynomials) the derived jerk and snap approach the exact ones as the
    sample step shrinks: halving it divides the worst error by more than 4 (measured: jerk
    5.9e-4 -> 7.6e-5 m/s^3, snap 2.2e-5 -> 1.4e-6 m/s^4 from 0.1 s to 0.05 s; the finite
    differences of the acceleration used before were 0.81 -> 0.42 m/s^3, first order at the
    ends)."""
    from sensiplan.trajectory import interpolant_jerk_at_samples, interpolant_snap_at_samples

    errors = []
    for dt in (0.1, 0.05):
        t = np.arange(0.0, 2.0 + 1e-9, dt)
        w = np.array([1.3, 2.1, 0.7])
        p, v, a = np.sin(w * t[:, None]), w * np.cos(w * t[:, None]), -w**2 * np.sin(w * t[:, None])
        j, s = -w**3 * np.cos(w * t[:, None]), w**4 * np.sin(w * t[:, None])
        jerk = interpolant_jerk_at_samples(t, p, v, a)
        snap = interpolant_snap_at_samples(t, p, v, a, j)
        errors.append((np.abs(jerk - j).max(), np.abs(snap - s).max()))
    (j1, s1), (j2, s2) = errors
    assert j2 < j1 / 4 and s2 < s1 / 4, errors
    assert j2 < 2e-4 and s2 < 1e-5, errors


def test_comments_and_blank_lines_are_skipped_and_column_order_is_free(tmp_path: Path) -> None:
    header = list(reversed(REQUIRED_TRAJECTORY_COLUMNS))
    rows = []
    for i in range(3):
        values = {c: 0.0 for c in header}
        values["t"] = 0.1 * i
        values["x"] = 1.0 + i
        rows.append(",".join(str(values[c]) for c in header))
    path = tmp_path / "reordered.csv"
    path.write_text("# made by hand\n" + ",".join(header) + "\n" + rows[0] + "\n\n"
                    + rows[1] + "\n" + rows[2] + "\n")
    traj = read_desired_trajectory(path)
    assert_close(traj.position[:, 0], [1.0, 2.0, 3.0], what="x")
    assert_close(traj.t_s, [0.0, 0.1, 0.2], rtol=1e-12, what="t")


def _good_rows(num_rows: int = 4) -> tuple[list[str], list[list[str]]]:
    header = list(REQUIRED_TRAJECTORY_COLUMNS)
    rows = []
    for i in range(num_rows):
        row = ["0"] * len(header)
        row[0] = f"{0.05 * i:.2f}"
        rows.append(row)
    return header, rows


def _write(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    path.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")
    return path


def _refusal(path: Path) -> str:
    with pytest.raises(TrajectoryFileError) as info:
        read_desired_trajectory(path)
    message = str(info.value)
    assert str(path) in message, message
    return message


def test_missing_column_is_named(tmp_path: Path) -> None:
    header, rows = _good_rows()
    index = header.index("vy")
    header.pop(index)
    for row in rows:
        row.pop(index)
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 1" in message and "missing column" in message and "vy" in message


def test_unknown_and_duplicated_columns_are_named(tmp_path: Path) -> None:
    header, rows = _good_rows()
    message = _refusal(_write(tmp_path / "a.csv", [*header, "speed"], [r + ["1"] for r in rows]))
    assert "row 1, column 13" in message and "unknown column 'speed'" in message
    message = _refusal(_write(tmp_path / "b.csv", [*header, "x"], [r + ["1"] for r in rows]))
    assert "row 1, column 13" in message and "duplicated column 'x'" in message


def test_partial_jerk_and_snap_columns_are_refused(tmp_path: Path) -> None:
    header, rows = _good_rows()
    message = _refusal(_write(tmp_path / "a.csv", [*header, "jx"], [r + ["1"] for r in rows]))
    assert "jy" in message and "jz" in message and "row 1" in message
    message = _refusal(_write(tmp_path / "b.csv", [*header, "sz", "sx"],
                              [r + ["1", "2"] for r in rows]))
    assert "snap columns" in message and "missing sy" in message and "row 1" in message


def test_bad_snap_cell_is_named(tmp_path: Path) -> None:
    header, rows = _good_rows()
    header = [*header, "sx", "sy", "sz"]
    rows = [r + ["0", "0", "0"] for r in rows]
    rows[1][header.index("sy")] = "steep"
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 3, column 'sy'" in message and "'steep' is not a number" in message


def test_non_numeric_cell_is_named(tmp_path: Path) -> None:
    header, rows = _good_rows()
    rows[2][header.index("az")] = "fast"
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 4, column 'az'" in message and "'fast' is not a number" in message


@pytest.mark.parametrize("bad", ["nan", "NaN", "inf", "-Infinity"])
def test_nan_and_inf_are_named(tmp_path: Path, bad: str) -> None:
    header, rows = _good_rows()
    rows[1][header.index("yaw")] = bad
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 3, column 'yaw'" in message and "not finite" in message


def test_time_must_start_at_zero(tmp_path: Path) -> None:
    header, rows = _good_rows()
    for i, row in enumerate(rows):
        row[0] = f"{0.05 * (i + 1):.2f}"
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 2, column 't'" in message and "start at 0" in message


def test_uneven_step_is_named(tmp_path: Path) -> None:
    header, rows = _good_rows(5)
    rows[2][0] = "0.11"
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 4, column 't'" in message and "uneven time step" in message
    assert "value 0.11 gives" in message and "np.float64" not in message  # plain numbers


def test_non_increasing_time_is_named(tmp_path: Path) -> None:
    header, rows = _good_rows(4)
    rows[3][0] = rows[2][0]
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 5, column 't'" in message and "does not increase" in message
    assert "np.float64" not in message and "(0.1)" in message
    header, rows = _good_rows(4)
    rows[1][0] = "0"
    message = _refusal(_write(tmp_path / "b.csv", header, rows))
    assert "row 3, column 't'" in message and "does not increase" in message


def test_shorter_last_interval_is_accepted_but_not_a_longer_one(tmp_path: Path) -> None:
    header, rows = _good_rows(4)
    rows[3][0] = "0.12"
    traj = read_desired_trajectory(_write(tmp_path / "short.csv", header, rows))
    assert_close(traj.intervals_s(), [0.05, 0.05, 0.02], rtol=1e-12, what="intervals")
    rows[3][0] = "0.16"
    message = _refusal(_write(tmp_path / "long.csv", header, rows))
    assert "row 5, column 't'" in message and "uneven time step" in message


def test_too_few_rows_and_empty_file(tmp_path: Path) -> None:
    header, rows = _good_rows(1)
    message = _refusal(_write(tmp_path / "one.csv", header, rows))
    assert "1 sample row" in message and "at least 2" in message
    message = _refusal(_write(tmp_path / "none.csv", header, []))
    assert "0 sample row" in message
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    assert "empty file" in _refusal(empty)
    missing = tmp_path / "does_not_exist.csv"
    assert "file not found" in _refusal(missing)


def test_ragged_row_is_named(tmp_path: Path) -> None:
    header, rows = _good_rows(3)
    rows[1] = rows[1][:-2]
    message = _refusal(_write(tmp_path / "a.csv", header, rows))
    assert "row 3 has 10 cells" in message


def test_tubes_csv_round_trip_and_columns(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 7
    table = TubeTable(
        t_s=np.arange(n) * 0.05,
        q=rng.normal(size=(n, 13)),
        u=rng.uniform(3000, 6000, size=(n, 4)),
        r_q=rng.uniform(0, 1e-2, size=(n, 13)),
        r_u=rng.uniform(0, 100, size=(n, 4)),
    )
    path = tmp_path / "tubes.csv"
    write_tubes_csv(path, table)
    header = path.read_text().splitlines()[0].split(",")
    assert header[:25] == (
        "t,x,y,z,vx,vy,vz,qw,qx,qy,qz,wx,wy,wz,u1,u2,u3,u4,r_x,r_y,r_z,r_u1,r_u2,r_u3,r_u4"
    ).split(",")
    assert header == tubes_csv_columns()
    assert header[25:] == ["r_vx", "r_vy", "r_vz", "r_qw", "r_qx", "r_qy", "r_qz",
                           "r_wx", "r_wy", "r_wz"]
    back = read_tubes_csv(path)
    for name in ("t_s", "q", "u", "r_q", "r_u"):
        np.testing.assert_array_equal(getattr(back, name), getattr(table, name), err_msg=name)


def test_tubes_csv_refusals(tmp_path: Path) -> None:
    n = 3
    table = TubeTable(
        t_s=np.arange(n) * 0.05, q=np.zeros((n, 13)), u=np.zeros((n, 4)),
        r_q=np.zeros((n, 13)), r_u=np.zeros((n, 4)),
    )
    path = tmp_path / "tubes.csv"
    write_tubes_csv(path, table)
    lines = path.read_text().splitlines()
    cells = lines[2].split(",")
    cells[lines[0].split(",").index("r_u3")] = "oops"
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([lines[0], lines[1], ",".join(cells), lines[3]]) + "\n")
    with pytest.raises(TrajectoryFileError, match=r"row 3, column 'r_u3': 'oops'"):
        read_tubes_csv(bad)
    with pytest.raises(ValueError, match="tubes.u has shape"):
        write_tubes_csv(tmp_path / "x.csv", TubeTable(
            t_s=table.t_s, q=table.q, u=np.zeros((n, 3)), r_q=table.r_q, r_u=table.r_u))


def test_atomic_writes_leave_no_temp_file_and_usual_permissions(tmp_path):
    import os
    import stat

    import pytest

    from sensiplan.atomic import atomic_open

    target = tmp_path / "out" / "result.json"
    with atomic_open(target, "w") as handle:
        handle.write("{}")
    assert target.read_text() == "{}"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    with pytest.raises(RuntimeError):
        with atomic_open(target, "w") as handle:
            handle.write("half")
            raise RuntimeError("killed")
    assert target.read_text() == "{}"  # the old file survives a failed write
    assert sorted(p.name for p in target.parent.iterdir()) == ["result.json"]


def test_atomic_write_fsyncs_the_file_before_the_rename_and_the_folder_after(
    tmp_path, monkeypatch
):
    import os
    import stat

    from sensiplan.atomic import atomic_open

    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        kind = "folder" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file"
        events.append(("fsync", kind))
        real_fsync(fd)

    def replace(src, dst) -> None:
        events.append(("replace", os.path.basename(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    with atomic_open(tmp_path / "a.json", "w") as handle:
        handle.write("{}")
    assert events == [("fsync", "file"), ("replace", "a.json"), ("fsync", "folder")]
    assert (tmp_path / "a.json").read_text() == "{}"


def test_a_wrapped_yaw_is_read_unwrapped_with_a_note(tmp_path, capsys) -> None:
    """A review's hover turning from 2.8 rad at 0.3 rad/s, written with its yaw wrapped to
    [-pi, pi) (as atan2 gives it), gave 25 m tubes: the file's jump of nearly 2 pi in one sample
    was chased by the feed-forward. Read, it equals the unwrapped file, with a note; `tubes` on
    both gives the same radii (tens of mm)."""
    from sensiplan.cli import main
    from sensiplan.trajectory_io import derivation_note, read_desired_trajectory_and_derived

    t = np.arange(0.0, 2.0 + 1e-9, 0.05)
    cols = {name: np.zeros_like(t) for name in REQUIRED_TRAJECTORY_COLUMNS}
    cols["z"] = np.ones_like(t)
    cols["yaw_rate"] = np.full_like(t, 0.3)
    paths = {}
    for name, yaw in (("unwrapped", 2.8 + 0.3 * t),
                      ("wrapped", (2.8 + 0.3 * t + np.pi) % (2 * np.pi) - np.pi)):
        cols["yaw"] = yaw
        paths[name] = tmp_path / f"{name}.csv"
        _write_minimal_csv(paths[name], t, cols)
    wrapped, derived = read_desired_trajectory_and_derived(paths["wrapped"])
    unwrapped, plain = read_desired_trajectory_and_derived(paths["unwrapped"])
    assert "yaw_unwrapped" in derived and "yaw_unwrapped" not in plain
    assert_close(wrapped.yaw, unwrapped.yaw, rtol=0, atol=1e-12, what="yaw")
    note = derivation_note(paths["wrapped"])
    assert note.splitlines()[0] == (
        f"note: {paths['wrapped']}: the yaw column jumps by more than pi between samples "
        "(wrapped to [-pi, pi)?); it was unwrapped (numpy.unwrap) into a continuous yaw")
    radii = {}
    for name, path in paths.items():
        capsys.readouterr()
        assert main(["tubes", str(path), "--out", str(tmp_path / f"{name}-tubes.csv")]) == 0
        printed = capsys.readouterr().out
        assert ("unwrapped (numpy.unwrap)" in printed) == (name == "wrapped")
        table = np.genfromtxt(tmp_path / f"{name}-tubes.csv", delimiter=",", names=True)
        radii[name] = np.stack([table["r_x"], table["r_y"], table["r_z"]], axis=1)
    assert_close(radii["wrapped"], radii["unwrapped"], rtol=1e-12, atol=0, what="radii")
    assert 1e-3 < radii["wrapped"].max() < 0.2


@pytest.mark.parametrize("t", [[0.0, 0.05, 0.05], [0.1, 0.05, 0.0], [0.0, float("nan"), 0.1]])
def test_a_desired_trajectory_refuses_times_that_do_not_increase(t) -> None:
    zeros3, zeros = np.zeros((3, 3)), np.zeros(3)
    with pytest.raises(ValueError, match="t_s must be finite and strictly increasing"):
        DesiredTrajectory(np.array(t), zeros3, zeros3, zeros3, zeros3, zeros, zeros, zeros)
