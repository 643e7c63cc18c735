"""Steering throughput: snap-bounded Kinosplines against ruckig (jerk-limited), same run.

Run: .venv/bin/python benchmarks/steering.py [--pairs N] [--seed S]
States are StateSampler draws in the window scene's room with the default bounds; each
call steers draw i to draw i + 1 (or, for the 1 s edges, to where draw i's velocity carries it in
1 s, nudged). Prints the time per call of each method, the ratio kinospline / ruckig and the
target ratio (issue: `duration` and `steer` of a 1 s edge at most 3x ruckig's time per call).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sensiplan.steering import KinosplineSteering, RuckigSteering, StateSampler, SteeringBounds

WORKSPACE_MIN = np.array([-3.0, -1.75, 0.0])
WORKSPACE_MAX = np.array([3.0, 1.75, 2.5])
TARGET_RATIO = 3.0


def _per_call_us(function, pairs, repeats: int = 3) -> float:
    """Best-of-repeats time per call [us]."""
    best = float("inf")
    for _ in range(repeats):
        began = time.perf_counter()
        for start, goal in pairs:
            function(start, goal)
        best = min(best, time.perf_counter() - began)
    return best / len(pairs) * 1e6


def _one_second_pairs(states: np.ndarray, steering, seed: int) -> list:
    """(start, goal) pairs whose snap-bounded motion lasts 0.8-1.2 s: the goal is where the
    start's velocity carries it in 1 s, nudged by a few cm and cm/s, at zero acceleration."""
    rng = np.random.default_rng(seed)
    pairs = []
    for start in states:
        goal = start.copy()
        goal[0:4] = start[0:4] + start[4:8] * 1.0 + rng.normal(0.0, [0.1, 0.1, 0.1, 0.05])
        goal[4:8] = np.clip(start[4:8] + rng.normal(0.0, [0.2, 0.2, 0.2, 0.02]),
                            -0.9 * steering.bounds.v_max, 0.9 * steering.bounds.v_max)
        goal[8:12] = 0.0
        if 0.8 <= steering.duration(start, goal) <= 1.2:
            pairs.append((start, goal))
    return pairs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=3000, help="steering pairs per measurement")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    bounds = SteeringBounds.default()
    snap, jerk = KinosplineSteering(bounds), RuckigSteering(bounds)
    states = StateSampler(WORKSPACE_MIN, WORKSPACE_MAX, bounds, args.seed).sample_many(
        args.pairs + 1
    )
    random_pairs = list(zip(states[:-1], states[1:], strict=True))
    snap.steer(*random_pairs[0])  # load the compiled kernels before timing
    short_pairs = _one_second_pairs(states, snap, args.seed)
    rows = []
    for label, pairs, method, target in (
        ("duration, random pairs", random_pairs, "duration", TARGET_RATIO),
        ("duration, 1 s edges", short_pairs, "duration", TARGET_RATIO),
        ("steer with sampling, 1 s edges", short_pairs, "steer", TARGET_RATIO),
        ("steer with sampling, random pairs", random_pairs, "steer", None),
        ("solve (no sampling), random pairs", random_pairs, "solve", None),
    ):
        ours = _per_call_us(getattr(snap, method), pairs)
        theirs = _per_call_us(getattr(jerk, method), pairs)
        rows.append((label, len(pairs), ours, theirs, ours / theirs, target))

    tree = states[:-1]
    query = states[-1]
    began = time.perf_counter()
    for _ in range(20):
        snap.duration_lower_bound(query, tree)
    lower_bound_us = (time.perf_counter() - began) / 20 / len(tree) * 1e6

    print(f"{'operation':<36} {'pairs':>6} {'kinospline us':>14} {'ruckig us':>10} "
          f"{'ratio':>6} {'target':>7}")  # fmt: skip
    for label, count, ours, theirs, ratio, target in rows:
        verdict = "" if target is None else (" met" if ratio <= target else " MISSED")
        target_text = "-" if target is None else f"<={target:.0f}x"
        print(f"{label:<36} {count:>6} {ours:>14.1f} {theirs:>10.1f} {ratio:>5.2f}x "
              f"{target_text:>7}{verdict}")  # fmt: skip
    print(f"duration_lower_bound (vectorised): {lower_bound_us:.3f} us per goal "
          f"over {len(tree)} goals")  # fmt: skip


if __name__ == "__main__":
    main()
