"""Evaluation: robust edge validity (paper Alg. 2, IsRobust) and the Monte Carlo verdict."""

from sensiplan.evaluation.robustness import (
    RobustCheck,
    poses_from_states,
    robust_edge_check,
    robust_sample_flags,
    robust_samples_ok,
)
from sensiplan.evaluation.verdict import (
    MAX_CLEARANCE_POSES,
    Verdict,
    event_start_samples,
    monte_carlo_verdict,
    parameter_schedule,
)

__all__ = [
    "MAX_CLEARANCE_POSES",
    "RobustCheck",
    "Verdict",
    "event_start_samples",
    "monte_carlo_verdict",
    "parameter_schedule",
    "poses_from_states",
    "robust_edge_check",
    "robust_sample_flags",
    "robust_samples_ok",
]
