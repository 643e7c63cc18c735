"""Steering throughput: steer (with sampling), duration only, and the vectorised lower bound.

Run: .venv/bin/python benchmarks/steering.py [--pairs N] [--seed S]
States are StateSampler draws in the window scene's room with the default bounds; each
call steers draw i to draw i + 1. Prints a table of calls per second.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sensiplan.steering import KinosplineSteering, StateSampler, SteeringBounds

WORKSPACE_MIN = np.array([-3.0, -1.75, 0.0])
WORKSPACE_MAX = np.array([3.0, 1.75, 2.5])


def _rate(function, count: int, repeats: int = 3) -> tuple[float, float]:
    """Best-of-repeats calls per second and the time per call [us]."""
    best = float("inf")
    for _ in range(repeats):
        began = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - began)
    return count / best, best / count * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=5000, help="steering pairs per measurement")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    bounds = SteeringBounds.default()
    steering = KinosplineSteering(bounds)
    rows = []
    for label, rest in (("moving states", False), ("rest states", True)):
        states = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, bounds, args.seed, rest=rest)
        states = states.sample_many(args.pairs + 1)
        starts, goals = states[:-1], states[1:]
        pairs = list(zip(starts, goals, strict=True))
        samples = np.mean([steering.steer(start, goal).num_samples for start, goal in pairs])

        def steer_all(pairs=pairs):
            for start, goal in pairs:
                steering.steer(start, goal)

        def solve_all(pairs=pairs):
            for start, goal in pairs:
                steering.solve(start, goal)

        def duration_all(pairs=pairs):
            for start, goal in pairs:
                steering.duration(start, goal)

        rows.append((f"steer, {label} ({samples:.0f} samples avg)", *_rate(steer_all, args.pairs)))
        rows.append((f"solve (no sampling), {label}", *_rate(solve_all, args.pairs)))
        rows.append((f"duration only, {label}", *_rate(duration_all, args.pairs)))

    tree = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, bounds, args.seed).sample_many(10_000)
    query = tree[0]
    rate, per_call = _rate(lambda: steering.duration_lower_bound(query, tree), 1, repeats=20)
    rows.append(
        ("duration_lower_bound, 10,000 goals per call", rate * len(tree), per_call / len(tree))
    )

    print(f"{'operation':<52} {'per second':>12} {'us per item':>12}")
    for name, per_second, microseconds in rows:
        print(f"{name:<52} {per_second:>12,.0f} {microseconds:>12.2f}")


if __name__ == "__main__":
    main()
