"""Exports of a planned desired trajectory to the formats flight stacks read (issue 10 item 2).

- ``px4``: PX4 ``TrajectorySetpoint`` fields in NED (``export.px4``);
- ``crazyflie``: the uav_trajectories polynomial CSV of the Crazyflie high-level commander,
  one exact degree-7 piece per sample interval (``export.crazyflie``);
- ``ros2_bag``: a ROS 2 bag folder (metadata.yaml + MCAP) with ``nav_msgs/msg/Path`` and
  ``trajectory_msgs/msg/MultiDOFJointTrajectory``, written without ROS by ``rosbags``
  (``export.ros2_bag``).

Our world frame is ENU (x east, y north, z up) with the body frame FLU (x forward, y left,
z up); yaw is the heading of the body x axis from world x, counter-clockwise about z.
"""
