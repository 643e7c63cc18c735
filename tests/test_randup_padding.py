"""RandUP's epsilon padding (issue 11): every particle's box grows by the padding on each axis."""

import numpy as np
import pytest
from test_continuous import constant_speed_line, thin_wall_scene

from sensiplan.dynamics.quadrotor import make_quadrotor_system
from sensiplan.planners import EstimatorContext, make_estimator
from sensiplan.trajectory import DesiredTrajectory


def test_padding_grows_every_particle_box():
    system = make_quadrotor_system()
    scene = thin_wall_scene()  # wall y in [-1, 1]; robot box half width 0.05 m
    context = EstimatorContext.from_scene(scene, system=system)
    line = constant_speed_line()
    beside = DesiredTrajectory(
        line.t_s, line.position + [0.0, 1.2, 0.0], line.velocity, line.acceleration,
        line.jerk, line.yaw, line.yaw_rate, line.yaw_acceleration,
    )  # fmt: skip
    start = np.zeros(12)
    start[0:3] = beside.position[0]
    start[4:7] = beside.velocity[0]
    # The box's -y side passes 0.15 m from the wall's end (y = 1.0).
    verdicts = {}
    for padding in (0.0, 0.1, 0.2):
        particles = make_estimator("particles", context, padding_m=padding)
        verdicts[padding] = particles.evaluate([particles.root(start)], [beside])[0]
    assert verdicts[0.0].valid and verdicts[0.1].valid
    assert not verdicts[0.2].valid and verdicts[0.2].reason == "collision"
    # Sample k is at x = -2 + 0.2 k; the padded box (half length 0.25 m) overlaps the wall's
    # x [-0.92, -0.88] for x in [-1.17, -0.63]: first at sample 5 (x = -1.0).
    assert verdicts[0.2].first_invalid_sample == 5
    with pytest.raises(ValueError, match="padding_m"):
        make_estimator("particles", context, padding_m=-0.01)
