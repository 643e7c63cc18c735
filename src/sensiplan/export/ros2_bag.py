"""A ROS 2 bag folder of a desired trajectory, as `ros2 bag record` writes one (metadata.yaml
plus MCAP storage), written without ROS by the ``rosbags`` library.

Topics (one message each, logged at the start time):

- ``/sensiplan/path`` (``nav_msgs/msg/Path``): one ``geometry_msgs/PoseStamped`` per sample,
  stamped start + t, position x, y, z and the yaw-only orientation (w, x, y, z) =
  (cos(yaw/2), 0, 0, sin(yaw/2));
- ``/sensiplan/trajectory`` (``trajectory_msgs/msg/MultiDOFJointTrajectory``): joint
  ``base_link``, one point per sample with the same transform, the velocity (linear v, angular
  (0, 0, yaw_rate)), the acceleration (linear a, angular (0, 0, yaw_acc)) and time_from_start t.

Frames: ROS's REP 103 world convention is ENU, as ours, so values are written unchanged in
``frame_id`` (default "world"). Message definitions are ROS 2 Humble's (unchanged in later
releases); the bag metadata is rosbag2 format version 8 (rosbags writes 8 or 9; no ROS
installation was at hand to check which releases' `ros2 bag` read it, so that is untested).
The bag is written into a temporary folder beside PATH, its files and folder fsynced, then
renamed to PATH (an earlier bag folder at PATH is replaced).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from sensiplan.atomic import fsync_folder
from sensiplan.trajectory import DesiredTrajectory

PATH_TOPIC = "/sensiplan/path"
TRAJECTORY_TOPIC = "/sensiplan/trajectory"
PATH_TYPE = "nav_msgs/msg/Path"
TRAJECTORY_TYPE = "trajectory_msgs/msg/MultiDOFJointTrajectory"
BAG_VERSION = 8


def _time(typestore, ns: int):
    return typestore.types["builtin_interfaces/msg/Time"](sec=int(ns // 10**9),
                                                          nanosec=int(ns % 10**9))


def trajectory_messages(traj: DesiredTrajectory, frame_id: str = "world",
                        start_time_ns: int = 0, joint: str = "base_link"):
    """(typestore, Path message, MultiDOFJointTrajectory message) of ``traj``."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    header = T["std_msgs/msg/Header"](stamp=_time(store, start_time_ns), frame_id=frame_id)
    elapsed_ns = np.round((np.asarray(traj.t_s, float) - traj.t_s[0]) * 1e9).astype(np.int64)

    def quaternion(yaw: float):
        return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=float(np.sin(yaw / 2)),
                                                 w=float(np.cos(yaw / 2)))

    def vector(values) -> object:
        x, y, z = (float(v) for v in values)
        return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    poses = []
    points = []
    for k in range(traj.num_samples):
        position, yaw = traj.position[k], float(traj.yaw[k])
        stamp = T["std_msgs/msg/Header"](stamp=_time(store, start_time_ns + int(elapsed_ns[k])),
                                         frame_id=frame_id)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]),
                                                  z=float(position[2])),
            orientation=quaternion(yaw),
        )  # fmt: skip
        poses.append(T["geometry_msgs/msg/PoseStamped"](header=stamp, pose=pose))
        transform = T["geometry_msgs/msg/Transform"](translation=vector(position),
                                                     rotation=quaternion(yaw))
        velocity = T["geometry_msgs/msg/Twist"](
            linear=vector(traj.velocity[k]), angular=vector([0.0, 0.0, traj.yaw_rate[k]]))
        acceleration = T["geometry_msgs/msg/Twist"](
            linear=vector(traj.acceleration[k]),
            angular=vector([0.0, 0.0, traj.yaw_acceleration[k]]))
        duration = T["builtin_interfaces/msg/Duration"](sec=int(elapsed_ns[k] // 10**9),
                                                        nanosec=int(elapsed_ns[k] % 10**9))
        points.append(T["trajectory_msgs/msg/MultiDOFJointTrajectoryPoint"](
            transforms=[transform], velocities=[velocity], accelerations=[acceleration],
            time_from_start=duration))  # fmt: skip
    path = T[PATH_TYPE](header=header, poses=poses)
    trajectory = T[TRAJECTORY_TYPE](header=header, joint_names=[joint], points=points)
    return store, path, trajectory


def write_ros2_bag(folder: str | os.PathLike[str], traj: DesiredTrajectory,
                   frame_id: str = "world", start_time_ns: int = 0) -> Path:
    """Write the bag folder (module docstring); returns its path."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    folder = Path(folder)
    store, path_msg, trajectory_msg = trajectory_messages(traj, frame_id, start_time_ns)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    bag = staging / folder.name
    try:
        with Writer(bag, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP) as writer:
            for topic, msgtype, message in ((PATH_TOPIC, PATH_TYPE, path_msg),
                                            (TRAJECTORY_TOPIC, TRAJECTORY_TYPE, trajectory_msg)):
                connection = writer.add_connection(topic, msgtype, typestore=store)
                writer.write(connection, start_time_ns, store.serialize_cdr(message, msgtype))
        for item in bag.iterdir():
            with open(item, "rb") as handle:
                os.fsync(handle.fileno())
        fsync_folder(bag)
        if folder.exists():  # an earlier bag folder (the CLI refuses anything else)
            replaced = staging / ".replaced"
            os.replace(folder, replaced)
            try:
                os.replace(bag, folder)
            except OSError:
                os.replace(replaced, folder)
                raise
        else:
            os.replace(bag, folder)
        fsync_folder(folder.parent)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return folder
