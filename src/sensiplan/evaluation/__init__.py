"""Evaluation: robust edge validity (paper Alg. 2, IsRobust), continuous-time margins and the
Monte Carlo verdict."""

from sensiplan.evaluation.continuous import (
    motion_margins,
    neighbour_max,
    rotation_angle,
    rotation_growth,
)
from sensiplan.evaluation.robustness import (
    RobustCheck,
    continuous_input_flags,
    input_margins,
    poses_from_states,
    robust_edge_check,
    robust_sample_flags,
    robust_samples_ok,
)
from sensiplan.evaluation.verdict import (
    CHECK_METHOD,
    DEFAULT_CHECK_STEP_S,
    Verdict,
    dense_times,
    event_start_samples,
    monte_carlo_verdict,
    parameter_schedule,
    tube_containment,
)

__all__ = [
    "CHECK_METHOD",
    "DEFAULT_CHECK_STEP_S",
    "RobustCheck",
    "Verdict",
    "continuous_input_flags",
    "input_margins",
    "dense_times",
    "event_start_samples",
    "motion_margins",
    "neighbour_max",
    "monte_carlo_verdict",
    "parameter_schedule",
    "poses_from_states",
    "robust_edge_check",
    "robust_sample_flags",
    "robust_samples_ok",
    "rotation_angle",
    "rotation_growth",
    "tube_containment",
]
