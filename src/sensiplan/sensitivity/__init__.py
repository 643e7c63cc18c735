"""Closed-loop rollout with exact sensitivity (paper eq. 3), uncertainty tubes (eq. 4) and
Monte Carlo simulation, for any ClosedLoopSystem."""

from sensiplan.sensitivity.montecarlo import (
    SAMPLING_METHODS,
    monte_carlo_rollouts,
    sample_parameters,
)
from sensiplan.sensitivity.rollout import (
    DEFAULT_MAX_STEP_S,
    RolloutOutput,
    RolloutState,
    batched_closed_loop_rollout,
    closed_loop_rollout,
    dense_reference,
    initial_rollout_state,
    interpolate_reference,
    pad_reference,
    parameter_batch_rollout,
    sample_references,
    stack_rollout_states,
    substeps_per_interval,
)
from sensiplan.sensitivity.tubes import (
    TUBE_METHODS,
    Tubes,
    compute_tubes,
    pose_sensitivities,
    pose_tube_radii,
    tube_radii,
)

__all__ = [
    "SAMPLING_METHODS",
    "TUBE_METHODS",
    "Tubes",
    "compute_tubes",
    "pose_sensitivities",
    "pose_tube_radii",
    "monte_carlo_rollouts",
    "parameter_batch_rollout",
    "sample_parameters",
    "tube_radii",
    "DEFAULT_MAX_STEP_S",
    "RolloutOutput",
    "RolloutState",
    "batched_closed_loop_rollout",
    "closed_loop_rollout",
    "dense_reference",
    "sample_references",
    "initial_rollout_state",
    "interpolate_reference",
    "pad_reference",
    "stack_rollout_states",
    "substeps_per_interval",
]
