"""Speed of the closed-loop rollout with and without sensitivity (issue 2 benchmark).

Prints one table: compile time, one nominal rollout and one with sensitivity for a 1 s edge
(21 samples, 20 intervals) and a 5 s trajectory (101 samples), the per-trajectory time when 32
are batched, the per-edge time of the planners' exact edge check in a batch of 8 (RK4
substeps of 0.01 s against the planners' PLANNING_MAX_STEP_S, alternately in the same run;
and the whole ``ExactEstimator.evaluate``), the same batched edge with each Lee feed-forward mode
(where its time goes: ``feedforward_rows``), and a 30-run Monte Carlo of the 5 s trajectory,
each with its ratio to the issue's target where there is one (< 1 meets it). Times are medians of
repeats, with block_until_ready. The persistent compilation cache is switched off so compile
times are real.

    .venv/bin/python benchmarks/tubes.py [--repeats N] [--max-step-s S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from functools import partial

import jax
import numpy as np

import sensiplan
from sensiplan.dynamics import make_quadrotor_system
from sensiplan.sensitivity import (
    batched_closed_loop_rollout,
    closed_loop_rollout,
    initial_rollout_state,
    monte_carlo_rollouts,
    sample_parameters,
    stack_rollout_states,
)
from sensiplan.trajectory import DesiredTrajectory


def min_jerk(duration_s: float, distance_m: float, dt_s: float = 0.05) -> DesiredTrajectory:
    """Rest-to-rest quintic along (1, 1, 0.5)/1.5 * distance, yaw 0 -> 0.5 rad."""
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    tau = t / duration_s
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration_s**2
    ddds = (60 - 360 * tau + 360 * tau**2) / duration_s**3
    dddds = (-360 + 720 * tau) / duration_s**4
    d = np.array([1.0, 1.0, 0.5]) / 1.5 * distance_m
    return DesiredTrajectory(
        t_s=t,
        position=np.array([0.0, 0.0, 1.0]) + s[:, None] * d,
        velocity=ds[:, None] * d,
        acceleration=dds[:, None] * d,
        jerk=ddds[:, None] * d,
        yaw=0.5 * s,
        yaw_rate=0.5 * ds,
        yaw_acceleration=0.5 * dds,
        snap=dddds[:, None] * d,
    )


def timed(fn, repeats: int) -> tuple[float, float]:
    """(first call incl. compilation, median wall time of `repeats` further calls) in seconds;
    the median process CPU time of those calls is kept in LAST_CPU_S (less sensitive to other
    load on the machine than wall time)."""
    global LAST_CPU_S
    start = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - start
    times, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    LAST_CPU_S = statistics.median(cpu)
    return first, statistics.median(times)


LAST_CPU_S = 0.0


def estimator_edge_rows(system, edge: DesiredTrajectory, repeats: int) -> list[tuple]:
    """Per-edge time of the exact estimator's rollout (sensitivity and dense substep output, as
    the planners' edge check runs it, all tangents in one group) for a 1 s edge in a batch of
    8: with 0.01 s RK4 substeps (the step of ``sensiplan tubes``, the planners' step before)
    against the planners' ``PLANNING_MAX_STEP_S``, measured alternately in this run; and the
    whole jitted edge check (rollout + tubes + continuous collision check) of
    ``ExactEstimator`` on the scene window (at the planners' step), alone and in a batch of 8."""
    from sensiplan.planners import EstimatorContext, make_estimator
    from sensiplan.planners.estimators import PLANNING_MAX_STEP_S
    from sensiplan.scenes import load_scene
    from sensiplan.sensitivity import rollout as rollout_module

    ref, dt = edge.reference_samples(), edge.intervals_s()
    init = initial_rollout_state(system, ref[0])
    b = 8
    ref_b, dt_b = np.repeat(ref[None], b, 0), np.repeat(dt[None], b, 0)
    init_b = stack_rollout_states([init] * b)
    inputs = rollout_module._normalise_inputs(system, ref_b, dt_b, None, None, None, (b,))
    ref_n, dt_n, p_n, gains_n, p_c = inputs

    def stepped(max_step_s: float):
        """The batched rollout of the planners' edge check with RK4 substeps <= max_step_s."""
        n_sub = rollout_module.substeps_per_interval(max_step_s)

        @jax.jit
        def run(ref, dt, init, p, gains):
            one = lambda r, d, z0, ps, k: rollout_module._rollout_single(
                system, n_sub, True, True, r, d, z0, ps, k, p_c
            )
            return jax.vmap(one)(ref, dt, init, p, gains)

        return partial(run, ref_n, dt_n, init_b, p_n, gains_n)

    variants = {"0.01": stepped(0.01), "planning": stepped(PLANNING_MAX_STEP_S)}
    jax.block_until_ready([fn() for fn in variants.values()])
    fine, coarse = (np.asarray(fn().Pi) for fn in variants.values())
    print(f"batch of 8, step {PLANNING_MAX_STEP_S} s vs 0.01 s: max |dPi| "
          f"{np.max(np.abs(coarse - fine)):.2e} (max |Pi| {np.max(np.abs(fine)):.2e})")
    results: dict[str, list[tuple[float, float]]] = {name: [] for name in variants}
    for _ in range(5):  # alternate, so both see the same load
        for name, fn in variants.items():
            results[name].append((*timed(fn, max(3, repeats // 4))[1:], LAST_CPU_S))
    rows = []
    labels = {"0.01": "RK4 step 0.01 s (before)",
              "planning": f"RK4 step {PLANNING_MAX_STEP_S} s (planners' default)"}
    for name, label in labels.items():
        wall = statistics.median(r[0] for r in results[name])
        cpu = statistics.median(r[1] for r in results[name])
        rows.append((f"1 s edge, dense sens., per edge, batch of 8, {label}", wall / b,
                     5e-4, cpu / b))
    scene = load_scene("window")
    exact = make_estimator("exact", EstimatorContext.from_scene(scene, system=system))
    root = exact.root(np.concatenate([ref[0, 0:3], [0.0], ref[0, 3:6], [0.0], ref[0, 6:9],
                                      [0.0]]))  # fmt: skip
    for n in (1, 8):
        _, wall = timed(lambda n=n: exact.evaluate([root] * n, [edge] * n), repeats)
        rows.append((f"ExactEstimator.evaluate, 1 s edge, per edge, batch of {n}", wall / n,
                     5e-4 if n == 8 else None, LAST_CPU_S / n))
    return rows


def feedforward_rows(edge: DesiredTrajectory, repeats: int) -> list[tuple]:
    """Where the exact edge's time goes: the batched 1 s edge of ``estimator_edge_rows`` (batch
    of 8, dense sensitivity, the planners' step) with each Lee feed-forward mode
    (``make_quadrotor_system(feedforward=...)``): "lee" (the default; the commanded attitude's
    derivatives, state-dependent, inside every RK4 stage and its tangents), "flatness" (the
    same derivatives of the feed-forward attitude, precomputed outside the time loop) and
    "yaw" (yaw rate only). Timed alternately in this run: wall and CPU time per edge, and in the
    label the CPU time's ratio to "lee"."""
    from sensiplan.planners.estimators import PLANNING_MAX_STEP_S
    from sensiplan.sensitivity import rollout as rollout_module

    b = 8
    n_sub = rollout_module.substeps_per_interval(PLANNING_MAX_STEP_S)
    ref, dt = edge.reference_samples(), edge.intervals_s()
    calls = {}
    for mode in ("lee", "flatness", "yaw"):
        system = make_quadrotor_system(feedforward=mode)
        init_b = stack_rollout_states([initial_rollout_state(system, ref[0])] * b)
        ref_n, dt_n, p_n, gains_n, p_c = rollout_module._normalise_inputs(
            system, np.repeat(ref[None], b, 0), np.repeat(dt[None], b, 0), None, None, None,
            (b,),
        )

        def one(r, d, z0, ps, k, system=system, p_c=p_c):
            return rollout_module._rollout_single(system, n_sub, True, True, r, d, z0, ps, k, p_c)

        run = jax.jit(jax.vmap(one))
        calls[mode] = partial(run, ref_n, dt_n, init_b, p_n, gains_n)
        jax.block_until_ready(calls[mode]())
    wall: dict[str, list[float]] = {mode: [] for mode in calls}
    cpu: dict[str, list[float]] = {mode: [] for mode in calls}
    for _ in range(5):  # alternate, so every mode sees the same load
        for mode, fn in calls.items():
            wall[mode].append(timed(fn, max(3, repeats // 4))[1] / b)
            cpu[mode].append(LAST_CPU_S / b)
    lee = statistics.median(cpu["lee"])
    rows = []
    for mode in calls:
        per_edge = statistics.median(cpu[mode])
        rows.append((f"batched 1 s edge, per edge, FF {mode!r} ({per_edge / lee:.2f}x CPU)",
                     statistics.median(wall[mode]), None, per_edge))
    return rows


def main() -> None:
    sensiplan.configure_jax(cache_dir="off")  # compile times are measured: no cache
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--max-step-s", type=float, default=0.01)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument(
        "--xla-pool",
        choices=("pinned", "default"),
        default="pinned",
        help="pinned: one XLA thread on the idlest core, as the sensiplan commands run "
        "(sensiplan.jax_config.run_xla_on_one_core); default: XLA's own pool",
    )
    args = parser.parse_args()
    if args.xla_pool == "pinned":
        from sensiplan.jax_config import run_xla_on_one_core

        run_xla_on_one_core()
    print(f"XLA thread pool: {args.xla_pool}")
    system = make_quadrotor_system()
    edge, long = min_jerk(1.0, 1.0), min_jerk(5.0, 4.0)
    rows = []  # (what, wall seconds, target seconds or None, CPU seconds or None)
    for label, traj in (("1 s edge (21 samples)", edge), ("5 s trajectory (101 samples)", long)):
        ref, dt = traj.reference_samples(), traj.intervals_s()
        init = initial_rollout_state(system, ref[0])
        for sens in (False, True):
            kind = "sensitivity" if sens else "nominal"
            run = partial(
                closed_loop_rollout,
                system,
                ref,
                dt,
                init,
                max_step_s=args.max_step_s,
                with_sensitivity=sens,
            )
            first, median = timed(run, args.repeats)
            target = {(0, True): 3e-3, (1, True): 10e-3}.get((traj is long, sens))
            rows.append((f"compile: {label}, {kind}", first - median, None, None))
            rows.append((f"{label}, {kind}, alone", median, target, LAST_CPU_S))
            b = args.batch
            ref_b, dt_b = np.repeat(ref[None], b, 0), np.repeat(dt[None], b, 0)
            init_b = stack_rollout_states([init] * b)
            run_b = partial(
                batched_closed_loop_rollout,
                system,
                ref_b,
                dt_b,
                init_b,
                max_step_s=args.max_step_s,
                with_sensitivity=sens,
            )
            first_b, median_b = timed(run_b, max(3, args.repeats // 4))
            target_b = 1e-3 if (traj is edge and sens) else None
            per_traj = f"{label}, {kind}, per trajectory, batch of {b}"
            rows.append((f"compile: {label}, {kind}, batch of {b}", first_b - median_b, None, None))
            rows.append((per_traj, median_b / b, target_b, LAST_CPU_S / b))
    rows.extend(estimator_edge_rows(system, edge, args.repeats))
    rows.extend(feedforward_rows(edge, args.repeats))
    params = sample_parameters(system, 30, seed=0, sampling="box")
    mc = partial(monte_carlo_rollouts, system, long, params, max_step_s=args.max_step_s)
    first, median = timed(mc, max(3, args.repeats // 4))
    rows.append(("compile: Monte Carlo 30 runs, 5 s", first - median, None, None))
    rows.append(("Monte Carlo, 30 runs of the 5 s trajectory (all runs)", median, None, LAST_CPU_S))

    print(f"devices: {jax.devices()}, cpu count {os.cpu_count()}, max_step_s {args.max_step_s}")
    print(f"load average {os.getloadavg()[0]:.1f} (wall times grow with other load; CPU time less)")
    print(f"{'what':<60} {'wall':>11} {'cpu':>9} {'target':>9} {'ratio':>6}")
    for what, seconds, target, cpu in rows:
        t_txt = f"{seconds * 1e3:8.2f} ms" if seconds < 1 else f"{seconds:8.2f} s "
        c_txt = f"{cpu * 1e3:6.2f} ms" if cpu is not None else f"{'':>9}"
        tgt = f"{target * 1e3:6.1f} ms" if target else f"{'-':>9}"
        ratio = f"{seconds / target:6.2f}" if target else f"{'-':>6}"
        print(f"{what:<60} {t_txt:>11} {c_txt} {tgt} {ratio}")


if __name__ == "__main__":
    main()
