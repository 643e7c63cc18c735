"""Steering: flat states, bounds, snap-bounded Kinosplines (default), jerk-limited ruckig
steering for comparison, and a random-state sampler."""

from sensiplan.steering.bounds import (
    DEFAULT_S_MAX,
    DOF_NAMES,
    NUM_DOFS,
    SteeringBounds,
    snap_feasible,
    stop_velocity_change,
    transition_duration,
)
from sensiplan.steering.kinospline import (
    Kinospline,
    KinosplineSteering,
    SteeringMethod,
    double_integrator_min_time,
    flat_state_duration_lower_bound,
    goal_with_shortest_yaw,
    shortest_turn_goal_yaw,
    states_steerable,
    wrap_angle,
)
from sensiplan.steering.registry import STEERING_METHODS, make_steering
from sensiplan.steering.ruckig_steering import RuckigSteering, jerk_states_steerable
from sensiplan.steering.sampler import StateSampler
from sensiplan.steering.state import (
    FLAT_STATE_DIM,
    FlatState,
    as_flat_vector,
    as_flat_vectors,
    jerk_feasible,
)

__all__ = [
    "DEFAULT_S_MAX",
    "DOF_NAMES",
    "FLAT_STATE_DIM",
    "NUM_DOFS",
    "STEERING_METHODS",
    "FlatState",
    "Kinospline",
    "KinosplineSteering",
    "RuckigSteering",
    "StateSampler",
    "SteeringBounds",
    "SteeringMethod",
    "as_flat_vector",
    "as_flat_vectors",
    "double_integrator_min_time",
    "flat_state_duration_lower_bound",
    "goal_with_shortest_yaw",
    "jerk_feasible",
    "jerk_states_steerable",
    "make_steering",
    "shortest_turn_goal_yaw",
    "snap_feasible",
    "states_steerable",
    "stop_velocity_change",
    "transition_duration",
    "wrap_angle",
]
