"""Helpers shared by the sub-commands: common options, input loading with user-facing errors,
and outputs that record versions, parameters and the seed, written atomically.

Options and their units
-----------------------
``--seed S``      integer >= 0 seeding every random draw of the command.
``--gains G``     the controller's 12 gains ``Kx(3), Kv(3), K_R(3), K_Omega(3)`` of the Lee
                  controller (paper ref. [24]): Kx [N/m], Kv [N s/m], K_R [N m/rad],
                  K_Omega [N m s/rad], each in body/world axes x, y, z. All must be > 0.
                  Default: the authors' gains Kx = 20,20,25  Kv = 9,9,12  K_R = 4.6,4.6,0.8
                  K_Omega = 0.5,0.5,0.08 (or the scene's gains where a scene sets them).
``--delta-p D``   the 6 half-ranges of the uncertain parameters ``m, x_cx, x_cy, J_x, J_y, J_z``:
                  mass [kg], centre-of-mass offsets x and y [m], principal inertias
                  [kg m^2]. All must be >= 0. Default: 7 % of m, 3 cm, 3 cm, 10 % of each J
                  (or the scene's delta_p where a scene sets it).
Numbers are separated by commas and/or spaces: ``--gains 20,20,25,9,9,12,4.6,4.6,0.8,0.5,0.5,0.08``
or ``--gains 20 20 25 ...``.

JSON files hold only standard JSON (``sensiplan.atomic.to_jsonable``): arrays become lists, and
a non-finite number is written as null (as a field that is not set).
"""

from __future__ import annotations

import argparse
import datetime
import functools
import hashlib
import importlib.metadata
import io
import json
import math
import os
import platform
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sensiplan.atomic import atomic_open, to_jsonable
from sensiplan.cli import CliError
from sensiplan.trajectory import DesiredTrajectory
from sensiplan.trajectory_io import TrajectoryFileError, read_desired_trajectory

GAINS_HELP = (
    "controller gains, 12 numbers Kx(3) [N/m], Kv(3) [N s/m], K_R(3) [N m/rad], "
    "K_Omega(3) [N m s/rad], comma or space separated, all > 0 "
    "(default: the authors' 20,20,25, 9,9,12, 4.6,4.6,0.8, 0.5,0.5,0.08)"
)
DELTA_P_HELP = (
    "parameter half-ranges, 6 numbers: m [kg], x_cx [m], x_cy [m], J_x, J_y, J_z [kg m^2], "
    "comma or space separated, all >= 0 (default: 7%% of m, 3 cm, 3 cm, 10%% of each J)"
)
_VERSION_PACKAGES = ("numpy", "jax", "jaxlib", "equinox", "scipy", "numba", "matplotlib",
                     "ruckig", "coal")


# ----------------------------------------------------------------------------------------------
# Options.


def add_seed_argument(parser: argparse.ArgumentParser, default: int = 0,
                      note: str = "") -> None:
    """Add ``--seed`` (integer >= 0); ``note`` is appended to its help."""
    parser.add_argument(
        "--seed", type=_non_negative_int, default=default,
        help=f"random seed, integer >= 0 (default {default}){note}",
    )


def add_steering_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--steering`` (a name of sensiplan.steering.STEERING_METHODS)."""
    from sensiplan.steering import STEERING_METHODS

    parser.add_argument(
        "--steering", choices=tuple(STEERING_METHODS), default="kinospline",
        help="steering method: kinospline (snap-bounded, the paper's, default) or ruckig "
        "(jerk-limited, for comparison)",
    )


def add_offset_arguments(parser: argparse.ArgumentParser, rule_default: str | None,
                         rule_help: str) -> None:
    """--offset-rule (coverage | percentile), --offset-max-under and --offset-percentile: how
    the GRU's safety offset is fitted on the validation split (`train`, `evaluate-model`)."""
    parser.add_argument("--offset-rule", choices=("coverage", "percentile"),
                        default=rule_default, help=rule_help)
    parser.add_argument("--offset-max-under", type=float, default=0.025,
                        help="coverage rule: largest share of validation samples with some r_q "
                        "(or r_u) output under-estimated (default 0.025)")
    parser.add_argument("--offset-percentile", type=float, default=75.0,
                        help="percentile rule: the percentile of |validation error| per output "
                        "(default 75)")


def check_offset_arguments(args: argparse.Namespace) -> None:
    """One CliError line for an --offset-max-under outside (0, 1) or an --offset-percentile
    outside (0, 100)."""
    if not 0.0 < args.offset_max_under < 1.0:
        raise CliError(f"--offset-max-under: {args.offset_max_under!r} must be within (0, 1)")
    if not 0.0 < args.offset_percentile < 100.0:
        raise CliError(f"--offset-percentile: {args.offset_percentile!r} must be within (0, 100)")


def add_gains_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--gains`` (12 numbers, parsed later by :func:`parse_gains`)."""
    parser.add_argument("--gains", nargs="+", metavar="G", default=None, help=GAINS_HELP)


def add_delta_p_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--delta-p`` (6 numbers, parsed later by :func:`parse_delta_p`)."""
    parser.add_argument(
        "--delta-p", dest="delta_p", nargs="+", metavar="D", default=None, help=DELTA_P_HELP
    )


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is negative; use an integer >= 0")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be at least 1")
    return value


#: The most Monte Carlo runs a command takes (--mc-runs, --runs): the runs' parameters, outcomes
#: and (for the figures) positions are kept in memory; 1e12 runs asked for 44 TiB at once.
MAX_MONTE_CARLO_RUNS = 100_000


def monte_carlo_runs(text: str) -> int:
    """argparse type: a number of Monte Carlo runs, 1..MAX_MONTE_CARLO_RUNS."""
    value = positive_int(text)
    if value > MAX_MONTE_CARLO_RUNS:
        raise argparse.ArgumentTypeError(
            f"{text!r} is more than the {MAX_MONTE_CARLO_RUNS:,} runs a command takes")
    return value


def parse_number_list(
    tokens: str | Sequence[str], count: int, option: str, what: str,
    check: Callable[[float], bool] | None = None, check_text: str = "",
) -> np.ndarray:
    """Parse ``count`` finite numbers given as comma/space separated tokens.

    ``option`` (e.g. "--gains") and ``what`` (the expected layout with units) go into the error.
    ``check`` is an extra condition on each value, described by ``check_text`` (e.g. "> 0").
    """
    if isinstance(tokens, str):
        tokens = [tokens]
    parts = [p for token in tokens for p in re.split(r"[,\s]+", token.strip()) if p]
    values = []
    for index, part in enumerate(parts, start=1):
        try:
            value = float(part)
        except ValueError:
            raise CliError(f"{option}: value {index} ({part!r}) is not a number") from None
        if not math.isfinite(value):
            raise CliError(f"{option}: value {index} ({part!r}) is not finite")
        if check is not None and not check(value):
            raise CliError(f"{option}: value {index} ({part!r}) must be {check_text}")
        values.append(value)
    if len(values) != count:
        raise CliError(f"{option}: expected {count} numbers ({what}), got {len(values)}")
    return np.asarray(values, dtype=float)


def parse_gains(tokens: Sequence[str] | None, count: int = 12) -> np.ndarray | None:
    """The ``--gains`` value as an array (None when the option was not given)."""
    if tokens is None:
        return None
    return parse_number_list(
        tokens, count, "--gains", "Kx(3), Kv(3), K_R(3), K_Omega(3)",
        check=lambda v: v > 0.0, check_text="> 0",
    )


def parse_delta_p(tokens: Sequence[str] | None, count: int = 6) -> np.ndarray | None:
    """The ``--delta-p`` value as an array (None when the option was not given)."""
    if tokens is None:
        return None
    return parse_number_list(
        tokens, count, "--delta-p", "m [kg], x_cx [m], x_cy [m], J_x, J_y, J_z [kg m^2]",
        check=lambda v: v >= 0.0, check_text=">= 0",
    )


def positive_seconds(
    option: str, value: float, maximum: float | None = None, minimum: float | None = None
) -> float:
    """Check a time option: finite, > 0, at most ``maximum`` and at least ``minimum`` [s]."""
    if not math.isfinite(value) or value <= 0.0:
        raise CliError(f"{option}: {value!r} must be a positive number of seconds")
    if maximum is not None and value > maximum:
        raise CliError(f"{option}: {value!r} s is larger than the maximum {maximum!r} s")
    if minimum is not None and value < minimum:
        raise CliError(f"{option}: {value!r} s is smaller than the minimum {minimum!r} s")
    return float(value)


# ----------------------------------------------------------------------------------------------
# Inputs.


@functools.cache
def quadrotor_system() -> Any:
    """The default quadrotor + Lee controller, built once per process.

    A ClosedLoopSystem is a static argument of the jitted rollouts, hashed by identity: reusing
    one object lets repeated commands in one process (tests, notebooks) skip re-tracing.
    Gains and delta_p overrides are passed to the computations, never baked into the system.
    """
    from sensiplan.dynamics.quadrotor import make_quadrotor_system

    return make_quadrotor_system()


def load_trajectory(path: str | os.PathLike[str]) -> DesiredTrajectory:
    """Read a desired-trajectory CSV; a malformed file becomes a one-line CliError."""
    try:
        return read_desired_trajectory(path)
    except TrajectoryFileError as exc:
        raise CliError(str(exc)) from exc


def load_scene(name_or_path: str) -> Any:
    """Load a built-in scene by name or a scene file; its errors become a CliError."""
    from sensiplan.scenes import SceneError
    from sensiplan.scenes import load_scene as _load_scene

    try:
        return _load_scene(name_or_path)
    except SceneError as exc:  # its message already names the file and field
        raise CliError(str(exc)) from exc
    except FileNotFoundError as exc:
        raise CliError(f"scene {name_or_path!r}: no such built-in scene or file ({exc})") from exc
    except UnicodeDecodeError as exc:
        raise CliError(f"scene {name_or_path!r}: not a UTF-8 TOML text file") from exc
    except (ValueError, OSError) as exc:
        raise CliError(f"scene {name_or_path!r}: {exc}") from exc


# ----------------------------------------------------------------------------------------------
# Outputs.


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes (recorded so an output names exactly what it came from)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def versions() -> dict[str, str]:
    """Versions of sensiplan (with its git revision when run from a checkout), Python, the
    platform and the numerical packages in use."""
    from sensiplan import __version__
    from sensiplan.provenance import source_revision

    found = {"sensiplan": __version__, **source_revision(), "python": sys.version.split()[0],
             "platform": platform.platform()}
    for name in _VERSION_PACKAGES:
        try:
            found[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    return found


def _working_directory() -> str | None:
    """The current folder, None when it was removed during the run."""
    try:
        return os.getcwd()
    except FileNotFoundError:
        return None


def run_metadata(command: str, argv_args: argparse.Namespace, seed: int | None,
                 parameters: Mapping[str, Any]) -> dict[str, Any]:
    """The record every output carries: command, its options (paths as given, relative to
    ``working_directory``), seed, parameters, versions."""
    options = {k: v for k, v in vars(argv_args).items() if k != "func" and not callable(v)}
    return {
        "command": f"sensiplan {command}",
        "options": options,
        "working_directory": _working_directory(),
        "seed": seed,
        "parameters": dict(parameters),
        "versions": versions(),
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def output_file_path(text: str) -> Path:
    """argparse type of an output file option: a path ending in a slash names a folder, which
    ``Path`` would silently drop (a review's ``--out results/`` became a file ``results``)."""
    if text.endswith(("/", os.sep)):
        raise argparse.ArgumentTypeError(f"{text!r} ends in a slash, which names a folder; "
                                         "give a file name")
    return Path(text)


def prepare_output_path(path: str | os.PathLike[str], option: str) -> Path:
    """Make the parent folder of an output file, check that it can be written and lock the
    file (``sensiplan.cli.outputs.prepare_output_file``); refuse a path that is a folder."""
    from sensiplan.cli.outputs import prepare_output_file

    return prepare_output_file(path, option)


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    with atomic_open(path) as handle:
        handle.write(data)


def write_json_atomic(path: str | os.PathLike[str], payload: Mapping[str, Any]) -> Path:
    """Write ``payload`` as indented standard JSON via a temp file + os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(to_jsonable(payload), indent=2, allow_nan=False) + "\n"
    _write_bytes_atomic(path, text.encode("utf-8"))
    return path


def write_npz_atomic(path: str | os.PathLike[str], arrays: Mapping[str, Any],
                     metadata: Mapping[str, Any] | None = None) -> Path:
    """Write arrays as a compressed .npz via a temp file + os.replace; ``metadata`` is stored
    as the JSON string array ``metadata`` (read it with ``json.loads(str(f["metadata"]))``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    contents = {k: np.asarray(v) for k, v in arrays.items()}
    if metadata is not None:
        contents["metadata"] = np.array(json.dumps(to_jsonable(metadata), allow_nan=False))
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **contents)
    _write_bytes_atomic(path, buffer.getvalue())
    return path


def check_parameters(system: Any, scene: Any, delta_p: np.ndarray, field: str) -> None:
    """Refuse (CliError) a delta_p box, or a scene's events on top of it, that takes a true
    parameter to a physical bound of the system (a negative mass flies nowhere, a centre of
    mass beyond the quadrotor's hover limit hovers nowhere); field: the
    option or scene field that set delta_p, named in the message."""
    from sensiplan.scenes.scene import SceneError, check_scene_parameters

    if scene is not None:
        try:
            check_scene_parameters(scene, system, delta_p, field)
        except SceneError as exc:
            raise CliError(str(exc)) from None
        return
    found = system.parameter_bound_violation(delta_p)
    if found is not None:
        _, index, value = found
        corner, bound = system.parameter_bound_text(index, value)
        raise CliError(f"{field}: the true {system.param_names[index]} reaches {value:.6g} "
                       f"({corner}); {bound}, got {np.asarray(delta_p, float).tolist()}")


def check_rk4_step(system: Any, gains: np.ndarray, traj: Any, step_s: float, field: str,
                   step_hint: str, min_step_s: float) -> None:
    """Refuse (CliError naming ``field``, the option or scene field of the gains) gains whose
    closed loop at rest on the trajectory's first sample has a mode too fast for RK4 steps of
    ``step_s`` [s] (h |lambda| > 2.5, RK4's stability limit being about 2.8): the rollout would
    diverge, and the message would blame the trajectory. step_hint: how to take a smaller
    step, for the message; min_step_s: the smallest step the command takes [s]."""
    from sensiplan.sensitivity.stiffness import fastest_mode_rate, stable_step_s

    position = np.asarray(traj.position[0], dtype=float)
    rate = fastest_mode_rate(system, position, float(traj.yaw[0]), gains)
    if not math.isfinite(rate):
        raise CliError(f"{field}: the closed loop at rest on the first sample is not finite "
                       "with these gains")
    stable = stable_step_s(rate, factor=2.5)
    if step_s > stable:
        raise CliError(
            f"{field}: the gains give the closed loop a mode of {rate:.4g} 1/s at rest, too fast "
            f"for RK4 steps of {step_s:g} s (h |lambda| = {step_s * rate:.3g} > 2.5): "
            + (f"{step_hint} {stable:.3g} s or less, or use softer gains" if stable >= min_step_s
               else f"it would need steps under {stable:.3g} s, below the smallest one "
               f"({min_step_s:g} s): use softer gains"))


def stiffness_checked_context(from_scene: Any, scene: Any, **kwargs: Any) -> Any:
    """``from_scene(scene, **kwargs)`` (EstimatorContext.from_scene), its refusals (gains too
    stiff to plan with, input bounds the robot at rest does not fit) as a CliError naming the
    scene field; with an explicit ``max_step_s``
    that the closed loop's fastest mode makes unstable for RK4, a warning on stderr."""
    from sensiplan.scenes.scene import SceneError
    from sensiplan.sensitivity.stiffness import stable_step_s

    name = scene.source or scene.name
    try:
        context = from_scene(scene, **kwargs)
    except SceneError as exc:  # names the scene file and field already
        raise CliError(str(exc)) from None
    except ValueError as exc:
        text = str(exc)
        field = "overrides.gains" if scene.gains is not None else "gains (the defaults)"
        if "too stiff" in text:
            raise CliError(f"{name}: {field}: {text}") from None
        if text.startswith("gains: "):  # e.g. gains whose loop at rest is unstable
            raise CliError(f"{name}: {field}: {text.split(': ', 1)[1]}") from None
        if text.startswith(f"{name}: events:"):
            raise CliError(text) from None
        side = text.split(":", 1)[0]
        if side in ("input_min", "input_max") and (
            "at rest at the start" in text or "lowest input the robot can produce" in text
            or "must be below input_max" in text
        ):
            given = getattr(scene, side) is not None
            field = f"overrides.{side}" if given else f"{side} (the default)"
            raise CliError(f"{name}: {field}: {text.split(': ', 1)[1]}") from None
        raise
    # RK4 is unstable from h |lambda| ~ 2.8 on; 2.5 leaves a little room
    unstable = stable_step_s(context.fastest_mode_per_s or 0.0, factor=2.5)
    if kwargs.get("max_step_s") is not None and context.max_step_s > unstable:
        from sensiplan.cli import outputs

        print(f"{outputs.current_command}: warning: --max-step {context.max_step_s:g} s is "
              "beyond RK4's stable "
              f"step for the closed loop's fastest mode ({context.fastest_mode_per_s:.4g} 1/s: "
              f"h |lambda| = {context.max_step_s * context.fastest_mode_per_s:.2g}); leave "
              f"--max-step out to have it chosen", file=sys.stderr)
    return context
