"""Write the example desired trajectory `examples/maneuver.csv`.

A smooth 3 m manoeuvre in 4 s: x follows a minimum-jerk (quintic) profile from -1.5 m to
1.5 m, y and z make a bump of 0.4 m and 0.2 m shaped 64 s^3 (1 - s)^3 (s = t / duration;
zero velocity and acceleration at both ends), and yaw turns from 0 to 0.5 rad on the same
minimum-jerk profile. Every derivative (velocity, acceleration, jerk, yaw rate and yaw
acceleration) is exact, from the polynomials. Samples every 0.05 s; with a duration that is not
a multiple of the step, the last interval is shorter and ends on the exact end state.

    python examples/make_example_trajectory.py [--out examples/maneuver.csv] [--duration 4.0]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from numpy.polynomial import Polynomial

from sensiplan.trajectory import SAMPLE_TIME_S, DesiredTrajectory
from sensiplan.trajectory_io import write_desired_trajectory

START_M = np.array([-1.5, 0.0, 1.0])
TRAVEL_M = np.array([3.0, 0.0, 0.0])
BUMP_M = np.array([0.0, 0.4, 0.2])
YAW_TURN_RAD = 0.5


def example_trajectory(duration_s: float = 4.0, step_s: float = SAMPLE_TIME_S) -> DesiredTrajectory:
    """The example manoeuvre sampled every ``step_s`` [s] plus the exact end at ``duration_s``."""
    if duration_s <= 0 or step_s <= 0:
        raise ValueError("duration and step must be positive")
    num_full = int(np.floor(duration_s / step_s + 1e-9))
    t = np.arange(num_full + 1) * step_s
    if duration_s - t[-1] > 1e-9 * step_s:
        t = np.append(t, duration_s)
    else:
        t[-1] = duration_s
    s = Polynomial([0.0, 1.0 / duration_s])  # normalised time as a polynomial in t
    min_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    bump = 64 * s**3 * (1 - s) ** 3
    axes = [START_M[i] + TRAVEL_M[i] * min_jerk + BUMP_M[i] * bump for i in range(3)]
    yaw = YAW_TURN_RAD * min_jerk

    def derivative(polys: list[Polynomial], order: int) -> np.ndarray:
        return np.stack([p.deriv(order)(t) if order else p(t) for p in polys], axis=1)

    return DesiredTrajectory(
        t_s=t,
        position=derivative(axes, 0),
        velocity=derivative(axes, 1),
        acceleration=derivative(axes, 2),
        jerk=derivative(axes, 3),
        yaw=yaw(t),
        yaw_rate=yaw.deriv(1)(t),
        yaw_acceleration=yaw.deriv(2)(t),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("maneuver.csv"))
    parser.add_argument("--duration", type=float, default=4.0, help="manoeuvre duration [s]")
    args = parser.parse_args()
    traj = example_trajectory(args.duration)
    write_desired_trajectory(args.out, traj)
    print(f"wrote {args.out}: {traj.num_samples} samples over {traj.duration_s:.3f} s")


if __name__ == "__main__":
    main()
