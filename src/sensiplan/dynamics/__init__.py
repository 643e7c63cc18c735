"""Robot/controller pairs: the generic ClosedLoopSystem, the quadrotor with the Lee controller,
quaternion helpers, and a tiny damped mass + PID pair for tests."""

from sensiplan.dynamics.double_integrator import make_double_integrator_system
from sensiplan.dynamics.lee import (
    DEFAULT_GAINS,
    GAIN_NAMES,
    desired_body_rate,
    feedforward_rotation,
    lee_controller_output,
    lee_wrench,
)
from sensiplan.dynamics.quadrotor import (
    DELTA_P,
    NOMINAL_PARAMS,
    allocation_matrix,
    hover_input,
    make_quadrotor_system,
    quadrotor_dynamics,
)
from sensiplan.dynamics.rotations import (
    quaternion_multiply,
    quaternion_to_rotation,
    rotation_to_quaternion,
)
from sensiplan.dynamics.system import REF_DIM, ClosedLoopSystem

__all__ = [
    "DEFAULT_GAINS",
    "DELTA_P",
    "GAIN_NAMES",
    "NOMINAL_PARAMS",
    "REF_DIM",
    "ClosedLoopSystem",
    "allocation_matrix",
    "desired_body_rate",
    "feedforward_rotation",
    "hover_input",
    "lee_controller_output",
    "lee_wrench",
    "make_double_integrator_system",
    "make_quadrotor_system",
    "quadrotor_dynamics",
    "quaternion_multiply",
    "quaternion_to_rotation",
    "rotation_to_quaternion",
]
