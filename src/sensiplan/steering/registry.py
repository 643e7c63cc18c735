"""The steering methods by name, for scene files and the command line."""

from __future__ import annotations

from sensiplan.steering.bounds import SteeringBounds
from sensiplan.steering.kinospline import KinosplineSteering, SteeringMethod
from sensiplan.steering.ruckig_steering import RuckigSteering
from sensiplan.trajectory import SAMPLE_TIME_S

#: name -> class; "kinospline" (snap-bounded, the default) and "ruckig" (jerk-limited).
STEERING_METHODS: dict[str, type[SteeringMethod]] = {
    "kinospline": KinosplineSteering,
    "ruckig": RuckigSteering,
}
DEFAULT_STEERING = "kinospline"


def make_steering(
    name: str = DEFAULT_STEERING,
    bounds: SteeringBounds | None = None,
    sample_time_s: float = SAMPLE_TIME_S,
    snap_to_samples: bool = True,
) -> SteeringMethod:
    """The steering method called ``name`` (a key of STEERING_METHODS)."""
    try:
        cls = STEERING_METHODS[name]
    except KeyError:
        raise ValueError(
            f"steering must be one of {', '.join(STEERING_METHODS)}, got {name!r}"
        ) from None
    return cls(bounds, sample_time_s=sample_time_s, snap_to_samples=snap_to_samples)
