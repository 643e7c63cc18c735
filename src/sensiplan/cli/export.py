"""`sensiplan export RESULT_DIR --format ros2-bag|px4|crazyflie --out PATH [--frame-id F]
[--start-time S] [--seed SEED]`: the planned trajectory in a format a flight stack reads.

RESULT_DIR is a folder `sensiplan plan` (or `optimise`) wrote with its trajectory.csv, or a
desired-trajectory CSV itself. Formats (src/sensiplan/export/):

  ros2-bag   PATH is a ROS 2 bag folder as `ros2 bag record` writes it (metadata.yaml and one
             MCAP file) with /sensiplan/path (nav_msgs/msg/Path) and /sensiplan/trajectory
             (trajectory_msgs/msg/MultiDOFJointTrajectory), world frame ENU as in ROS (REP 103),
             frame_id --frame-id (default world), stamped from --start-time (s since the epoch,
             default 0). Written without ROS (rosbags). An earlier bag folder at PATH is
             replaced; any other existing folder is refused.
  px4        PATH is a CSV of PX4 TrajectorySetpoint fields, one row per sample, in PX4's NED
             frame (timestamp [us from the start], position, velocity, acceleration, jerk,
             yaw from north about down, yawspeed).
  crazyflie  PATH is a uav_trajectories polynomial CSV (Duration, x^0..x^7, y^0..., z^0...,
             yaw^0...) for the Crazyflie high-level commander: one degree-7 piece per sample
             interval, equal to the trajectory the controller tracks. The firmware holds at
             most 31 pieces (4 KiB of trajectory memory); a longer trajectory is written with
             a warning.

Every output is checked before work starts, locked while it is written, and written
atomically.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from pathlib import Path
from typing import Any

from sensiplan.cli import CliError
from sensiplan.cli.common import add_seed_argument
from sensiplan.cli.outputs import (
    _acquire,
    check_recorded_outputs,
    prepare_output_dir,
    prepare_output_file,
    register_inputs,
)

FORMATS = ("ros2-bag", "px4", "crazyflie")


#: The largest seconds field of a ROS 2 builtin_interfaces/Time (int32).
ROS_TIME_MAX_S = 2**31 - 1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `export` sub-command."""
    parser = subparsers.add_parser(
        "export",
        help="export a planned trajectory as a ROS 2 bag, PX4 setpoints or a Crazyflie "
        "polynomial trajectory",
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("result_dir", metavar="RESULT_DIR", type=Path,
                        help="a plan result folder (with trajectory.csv) or a trajectory CSV")
    parser.add_argument("--format", required=True, dest="export_format", metavar="F",
                        help=f"one of {', '.join(FORMATS)}")
    parser.add_argument("--out", required=True, type=Path, metavar="PATH",
                        help="the bag folder (ros2-bag) or CSV file (px4, crazyflie) to write")
    parser.add_argument("--frame-id", default="world", metavar="F",
                        help="ros2-bag: frame_id of the messages (default world)")
    parser.add_argument("--start-time", default=0.0, type=float, metavar="S",
                        help="ros2-bag: stamp of the first sample, s since the epoch "
                        "(default 0)")  # fmt: skip
    add_seed_argument(parser, note="; export draws nothing, so the output does not depend on "
                      "it, and none of the formats holds a run record to store it in")
    parser.set_defaults(func=run)


def load_result_trajectory(source: Path) -> Any:
    """The desired trajectory of a result folder (its trajectory.csv) or of a CSV file."""
    from sensiplan.trajectory_io import read_desired_trajectory

    if source.is_dir():
        path = source / "trajectory.csv"
        if path.is_file() and not (source / "result.json").is_file():
            raise CliError(
                f"{source}: no result.json beside its trajectory.csv: not a finished plan folder "
                "(a plan stopped while writing?); plan again, or give the CSV file itself to "
                "export it unverified")
        check_recorded_outputs(source, ("trajectory.csv",))
        if not path.is_file():
            status = ""
            try:
                result = json.loads((source / "result.json").read_text(encoding="utf-8"))
                status = f" (result.json: status {result.get('status')}, no trajectory)"
            except (OSError, ValueError, AttributeError):
                pass
            raise CliError(f"{path}: not found{status}")
    elif source.is_file():
        path = source
    else:
        raise CliError(f"RESULT_DIR: {source} is neither a folder nor a file")
    register_inputs(trajectory=path)  # no --out may overwrite it
    try:
        return read_desired_trajectory(path)
    except UnicodeDecodeError as error:
        raise CliError(f"{path}: not a UTF-8 CSV text file") from error
    except ValueError as error:  # TrajectoryFileError names the file, row and column
        raise CliError(str(error)) from error


def prepare_bag_folder(path: Path) -> Path:
    """Check that the bag folder ``path`` can be written (its parent created and writable; an
    existing path must be an earlier bag folder) and lock it (``.NAME.lock`` beside it)."""
    if path.exists():
        if not path.is_dir():
            raise CliError(f"--out: {path} is a file; a ROS 2 bag is a folder, give a folder path")
        if any(path.iterdir()) and not (path / "metadata.yaml").is_file():
            raise CliError(f"--out: {path} is a folder that is not a ROS 2 bag (no "
                           "metadata.yaml); give a new path or an earlier bag folder")
    prepare_output_dir(path.parent, "--out", lock=False)
    _acquire(path.parent / f".{path.name}.lock", "--out", f"the bag folder {path}")
    return path


def run(args: argparse.Namespace) -> int:
    from sensiplan.export.crazyflie import CRAZYFLIE_MAX_PIECES, write_crazyflie_csv
    from sensiplan.export.px4 import write_px4_csv
    from sensiplan.export.ros2_bag import write_ros2_bag

    fmt = args.export_format
    if fmt not in FORMATS:
        raise CliError(f"--format: unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if not math.isfinite(args.start_time) or args.start_time < 0:
        raise CliError(f"--start-time: {args.start_time!r} must be a non-negative number of s")
    if not args.frame_id.strip():
        raise CliError("--frame-id: must not be empty")
    traj = load_result_trajectory(Path(args.result_dir))
    out = Path(args.out)
    samples = f"{traj.num_samples} samples, {traj.duration_s:.2f} s"
    if fmt == "ros2-bag":
        # builtin_interfaces/Time counts seconds in an int32: the last stamp must fit
        last = args.start_time + traj.duration_s
        if last > ROS_TIME_MAX_S:
            raise CliError(f"--start-time: {args.start_time!r} puts the last stamp at {last:.6g} "
                           f"s, beyond ROS 2 time's {ROS_TIME_MAX_S} s (int32 seconds, "
                           "year 2038)")
        prepare_bag_folder(out)
        write_ros2_bag(out, traj, frame_id=args.frame_id,
                       start_time_ns=int(round(args.start_time * 1e9)))
        stamp = datetime.datetime.fromtimestamp(args.start_time, datetime.UTC).isoformat()
        print(f"wrote the ROS 2 bag {out} (MCAP; /sensiplan/path nav_msgs/msg/Path and "
              f"/sensiplan/trajectory trajectory_msgs/msg/MultiDOFJointTrajectory, {samples}, "
              f"frame {args.frame_id}, from {stamp})")  # fmt: skip
    elif fmt == "px4":
        prepare_output_file(out, "--out")
        write_px4_csv(out, traj)
        print(f"wrote {out} (PX4 TrajectorySetpoint fields in NED, {samples})")
    else:
        prepare_output_file(out, "--out")
        pieces = write_crazyflie_csv(out, traj)
        fits = pieces <= CRAZYFLIE_MAX_PIECES
        print(f"wrote {out} (Crazyflie uav_trajectories CSV, {pieces} degree-7 pieces of "
              f"{samples}; the firmware holds {CRAZYFLIE_MAX_PIECES}: "
              f"{'fits' if fits else 'does not fit'})")  # fmt: skip
        if not fits:
            print(
                f"sensiplan export: warning: {pieces} pieces exceed the {CRAZYFLIE_MAX_PIECES} "
                "that the Crazyflie firmware's 4096-byte trajectory memory holds (132 bytes a "
                "piece) and refuses it whole: split the file into parts of at most "
                f"{CRAZYFLIE_MAX_PIECES} rows or build the firmware with a larger "
                "TRAJECTORY_MEMORY_SIZE",
                file=sys.stderr,
            )
    return 0
