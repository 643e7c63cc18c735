"""Peak memory and time of a long continuous-time Monte Carlo verdict (issue 12 benchmark).

A 60 s trajectory (a slow figure-of-eight around 10 floor-to-ceiling cylinders, 1,201 samples,
24,001 checked substeps per run) is judged with 30 runs, each setting in its own process (peak
RSS from ``getrusage``; times after a compiling warm-up verdict): the verdict as shipped (runs
in chunks of ``RUN_CHUNK``), and the baseline of one chunk holding all runs (collision queries
in chunks of ``CHECK_CHUNK`` poses in both; the verdict before issue 12 also checked all poses in
one call, 7.3 GB for a 21 s plan with 5 cylinders, which this machine cannot afford at 60 s).
Target: peak under 1.5 GB. Prints one table with the ratio to the
baseline and to the target.

    .venv/bin/python benchmarks/verdict_memory.py [--runs 30] [--duration-s 60]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

TARGET_PEAK_MB = 1500.0

CHILD = r"""
import json, resource, sys, time
import numpy as np
import sensiplan
sensiplan.configure_jax()
from sensiplan.dynamics import make_quadrotor_system
from sensiplan.evaluation import monte_carlo_verdict
from sensiplan.scenes import scene_from_dict
from sensiplan.trajectory import DesiredTrajectory

runs, duration, chunk = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
cylinders = [
    {"kind": "cylinder", "name": f"column {i}", "center": [x, y, 1.25], "radius": 0.12,
     "length": 2.5}
    for i, (x, y) in enumerate(
        [(-2.4, -1.2), (-2.4, 1.2), (-1.2, 0.0), (0.0, -1.2), (0.0, 1.2),
         (1.2, 0.0), (2.4, -1.2), (2.4, 1.2), (-2.6, 0.0), (2.6, 0.0)])
]
scene = scene_from_dict({
    "name": "ten-columns",
    "workspace": {"min": [-3.5, -2.5, 0.0], "max": [3.5, 2.5, 2.5]},
    "robot": {"half_extents": [0.25, 0.25, 0.095], "center": [0.0, 0.0, -0.055]},
    "start": {"position": [0.0, 0.0, 1.2], "yaw_deg": 0.0},
    "goal": {"position": [0.0, 0.0, 1.2], "yaw_deg": 0.0},
    "obstacles": cylinders,
}, "ten-columns.toml")
t = np.arange(0.0, duration + 1e-9, 0.05)
w = 2 * np.pi / 20.0  # one figure-of-eight every 20 s, through the room's free middle lanes
pos = np.stack([1.8 * np.sin(w * t), 0.6 * np.sin(2 * w * t), 1.2 + 0 * t], -1)
vel = np.stack([1.8 * w * np.cos(w * t), 1.2 * w * np.cos(2 * w * t), 0 * t], -1)
acc = np.stack([-1.8 * w**2 * np.sin(w * t), -2.4 * w**2 * np.sin(2 * w * t), 0 * t], -1)
jerk = np.stack([-1.8 * w**3 * np.cos(w * t), -4.8 * w**3 * np.cos(2 * w * t), 0 * t], -1)
zero = np.zeros(len(t))
traj = DesiredTrajectory(t, pos, vel, acc, jerk, zero, zero, zero)
system = make_quadrotor_system()
monte_carlo_verdict(system, scene, traj, runs=min(runs, chunk), seed=0, run_chunk=chunk)  # compile
start = time.perf_counter()
verdict = monte_carlo_verdict(system, scene, traj, runs=runs, seed=0, run_chunk=chunk)
elapsed = time.perf_counter() - start
peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps({"peak_mb": peak_mb, "time_s": elapsed, "success_rate": verdict.success_rate,
                  "samples": traj.num_samples, "check_step_s": verdict.check_step_s}))
"""


def run_child(runs: int, duration_s: float, chunk: int) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(runs), str(duration_s), str(chunk)],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--duration-s", type=float, default=60.0)
    args = parser.parse_args()
    from sensiplan.evaluation.verdict import RUN_CHUNK

    shipped = run_child(args.runs, args.duration_s, RUN_CHUNK)
    baseline = run_child(args.runs, args.duration_s, args.runs)
    print(
        f"continuous verdict, {args.runs} runs x {shipped['samples']} samples "
        f"(checked every {shipped['check_step_s']} s), 10 cylinders"
    )
    print(f"{'setting':<34} {'peak RSS MB':>12} {'time s':>8} {'/ baseline':>11} {'/ target':>9}")
    for name, row in (
        (f"runs in chunks of {RUN_CHUNK} (shipped)", shipped),
        (f"one chunk of {args.runs} runs (baseline)", baseline),
    ):
        print(
            f"{name:<34} {row['peak_mb']:>12.0f} {row['time_s']:>8.1f} "
            f"{row['peak_mb'] / baseline['peak_mb']:>11.2f} "
            f"{row['peak_mb'] / TARGET_PEAK_MB:>9.2f}"
        )
    print(f"success rate (same draws in both): {shipped['success_rate']:.3f} / "
          f"{baseline['success_rate']:.3f}")


if __name__ == "__main__":
    main()
