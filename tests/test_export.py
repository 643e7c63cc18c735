"""`sensiplan export` (issue 10 item 2) and `sensiplan view`: each export read back by an
independent reader (rosbags' bag reader and the MCAP magic; numpy polynomials for the
Crazyflie pieces; the NED frame change inverted with rotation matrices for PX4)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.cli import main
from sensiplan.trajectory import DesiredTrajectory, hermite5, hermite7
from sensiplan.trajectory_io import write_desired_trajectory, write_tubes_csv


def smooth_trajectory(samples: int = 41, last_interval: float = 0.03) -> DesiredTrajectory:
    """Analytic x, y, z, yaw with exact derivatives; 0.05 s step, a shorter last interval.
    The yaw passes -pi/2, where PX4's yaw (pi/2 - yaw) wraps at +-pi."""
    t = np.concatenate([0.05 * np.arange(samples - 1), [0.05 * (samples - 2) + last_interval]])
    w = 2.0
    pos = np.stack([-1 + 0.5 * t + 0.2 * np.sin(w * t), 0.3 * np.cos(1.5 * t), 1 + 0.1 * t**2], 1)
    vel = np.stack([0.5 + 0.2 * w * np.cos(w * t), -0.45 * np.sin(1.5 * t), 0.2 * t], 1)
    acc = np.stack([-0.2 * w**2 * np.sin(w * t), -0.675 * np.cos(1.5 * t), 0.2 + 0 * t], 1)
    jerk = np.stack([-0.2 * w**3 * np.cos(w * t), 1.0125 * np.sin(1.5 * t), 0 * t], 1)
    snap = np.stack([0.2 * w**4 * np.sin(w * t), 1.51875 * np.cos(1.5 * t), 0 * t], 1)
    yaw = -1.6 + 0.5 * np.sin(2 * t)
    return DesiredTrajectory(t, pos, vel, acc, jerk, yaw, np.cos(2 * t), -2 * np.sin(2 * t), snap)


class _Tubes:
    def __init__(self, traj: DesiredTrajectory) -> None:
        n = traj.num_samples
        self.t_s = traj.t_s
        self.q = np.zeros((n, 13))
        self.q[:, 0:3] = traj.position + 1e-3
        self.q[:, 6] = 1.0
        self.u = np.full((n, 4), 4e5)
        self.r_q = np.full((n, 13), 1e-3)
        self.r_u = np.full((n, 4), 10.0)


@pytest.fixture
def result_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "result"
    folder.mkdir()
    traj = smooth_trajectory()
    write_desired_trajectory(folder / "trajectory.csv", traj)
    write_tubes_csv(folder / "tubes.csv", _Tubes(traj))
    (folder / "result.json").write_text(json.dumps({
        "status": "exact_solution", "planner": "r-sarrt", "scene": "window", "seed": 3,
        "duration_s": traj.duration_s, "verdict": {"success_rate": 1.0, "runs": 3},
        "options": {"scene": "window"},
    }))  # fmt: skip
    return folder


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    return rows[0], np.array([[float(v) for v in row] for row in rows[1:]])


def test_crazyflie_pieces_are_the_tracked_interpolant(result_dir, tmp_path, capsys) -> None:
    from numpy.polynomial import polynomial as P

    out = tmp_path / "cf.csv"
    # one piece per sample interval (more pieces allowed than the firmware's 31)
    assert main(["export", str(result_dir), "--format", "crazyflie", "--out", str(out),
                 "--max-pieces", "1000"]) == 0  # fmt: skip
    captured = capsys.readouterr()
    assert "40 degree-7 pieces" in captured.out and "does not fit" in captured.out
    assert "one sample interval each, the tracked trajectory: at most" in captured.out
    assert "warning: 40 pieces (--max-pieces 1000) exceed the 31" in captured.err
    header, table = _read_csv(out)
    axes = ("x", "y", "z", "yaw")
    assert header == ["Duration", *(f"{a}^{k}" for a in axes for k in range(8))]
    traj = smooth_trajectory()
    h = np.diff(traj.t_s)
    assert table.shape == (40, 33)
    assert_close(table[:, 0], h, rtol=1e-15, what="piece durations = sample intervals")
    for i, row in enumerate(table):
        duration = row[0]
        for a in range(4):
            c = row[1 + 8 * a: 9 + 8 * a]
            if a < 3:
                ends = [traj.position[:, a], traj.velocity[:, a], traj.acceleration[:, a],
                        traj.jerk[:, a]]
            else:
                ends = [traj.yaw, traj.yaw_rate, traj.yaw_acceleration]
                assert c[6] == 0.0 and c[7] == 0.0, "yaw is the quintic"
            for d, values in enumerate(ends):
                derivative = P.polyder(c, d) if d else c
                for s, k in ((0.0, i), (duration, i + 1)):
                    tol = 1e-12 * 100.0**d  # rounding of the coefficients, amplified by h^-d
                    assert abs(P.polyval(s, derivative) - values[k]) <= tol, (i, a, d, s)
            # between the samples: the rollout's interpolant (hermite7 / hermite5)
            s = 0.37 * duration
            if a < 3:
                expected = hermite7(*(e[i] for e in ends), *(e[i + 1] for e in ends), duration, s)
            else:
                expected = hermite5(*(e[i] for e in ends), *(e[i + 1] for e in ends), duration, s)
            assert_close(P.polyval(s, c), expected[0], rtol=0, atol=1e-11, what=f"mid {i} {a}")
    # a trajectory of at most 31 pieces fits, without a warning
    short = tmp_path / "short.csv"
    write_desired_trajectory(short, smooth_trajectory(samples=32))
    assert main(["export", str(short), "--format", "crazyflie", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "31 degree-7 pieces" in captured.out and ": fits" in captured.out
    assert captured.err == ""


def _rz(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_px4_setpoints_invert_to_our_enu_flu_trajectory(result_dir, tmp_path) -> None:
    out = tmp_path / "px4.csv"
    assert main(["export", str(result_dir), "--format", "px4", "--out", str(out)]) == 0
    header, table = _read_csv(out)
    col = {name: table[:, i] for i, name in enumerate(header)}
    traj = smooth_trajectory()
    assert np.array_equal(col["timestamp"], np.round((traj.t_s - traj.t_s[0]) * 1e6))
    # NED (north, east, down) back to ENU (east, north, up), component by component
    for field, ours in (("position", traj.position), ("velocity", traj.velocity),
                        ("acceleration", traj.acceleration), ("jerk", traj.jerk)):
        north, east, down = (col[f"{field}[{i}]"] for i in range(3))
        assert_close(np.stack([east, north, -down], axis=1), ours, rtol=1e-15, what=field)
    assert np.all(col["position[2]"] < 0), "above the ground is negative down"
    # the attitude: PX4's body FRD at yaw psi_ned about down, turned back into ENU / FLU
    ned_from_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    flu_from_frd = np.diag([1.0, -1.0, -1.0])
    for k, psi_ned in enumerate(col["yaw"]):
        assert -np.pi <= psi_ned < np.pi
        r_ned_frd = _rz(psi_ned)  # a heading-only attitude in NED (rotation about down)
        r_enu_flu = ned_from_enu.T @ r_ned_frd @ flu_from_frd
        assert_close(r_enu_flu, _rz(traj.yaw[k]), atol=1e-12, what=f"attitude at sample {k}")
    assert np.any(col["yaw"] > 3.0) and np.any(col["yaw"] < -3.0), "the yaw wraps at +-pi"
    # yawspeed is the rate of PX4's yaw (central differences of the unwrapped yaw)
    unwrapped = np.unwrap(col["yaw"])
    rate = np.gradient(unwrapped[:-1], traj.t_s[:-1])[1:-1]
    assert_close(rate, col["yawspeed"][1:-2], atol=5e-3, what="d(yaw)/dt = yawspeed")
    assert_close(col["yawspeed"], -traj.yaw_rate, rtol=1e-15)


def test_ros2_bag_reads_back_with_rosbags(result_dir, tmp_path) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    out = tmp_path / "bags" / "plan_bag"
    args = ["export", str(result_dir), "--format", "ros2-bag", "--out", str(out),
            "--frame-id", "map", "--start-time", "1700000000.123456789"]  # fmt: skip
    assert main(args) == 0
    assert main(args) == 0, "an earlier bag folder is replaced"
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "plan_bag.mcap"]
    assert (out / "plan_bag.mcap").read_bytes()[:8] == b"\x89MCAP0\r\n", "MCAP storage"
    assert sorted(p.name for p in out.parent.iterdir()) == ["plan_bag"], "no temporary is left"
    traj = smooth_trajectory()
    start_ns = 1_700_000_000_123_456_789  # to the nanosecond (a float lost 21 ns)
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(out) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {
            "/sensiplan/path": "nav_msgs/msg/Path",
            "/sensiplan/trajectory": "trajectory_msgs/msg/MultiDOFJointTrajectory",
        }
        messages = {}
        for connection, timestamp, raw in reader.messages():
            assert timestamp == start_ns
            messages[connection.topic] = store.deserialize_cdr(raw, connection.msgtype)
    path, trajectory = messages["/sensiplan/path"], messages["/sensiplan/trajectory"]
    assert path.header.frame_id == "map" and len(path.poses) == traj.num_samples
    elapsed_ns = np.round((traj.t_s - traj.t_s[0]) * 1e9).astype(np.int64)
    for k, pose in enumerate(path.poses):
        stamp = pose.header.stamp.sec * 10**9 + pose.header.stamp.nanosec
        assert stamp == start_ns + elapsed_ns[k]
        p, q = pose.pose.position, pose.pose.orientation
        assert_close([p.x, p.y, p.z], traj.position[k], rtol=1e-15)
        assert_close(np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y**2 + q.z**2)),
                     np.arctan2(np.sin(traj.yaw[k]), np.cos(traj.yaw[k])), atol=1e-12)
    assert trajectory.joint_names == ["base_link"] and len(trajectory.points) == traj.num_samples
    for k, point in enumerate(trajectory.points):
        (transform,), (twist,), (accel,) = point.transforms, point.velocities, point.accelerations
        t = transform.translation
        assert_close([t.x, t.y, t.z], traj.position[k], rtol=1e-15)
        assert_close([twist.linear.x, twist.linear.y, twist.linear.z], traj.velocity[k])
        assert_close([accel.linear.x, accel.linear.y, accel.linear.z], traj.acceleration[k])
        assert_close([twist.angular.z, accel.angular.z],
                     [traj.yaw_rate[k], traj.yaw_acceleration[k]], rtol=1e-15)  # fmt: skip
        d = point.time_from_start
        assert d.sec * 10**9 + d.nanosec == elapsed_ns[k]


def test_export_refusals_are_one_line_with_exit_2(result_dir, tmp_path, capsys) -> None:
    def refused(args: list[str], *words: str) -> None:
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        for word in words:
            assert word in err, err

    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,1\n")
    other = tmp_path / "not_a_bag"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    failed = tmp_path / "failed"
    failed.mkdir()
    (failed / "result.json").write_text(json.dumps({"status": "timeout"}))
    # a recording of `ros2 bag record`: replacing it would delete it
    recording = tmp_path / "rosbag2_2026_12_21"
    recording.mkdir()
    (recording / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 8\n  topics_with_message_count:\n"
        "    - topic_metadata:\n        name: /camera/image\n        type: "
        "sensor_msgs/msg/Image\n")
    (recording / "rosbag2_2026_12_21_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    cases = [
        (["--format", "kml", "--out", str(tmp_path / "x")], "unknown format 'kml'"),
        (["--format", "px4", "--out", str(tmp_path)], "is a folder"),
        (["--format", "ros2-bag", "--out", str(other)], "not a ROS 2 bag"),
        (["--format", "ros2-bag", "--out", str(bad)], "is a file"),
        (["--format", "ros2-bag", "--out", str(recording)], "sensiplan export did not write"),
        (["--format", "ros2-bag", "--out", str(tmp_path / "b"), "--frame-id", "/world"],
         "starts with '/'"),
        # the plan folder's own record is an input (it was overwritten with exit 0)
        (["--format", "px4", "--out", str(result_dir / "result.json")], "result.json"),
        (["--format", "crazyflie", "--max-pieces", "0", "--out", str(tmp_path / "c.csv")],
         "--max-pieces"),
        (["--format", "ros2-bag", "--out", str(tmp_path / "b"), "--start-time", "-1"],
         "--start-time"),
        # ROS 2 time counts seconds in an int32 (a traceback before)
        (["--format", "ros2-bag", "--out", str(tmp_path / "b"), "--start-time", "3e9"],
         "beyond ROS 2 time's 2147483647 s"),
    ]
    for extra, word in cases:
        refused(["export", str(result_dir), *extra], word)
    refused(["export", str(bad), "--format", "px4", "--out", str(tmp_path / "p.csv")],
            str(bad))
    refused(["export", str(failed), "--format", "px4", "--out", str(tmp_path / "p.csv")],
            "trajectory.csv: not found", "status timeout")
    assert (other / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in recording.iterdir()) == [
        "metadata.yaml", "rosbag2_2026_12_21_0.mcap"]
    assert json.loads((result_dir / "result.json").read_text())["status"] == "exact_solution"
    # a damaged record vouches for nothing: refused, not skipped
    (result_dir / "result.json").write_text('{"status": "exact_sol')
    refused(["export", str(result_dir), "--format", "px4", "--out", str(tmp_path / "p.csv")],
            "result.json: not a readable JSON file")
    (result_dir / "result.json").write_text("[]")
    refused(["export", str(result_dir), "--format", "px4", "--out", str(tmp_path / "p.csv")],
            "not a result record")
    assert not (tmp_path / "b").exists()


def test_view_writes_the_page_of_a_result_folder(result_dir, tmp_path, capsys) -> None:
    from sensiplan.plots.html import PLOT_DIV_ID

    assert main(["view", str(result_dir)]) == 0
    page = result_dir / "plan.html"
    text = page.read_text(encoding="utf-8")
    assert f'id="{PLOT_DIV_ID}"' in text and "r-sarrt on window, seed 3" in text
    assert "41 samples, tube" in capsys.readouterr().out
    # runs from `simulate --out` with the verdict of `simulate --report`
    traj = smooth_trajectory()
    runs = np.repeat(traj.position[None], 3, axis=0) + 0.01
    np.savez(tmp_path / "runs.npz", t=traj.t_s, position=runs)
    (tmp_path / "verdict.json").write_text(json.dumps(
        {"first_collision_time_s": [None, 0.5, None]}))  # fmt: skip
    out = tmp_path / "view" / "page.html"
    assert main(["view", str(result_dir), "--runs", str(tmp_path / "runs.npz"), "--report",
                 str(tmp_path / "verdict.json"), "--out", str(out)]) == 0  # fmt: skip
    text = out.read_text(encoding="utf-8")
    assert "MC runs, collision (1)" in text and "MC runs, no collision (2)" in text
    assert "3 Monte Carlo runs" in capsys.readouterr().out
    # runs simulated from this plan's trajectory file pass; from another file they are refused
    from sensiplan.cli.common import file_sha256

    for name, sha in (("ours", file_sha256(result_dir / "trajectory.csv")), ("other", "ab" * 32)):
        np.savez(tmp_path / f"{name}.npz", t=traj.t_s, position=runs, metadata=json.dumps(
            {"parameters": {"trajectory_sha256": sha}}))  # fmt: skip
    assert main(["view", str(result_dir), "--runs", str(tmp_path / "ours.npz"), "--out",
                 str(out)]) == 0  # fmt: skip
    (tmp_path / "other.json").write_text(json.dumps({
        "first_collision_time_s": [None, None, None],
        "metadata": {"parameters": {"trajectory_sha256": "cd" * 32}}}))  # fmt: skip
    capsys.readouterr()
    # refusals: one line, exit 2
    (tmp_path / "short.json").write_text(json.dumps({"first_collision_time_s": [None]}))
    for args, word in (
        ([str(tmp_path / "nowhere")], "is not a folder"),
        ([str(tmp_path)], "result.json: not found"),
        ([str(result_dir), "--report", str(tmp_path / "verdict.json")], "--report needs --runs"),
        ([str(result_dir), "--runs", str(tmp_path / "runs.npz"), "--report",
          str(tmp_path / "short.json")], "one time (or null) per run"),
        ([str(result_dir), "--runs", str(tmp_path / "verdict.json")], "not a readable .npz"),
        ([str(result_dir), "--scene", "nosuchscene"], "nosuchscene"),
        ([str(result_dir), "--runs", str(tmp_path / "other.npz")],
         "was simulated from another trajectory file (SHA-256 ababababab"),
        ([str(result_dir), "--runs", str(tmp_path / "ours.npz"), "--report",
          str(tmp_path / "other.json")], "--report: "),
    ):
        assert main(["view", *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and word in err and "Traceback" not in err, err


def _fast_trajectory(seconds: float = 4.0, last_interval: float = 0.05) -> DesiredTrajectory:
    """A livelier analytic trajectory (0.05 s samples): pieces over several samples stray
    measurably from the tracked Hermite interpolant."""
    t = np.arange(0.0, seconds + 1e-9, 0.05)
    t[-1] = t[-2] + last_interval
    w = np.array([11.0, 9.0, 7.0])
    amp = np.array([0.6, 0.4, 0.2])
    derivs = [amp * np.sin(w * t[:, None] + d * np.pi / 2) * w**d for d in range(5)]
    derivs[0] = derivs[0] + [0.0, 0.0, 1.0]
    yaw = 0.8 * np.sin(1.1 * t)
    return DesiredTrajectory(t, derivs[0], derivs[1], derivs[2], derivs[3], yaw,
                             0.88 * np.cos(1.1 * t), -0.968 * np.sin(1.1 * t), derivs[4])


def test_crazyflie_pieces_fit_the_firmware_and_their_deviation_is_measured(tmp_path, capsys):
    from numpy.polynomial import polynomial as P

    from sensiplan.export.crazyflie import fit_crazyflie_pieces

    traj = _fast_trajectory()  # 81 samples, 80 intervals: 3 intervals a piece fit 31
    source = tmp_path / "fast.csv"
    write_desired_trajectory(source, traj)
    out = tmp_path / "cf.csv"
    assert main(["export", str(source), "--format", "crazyflie", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    _, table = _read_csv(out)
    assert len(table) <= 31 and "3 sample intervals each but the last, which spans 2: at most" \
        in captured.out, captured.out
    assert ": fits" in captured.out and captured.err == ""
    fit = fit_crazyflie_pieces(traj)
    assert_close(table[:, 0], fit.durations, rtol=1e-15, what="durations written")
    # independent: the pieces at their ends carry the samples' p, v, a, j (so they join with
    # equal derivatives), and between them their distance to the tracked interpolant
    # (hermite7 per sample interval) is the deviation reported
    ends = np.concatenate([[0.0], np.cumsum(table[:, 0])]) + traj.t_s[0]
    index = [int(np.argmin(np.abs(traj.t_s - e))) for e in ends]
    assert_close(traj.t_s[index], ends, atol=1e-12, what="pieces end at samples")
    worst = 0.0
    for i, row in enumerate(table):
        for a in range(3):
            c = row[1 + 8 * a: 9 + 8 * a]
            values = (traj.position, traj.velocity, traj.acceleration, traj.jerk)
            for d, v in enumerate(values):
                derivative = P.polyder(c, d) if d else c
                for s, k in ((0.0, index[i]), (row[0], index[i + 1])):
                    assert abs(P.polyval(s, derivative) - v[k, a]) <= 1e-9 * 10.0**d, (i, a, d)
        for k in range(index[i], index[i + 1]):
            h = traj.t_s[k + 1] - traj.t_s[k]
            for s in np.linspace(0.0, h, 7):
                ours = [P.polyval(traj.t_s[k] - ends[i] + s, row[1 + 8 * a: 9 + 8 * a])
                        for a in range(3)]
                tracked = [hermite7(traj.position[k, a], traj.velocity[k, a],
                                    traj.acceleration[k, a], traj.jerk[k, a],
                                    traj.position[k + 1, a], traj.velocity[k + 1, a],
                                    traj.acceleration[k + 1, a], traj.jerk[k + 1, a], h, s)[0]
                           for a in range(3)]  # fmt: skip
                worst = max(worst, float(np.linalg.norm(np.subtract(ours, tracked))))
    # 7 points an interval here (float64) against the fit's 20 (in the firmware's float32,
    # whose rounding, ~1e-7 m, comes on top): the same maximum within a few per cent
    assert worst > 1e-6 and abs(worst - fit.max_position_deviation_m) <= 0.05 * worst + 3e-7, (
        worst, fit.max_position_deviation_m)
    # a stricter --max-deviation than the pieces achieve is warned about
    assert main(["export", str(source), "--format", "crazyflie", "--out", str(out),
                 "--max-deviation", f"{worst / 2:.3g}"]) == 0  # fmt: skip
    assert "beyond --max-deviation" in capsys.readouterr().err


def test_a_tiny_last_interval_is_merged_not_overflowed(tmp_path, capsys):
    from sensiplan.export.crazyflie import fit_crazyflie_pieces

    traj = _fast_trajectory(seconds=1.0, last_interval=1e-8)
    source = tmp_path / "tiny.csv"
    write_desired_trajectory(source, traj)
    out = tmp_path / "cf.csv"
    assert main(["export", str(source), "--format", "crazyflie", "--out", str(out)]) == 0
    summary = capsys.readouterr().out
    _, table = _read_csv(out)
    assert table[-1, 0] > 0.05 and np.all(np.abs(table[:, 1:]) < np.finfo(np.float32).max)
    # not the tracked trajectory any more where merged: said, and its deviation measured
    fit = fit_crazyflie_pieces(traj)
    assert not fit.exact and fit.samples_per_piece == 1 and fit.max_position_deviation_m > 0
    assert "one sample interval each but the last, which spans 2" in summary, summary
    # pieces of several intervals whose remainder is merged too: 80 intervals, at most 12
    # pieces -> 7 a piece, the last 7 + 3
    fast = tmp_path / "fast.csv"
    write_desired_trajectory(fast, _fast_trajectory())
    assert main(["export", str(fast), "--format", "crazyflie", "--out", str(out),
                 "--max-pieces", "12"]) == 0  # fmt: skip
    summary = capsys.readouterr().out
    assert "11 degree-7 pieces" in summary, summary
    assert "7 sample intervals each but the last, which spans 10" in summary, summary
    # one piece: the remainder merged into it, it spans all 80 (a review read "53 each")
    assert main(["export", str(fast), "--format", "crazyflie", "--out", str(out),
                 "--max-pieces", "1"]) == 0  # fmt: skip
    summary = capsys.readouterr().out
    _, table = _read_csv(out)
    assert len(table) == 1 and table[0, 0] == pytest.approx(_fast_trajectory().duration_s)
    assert "one degree-7 piece of" in summary and "spanning all 80 sample intervals" in summary
    # PX4 counts whole microseconds: two samples 10 ns apart are refused, naming them
    code = main(["export", str(source), "--format", "px4", "--out", str(tmp_path / "p.csv")])
    err = capsys.readouterr().err
    assert code == 2 and "samples 19 and 20 are 1e-08 s apart" in err, err


def test_a_start_time_beyond_ros_time_is_refused_before_it_is_converted(result_dir, tmp_path,
                                                                        capsys):
    # a float conversion of 1e400 raised OverflowError; 1e999999999 built a huge integer
    for text in ("1e400", "1e999999999"):
        code = main(["export", str(result_dir), "--format", "ros2-bag", "--out",
                     str(tmp_path / "b"), "--start-time", text])  # fmt: skip
        err = capsys.readouterr().err
        assert code == 2 and "beyond ROS 2 time's 2147483647 s" in err and err.count("\n") == 1


def test_an_export_never_replaces_another_commands_results(result_dir, tmp_path, capsys):
    """A review replaced another plan's result.json and trajectory.csv, and a bag's
    metadata.yaml, with exports (rc 0): files another command's results record are refused,
    a new file beside them is written; a path ending in a slash names a folder."""
    victim = tmp_path / "victim"
    victim.mkdir()
    for name in ("trajectory.csv", "tubes.csv"):
        (victim / name).write_text(name)
    record = json.dumps({"command": "sensiplan plan", "status": "exact_solution",
                         "files": {"trajectory.csv": "0" * 64, "tubes.csv": "0" * 64}})
    (victim / "result.json").write_text(record)
    for name, fmt in (("result.json", "px4"), ("trajectory.csv", "crazyflie"),
                      ("tubes.csv", "px4")):
        code = main(["export", str(result_dir), "--format", fmt, "--out", str(victim / name)])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1, err
        assert f"is part of the result of `sensiplan plan` in {victim}" in err, err
    assert (victim / "result.json").read_text() == record
    assert (victim / "trajectory.csv").read_text() == "trajectory.csv"
    assert main(["export", str(result_dir), "--format", "px4",
                 "--out", str(victim / "px4.csv")]) == 0  # fmt: skip
    bag = tmp_path / "bag"
    assert main(["export", str(result_dir), "--format", "ros2-bag", "--out", str(bag)]) == 0
    metadata = (bag / "metadata.yaml").read_text()
    capsys.readouterr()
    code = main(["export", str(result_dir), "--format", "px4", "--out", str(bag / "metadata.yaml")])
    err = capsys.readouterr().err
    assert code == 2 and f"is part of the ROS 2 bag {bag}" in err, err
    assert (bag / "metadata.yaml").read_text() == metadata
    code = main(["export", str(result_dir), "--format", "px4", "--out", f"{tmp_path}/new/"])
    err = capsys.readouterr().err
    assert code == 2 and "ends in a slash, which names a folder" in err, err
    assert not (tmp_path / "new").exists()
