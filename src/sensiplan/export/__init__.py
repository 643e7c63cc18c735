"""Exports of a planned desired trajectory to the formats flight stacks read (issue 10 item 2).

- ``px4``: PX4 ``TrajectorySetpoint`` fields in NED (``export.px4``);
- ``crazyflie``: the uav_trajectories polynomial CSV of the Crazyflie high-level commander,
  degree-7 pieces that fit the firmware's 31 (``export.crazyflie``);
- ``ros2_bag``: a ROS 2 bag folder (metadata.yaml + MCAP) with ``nav_msgs/msg/Path`` and
  ``trajectory_msgs/msg/MultiDOFJointTrajectory``, written without ROS by ``rosbags``
  (``export.ros2_bag``).

Our world frame is ENU (x east, y north, z up) with the body frame FLU (x forward, y left,
z up); yaw is the heading of the body x axis from world x, counter-clockwise about z.
"""

from sensiplan.export.crazyflie import (
    CRAZYFLIE_MAX_PIECES,
    CrazyflieFit,
    fit_crazyflie_pieces,
    write_crazyflie_csv,
)
from sensiplan.export.px4 import trajectory_setpoints, write_px4_csv
from sensiplan.export.ros2_bag import write_ros2_bag

__all__ = [
    "CRAZYFLIE_MAX_PIECES",
    "CrazyflieFit",
    "fit_crazyflie_pieces",
    "trajectory_setpoints",
    "write_crazyflie_csv",
    "write_px4_csv",
    "write_ros2_bag",
]
