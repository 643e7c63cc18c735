"""`sensiplan export RESULT_DIR --format ros2-bag|px4|crazyflie --out PATH [--frame-id F]
[--start-time S] [--max-pieces N] [--max-deviation M] [--seed SEED]`: the planned trajectory
in a format a flight stack reads.

RESULT_DIR is a folder `sensiplan plan` (or `optimise`) wrote with its trajectory.csv, or a
desired-trajectory CSV itself. Formats (src/sensiplan/export/):

  ros2-bag   PATH is a ROS 2 bag folder as `ros2 bag record` writes it (metadata.yaml and one
             MCAP file) with /sensiplan/path (nav_msgs/msg/Path) and /sensiplan/trajectory
             (trajectory_msgs/msg/MultiDOFJointTrajectory), world frame ENU as in ROS (REP 103),
             frame_id --frame-id (default world), stamped from --start-time (s since the epoch,
             default 0). Written without ROS (rosbags). A bag folder at PATH whose
             metadata.yaml names exactly this command's two topics and that holds only MCAP
             files besides it (an earlier export) is replaced; any other non-empty folder is
             refused.
  px4        PATH is a CSV of PX4 TrajectorySetpoint fields, one row per sample, in PX4's NED
             frame (timestamp [us from the start], position, velocity, acceleration, jerk,
             yaw from north about down, yawspeed).
  crazyflie  PATH is a uav_trajectories polynomial CSV (Duration, x^0..x^7, y^0..., z^0...,
             yaw^0...) for the Crazyflie high-level commander. The firmware holds at most 31
             pieces (4 KiB of trajectory memory): each degree-7 piece spans the fewest sample
             intervals that keep the count within --max-pieces (default 31), through the
             position, velocity, acceleration and jerk of the samples at its ends; one piece
             per interval (when that fits) is the trajectory the controller tracks (up to
             the firmware's float32 rounding, which the summary's deviation includes).
             The summary says how far the pieces stray from it in position and yaw (and
             warns when the position strays beyond --max-deviation, default 0.005 m).

Every output is checked before work starts, locked while it is written, and written
atomically.
"""

from __future__ import annotations

import argparse
import datetime
import decimal
import json
import math
import re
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
    recorded_outputs,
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
    parser.add_argument("--out", required=True, metavar="PATH",
                        help="the bag folder (ros2-bag) or CSV file (px4, crazyflie) to write")
    parser.add_argument("--frame-id", default="world", metavar="F",
                        help="ros2-bag: frame_id of the messages (default world)")
    parser.add_argument("--start-time", default="0", metavar="S",
                        help="ros2-bag: stamp of the first sample, s since the epoch "
                        "(default 0; read as a decimal, to the nanosecond)")  # fmt: skip
    parser.add_argument("--max-pieces", type=int, default=None, metavar="N",
                        help="crazyflie: most pieces to write (default 31, what the firmware "
                        "holds)")
    parser.add_argument("--max-deviation", type=float, default=0.005, metavar="M",
                        help="crazyflie: warn when the pieces stray further than M [m] from "
                        "the tracked trajectory (default 0.005)")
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
        # no --out may overwrite the plan's own record or files
        register_inputs(**{
            f"input (the plan's {name})": source / name
            for name in ("result.json", *recorded_outputs(source / "result.json"))
        })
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


def _is_our_bag(path: Path) -> bool:
    """A bag folder this command wrote: metadata.yaml naming both sensiplan topics and, besides
    it, only MCAP files (a recording of ``ros2 bag record`` is not replaced)."""
    from sensiplan.export.ros2_bag import PATH_TOPIC, TRAJECTORY_TOPIC

    try:
        metadata = (path / "metadata.yaml").read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    others = [p.name for p in path.iterdir() if p.name != "metadata.yaml"]
    topics = re.findall(r"^\s*name:\s*(\S+)\s*$", metadata, flags=re.MULTILINE)
    return (
        sorted(topics) == sorted([PATH_TOPIC, TRAJECTORY_TOPIC])
        and all(name.endswith(".mcap") for name in others)
    )


def prepare_bag_folder(path: Path) -> Path:
    """Check that the bag folder ``path`` can be written (its parent created and writable; an
    existing path must be an empty folder or a bag this command wrote) and lock it
    (``.NAME.lock`` beside it)."""
    if path.exists():
        if not path.is_dir():
            raise CliError(f"--out: {path} is a file; a ROS 2 bag is a folder, give a folder path")
        if any(path.iterdir()) and not (path / "metadata.yaml").is_file():
            raise CliError(f"--out: {path} is a folder that is not a ROS 2 bag (no "
                           "metadata.yaml); give a new path or an earlier bag folder")
        if any(path.iterdir()) and not _is_our_bag(path):
            raise CliError(f"--out: {path} is a ROS 2 bag that sensiplan export did not write "
                           "(other topics or other files in it), which replacing would delete; "
                           "give a new path")
    prepare_output_dir(path.parent, "--out", lock=False)
    _acquire(path.parent / f".{path.name}.lock", "--out", f"the bag folder {path}")
    return path


def _start_time_ns(text: str) -> int:
    """--start-time [s since the epoch] as whole nanoseconds, read as a decimal (a float of
    1.7e9 s keeps only about 0.2 us)."""
    try:
        value = decimal.Decimal(text.strip())
    except decimal.InvalidOperation:
        raise CliError(f"--start-time: {text!r} is not a number of s") from None
    if not value.is_finite() or value < 0:
        raise CliError(f"--start-time: {text!r} must be a non-negative number of s")
    if value > ROS_TIME_MAX_S:  # before the conversion: 1e999999999 would take forever
        raise CliError(f"--start-time: {text!r} is beyond ROS 2 time's {ROS_TIME_MAX_S} s "
                       "(int32 seconds, year 2038)")
    return int((value * 10**9).to_integral_value(rounding=decimal.ROUND_HALF_EVEN))


def run(args: argparse.Namespace) -> int:
    from sensiplan.export.crazyflie import CRAZYFLIE_MAX_PIECES, write_crazyflie_csv
    from sensiplan.export.px4 import write_px4_csv
    from sensiplan.export.ros2_bag import write_ros2_bag

    fmt = args.export_format
    if fmt not in FORMATS:
        raise CliError(f"--format: unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")
    start_time_ns = _start_time_ns(args.start_time)
    start_time_s = start_time_ns / 1e9
    if not args.frame_id.strip():
        raise CliError("--frame-id: must not be empty")
    if args.frame_id.startswith("/"):
        # tf2 refuses frame ids with a leading slash (ROS 2 dropped them from ROS 1)
        raise CliError(f"--frame-id: {args.frame_id!r} starts with '/', which ROS 2's tf2 "
                       f"refuses; give {args.frame_id.lstrip('/')!r}")
    max_pieces = CRAZYFLIE_MAX_PIECES if args.max_pieces is None else args.max_pieces
    if max_pieces < 1:
        raise CliError(f"--max-pieces: {args.max_pieces!r} must be at least 1")
    if not math.isfinite(args.max_deviation) or args.max_deviation <= 0:
        raise CliError(f"--max-deviation: {args.max_deviation!r} must be a positive number of m")
    traj = load_result_trajectory(Path(args.result_dir))
    out = Path(args.out)
    samples = f"{traj.num_samples} samples, {traj.duration_s:.2f} s"
    if fmt == "ros2-bag":
        # builtin_interfaces/Time counts seconds in an int32: the last stamp must fit
        last = start_time_s + traj.duration_s
        if last > ROS_TIME_MAX_S:
            raise CliError(f"--start-time: {args.start_time!r} puts the last stamp at {last:.6g} "
                           f"s, beyond ROS 2 time's {ROS_TIME_MAX_S} s (int32 seconds, "
                           "year 2038)")
        prepare_bag_folder(out)
        write_ros2_bag(out, traj, frame_id=args.frame_id, start_time_ns=start_time_ns)
        stamp = datetime.datetime.fromtimestamp(start_time_s, datetime.UTC).isoformat()
        print(f"wrote the ROS 2 bag {out} (MCAP; /sensiplan/path nav_msgs/msg/Path and "
              f"/sensiplan/trajectory trajectory_msgs/msg/MultiDOFJointTrajectory, {samples}, "
              f"frame {args.frame_id}, from {stamp})")  # fmt: skip
    elif fmt == "px4":
        prepare_output_file(args.out, "--out")  # the raw text: a final slash names a folder
        try:
            write_px4_csv(out, traj)
        except ValueError as error:
            raise CliError(f"{args.result_dir}: {error}") from error
        print(f"wrote {out} (PX4 TrajectorySetpoint fields in NED, {samples})")
    else:
        prepare_output_file(args.out, "--out")  # the raw text: a final slash names a folder
        try:
            fit = write_crazyflie_csv(out, traj, max_pieces)
        except ValueError as error:
            raise CliError(f"{args.result_dir}: {error}") from error
        fits = fit.pieces <= CRAZYFLIE_MAX_PIECES
        off = (f"at most {fit.max_position_deviation_m * 1e3:.3g} mm and "
               f"{math.degrees(fit.max_yaw_deviation_rad):.3g} deg from the tracked trajectory "
               "in the firmware's float32")
        k, last = fit.samples_per_piece, fit.last_piece_intervals
        if fit.exact:
            span = f"one sample interval each, the tracked trajectory: {off}"
        elif fit.pieces == 1:  # the short remainder merged into it: it spans them all
            span = f"spanning all {last} sample intervals: {off}"
        else:
            each = "one sample interval" if k == 1 else f"{k} sample intervals"
            rest = "" if last == k else f" but the last, which spans {last}"
            span = f"{each} each{rest}: {off}"
        pieces = "one degree-7 piece" if fit.pieces == 1 else f"{fit.pieces} degree-7 pieces"
        print(f"wrote {out} (Crazyflie uav_trajectories CSV, {pieces} of "
              f"{samples}, {span}; the firmware holds {CRAZYFLIE_MAX_PIECES}: "
              f"{'fits' if fits else 'does not fit'})")  # fmt: skip
        if not fits:
            print(
                f"sensiplan export: warning: {fit.pieces} pieces (--max-pieces "
                f"{max_pieces}) exceed the {CRAZYFLIE_MAX_PIECES} that the Crazyflie "
                "firmware's 4096-byte trajectory memory holds (132 bytes a piece), and it "
                "refuses the trajectory whole",
                file=sys.stderr,
            )
        if fit.max_position_deviation_m > args.max_deviation:
            print(
                f"sensiplan export: warning: the {fit.pieces} pieces stray up to "
                f"{fit.max_position_deviation_m:.3g} m from the planned trajectory (beyond "
                f"--max-deviation {args.max_deviation:g} m), outside what its tubes and "
                "verdict cover: split the plan into shorter uploads",
                file=sys.stderr,
            )
    return 0
