"""Closed-loop rollout with exact sensitivity (paper eq. 3), uncertainty tubes (eq. 4) and
Monte Carlo simulation, for any ClosedLoopSystem."""

from sensiplan.sensitivity.rollout import (
    DEFAULT_MAX_STEP_S,
    RolloutOutput,
    RolloutState,
    batched_closed_loop_rollout,
    closed_loop_rollout,
    initial_rollout_state,
    interpolate_reference,
    pad_reference,
    stack_rollout_states,
    substeps_per_interval,
)

__all__ = [
    "DEFAULT_MAX_STEP_S",
    "RolloutOutput",
    "RolloutState",
    "batched_closed_loop_rollout",
    "closed_loop_rollout",
    "initial_rollout_state",
    "interpolate_reference",
    "pad_reference",
    "stack_rollout_states",
    "substeps_per_interval",
]
