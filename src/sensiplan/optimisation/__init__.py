"""Accuracy optimisation (A-Optim, paper Sect. IV-C) of a robust trajectory and its gains."""

from sensiplan.optimisation.aoptim import (
    AOptim,
    AOptimNotRobust,
    AOptimParameters,
    AOptimResult,
    TrajectoryScore,
    accuracy_cost,
    shifted_indices,
    splice_segment,
)

__all__ = [
    "AOptim",
    "AOptimNotRobust",
    "AOptimParameters",
    "AOptimResult",
    "TrajectoryScore",
    "accuracy_cost",
    "shifted_indices",
    "splice_segment",
]
