"""Paper Table II: success rate and planning time of several planners on one scene.

One *plan* = one planner run with seed ``base_seed + i`` (time limit, iteration limit), then,
when solved, ``monte_carlo_verdict`` of the planned trajectory with ``mc_runs`` runs (seed of the
plan). Records are kept one JSON object per line in ``records.jsonl``; the file is rewritten
atomically after every plan, so an interrupted benchmark resumes at the first missing
(planner, plan index) pair.

Aggregation per planner (``summarize``):
- ``solved``: plans whose status is ``exact_solution`` (a trajectory within the limits);
- ``success_pct``: Monte Carlo success over all runs of the solved plans (successes / runs, %),
  the paper's "success (no crash)";
- planning time mean, std (population) and median [s] over ALL plans, a failed plan counting
  with the time it ran (its time limit for a timeout), so a planner that fails is not flattered;
- also the mean trajectory duration [s] of the solved plans and mean iterations.
Planning time excludes JIT compilation: estimators are compiled (``warmup``) before the first plan.
"""

from __future__ import annotations

import csv
import io
import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sensiplan.atomic import atomic_open, to_jsonable
from sensiplan.planners import (
    EstimatorContext,
    PlannerResult,
    PlannerStatus,
    PlanningProblem,
    build_planner,
    planner_parameters,
    planner_status,
)
from sensiplan.planners.core import flat_vector
from sensiplan.planners.neighbours import TravelBound
from sensiplan.trajectory import DesiredTrajectory

TABLE_COLUMNS = (
    "planner",
    "plans",
    "solved",
    "success_pct",
    "plan_time_mean_s",
    "plan_time_std_s",
    "plan_time_median_s",
    "duration_mean_s",
    "iterations_mean",
)


@dataclass
class PlanRecord:
    """One benchmark plan (times in s; success_rate 0..1 or None when not solved; status a
    ``PlannerStatus`` word; verdict: the whole Monte Carlo verdict (``Verdict.to_dict()``:
    clearances, check method and step, tube_containment, ...) or None; code_version: the
    sensiplan version and git revision that planned it (``provenance``); records written
    before either existed read them as None)."""

    planner: str
    tubes: str
    plan_index: int
    seed: int
    status: str
    reason: str
    planning_time_s: float
    iterations: int
    tree_size: int
    duration_s: float | None
    mc_runs: int
    mc_successes: int | None
    success_rate: float | None
    stats: dict[str, Any]
    verdict: dict[str, Any] | None = None
    code_version: dict[str, Any] | None = None


def warm_up(
    estimators: dict[str, Any],
    all_batch_sizes: bool = False,
    problem: PlanningProblem | None = None,
) -> float:
    """Compile the estimators' jitted calls (batch size 1, or every batch bucket for the
    planners that batch neighbour connections) and, with ``problem``, the steering's and the
    neighbour filter's numba kernels (one steering call start -> goal and one travel bound), so
    that planning times hold no compilation; returns the seconds it took."""
    started = time.perf_counter()
    for estimator in estimators.values():
        estimator.warmup(None if all_batch_sizes else (1,))
    if problem is not None:
        start, goal = flat_vector(problem.start), flat_vector(problem.goal)
        steering = problem.steering
        steering.duration(start, goal)
        steering.duration_lower_bound(start, goal[None])
        steering.steer(start, goal)
        bound = TravelBound.for_steering(steering)
        if bound is not None:
            for towards in (False, True):
                bound.between(bound.states(goal[None]), bound.states(start[None])[0], towards)
    return time.perf_counter() - started


def plan_once(
    planner_name: str,
    scene: Any,
    problem: PlanningProblem,
    context: EstimatorContext,
    *,
    tubes: str,
    seed: int,
    time_limit_s: float,
    max_iterations: int | None,
    estimators: dict[str, Any],
    parameter_overrides: dict[str, Any] | None = None,
    progress: Callable[[int, int, float, float], None] | None = None,
) -> tuple[PlannerResult, Any]:
    """Build the planner (reusing compiled estimators), reseed the particles, solve."""
    parameters = planner_parameters(planner_name, seed=seed, **(parameter_overrides or {}))
    planner = build_planner(
        planner_name, problem, context, tubes=tubes, parameters=parameters, estimators=estimators
    )
    particles = estimators.get("particles")
    if particles is not None:
        particles.reseed(seed)
    result = planner.solve(time_limit_s, max_iterations, progress=progress)
    return result, planner


#: Verified trajectories are padded to a multiple of this many samples (verification_trajectory).
VERIFY_SAMPLES_MULTIPLE = 100


def verification_trajectory(
    trajectory: DesiredTrajectory, multiple: int = VERIFY_SAMPLES_MULTIPLE
) -> DesiredTrajectory:
    """The trajectory the Monte Carlo verdict flies: the plan, then, if it ends at rest (zero
    velocity, acceleration, jerk, yaw rate and yaw acceleration), a hover on its end state up to
    a multiple of ``multiple`` samples (0.05 s apart). The hover only adds checked samples (the
    verdict can only get stricter) and gives every plan one of few lengths, so the verdict's
    pose and motion-margin programs compile once per length bucket instead of once per plan
    (its rollout runs in time chunks, one program for every length)."""
    n = trajectory.num_samples
    extra = (-n) % multiple
    end = trajectory.reference_samples()[-1]
    at_rest = not np.any(end[3:12]) and not np.any(end[13:15])
    if extra == 0 or not at_rest:
        return trajectory
    dt = float(np.median(trajectory.intervals_s())) if n > 1 else 0.05
    t = np.concatenate([trajectory.t_s, trajectory.t_s[-1] + dt * np.arange(1, extra + 1)])
    ref = np.concatenate([trajectory.reference_samples(), np.repeat(end[None], extra, axis=0)])
    return DesiredTrajectory.from_reference_samples(t, ref)


def verdict_of(
    result: PlannerResult,
    context: EstimatorContext,
    scene: Any,
    runs: int,
    seed: int,
    tube_estimator: Any | None = None,
    sampling: str = "box",
) -> dict[str, Any] | None:
    """``monte_carlo_verdict(...).to_dict()`` of a solved plan (flown as
    ``verification_trajectory``), None otherwise. With ``tube_estimator`` (an estimator with
    ``tubes(trajectory)``, e.g. ``exact``) the verdict also reports ``tube_containment``;
    sampling: the verdict's parameter draws ("box" or "ellipsoid")."""
    judged = judge_plan(result, context, scene, runs, seed, tube_estimator, sampling)
    return None if judged is None else judged[0]


def judge_plan(
    result: PlannerResult,
    context: EstimatorContext,
    scene: Any,
    runs: int,
    seed: int,
    tube_estimator: Any | None = None,
    sampling: str = "box",
) -> tuple[dict[str, Any], np.ndarray] | None:
    """`verdict_of` plus the judged runs' positions at the flown samples (runs, T', 3) [m]
    (NaN where a run diverged): the runs a figure should draw. None when not solved."""
    if not result.solved:
        return None
    from sensiplan.evaluation.verdict import monte_carlo_verdict

    traj = verification_trajectory(result.trajectory)
    verdict = monte_carlo_verdict(
        context.system,
        scene,
        traj,
        runs=runs,
        seed=seed,
        sampling=sampling,
        gains=context.gains,
        delta_p=context.delta_p,  # the true box: the verdict applies the events itself
        tubes=None if tube_estimator is None else tube_estimator.tubes(traj),
        keep_positions=True,
    )
    out = verdict.to_dict()
    out["verified_samples"] = traj.num_samples
    out["planned_samples"] = result.trajectory.num_samples
    return out, verdict.sample_positions


class RecordStore:
    """``records.jsonl`` of PlanRecords, rewritten atomically after each append. Status words
    of earlier versions ("solved", "failed") are read as today's (``planner_status``)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.records: list[PlanRecord] = []
        if self.path.exists():
            for number, line in enumerate(self.path.read_text().splitlines(), start=1):
                if not line.strip():
                    continue
                try:
                    record = PlanRecord(**json.loads(line))
                    record.status = str(planner_status(record.status))
                    self.records.append(record)
                except (json.JSONDecodeError, TypeError, ValueError) as error:
                    raise ValueError(
                        f"{self.path}: line {number} is not a plan record ({error})"
                    ) from error

    def has(self, planner: str, plan_index: int) -> bool:
        return any(r.planner == planner and r.plan_index == plan_index for r in self.records)

    def append(self, record: PlanRecord) -> None:
        self.records.append(record)
        text = "".join(json.dumps(to_jsonable(asdict(r))) + "\n" for r in self.records)
        _write_text_atomic(self.path, text)


def _write_text_atomic(path: Path, text: str) -> None:
    with atomic_open(path, "w") as handle:
        handle.write(text)


def summarize(records: Sequence[PlanRecord], planners: Sequence[str]) -> list[dict[str, Any]]:
    """One Table II row per planner (see module docstring for the definitions)."""
    rows = []
    for name in planners:
        mine = [r for r in records if r.planner == name]
        if not mine:
            continue
        solved = [r for r in mine if r.status == PlannerStatus.EXACT_SOLUTION]
        runs = sum(r.mc_runs for r in solved if r.mc_successes is not None)
        successes = sum(r.mc_successes for r in solved if r.mc_successes is not None)
        times = [r.planning_time_s for r in mine]
        durations = [r.duration_s for r in solved if r.duration_s is not None]
        rows.append(
            {
                "planner": name,
                "plans": len(mine),
                "solved": len(solved),
                "success_pct": 100.0 * successes / runs if runs else None,
                "plan_time_mean_s": statistics.fmean(times),
                "plan_time_std_s": statistics.pstdev(times) if len(times) > 1 else 0.0,
                "plan_time_median_s": statistics.median(times),
                "duration_mean_s": statistics.fmean(durations) if durations else None,
                "iterations_mean": statistics.fmean(r.iterations for r in mine),
            }
        )
    return rows


def _fmt(value: Any, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def table_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """Table II as Markdown (planners as rows)."""
    lines = [
        "| planner | plans | solved | success (%) | plan time (s) mean ± std | median (s) "
        "| duration (s) | iterations |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['planner']} | {r['plans']} | {r['solved']} | {_fmt(r['success_pct'])} | "
            f"{_fmt(r['plan_time_mean_s'], 2)} ± {_fmt(r['plan_time_std_s'], 2)} | "
            f"{_fmt(r['plan_time_median_s'], 2)} | {_fmt(r['duration_mean_s'], 2)} | "
            f"{_fmt(r['iterations_mean'], 0)} |"
        )
    return "\n".join(lines) + "\n"


def table_csv(rows: Sequence[dict[str, Any]]) -> str:
    """Table II as CSV with the TABLE_COLUMNS header."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=TABLE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r[k] is None else r[k] for k in TABLE_COLUMNS})
    return buffer.getvalue()


def write_tables(out_dir: Path, rows: Sequence[dict[str, Any]], metadata: dict[str, Any]) -> None:
    """table.md, table.csv and table.json (rows + metadata), each written atomically."""
    _write_text_atomic(out_dir / "table.md", table_markdown(rows))
    _write_text_atomic(out_dir / "table.csv", table_csv(rows))
    payload = {"rows": list(rows), "metadata": metadata}
    _write_text_atomic(out_dir / "table.json", json.dumps(to_jsonable(payload), indent=2) + "\n")
