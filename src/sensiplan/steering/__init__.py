"""Steering: flat states, bounds, Kinospline (ruckig) steering and a random-state sampler."""

from sensiplan.steering.bounds import DOF_NAMES, NUM_DOFS, SteeringBounds
from sensiplan.steering.kinospline import (
    Kinospline,
    KinosplineSteering,
    double_integrator_min_time,
    flat_state_duration_lower_bound,
    shortest_turn_goal_yaw,
    states_steerable,
    wrap_angle,
)
from sensiplan.steering.sampler import StateSampler
from sensiplan.steering.state import (
    FLAT_STATE_DIM,
    FlatState,
    as_flat_vector,
    as_flat_vectors,
    jerk_feasible,
)

__all__ = [
    "DOF_NAMES",
    "FLAT_STATE_DIM",
    "NUM_DOFS",
    "FlatState",
    "Kinospline",
    "KinosplineSteering",
    "StateSampler",
    "SteeringBounds",
    "as_flat_vector",
    "as_flat_vectors",
    "double_integrator_min_time",
    "flat_state_duration_lower_bound",
    "jerk_feasible",
    "shortest_turn_goal_yaw",
    "states_steerable",
    "wrap_angle",
]
