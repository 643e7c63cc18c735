"""`sensiplan simulate TRAJ.csv --runs N --seed S --sampling box|ellipsoid --out RUNS.npz
[--output-step S] [--scene NAME_OR_PATH --report VERDICT.json]`: Monte Carlo closed loops.

N true parameter vectors are drawn (seeded) uniformly in the delta_p box or inside the delta_p
ellipsoid; each closed loop starts on the first desired state and is tracked by the Lee
controller, which only knows the nominal parameters p_c.

RUNS.npz arrays:
  t (T,) [s]; p (N, 6) true parameters [m kg, x_cx m, x_cy m, J_x, J_y, J_z kg m^2];
  position (N, T, 3) [m] of the body origin; attitude (N, T, 4) the body-to-world unit
  quaternion (w, x, y, z; w >= 0); nominal_position (T, 3) [m] (the run at p_c);
  states (N, T, 13); nominal_states (T, 13); inputs (N, Ts, 4) [(rad/s)^2] and
  nominal_inputs (Ts, 4) at the file's samples; event_samples (E,) the sample each scene
  event applies from (with --scene: every run, the nominal one too, flies the scene's events,
  as the verdict does; p holds the draws before them); state_names, input_names, param_names
  (string arrays); metadata: a JSON string (command, options, seed, sampling, gains, delta_p,
  output_step_s, versions).
Without --output-step the states are at the file's samples (T = Ts, RK4 steps of at most
0.01 s); with --output-step S (a divisor of the file's step) each interval is integrated in
exactly step / S RK4 steps and the states are given at every one of them. The parameters drawn
for a seed are the same whatever the output step and whether or not --report is asked, so a
verdict can be re-checked run by run.

With --scene, the Monte Carlo verdict of the scene (paper Sect. VI-B: success = no collision of
the robot's real shape along the whole run; clearance; input saturations; the scene's parameter
events applied) is printed and, with --report, written as JSON: the verdict's fields at the top
level (success_rate 0..1, runs, successes, collisions, min_clearance_m, saturated_runs,
saturated_samples, seed, sampling) plus "metadata". The scene's gains / delta_p apply unless
--gains / --delta-p override them.
"""

from __future__ import annotations

import argparse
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
    load_scene,
    load_trajectory,
    monte_carlo_runs,
    output_file_path,
    parse_delta_p,
    parse_gains,
    prepare_output_path,
    quadrotor_system,
    run_metadata,
    write_json_atomic,
    write_npz_atomic,
)
from sensiplan.cli.outputs import register_inputs


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `simulate` sub-command."""
    parser = subparsers.add_parser(
        "simulate",
        help="Monte Carlo closed loops of a desired trajectory (and a scene verdict)",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("trajectory", type=Path, metavar="TRAJ.csv",
                        help="desired trajectory CSV (t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az)")
    parser.add_argument("--runs", type=monte_carlo_runs, default=30, metavar="N",
                        help="number of Monte Carlo runs (default 30)")
    parser.add_argument("--sampling", choices=("box", "ellipsoid"), default="box",
                        help="draw p uniformly in the delta_p box or inside the delta_p "
                             "ellipsoid (default box)")
    parser.add_argument("--out", type=output_file_path, default=None, metavar="RUNS.npz",
                        help="write the runs: arrays t, p, position, attitude, states, "
                             "inputs, nominal_position, nominal_states, nominal_inputs, "
                             "state_names, input_names, param_names, metadata (shapes and "
                             "units: the docstring of src/sensiplan/cli/simulate.py)")
    parser.add_argument("--output-step", type=float, default=None, metavar="S",
                        help="states every S seconds (S divides the file's sample step; "
                             "default: at the file's samples)")
    parser.add_argument("--scene", default=None, metavar="NAME_OR_PATH",
                        help="judge the runs against a scene (built-in name or TOML file)")
    parser.add_argument("--report", type=output_file_path, default=None, metavar="VERDICT.json",
                        help="with --scene: write the verdict as JSON")
    add_gains_argument(parser)
    add_delta_p_argument(parser)
    add_seed_argument(parser)
    parser.set_defaults(func=run)


def _scene_override(scene: Any, name: str) -> np.ndarray | None:
    value = None if scene is None else getattr(scene, name)
    return None if value is None else np.asarray(value, dtype=float)


#: The finest --output-step [s]: 1e-7 s asked for 45 GB of states for a few runs.
MIN_OUTPUT_STEP_S = 1e-4


def output_substeps(traj: Any, output_step_s: float | None) -> int | None:
    """RK4 steps per sample interval for --output-step (None: at the samples); CliError unless
    the step is positive and divides the trajectory's sample step."""
    if output_step_s is None:
        return None
    intervals = np.asarray(traj.intervals_s(), dtype=float)
    step = float(np.max(intervals)) if len(intervals) else 0.0
    if not (output_step_s > 0 and np.isfinite(output_step_s)):
        raise CliError(f"--output-step: must be a positive number of seconds, got {output_step_s}")
    if output_step_s < MIN_OUTPUT_STEP_S:  # every run's states at every step are kept
        raise CliError(f"--output-step: {output_step_s} s is smaller than the minimum "
                       f"{MIN_OUTPUT_STEP_S} s")
    ratio = step / output_step_s
    if step <= 0 or abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise CliError(f"--output-step: {output_step_s} s does not divide the trajectory's "
                       f"sample step {step:g} s")
    if np.any(np.abs(intervals[:-1] - step) > 1e-9):
        raise CliError("--output-step: the trajectory's samples are not evenly spaced")
    return int(round(ratio))


def simulate_runs(system: Any, traj: Any, runs: int, seed: int, sampling: str,
                  gains: np.ndarray, delta_p: np.ndarray,
                  substeps: int | None = None, scene: Any = None) -> dict[str, np.ndarray]:
    """Draw the parameters and roll out every closed loop plus the nominal one.

    Returns the RUNS.npz arrays (t, p, position, attitude, nominal_position, states, inputs,
    nominal_states, nominal_inputs, event_samples); substeps: RK4 steps per interval with
    states at each (None: states at the samples). With a scene, its events change the true
    parameters of every run, the nominal one too, from their samples on (``event_samples``),
    as in the verdict (``evaluation.verdict.parameter_schedule``); p holds the draws before
    the events."""
    import jax
    import jax.numpy as jnp

    from sensiplan.dynamics.rotations import rotation_to_quaternion
    from sensiplan.evaluation.robustness import poses_from_states
    from sensiplan.evaluation.verdict import (
        dense_times,
        event_start_samples,
        parameter_schedule,
    )
    from sensiplan.sensitivity.montecarlo import monte_carlo_rollouts, sample_parameters

    params = np.asarray(sample_parameters(system, runs, seed, sampling, delta_p=delta_p),
                        dtype=float)
    nominal = np.asarray(system.nominal_params, dtype=float)[None, :]
    events = list(scene.events) if scene is not None else []
    starts = event_start_samples(system, scene, traj) if events else []

    def scheduled(drawn: np.ndarray) -> np.ndarray:
        if not events:
            return drawn
        deltas = [event.delta_param for event in events]
        return parameter_schedule(drawn, deltas, starts, traj.num_samples)

    states, inputs = monte_carlo_rollouts(system, traj, scheduled(params), gains=gains,
                                          substeps=substeps)  # fmt: skip
    nominal_states, nominal_inputs = monte_carlo_rollouts(system, traj, scheduled(nominal),
                                                          gains=gains, substeps=substeps)
    states = np.asarray(states)
    inputs = np.asarray(inputs)
    nominal_states = np.asarray(nominal_states)[0]
    finite = np.all(np.isfinite(states), axis=-1, keepdims=True)
    positions, rotations = poses_from_states(system, np.where(finite, states, 0.0))
    attitude = np.asarray(jax.vmap(rotation_to_quaternion)(
        jnp.asarray(rotations).reshape(-1, 3, 3))).reshape(states.shape[:2] + (4,))
    positions = np.where(finite, np.asarray(positions), np.nan)
    attitude = np.where(finite, attitude, np.nan)
    nominal_positions, _ = poses_from_states(system, nominal_states)
    t = (np.asarray(traj.t_s, dtype=float) if substeps is None
         else traj.t_s[0] + dense_times(traj, substeps))
    return {
        "t": t,
        "p": params,
        "position": positions,
        "attitude": attitude,
        "nominal_position": np.asarray(nominal_positions),
        "states": states,
        "inputs": inputs,
        "nominal_states": nominal_states,
        "nominal_inputs": np.asarray(nominal_inputs)[0],
        "event_samples": np.asarray(starts, dtype=int),
    }


def _print_verdict(scene_name: str, verdict: dict[str, Any]) -> None:
    rate = verdict.get("success_rate")
    clearance = verdict.get("min_clearance_m")
    clearance_text = (f"{1e3 * clearance:.1f} mm" if isinstance(clearance, (int, float))
                      else str(clearance))
    print(f"verdict in scene {scene_name}: success rate {100 * rate:.1f} % "
          f"({verdict.get('successes')}/{verdict.get('runs')} runs without collision, inside "
          "the workspace and finite)")
    # a run can count as touching with a positive clearance: the check grows the box by the
    # motion between two checked steps, the clearance is measured at the steps
    firsts = verdict.get("first_collision_time_s") or []
    clearances = verdict.get("run_min_clearance_m") or []
    margin_only = sum(1 for f, c in zip(firsts, clearances, strict=False)
                      if f is not None and isinstance(c, (int, float)) and c > 0.0)
    print(f"  collisions: {verdict.get('collisions')} runs"
          + (f" ({margin_only} failed runs are clear of every obstacle at the checked steps: "
             "they touch only with the motion margin between steps, or leave the workspace)"
             if margin_only else "")
          + f"; workspace exits: {verdict.get('workspace_exits')} runs; diverged: "
          f"{verdict.get('diverged')} runs; minimum clearance {clearance_text} (at the checked "
          f"steps); input saturation in {verdict.get('saturated_runs')} runs "
          f"({verdict.get('saturated_samples')} samples)")


def run(args: argparse.Namespace) -> int:
    """Run `sensiplan simulate`."""
    if args.report is not None and args.scene is None:
        raise CliError("--report needs --scene (the verdict is judged against a scene)")
    if args.out is None and args.scene is None:
        raise CliError("nothing to do: give --out RUNS.npz and/or --scene NAME_OR_PATH")
    register_inputs(trajectory=args.trajectory,
                    scene_file=args.scene if args.scene and Path(args.scene).is_file() else None)
    out = prepare_output_path(args.out, "--out") if args.out is not None else None
    if out is not None and out.suffix.lower() != ".npz":
        raise CliError(f"--out: {out} must end in .npz")
    report = prepare_output_path(args.report, "--report") if args.report is not None else None
    traj = load_trajectory(args.trajectory)
    substeps = output_substeps(traj, args.output_step)
    from sensiplan.trajectory_io import derivation_note

    note = derivation_note(args.trajectory)  # jerk / snap not in the file: say where from
    if note is not None:
        print(note)
    scene = load_scene(args.scene) if args.scene is not None else None

    system = quadrotor_system()
    gains = parse_gains(args.gains, len(system.default_gains))
    delta_p = parse_delta_p(args.delta_p, len(system.delta_p))
    gains_field = "--gains" if gains is not None else "gains (the defaults)"
    if gains is None:
        gains = _scene_override(scene, "gains")
        gains_field = "overrides.gains" if gains is not None else gains_field
    if delta_p is None:
        delta_p = _scene_override(scene, "delta_p")
    gains = np.asarray(system.default_gains if gains is None else gains, dtype=float)
    from sensiplan.sensitivity.rollout import DEFAULT_MAX_STEP_S  # monte_carlo_rollouts' step

    step_s = (DEFAULT_MAX_STEP_S if substeps is None
              else float(np.max(traj.intervals_s())) / substeps)
    check_rk4_step(system, gains, traj, step_s, gains_field, "give --output-step",
                   MIN_OUTPUT_STEP_S)
    delta_p_field = ("--delta-p" if args.delta_p is not None else
                     "overrides.delta_p" if delta_p is not None else "delta_p")  # fmt: skip
    delta_p = np.asarray(system.delta_p if delta_p is None else delta_p, dtype=float)
    check_parameters(system, scene, delta_p, delta_p_field)

    from sensiplan.scenes import scene_digest

    parameters = {
        "trajectory": str(args.trajectory),
        "trajectory_sha256": file_sha256(args.trajectory),
        "runs": args.runs,
        "sampling": args.sampling,
        "gains": gains,
        "gain_names": list(system.gain_names),
        "delta_p": delta_p,
        "nominal_params": np.asarray(system.nominal_params),
        "param_names": list(system.param_names),
        "scene": None if scene is None else scene.name,
        "scene_sha256": None if scene is None else scene_digest(scene),
        "output_step_s": args.output_step,
    }
    metadata = run_metadata("simulate", args, args.seed, parameters)
    print(f"simulating {args.runs} closed loops of {args.trajectory} "
          f"({traj.num_samples} samples, {traj.duration_s:.3f} s), p drawn in the delta_p "
          f"{args.sampling}, seed {args.seed}")

    if out is not None:
        arrays = simulate_runs(system, traj, args.runs, args.seed, args.sampling, gains,
                               delta_p, substeps, scene=scene)
        deviation = np.linalg.norm(arrays["position"] - arrays["nominal_position"][None],
                                   axis=2)
        arrays.update(
            state_names=np.array(system.state_names),
            input_names=np.array(system.input_names),
            param_names=np.array(system.param_names),
        )
        write_npz_atomic(out, arrays, metadata)
        finite_runs = np.all(np.isfinite(arrays["states"]), axis=(1, 2))
        if not finite_runs.all():
            print(f"  warning: {int((~finite_runs).sum())} of {args.runs} runs diverged "
                  f"(non-finite states, kept as NaN/inf in {out})")
        if finite_runs.any():
            largest = float(deviation[finite_runs].max())
            print(f"  largest distance from the nominal run: {1e3 * largest:.3f} mm "
                  f"(finite runs); wrote {out}")
        else:
            print(f"  every run diverged, no distance from the nominal run; wrote {out}")

    if scene is not None:
        from sensiplan.evaluation.verdict import monte_carlo_verdict

        verdict = monte_carlo_verdict(system, scene, traj, runs=args.runs, seed=args.seed,
                                      sampling=args.sampling, gains=gains, delta_p=delta_p)
        verdict_dict = dict(verdict.to_dict())
        _print_verdict(scene.name, verdict_dict)
        if report is not None:
            write_json_atomic(report, {**verdict_dict, "trajectory": str(args.trajectory),
                                       "scene": scene.name,
                                       "metadata": metadata})
            print(f"wrote {report}")
    return 0
