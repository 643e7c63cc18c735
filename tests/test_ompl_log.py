"""OMPL benchmark logs (issue 10 item 3): read back by a parser written here from the format's
rules (``ompl::tools::Benchmark::saveResultsToStream``, as ``ompl_benchmark_statistics.py``
reads it), not from our writer."""

from __future__ import annotations

import datetime
from typing import Any

import pytest

# OMPL's PlannerStatus::asString() values in enum order (UNKNOWN = 0 ... INFEASIBLE = 9).
OMPL_STATUS = ["Unknown status", "Invalid start", "Invalid goal", "Unrecognized goal type",
               "Timeout", "Approximate solution", "Exact solution", "Crash", "Abort",
               "Infeasible"]
RUN_TYPES = {"REAL", "INTEGER", "BOOLEAN", "ENUM"}


class _Lines:
    def __init__(self, text: str) -> None:
        assert text.endswith("\n"), "the log ends with a newline"
        self.lines = text[:-1].split("\n")
        self.at = 0

    def take(self) -> str:
        assert self.at < len(self.lines), "the log ends early"
        line = self.lines[self.at]
        self.at += 1
        return line

    def count(self, suffix: str) -> int:
        line = self.take()
        number, _, rest = line.partition(" ")
        assert rest == suffix, f"expected 'N {suffix}', got {line!r}"
        return int(number)

    def value(self, suffix: str) -> str:
        line = self.take()
        assert line.endswith(" " + suffix), f"expected '... {suffix}', got {line!r}"
        return line[: -len(suffix) - 1]

    def block(self) -> str:
        assert self.take() == "<<<|"
        text = []
        while (line := self.take()) != "|>>>":
            text.append(line)
        return "\n".join(text)


def _cell(text: str, kind: str, enum_size: int) -> Any:
    if text == "" or text in ("nan", "inf"):
        return None
    if kind == "REAL":
        return float(text)
    if kind == "INTEGER":
        return int(text)
    if kind == "BOOLEAN":
        assert text in ("0", "1"), text
        return text == "1"
    value = int(text)
    assert 0 <= value < enum_size, text
    return value


def parse_ompl_log(text: str) -> dict[str, Any]:
    """Every field of an OMPL benchmark log; fails on any line out of the format."""
    lines = _Lines(text)
    head = lines.take().split(" ")
    assert len(head) == 3 and head[1] == "version", head
    log: dict[str, Any] = {"library": head[0], "version": head[2]}
    experiment = lines.take()
    assert experiment.startswith("Experiment ") and len(experiment.split()) == 2
    log["experiment"] = experiment.split()[1]
    log["experiment_properties"] = {}
    for _ in range(lines.count("experiment properties")):
        key, value = lines.take().split(" = ")
        *name, kind = key.split(" ")
        log["experiment_properties"][" ".join(name)] = (kind, value)
    host = lines.take()
    assert host.startswith("Running on ") and len(host.split()) == 3
    start = lines.take()
    assert start.startswith("Starting at ")
    log["date"] = start[len("Starting at "):]
    log["setup"], log["cpu"] = lines.block(), lines.block()
    log["seed"] = int(lines.value("is the random seed"))
    log["time_limit_s"] = float(lines.value("seconds per run"))
    log["memory_limit_mb"] = float(lines.value("MB per run"))
    log["runs_per_planner"] = int(lines.value("runs per planner"))
    log["total_s"] = float(lines.value("seconds spent to collect the data"))
    enums = {}
    for _ in range(lines.count("enum type")):
        name, *values = lines.take().split("|")
        enums[name] = values
    log["enums"] = enums
    planners = {}
    for _ in range(lines.count("planners")):
        name = lines.take()
        common = dict(lines.take().split(" = ") for _ in range(lines.count("common properties")))
        properties = []
        for _ in range(lines.count("properties for each run")):
            *words, kind = lines.take().split(" ")
            assert kind in RUN_TYPES and words, kind
            properties.append((" ".join(words), kind))
        runs = []
        for _ in range(lines.count("runs")):
            line = lines.take()
            assert line.endswith("; "), line
            cells = line.split("; ")[:-1]
            assert len(cells) == len(properties)
            runs.append({name: _cell(c, kind, len(enums.get(name, [])))
                         for (name, kind), c in zip(properties, cells, strict=True)})
        assert lines.take() == ".", "a planner's data ends with a '.' line"
        planners[name] = {"common": common, "properties": properties, "runs": runs}
    log["planners"] = planners
    assert lines.at == len(lines.lines), "nothing after the last planner"
    return log


def _record(**fields):
    from sensiplan.experiments.benchmark import PlanRecord

    values = dict(planner="rrt", tubes="exact", plan_index=0, seed=3, status="exact_solution",
                  reason="", planning_time_s=0.123456789, iterations=12, tree_size=9,
                  duration_s=4.35, mc_runs=30, mc_successes=29, success_rate=29 / 30,
                  stats={"edge_evaluations": 40})
    values.update(fields)
    return PlanRecord(**values)


def test_log_of_records_parses_back_with_every_value() -> None:
    from sensiplan.experiments.ompl_log import ompl_log_text

    records = [
        _record(),
        _record(plan_index=1, seed=4, status="timeout", planning_time_s=60.0, duration_s=None,
                mc_runs=0, mc_successes=None, success_rate=None, stats={}),
        _record(planner="r-sarrt", plan_index=0, status="failed"),  # a legacy word
        _record(planner="r-sarrt", plan_index=1, status="invalid_goal", duration_s=None,
                mc_runs=0, mc_successes=None, success_rate=None, planning_time_s=0.0),
    ]
    config = {"scene": "window", "plans": 2, "mc_runs": 30, "seed": 3, "time_limit": 60.0,
              "max_iterations": None, "tubes": "exact", "jerk_max": None,
              "convergence_iterations": None}
    text = ompl_log_text(records, ["r-sarrt", "rrt", "sarrt"], config, version="0.1.0",
                         started=datetime.datetime(2026, 1, 2, 3, 4, 5))
    log = parse_ompl_log(text)
    assert (log["library"], log["version"], log["experiment"]) == ("sensiplan", "0.1.0", "window")
    assert log["experiment_properties"] == {"scene": ("TEXT", "window"),
                                            "tubes": ("TEXT", "exact"),
                                            "mc_runs": ("INTEGER", "30")}
    assert log["date"] == "2026-01-02 03:04:05" and log["seed"] == 3
    assert (log["time_limit_s"], log["runs_per_planner"]) == (60.0, 2)
    assert log["total_s"] == pytest.approx(0.123456789 * 2 + 60.0)
    assert log["enums"] == {"status": OMPL_STATUS}
    assert list(log["planners"]) == ["r-sarrt", "rrt"], "planners in the given order, with runs"
    rrt = log["planners"]["rrt"]
    names = [name for name, _ in rrt["properties"]]
    assert names == sorted(names), "property names sorted, as OMPL writes them"
    assert rrt["common"]["goal_bias"] == "0.05" and "seed" not in rrt["common"]
    solved, timeout = rrt["runs"]
    assert solved["time"] == 0.123456789 and solved["status"] == OMPL_STATUS.index("Exact solution")
    assert solved["solved"] is True and solved["approximate solution"] is False
    assert solved["best cost"] == 4.35 and solved["graph states"] == 9
    assert solved["monte carlo success rate"] == 29 / 30 and solved["monte carlo runs"] == 30
    assert solved["edge evaluations"] == 40 and solved["seed"] == 3
    assert timeout["status"] == OMPL_STATUS.index("Timeout") and timeout["solved"] is False
    assert timeout["best cost"] is None and timeout["approximate solution"] is None
    assert timeout["edge evaluations"] is None and timeout["time"] == 60.0
    failed, invalid = log["planners"]["r-sarrt"]["runs"]
    assert failed["status"] == OMPL_STATUS.index("Timeout")
    assert invalid["status"] == OMPL_STATUS.index("Invalid goal")


def test_every_status_has_its_ompl_index() -> None:
    from sensiplan.experiments.ompl_log import OMPL_STATUS_INDEX, OMPL_STATUS_NAMES
    from sensiplan.planners import PlannerStatus

    assert list(OMPL_STATUS_NAMES) == OMPL_STATUS
    words = {status: OMPL_STATUS[OMPL_STATUS_INDEX[status]] for status in PlannerStatus}
    assert words == {
        PlannerStatus.EXACT_SOLUTION: "Exact solution",
        PlannerStatus.APPROXIMATE_SOLUTION: "Approximate solution",
        PlannerStatus.TIMEOUT: "Timeout",
        PlannerStatus.INVALID_START: "Invalid start",
        PlannerStatus.INVALID_GOAL: "Invalid goal",
        PlannerStatus.INFEASIBLE: "Infeasible",
    }
