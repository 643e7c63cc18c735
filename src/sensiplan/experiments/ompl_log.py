"""OMPL benchmark logs of our benchmark records, for ``ompl_benchmark_statistics.py`` and
Planner Arena.

The layout is the one ``ompl::tools::Benchmark::saveResultsToStream`` writes, line by line:

    sensiplan version 0.1.0                 (OMPL: "OMPL version 1.6.0")
    Experiment window                       (one word)
    3 experiment properties                 then lines "name TYPE = value"
    Running on HOST
    Starting at 2026-01-01 12:00:00
    <<<|                                    setup text, then "|>>>"
    <<<|                                    CPU text, then "|>>>"
    0 is the random seed
    60 seconds per run
    0 MB per run                            (no memory limit is enforced)
    20 runs per planner
    123.4 seconds spent to collect the data (sum of the records' planning times)
    1 enum type
    status|Unknown status|Invalid start|...|Infeasible   (OMPL's PlannerStatus, in its order)
    2 planners
    rrt                                     then, per planner:
    8 common properties                     lines "name = value" (planner parameters)
    9 properties for each run               lines "words TYPE" (TYPE: REAL, INTEGER, BOOLEAN, ENUM)
    20 runs                                 one line per run: each property's value then "; "
    .                                       (empty value: the property does not apply)

Property names are sorted, as OMPL sorts them. Per run: ``time REAL`` (planning time [s],
compilation excluded), ``status ENUM`` (index into the enum line), ``solved BOOLEAN`` (exact
solution), ``iterations INTEGER``, ``graph states INTEGER`` (tree size), ``seed INTEGER``,
``edge evaluations INTEGER``, and for solved runs ``approximate solution BOOLEAN`` (0),
``best cost REAL`` (trajectory duration [s]) and the Monte Carlo verdict ``monte carlo runs
INTEGER``, ``monte carlo successes INTEGER``, ``monte carlo success rate REAL`` (0..1).
"""

from __future__ import annotations

import datetime
import math
import os
import platform
import socket
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from sensiplan.atomic import atomic_open
from sensiplan.planners import PlannerStatus, planner_parameters, planner_status

#: OMPL's ompl::base::PlannerStatus::StatusType values, in enum order, as asString() names them.
OMPL_STATUS_NAMES: tuple[str, ...] = (
    "Unknown status",
    "Invalid start",
    "Invalid goal",
    "Unrecognized goal type",
    "Timeout",
    "Approximate solution",
    "Exact solution",
    "Crash",
    "Abort",
    "Infeasible",
)
#: Our status -> its OMPL enum index.
OMPL_STATUS_INDEX: dict[PlannerStatus, int] = {
    PlannerStatus.INVALID_START: 1,
    PlannerStatus.INVALID_GOAL: 2,
    PlannerStatus.TIMEOUT: 4,
    PlannerStatus.APPROXIMATE_SOLUTION: 5,
    PlannerStatus.EXACT_SOLUTION: 6,
    PlannerStatus.INFEASIBLE: 9,
}


def ompl_log_text(
    records: Sequence[Any],
    planners: Sequence[str],
    config: Mapping[str, Any],
    *,
    version: str,
    started: datetime.datetime,
) -> str:
    """The OMPL benchmark log of ``records`` (``PlanRecord``s) for ``planners`` (in that order,
    those with records only). ``config``: the benchmark settings (scene, plans, mc_runs, seed,
    time_limit, tubes, ...); ``version``: sensiplan's; ``started``: the time written after
    "Starting at"."""
    lines = [
        f"sensiplan version {version}",
        f"Experiment {_word(str(config.get('scene', 'NO_NAME')))}",
    ]
    properties = {
        "scene TEXT": config.get("scene"),
        "tubes TEXT": config.get("tubes"),
        "mc_runs INTEGER": config.get("mc_runs"),
    }
    lines.append(f"{len(properties)} experiment properties")
    lines += [f"{name} = {_text(value)}" for name, value in properties.items()]
    lines += [
        f"Running on {_word(socket.gethostname() or 'UNKNOWN')}",
        f"Starting at {started.strftime('%Y-%m-%d %H:%M:%S')}",
        "<<<|",
        *(f"{key}: {_text(value)}" for key, value in config.items()),
        "|>>>",
        "<<<|",
        *_cpu_lines(),
        "|>>>",
        f"{int(config.get('seed', 0))} is the random seed",
        f"{_number(config.get('time_limit', 0.0))} seconds per run",
        "0 MB per run",
        f"{int(config.get('plans', 0))} runs per planner",
        f"{_number(sum(float(r.planning_time_s) for r in records))} seconds spent to collect "
        "the data",
        "1 enum type",
        "|".join(("status", *OMPL_STATUS_NAMES)),
    ]
    present = [p for p in planners if any(r.planner == p for r in records)]
    lines.append(f"{len(present)} planners")
    for name in present:
        runs = sorted((r for r in records if r.planner == name), key=lambda r: r.plan_index)
        common = _common_properties(name, config)
        lines.append(name)
        lines.append(f"{len(common)} common properties")
        lines += [f"{key} = {common[key]}" for key in sorted(common)]
        values = [_run_properties(r) for r in runs]
        names = sorted({key for run in values for key in run})
        lines.append(f"{len(names)} properties for each run")
        lines += names
        lines.append(f"{len(values)} runs")
        lines += ["".join(f"{run.get(key, '')}; " for key in names) for run in values]
        lines.append(".")
    return "\n".join(lines) + "\n"


def write_ompl_log(path: str | os.PathLike[str], records: Sequence[Any],
                   planners: Sequence[str], config: Mapping[str, Any], *, version: str,
                   started: datetime.datetime) -> Path:
    """Write ``ompl_log_text(...)`` to ``path`` atomically."""
    path = Path(path)
    text = ompl_log_text(records, planners, config, version=version, started=started)
    with atomic_open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
    return path


def _common_properties(name: str, config: Mapping[str, Any]) -> dict[str, str]:
    parameters = asdict(planner_parameters(
        name, convergence_iterations=config.get("convergence_iterations")))
    parameters.pop("seed", None)  # per run (seed + plan index)
    common = {key: _text(value) for key, value in parameters.items()}
    common["tubes"] = _text(config.get("tubes"))
    common["max_iterations"] = _text(config.get("max_iterations"))
    return common


def _run_properties(record: Any) -> dict[str, str]:
    status = planner_status(record.status)
    solved = status == PlannerStatus.EXACT_SOLUTION
    run = {
        "time REAL": _number(record.planning_time_s),
        "status ENUM": str(OMPL_STATUS_INDEX[status]),
        "solved BOOLEAN": "1" if solved else "0",
        "iterations INTEGER": str(int(record.iterations)),
        "graph states INTEGER": str(int(record.tree_size)),
        "seed INTEGER": str(int(record.seed)),
    }
    evaluations = (record.stats or {}).get("edge_evaluations")
    if evaluations is not None:
        run["edge evaluations INTEGER"] = str(int(evaluations))
    if solved:
        run["approximate solution BOOLEAN"] = "0"
        if record.duration_s is not None:
            run["best cost REAL"] = _number(record.duration_s)
        if record.mc_successes is not None:
            run["monte carlo runs INTEGER"] = str(int(record.mc_runs))
            run["monte carlo successes INTEGER"] = str(int(record.mc_successes))
            run["monte carlo success rate REAL"] = _number(record.success_rate)
    return run


def _cpu_lines() -> list[str]:
    lines = [f"platform: {platform.platform()}", f"cores: {os.cpu_count()}"]
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as handle:
            models = [line.split(":", 1)[1].strip() for line in handle
                      if line.startswith("model name")]
    except OSError:
        models = []
    if models:
        lines.append(f"model: {models[0]}")
    return lines


def _number(value: Any) -> str:
    if value is None:
        return ""
    value = float(value)
    if math.isnan(value):
        return "nan"
    if math.isinf(value):
        return "inf"
    return repr(value)


def _text(value: Any) -> str:
    """One line, no " = " (the separator of name and value) and no leading "|>>>"."""
    if isinstance(value, bool):
        return "1" if value else "0"
    if value is None:
        return ""
    if isinstance(value, (list, tuple)):
        value = ",".join(_text(v) for v in value)
    text = " ".join(str(value).split())
    return text.replace(" = ", "=").removeprefix("|>>>")


def _word(text: str) -> str:
    return "_".join(text.split()) or "NO_NAME"
