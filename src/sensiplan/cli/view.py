"""`sensiplan view RESULT_DIR [--scene S] [--runs RUNS.npz [--report VERDICT.json]]
[--out FILE] [--seed SEED]`: write the interactive 3-D view (plan.html) of a
`sensiplan plan` result.

RESULT_DIR is a folder `sensiplan plan` wrote: result.json (always), trajectory.csv and tubes.csv
(a solved plan). The page shows the scene (obstacles, rings, waypoints, start, goal), the planned
path, the nominal closed loop and its tube, and plays the robot's box along it (see
plots/html.py). The scene is the one result.json names (the SCENE argument of the run, read
again: a built-in name or the scene file, relative to the current folder or to RESULT_DIR);
`--scene` gives it when the file has moved. A plan without a solution shows the scene, start
and goal.

Monte Carlo runs: `sensiplan plan` draws them in its own plan.html but does not save their
states, so `view` draws runs only from `--runs RUNS.npz` (written by `sensiplan simulate
RESULT_DIR/trajectory.csv --out RUNS.npz`), coloured by outcome when `--report VERDICT.json`
(from the same `simulate` call with `--scene S --report`) gives each run's first collision,
else grey. Runs or a report whose metadata names another trajectory file than
RESULT_DIR/trajectory.csv (SHA-256) are refused. The page is written to `--out` (default
RESULT_DIR/plan.html) atomically.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from sensiplan.cli import CliError
from sensiplan.cli.common import add_seed_argument, load_scene, output_file_path
from sensiplan.cli.outputs import check_recorded_outputs, prepare_output_file, register_inputs


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `view` sub-command."""
    parser = subparsers.add_parser(
        "view",
        help="write the interactive 3-D view (plan.html) of a plan result folder",
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("result_dir", metavar="RESULT_DIR", type=Path,
                        help="a folder written by `sensiplan plan`")
    parser.add_argument("--scene", default=None, metavar="S",
                        help="the scene (built-in name or TOML; default: the one result.json "
                        "names)")  # fmt: skip
    parser.add_argument("--runs", type=Path, default=None, metavar="RUNS.npz",
                        help="Monte Carlo runs to draw (from `sensiplan simulate --out`)")
    parser.add_argument("--report", type=Path, default=None, metavar="VERDICT.json",
                        help="the verdict of those runs (from `sensiplan simulate --scene S "
                        "--report`): colours them by outcome")  # fmt: skip
    parser.add_argument("--out", type=output_file_path, default=None, metavar="FILE",
                        help="the page to write (default RESULT_DIR/plan.html)")
    add_seed_argument(parser, note="; view draws nothing, so the page does not depend on it "
                      "(it shows the seed of the plan, from result.json)")
    parser.set_defaults(func=run)


def read_result(result_dir: Path) -> dict:
    """result.json of a plan folder, as a dict (CliError naming the file otherwise)."""
    if not result_dir.is_dir():
        raise CliError(f"RESULT_DIR: {result_dir} is not a folder")
    path = result_dir / "result.json"
    if not path.is_file():
        raise CliError(f"{path}: not found (RESULT_DIR must be a folder `sensiplan plan` wrote)")
    try:
        result = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise CliError(f"{path}: not a readable JSON file ({error})") from error
    if not isinstance(result, dict):
        raise CliError(f"{path}: expected a JSON object, got {type(result).__name__}")
    return result


def scene_of(result: dict, result_dir: Path, given: str | None) -> Any:
    """The scene of a result: ``given``, else the run's SCENE argument (as given, then relative
    to RESULT_DIR), else the scene name (built-in)."""
    if given is not None:
        return load_scene(given)
    options = result.get("options") if isinstance(result.get("options"), dict) else {}
    named = options.get("scene") or result.get("scene")
    if not isinstance(named, str) or not named:
        raise CliError(f"{result_dir / 'result.json'}: names no scene; pass --scene")
    candidates = [named]
    if not Path(named).is_absolute():
        candidates.append(str(result_dir / named))
    for candidate in candidates:
        if Path(candidate).is_file():
            return load_scene(candidate)  # a broken scene file: its own one-line error
    try:
        return load_scene(named)  # a built-in scene name
    except CliError:
        pass
    raise CliError(
        f"{result_dir / 'result.json'}: scene {named!r} is neither a built-in scene nor a file "
        "found from here or from RESULT_DIR; pass --scene"
    )


def runs_trajectory_sha256(path: Path) -> str | None:
    """The SHA-256 of the trajectory file a RUNS.npz (or a VERDICT.json of `simulate --report`)
    was simulated from (its metadata's parameters.trajectory_sha256), None when it does not
    record one."""
    try:
        if path.suffix == ".json":
            meta = json.loads(path.read_text(encoding="utf-8")).get("metadata", {})
        else:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["metadata"])) if "metadata" in data else {}
    except (OSError, ValueError, AttributeError):
        return None
    parameters = meta.get("parameters", {}) if isinstance(meta, dict) else {}
    found = parameters.get("trajectory_sha256") if isinstance(parameters, dict) else None
    return found if isinstance(found, str) else None


def read_runs(path: Path, report: Path | None) -> tuple[np.ndarray, list | None, list | None]:
    """(positions (N, T, 3), success (N,) or None, first collision sample (N,) or None)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if "position" not in data:
                raise CliError(f"--runs: {path} has no array 'position' (a RUNS.npz from "
                               "`sensiplan simulate --out`)")  # fmt: skip
            position = np.asarray(data["position"], float)
            t = np.asarray(data["t"], float) if "t" in data else None
    except CliError:
        raise
    except (OSError, ValueError) as error:
        raise CliError(f"--runs: {path} is not a readable .npz file ({error})") from error
    if position.ndim != 3 or position.shape[2] != 3 or not np.all(np.isfinite(position)):
        raise CliError(f"--runs: {path}: 'position' must be finite numbers of shape (N, T, 3), "
                       f"got shape {position.shape}")  # fmt: skip
    if report is None:
        return position, None, None
    try:
        verdict = json.loads(report.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise CliError(f"--report: {report} is not a readable JSON file ({error})") from error
    first = verdict.get("first_collision_time_s") if isinstance(verdict, dict) else None
    if not isinstance(first, list) or len(first) != len(position):
        raise CliError(
            f"--report: {report}: first_collision_time_s must list one time (or null) per run "
            f"of {path} ({len(position)} runs), got "
            f"{'none' if first is None else len(first) if isinstance(first, list) else first!r}"
        )
    elapsed = (t - t[0]) if t is not None else 0.05 * np.arange(position.shape[1])
    indices = []
    for i, value in enumerate(first):
        if value is None:
            indices.append(None)
        elif isinstance(value, int | float) and math.isfinite(value):
            indices.append(int(np.searchsorted(elapsed, float(value) - 1e-9)))
        else:
            raise CliError(f"--report: {report}: first_collision_time_s[{i}] = {value!r} is "
                           "neither a number of seconds nor null")  # fmt: skip
    return position, [i is None for i in indices], indices


def plan_title(result: dict) -> str:
    """One line about the plan from result.json."""
    head = (f"{result.get('planner', 'plan')} on {result.get('scene', '?')}, seed "
            f"{result.get('seed', '?')}")  # fmt: skip
    if result.get("status") != "exact_solution":
        return f"{head}: no trajectory ({result.get('status', '?')})"
    text = head
    if isinstance(result.get("duration_s"), int | float):
        text += f": duration {result['duration_s']:.2f} s"
    verdict = result.get("verdict")
    if isinstance(verdict, dict) and isinstance(verdict.get("success_rate"), int | float):
        text += (f", Monte Carlo success {100 * verdict['success_rate']:.0f} % of "
                 f"{verdict.get('runs', '?')}")  # fmt: skip
    return text


def build_view(result_dir: Path, scene: Any, result: dict, runs: Path | None,
               report: Path | None) -> Any:
    """The PlanView of a plan folder (trajectory and tubes when present, runs from --runs)."""
    from sensiplan.plots.html import PlanView
    from sensiplan.trajectory_io import read_desired_trajectory, read_tubes_csv

    check_recorded_outputs(result_dir, ("trajectory.csv", "tubes.csv"))
    t_s = desired = nominal = radii = None
    trajectory = result_dir / "trajectory.csv"
    if trajectory.is_file():
        try:
            traj = read_desired_trajectory(trajectory)
            t_s, desired = traj.t_s, traj.position
            tubes_path = result_dir / "tubes.csv"
            if tubes_path.is_file():
                tubes = read_tubes_csv(tubes_path)
                if len(tubes.t_s) != len(t_s):
                    raise CliError(f"{tubes_path}: {len(tubes.t_s)} samples, but {trajectory} "
                                   f"has {len(t_s)}")  # fmt: skip
                nominal, radii = tubes.q, tubes.r_q[:, 0:3]
        except ValueError as error:  # TrajectoryFileError: names file, row and column
            raise CliError(str(error)) from error
    elif result.get("status") == "exact_solution":
        raise CliError(f"{trajectory}: not found, but result.json says the plan was solved")
    positions = success = first = None
    if runs is not None and trajectory.is_file():
        from sensiplan.cli.common import file_sha256

        ours = file_sha256(trajectory)
        for option, path in (("--runs", runs), ("--report", report)):
            recorded = None if path is None else runs_trajectory_sha256(Path(path))
            if recorded is not None and recorded != ours:
                raise CliError(
                    f"{option}: {path} was simulated from another trajectory file (SHA-256 "
                    f"{recorded[:12]}...) than {trajectory} ({ours[:12]}...); run `sensiplan "
                    f"simulate {trajectory} --out RUNS.npz` for the runs of this plan"
                )
    if runs is not None:
        positions, success, first = read_runs(runs, report)
    elif report is not None:
        raise CliError("--report needs --runs (the runs whose outcomes it gives)")
    return PlanView(scene=scene, t_s=t_s, desired_position=desired, nominal_states=nominal,
                    position_radii=radii, runs_position=positions, runs_success=success,
                    runs_first_collision=first, title=plan_title(result))  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from sensiplan.plots.html import write_plan_html

    result_dir = Path(args.result_dir)
    result = read_result(result_dir)
    for option, path in (("--runs", args.runs), ("--report", args.report)):
        if path is not None and not Path(path).is_file():
            raise CliError(f"{option}: {path} is not a file")
    scene = scene_of(result, result_dir, args.scene)
    register_inputs(result_json=result_dir / "result.json",
                    trajectory=result_dir / "trajectory.csv", tubes_csv=result_dir / "tubes.csv",
                    runs=args.runs, report=args.report)
    view = build_view(result_dir, scene, result, args.runs, args.report)
    out = prepare_output_file(args.out if args.out is not None else result_dir / "plan.html",
                              "--out")  # fmt: skip
    path = write_plan_html(out, view)
    drawn = "the scene only (no trajectory)" if view.t_s is None else (
        f"{len(view.t_s)} samples" + ("" if view.nominal_states is None else ", tube")
        + ("" if view.runs_position is None else f", {len(view.runs_position)} Monte Carlo runs"))
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, {drawn}); open it in a browser "
          "(no network needed)")  # fmt: skip
    return 0
