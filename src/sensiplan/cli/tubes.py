"""`sensiplan tubes TRAJ.csv --out TUBES.csv`: closed-loop sensitivity tubes of a trajectory.

The robot starts on the first desired state (position, velocity, the attitude implied by the
desired acceleration and yaw, turning at its body rate, Pi = 0) and tracks it with the Lee
controller at nominal parameters p_c; Pi = dq/dp and Theta = du/dp are integrated alongside
(paper eq. 3) and turned into radii (eq. 4): ``ellipsoid`` r_i = sqrt(diag(Pi W Pi^T)),
W = diag(delta_p^2), or ``box`` r_i = sum_j |Pi_ij| delta_p_j (first-order bound over the whole
parameter box).

Writes TUBES.csv (columns in ``sensiplan.trajectory_io``), TUBES.meta.json beside it (command,
options, seed, gains, delta_p, versions, and the summary printed), and with --plot a figure; all
of them are checked and locked before any work.

The tube estimator is one function per ``--tubes`` choice in ``TUBE_ESTIMATORS``; ``exact``
integrates eq. 3; ``gru`` predicts with a trained GRU (the shipped model unless ``--model``).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sensiplan.cli import CliError
from sensiplan.cli.common import (
    add_delta_p_argument,
    add_gains_argument,
    add_seed_argument,
    check_parameters,
    check_rk4_step,
    file_sha256,
    load_trajectory,
    output_file_path,
    parse_delta_p,
    parse_gains,
    positive_seconds,
    prepare_output_path,
    quadrotor_system,
    run_metadata,
    write_json_atomic,
)
from sensiplan.cli.outputs import register_inputs

MAX_INTERNAL_STEP_S = 0.05  # one RK4 step per 0.05 s sample at most
#: 500 RK4 steps per 0.05 s sample at most: 1e-9 s asked for 5e7 per sample (no end in sight)
MIN_INTERNAL_STEP_S = 1e-4


def exact_tubes(system: Any, traj: Any, *, gains: np.ndarray, delta_p: np.ndarray,
                method: str, max_step_s: float) -> Any:
    """Tubes by integrating the sensitivity ODE (paper eq. 3) along the nominal closed loop."""
    from sensiplan.sensitivity.tubes import compute_tubes

    return compute_tubes(system, traj, gains=gains, delta_p=delta_p, method=method,
                         max_step_s=max_step_s, dense_inputs=True)


def gru_tubes(system: Any, traj: Any, *, gains: np.ndarray, delta_p: np.ndarray,
              method: str, max_step_s: float, model: Path | None = None,
              offset: bool = False) -> Any:
    """Learned tubes (paper Sect. III-B): the GRU's inputs and position/input radii along the
    simulated nominal closed loop (the states come from the simulation). ``model``: a folder
    from `sensiplan train` (default: the shipped model); ``offset``: add the card's safety
    offset. A model whose card differs in delta_p, gains or sample time is refused."""
    from sensiplan.learning.estimator import ModelError
    from sensiplan.learning.estimator import gru_tubes as predict

    try:
        return predict(system, traj, gains=gains, delta_p=delta_p, method=method,
                       max_step_s=max_step_s, model=model, offset=offset)
    except (ModelError, ValueError, OSError) as error:
        raise CliError(f"--tubes gru: {error}") from error


# name -> estimator(system, traj, gains=, delta_p=, method=, max_step_s=) -> Tubes
TUBE_ESTIMATORS: dict[str, Callable[..., Any]] = {"exact": exact_tubes, "gru": gru_tubes}


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `tubes` sub-command."""
    parser = subparsers.add_parser(
        "tubes",
        help="compute the sensitivity tubes of a desired trajectory",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("trajectory", type=Path, metavar="TRAJ.csv",
                        help="desired trajectory CSV (t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az)")
    parser.add_argument("--out", type=output_file_path, required=True, metavar="TUBES.csv",
                        help="output tubes CSV")
    parser.add_argument("--method", choices=("ellipsoid", "box"), default="ellipsoid",
                        help="radius formula: ellipsoid sqrt(diag(Pi W Pi^T)) (paper eq. 4) or "
                             "box sum_j |Pi_ij| delta_p_j (default ellipsoid)")
    parser.add_argument("--tubes", choices=tuple(TUBE_ESTIMATORS), default="exact",
                        help="tube estimator: exact (integrated sensitivity) or gru (learned)")
    parser.add_argument("--model", type=Path, default=None, metavar="DIR",
                        help="--tubes gru: trained model folder (default: the shipped model)")
    parser.add_argument("--safety-offset", action="store_true",
                        help="--tubes gru: add the model card's safety offset to the radii "
                        "(the planners do; off by default so columns compare with exact)")
    parser.add_argument("--max-step", dest="max_step_s", type=float, default=0.01,
                        metavar="S",
                        help="largest internal RK4 step [s], 0.0001 to 0.05 (default 0.01)")
    parser.add_argument("--plot", type=output_file_path, default=None, metavar="TUBES.png",
                        help="also draw the tube figure (PNG, PDF or SVG)")
    add_gains_argument(parser)
    add_delta_p_argument(parser)
    add_seed_argument(parser, note="; recorded in the outputs (exact tubes draw nothing)")
    parser.set_defaults(func=run)


def _per_sample(flags: np.ndarray, substeps: int) -> np.ndarray:
    """Per-sample flags (T,) from flags at every substep (K = (T-1) substeps + 1): sample 0
    is substep 0, sample k >= 1 any substep after sample k-1 up to k (as the planners' checks)."""
    inner = flags[1:].reshape(-1, substeps).any(axis=1)
    return np.concatenate([flags[:1], inner])


def summarize_tubes(tubes: Any, input_min: np.ndarray, input_max: np.ndarray) -> dict[str, Any]:
    """Numbers printed and recorded: largest radii, input range, bound violations. The inputs
    are checked at every RK4 substep and on the side before every sample where the tubes have
    them (exact tubes: the interpolant's snap, and so u, jumps at samples), else at the samples
    (gru). No motion margin between substeps is added (the planners' check adds one)."""
    t = np.asarray(tubes.t_s)
    r_q = np.asarray(tubes.r_q)
    dense = tubes.u_dense is not None
    u = np.asarray(tubes.u_dense if dense else tubes.u)
    r_u = np.asarray(tubes.r_u_dense if dense else tubes.r_u)
    low = u - r_u
    high = u + r_u
    violating = np.any(low < input_min, axis=1) | np.any(high > input_max, axis=1)
    nominal_outside = np.any(u < input_min, axis=1) | np.any(u > input_max, axis=1)
    if dense:
        violating = _per_sample(violating, tubes.substeps)
        nominal_outside = _per_sample(nominal_outside, tubes.substeps)
        # and the side before each sample (the interval that ends there), where u jumps
        u_b, r_b = np.asarray(tubes.u_before), np.asarray(tubes.r_u_before)
        violating |= np.any(u_b - r_b < input_min, axis=1) | np.any(u_b + r_b > input_max, axis=1)
        nominal_outside |= np.any(u_b < input_min, axis=1) | np.any(u_b > input_max, axis=1)
        low, high = np.concatenate([low, u_b - r_b]), np.concatenate([high, u_b + r_b])
        u, r_u = np.concatenate([u, u_b]), np.concatenate([r_u, r_b])
    r_norm = np.linalg.norm(r_q[:, :3], axis=1)
    return {
        "num_samples": int(len(t)),
        "duration_s": float(t[-1] - t[0]),
        "max_position_radius_m": {name: float(r_q[:, i].max()) for i, name in enumerate("xyz")},
        "max_position_radius_norm_m": float(r_norm.max()),
        "time_of_max_position_radius_s": float(t[int(np.argmax(r_norm))]),
        "max_input_radius": [float(v) for v in r_u.max(axis=0)],
        "inputs_checked_at": ("every RK4 substep and both sides of every sample" if dense
                              else "the samples"),
        "input_range": [float(u.min()), float(u.max())],
        "input_tube_range": [float(low.min()), float(high.max())],
        "input_bounds": [float(np.min(input_min)), float(np.max(input_max))],
        "inputs_within_bounds": bool(not violating.any()),
        "samples_outside_input_bounds": int(violating.sum()),
        "nominal_samples_outside_input_bounds": int(nominal_outside.sum()),
    }


def _print_summary(path: Path, summary: dict[str, Any], estimator: str, method: str,
                   max_step_s: float) -> None:
    r = summary["max_position_radius_m"]
    lo, hi = summary["input_range"]
    tlo, thi = summary["input_tube_range"]
    blo, bhi = summary["input_bounds"]
    where = ("" if summary["inputs_checked_at"] == "the samples" else
             " (at the sample, on its side before, or in the interval before it)")
    status = ("inside the bounds" if summary["inputs_within_bounds"] else
              f"OUTSIDE the bounds at {summary['samples_outside_input_bounds']} samples{where}")
    print(f"tubes of {path}: {summary['num_samples']} samples over {summary['duration_s']:.3f} s "
          f"({estimator}, {method} bound, internal step <= {max_step_s:g} s)")
    print(f"  max position radius: r_x {1e3 * r['x']:.3f} mm, r_y {1e3 * r['y']:.3f} mm, "
          f"r_z {1e3 * r['z']:.3f} mm; |r| {1e3 * summary['max_position_radius_norm_m']:.3f} mm "
          f"at t = {summary['time_of_max_position_radius_s']:.2f} s")
    print(f"  inputs u in [{lo:.1f}, {hi:.1f}] (rad/s)^2, with the tube [{tlo:.1f}, {thi:.1f}] "
          f"(at {summary['inputs_checked_at']}); admissible [{blo:g}, {bhi:g}]: {status}")
    if summary["nominal_samples_outside_input_bounds"]:
        print(f"  warning: the nominal inputs themselves leave the admissible range at "
              f"{summary['nominal_samples_outside_input_bounds']} samples: the real rotors "
              "saturate there, so the real closed loop is not the one these tubes linearise "
              "and the tubes do not bound it (slow the trajectory down)")
    if "nominal_tracking_error_max_m" in summary:
        print(f"  nominal tracking error: max |x - x_d| "
              f"{1e3 * summary['nominal_tracking_error_max_m']:.3f} mm")


def meta_path_of(out: Path) -> Path:
    """The metadata file written beside the tubes CSV ``out``: TUBES.meta.json."""
    return out.with_suffix(".meta.json")


def prepare_meta_path(out: Path) -> Path:
    """Check and lock the metadata file of ``out`` before any work, like ``--out`` itself: a
    folder or other non-regular file in its place is refused in one line naming it."""
    meta = meta_path_of(out)
    if meta.is_dir() or (meta.exists() and not meta.is_file()):
        kind = "a folder" if meta.is_dir() else "not a regular file"
        raise CliError(f"--out: the metadata file {meta} (written beside {out}) is {kind}; "
                       "remove it or choose another --out")
    return prepare_output_path(meta, "--out")


def run(args: argparse.Namespace) -> int:
    """Run `sensiplan tubes`."""
    max_step_s = positive_seconds("--max-step", args.max_step_s, MAX_INTERNAL_STEP_S,
                                  MIN_INTERNAL_STEP_S)
    register_inputs(trajectory=args.trajectory)
    out = prepare_output_path(args.out, "--out")
    meta_path = prepare_meta_path(out)
    plot_path = prepare_output_path(args.plot, "--plot") if args.plot is not None else None
    if plot_path is not None and plot_path.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise CliError(f"--plot: {plot_path} must end in .png, .pdf or .svg")
    traj = load_trajectory(args.trajectory)
    from sensiplan.trajectory_io import derivation_note

    note = derivation_note(args.trajectory)  # jerk / snap not in the file: say where from
    if note is not None:
        print(note)

    system = quadrotor_system()
    gains = parse_gains(args.gains, len(system.default_gains))
    delta_p = parse_delta_p(args.delta_p, len(system.delta_p))
    gains_field = "--gains" if gains is not None else "gains (the defaults)"
    gains = np.asarray(system.default_gains if gains is None else gains, dtype=float)
    check_rk4_step(system, gains, traj, max_step_s, gains_field, "give --max-step",
                   MIN_INTERNAL_STEP_S)
    delta_p = np.asarray(system.delta_p if delta_p is None else delta_p, dtype=float)
    check_parameters(system, None, delta_p, "--delta-p" if args.delta_p is not None else "delta_p")

    estimator = TUBE_ESTIMATORS[args.tubes]
    extra = {"model": args.model, "offset": args.safety_offset} if args.tubes == "gru" else {}
    tubes = estimator(system, traj, gains=gains, delta_p=delta_p, method=args.method,
                      max_step_s=max_step_s, **extra)

    finite = np.all(np.isfinite(np.concatenate(
        [np.asarray(a).reshape(len(traj.t_s), -1) for a in (tubes.q, tubes.u,
                                                             np.asarray(tubes.r_q)[:, :3],
                                                             tubes.r_u)], axis=1)), axis=1)
    if not finite.all():
        first = int(np.argmin(finite))
        raise CliError(
            f"{args.trajectory}: the closed loop diverged (non-finite state, input or radius "
            f"from sample {first}, t = {traj.t_s[first]:.3f} s); is the trajectory feasible "
            f"for the quadrotor (e.g. no free fall, thrust direction defined)?"
        )

    from sensiplan.trajectory_io import write_tubes_csv

    input_min = np.asarray(system.input_min, dtype=float)
    input_max = np.asarray(system.input_max, dtype=float)
    summary = summarize_tubes(tubes, input_min, input_max)  # before any file is written
    write_tubes_csv(out, tubes, r_rot=tubes.r_rot)  # r_rot: exact tubes only (None for gru)
    # max over samples of |x - x_d| of the nominal closed loop
    summary["nominal_tracking_error_max_m"] = float(np.max(np.linalg.norm(
        np.asarray(tubes.q)[:, :3] - traj.position, axis=1)))
    metadata = run_metadata("tubes", args, args.seed, {
        "trajectory": str(args.trajectory),
        "trajectory_sha256": file_sha256(args.trajectory),
        "estimator": args.tubes,
        "method": args.method,
        "max_step_s": max_step_s,
        "gains": gains,
        "gain_names": list(system.gain_names),
        "delta_p": delta_p,
        "nominal_params": np.asarray(system.nominal_params),
        "param_names": list(system.param_names),
        "input_min": input_min,
        "input_max": input_max,
    })
    write_json_atomic(meta_path, {**metadata, "summary": summary})
    _print_summary(args.trajectory, summary, args.tubes, args.method, max_step_s)
    print(f"wrote {out} and {meta_path}")
    if plot_path is not None:
        from sensiplan.plots.tubes import plot_tubes

        plot_tubes(tubes, plot_path, input_min=input_min, input_max=input_max,
                   title=f"Tubes of {args.trajectory.name} ({args.tubes}, {args.method} bound)")
        print(f"wrote {plot_path}")
    return 0
