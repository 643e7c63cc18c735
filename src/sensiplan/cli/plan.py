"""`sensiplan plan SCENE [--planner P] [--tubes exact|gru] [--seed S] [--time-limit T]
[--max-iterations N] [--steering S] [--jerk-max J] [--mc-runs M] [--mc-sampling box|ellipsoid]
[--tube-bound ellipsoid|box] [--out DIR]`: plan a trajectory and verify it by Monte Carlo.

Planners (paper Sect. VI-B): rrt, rrt-star (nominal check of the desired states), sarrt (nominal
RRT, solution path checked with tubes, non-robust nodes cut), randup-rrt (20 particles), r-sarrt
(paper Alg. 2, robust edges with tubes), r-sarrt-star (its duration-optimal version). The default
is r-sarrt with exact tubes, the fastest robust setup.

DIR receives:
  result.json    status (exact_solution | timeout | invalid_start | invalid_goal |
                 infeasible, OMPL's words, see planners/README.md) and why,
                 planning_time_s (JIT compilation
                 and the guide search excluded: compile_time_s before it,
                 stats.jit_compile_time_s what compiled inside planning,
                 stats.sampler.guide_time_s the guide; total_time_s beside it), iterations,
                 tree_size, duration_s, verdict (the Monte Carlo verdict: success_rate 0..1,
                 runs, ...), warnings (also printed before planning: options without effect
                 on the planner, a scene's waypoints and rings, which plan does not fly
                 through, and, for r-sarrt and r-sarrt-star (exact or gru tubes), a goal whose
                 robot, held at rest there for 2 s, fails the exact robust check, and with
                 --steering ruckig a direct start-to-goal edge that fails it on the inputs;
                 a guided problem whose guide search finds no free path, or that is proven
                 closed; after a goal- or fixed-mode timeout, the yaws of the scene's
                 rotated walls, which --yaw free turns to, printed with the summary),
                 the seed, versions and every parameter;
  trajectory.csv the planned desired trajectory (t,x,y,z,yaw,vx,vy,vz,yaw_rate,ax,ay,az,...);
  tubes.csv      the nominal closed loop and its exact tubes along the whole trajectory (with
                 the orientation radii r_rot_x,r_rot_y,r_rot_z);
  plan.png       scene, planned path, tube and the Monte Carlo runs (green: no collision);
  plan.html      the same as an interactive 3-D page with time playback, offline
                 (plots/html.py; `sensiplan view DIR` writes it again from the files).

STEERING: `--steering kinospline` (default) plans with the snap-bounded Kinosplines of the paper
(the scene's `[bounds] s_max`), `--steering ruckig` with jerk-limited ruckig profiles for
comparison (the controller keeps its full Lee feed-forward, see dynamics/README.md): their jerk
steps make the interpolant's snap, which that feed-forward flies, put the rotor commands out of
their bounds, so r-sarrt and r-sarrt-star refuse nearly every such edge on the input check (in
practice ruckig is for the nominal planners; plan warns when the direct edge already fails).
`--jerk-max J` caps the x, y, z jerk bound of the steering at min(scene bound, J) [m/s^3]; the
default `scene` keeps the scene's bound (15 m/s^3 on `window`, the authors'). result.json records
the steering and the bounds used.

YAW: `--yaw goal` (default) turns the robot from the start yaw to the goal yaw with its progress
and never the other way, so no plan winds the yaw beyond the wrapped start-to-goal difference
and the robot box keeps the attitude the scene's openings were drawn for; `fixed` keeps the
start yaw until the final connection, `velocity` draws states facing their direction of travel
(between them the yaw is steered on its own and can lag the heading: by up to 92 deg at
0.3 m/s and more in a review's window plan; never a full turn), `free` draws yaw uniformly
as the paper does (use it, with `--sampling uniform`, for the paper's Table II).
`--sampling guided` (default) draws most states near a guide path searched in a voxel grid
of the free space, with velocities along it (planners/README.md); `uniform` is the paper's
sampler. The scene's `[planning]` table can set either; result.json records both.

CHECKS: the robust planners check every edge in continuous time (every RK4 substep, 25 ms by
default, less for much stiffer gains (sensitivity/stiffness.py), `--max-step`; the robot box
grown by the position and orientation tubes and the motion to the next substep,
evaluation/README.md); `--tube-bound box` uses the bound over the whole
delta_p box instead of the paper's ellipsoid. The verdict checks every 2.5 ms substep of every
run (`check_method`, `check_step_s` in result.json), draws the parameters in the delta_p box
(`--mc-sampling`) and reports `tube_containment`, the share of samples whose real robot box lies
in the grown tube.

Without a solution only result.json is written and the exit status is 1; the trajectory.csv,
tubes.csv and plan.png that an earlier run wrote (listed with their SHA-256 under "files" in its
result.json, and unchanged since) are removed, any other file is kept. DIR is checked for
writing before any work and locked while the run writes (a second run into it is refused).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from sensiplan.cli import CliError, close_progress_line, open_progress_line
from sensiplan.cli.common import (
    add_seed_argument,
    add_steering_argument,
    check_parameters,
    load_scene,
    monte_carlo_runs,
    non_negative_float,
    positive_int,
    positive_seconds,
    quadrotor_system,
    run_metadata,
    stiffness_checked_context,
    write_json_atomic,
)
from sensiplan.cli.outputs import (
    file_manifest,
    prepare_output_dir,
    recorded_outputs,
    remove_unchanged_outputs,
)
from sensiplan.scenes import scene_digest

#: Default of --jerk-max: the scene's own jerk bound (see the STEERING paragraph).
DEFAULT_JERK_MAX = "scene"
PLANNER_NAMES = ("rrt", "rrt-star", "sarrt", "randup-rrt", "r-sarrt", "r-sarrt-star")
#: --yaw and --sampling choices (sensiplan.planners.sampling.YAW_MODES / SAMPLING_MODES).
YAW_MODES = ("free", "fixed", "goal", "velocity")
SAMPLING_MODES = ("guided", "uniform")
DEFAULT_PLANNER = "r-sarrt"
TUBE_METHODS = ("exact", "gru")
OUTPUT_FILES = ("result.json", "trajectory.csv", "tubes.csv", "plan.png", "plan.html")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `plan` sub-command."""
    parser = subparsers.add_parser(
        "plan",
        help="plan a robust trajectory through a scene and verify it by Monte Carlo",
        description=__doc__.split("\n\n")[0],
        epilog="\n\n".join(__doc__.split("\n\n")[1:]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "scene", metavar="SCENE", help="built-in scene name (window, rings) or TOML"
    )
    add_planning_arguments(parser)
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (default out/plan-SCENE)",
    )
    parser.set_defaults(func=run)


def add_planning_arguments(parser: argparse.ArgumentParser, planner_option: bool = True) -> None:
    """Options shared by `plan` and `benchmark`."""
    if planner_option:
        parser.add_argument(
            "--planner",
            default=DEFAULT_PLANNER,
            metavar="P",
            help=f"one of {', '.join(PLANNER_NAMES)} (default {DEFAULT_PLANNER})",
        )
    parser.add_argument(
        "--tubes",
        default="exact",
        metavar="METHOD",
        help="tube method of sarrt, r-sarrt, r-sarrt-star: exact (sensitivity "
        "integration) or gru (learned; --model or the shipped model) (default exact)",
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        metavar="DIR",
        help="trained GRU model folder for --tubes gru (default: the shipped one)",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=60.0,
        metavar="S",
        help="planning time limit per plan [s] (default 60 for plan, 120 for benchmark; JAX "
        "compilation inside planning does not count)",
    )
    parser.add_argument(
        "--max-iterations",
        type=positive_int,
        default=None,
        metavar="N",
        help="iteration limit per plan (default: none)",
    )
    parser.add_argument(
        "--jerk-max",
        default=DEFAULT_JERK_MAX,
        metavar="J",
        help="cap on the x, y, z jerk bound of the steering [m/s^3], or 'scene' for the "
        "scene's own bound (default scene; see STEERING below)",
    )
    parser.add_argument(
        "--convergence-iterations",
        type=positive_int,
        default=None,
        metavar="N",
        help="rrt-star, r-sarrt-star: stop when the best duration improved by less than 1 %% "
        "over the last N iterations (default 3000); r-sarrt-star also stops when it has not "
        "improved for max(100, 3 i) iterations, i the iteration of its last improvement",
    )
    parser.add_argument(
        "--mc-runs",
        type=monte_carlo_runs,
        default=30,
        metavar="M",
        help="Monte Carlo runs of the verdict (default 30, at most 100,000)",
    )
    parser.add_argument(
        "--mc-sampling",
        choices=("box", "ellipsoid"),
        default="box",
        help="the verdict's parameter draws: uniform in the delta_p box (default) or inside "
        "the delta_p ellipsoid",
    )
    parser.add_argument(
        "--randup-padding",
        type=non_negative_float,
        default=0.0,
        metavar="M",
        help="randup-rrt: grow every particle's robot box by M metres on each axis (RandUP's "
        "epsilon padding; default 0, as in the paper's Table II)",
    )
    parser.add_argument(
        "--max-step",
        dest="max_step_s",
        type=float,
        default=None,
        metavar="S",
        help="largest RK4 substep of the robust edge checks [s]; every substep is checked "
        "(default 0.025, two per 0.05 s sample, or 0.05/n s where stiff gains need it: h |lambda| "
        "<= 1 for the closed loop's fastest mode; 0.01 is the step of `sensiplan tubes`; "
        "0.001 to 0.05)",
    )
    parser.add_argument(
        "--tube-bound",
        choices=("ellipsoid", "box"),
        default="ellipsoid",
        help="tube radii: ellipsoid (paper eq. 4, default) or box (sum_j |Pi_ij| delta_p_j, "
        "covers the whole delta_p box to first order: a review's large box, mass +-25 %% and "
        "inertia +-40 %%, had runs up to 1.06x past it)",
    )
    parser.add_argument(
        "--yaw",
        choices=YAW_MODES,
        default=None,
        help="yaw of the drawn states: free (uniform, the paper), fixed (the start yaw), goal "
        "(start to goal yaw with the progress), velocity (drawn states face their direction "
        "of travel; between them the yaw may lag it) "
        "(default: the scene's [planning] yaw, else goal; see YAW below)",
    )
    parser.add_argument(
        "--sampling",
        choices=SAMPLING_MODES,
        default=None,
        help="guided (states near a guide path through the free space, goal draws, informed "
        "once solved) or uniform (the paper's) (default: the scene's [planning] sampling, "
        "else guided)",
    )
    add_seed_argument(parser)
    add_steering_argument(parser)


def sampling_name(problem: Any) -> str:
    """"guided" or "uniform" (the paper's draws) for result files."""
    return "uniform" if problem.sampling is None else "guided"


def check_planner(name: str) -> str:
    if name not in PLANNER_NAMES:
        raise CliError(f"unknown planner {name!r}; choose one of {', '.join(PLANNER_NAMES)}")
    return name


def parse_jerk_max(text: str) -> float | None:
    """``--jerk-max``: a positive number [m/s^3] or 'scene' (None: the scene's bound)."""
    if str(text).strip().lower() == "scene":
        return None
    try:
        value = float(text)
    except ValueError:
        raise CliError(f"--jerk-max: {text!r} is neither a number of m/s^3 nor 'scene'") from None
    if not math.isfinite(value) or value <= 0:
        raise CliError(f"--jerk-max: {text!r} must be a positive number of m/s^3 or 'scene'")
    return value


def check_tubes(args: argparse.Namespace) -> None:
    """Refuse an unknown tube method and `--tubes gru` without a usable model."""
    if args.tubes not in TUBE_METHODS:
        raise CliError(f"--tubes: unknown tube method {args.tubes!r}; choose exact or gru")
    if args.tubes == "gru" and getattr(args, "tube_bound", "ellipsoid") == "box":
        raise CliError("--tube-bound: 'box' with --tubes gru: the GRU was trained on ellipsoid "
                       "radii (eq. 4) only; use --tubes exact for box tubes, got 'box'")
    if args.tubes == "gru":
        from sensiplan.learning.estimator import resolve_model_dir

        try:
            resolve_model_dir(args.model)
        except ValueError as error:
            where = "the shipped default" if args.model is None else str(args.model)
            raise CliError(
                f"--tubes gru needs a trained model: none found at {where} ({error}); pass "
                "--model DIR with a model from `sensiplan train`"
            ) from error


def edge_check_step(args: argparse.Namespace) -> float | None:
    """``--max-step`` [s], checked (at most one RK4 step per 0.05 s sample); None when not
    given (EstimatorContext.from_scene then takes PLANNING_MAX_STEP_S, or less for stiff
    gains)."""
    from sensiplan.planners.estimators import MIN_PLANNING_STEP_S
    from sensiplan.sensitivity.rollout import NOMINAL_SAMPLE_TIME_S

    if args.max_step_s is None:
        return None
    return positive_seconds("--max-step", args.max_step_s, NOMINAL_SAMPLE_TIME_S,
                            MIN_PLANNING_STEP_S)


def build_context(scene: Any, args: argparse.Namespace) -> Any:
    """The estimator context (cached quadrotor, the scene's overrides, ``--max-step``) plus the
    GRU model path."""
    from sensiplan.planners import EstimatorContext
    context = stiffness_checked_context(
        EstimatorContext.from_scene, scene, system=quadrotor_system(), seed=args.seed,
        tube_method=args.tube_bound, max_step_s=edge_check_step(args),
    )
    # the parameter box and events must keep the true parameters physical (mass > 0)
    check_parameters(scene=scene, system=context.system, delta_p=context.delta_p,
                     field="overrides.delta_p" if scene.delta_p is not None else "delta_p")
    found = context.system.parameter_bound_violation(context.planning_delta_p)
    if found is not None:  # the planners' box (tubes, RandUP particles) must stay physical too
        _, index, value = found
        _, bound = context.system.parameter_bound_text(index, value)
        raise CliError(
            f"{scene.source or scene.name}: events: the planners cover the scene's box widened "
            f"by the events' changes (delta_p + {context.event_margin.tolist()}), whose corner "
            f"takes the true {context.system.param_names[index]} to {value:.6g}; {bound}"
        )
    context.options["steering"] = args.steering  # the GRU refuses a card of another steering
    context.options["randup_padding_m"] = args.randup_padding
    if args.tubes == "gru" and args.model is not None:
        context.options["model_path"] = str(args.model)
    return context


def make_estimators(context: Any, planner: str, tubes: str) -> dict[str, Any]:
    """Build the estimators the planner needs; a GRU that cannot be loaded is a CliError."""
    from sensiplan.planners import make_estimator, planner_estimators

    needed = sorted(set(planner_estimators(planner, tubes).values()))
    if "gru" in needed and np.any(context.event_margin):
        raise CliError(
            "--tubes gru: the scene's events widen the planners' delta_p by "
            f"{context.event_margin.tolist()}, a box the GRU was not trained for; plan with "
            "--tubes exact"
        )
    estimators = {}
    for name in needed:
        try:
            options = {}
            if name == "gru":
                options = {"model": context.options.get("model_path")}
            elif name == "particles":
                options = {"padding_m": context.options.get("randup_padding_m", 0.0)}
            estimators[name] = make_estimator(name, context, **options)
        except (ValueError, OSError, TypeError) as error:
            raise CliError(f"--tubes {name}: {error}") from error
    return estimators


class StatusLine:
    """A one-line progress display on stderr, redrawn in place.

    As a planner's progress callback it shows the wall time since the search started, read
    when the line is drawn, so it never goes back. The planner's ``elapsed`` is not shown as
    such: in the loop it is read before the iteration it reports, and the last call passes
    the planning time less the JIT compilation inside it. ``now - elapsed`` is never before
    the start, so the earliest one seen places it."""

    def __init__(self, label: str, stream: Any = None, clock: Any = time.perf_counter) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = 0
        self.clock = clock
        self.search_started = math.inf

    def __call__(self, iterations: int, nodes: int, elapsed: float, best: float) -> None:
        now = self.clock()
        self.search_started = min(self.search_started, now - elapsed)
        best_text = f"best {best:.2f} s" if math.isfinite(best) else "no solution yet"
        self.show(
            f"{self.label}: {now - self.search_started:6.1f} s  iteration {iterations}  "
            f"nodes {nodes}  {best_text}"
        )

    def show(self, text: str) -> None:
        pad = max(0, self.width - len(text))
        self.width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
        open_progress_line(self.done)

    def done(self) -> None:
        close_progress_line(self.done)
        if self.width:
            self.stream.write("\n")
            self.stream.flush()
            self.width = 0


def unflown_targets(scene: Any) -> str | None:
    """The warning for a scene whose waypoints or rings `plan` does not fly through (it plans
    from start to goal; they are inputs of `optimise`, RA-SAMP), or None."""
    if not (scene.waypoints or scene.rings):
        return None
    what = " and ".join(
        f"{len(items)} {name}{'s' if len(items) > 1 else ''}"
        for name, items in (("waypoint", scene.waypoints), ("ring", scene.rings)) if items
    )
    verb = "is" if what.startswith("1 ") and " and " not in what else "are"
    return (f"the scene's {what} {verb} not flown through: `sensiplan plan` flies from start "
            "to goal; `sensiplan optimise` (RA-SAMP) passes them")


def run(args: argparse.Namespace) -> int:
    from sensiplan.experiments.benchmark import judge_plan, plan_once, warm_up
    from sensiplan.planners import PlanningProblem
    from sensiplan.planners.sampling import (
        ALIGNED_ENOUGH_ROOM_M,
        ALIGNED_PREFERENCE_M,
        CLOSED_REASON,
        PASSAGE_TRIGGER_ROOM_M,
        aligned_yaws,
        free_mode_yaw_plan,
        guide_room_m,
        problem_guide,
        proven_closed,
    )

    planner_name = check_planner(args.planner)
    check_tubes(args)
    time_limit = positive_seconds("--time-limit", args.time_limit)
    edge_check_step(args)  # refused before any output is made
    scene = load_scene(args.scene)
    out_dir = Path(args.out) if args.out is not None else Path("out") / f"plan-{scene.name}"
    out_dir = prepare_output_dir(out_dir, "--out")
    earlier_files = recorded_outputs(out_dir / "result.json")
    started = time.perf_counter()
    context = build_context(scene, args)
    problem = PlanningProblem.from_scene(
        scene, jerk_max=parse_jerk_max(args.jerk_max), steering=args.steering, yaw=args.yaw,
        sampling=args.sampling,
    )
    status = StatusLine(f"{planner_name} on {scene.name}")
    status.show(f"{planner_name} on {scene.name}: compiling the edge checks ...")
    estimators = make_estimators(context, planner_name, args.tubes)
    warnings = []
    if args.tubes == "gru" and "gru" not in estimators:
        warnings.append(f"--tubes gru has no effect on {planner_name}, which checks no GRU "
                        "tubes (r-sarrt and r-sarrt-star do)")
    if args.model is not None and args.tubes != "gru":
        warnings.append(f"--model {args.model} has no effect without --tubes gru")
    if args.randup_padding > 0 and planner_name != "randup-rrt":
        warnings.append(f"--randup-padding {args.randup_padding:g} has no effect on "
                        f"{planner_name} (randup-rrt pads its particles)")
    unflown = unflown_targets(scene)
    if unflown is not None:
        warnings.append(unflown)
    for text in warnings:
        status.done()
        print(f"sensiplan plan: warning: {text}", file=sys.stderr)
    compile_time = warm_up(
        estimators, all_batch_sizes=planner_name.endswith("-star"), problem=problem
    )
    # the exact estimator also checks the goal and diagnoses a stall with --tubes gru (and
    # writes the tubes of a plan): the learned tubes approximate it
    exact = _exact_estimator(context, estimators) if planner_name in ROBUST_PLANNERS else None
    if exact is not None:
        goal_problem = goal_hover_failure(exact, problem.goal)
        if goal_problem is not None:
            warnings.append(
                f"the goal held at rest for {GOAL_HOVER_S:g} s fails the exact robust check "
                f"({goal_problem}), so {planner_name} will probably not reach it"
                + (" (its tube does not fit there: move the goal away from what it touches)"
                   if goal_problem == "collision" else
                   " (the inputs' tube at rest already leaves the input bounds, wherever the "
                   "robot hovers: narrow the uncertainty box delta_p or widen the input bounds)"
                   if goal_problem == "input bounds" else "")
            )
            status.done()
            print(f"sensiplan plan: warning: {warnings[-1]}", file=sys.stderr)
    # The guide search (once per problem, cached) before the clock: a scene without a guide
    # path is said now, not only after the time limit (a review waited 60 s to read it).
    guide_started = time.perf_counter()
    guided = problem.sampling is not None and problem.sampling.guide
    no_guide = guided and problem_guide(problem) is None
    guide_s = time.perf_counter() - guide_started
    other_yaw = None
    free_found = None  # in goal or fixed mode without a guide: free mode's search found one
    switched = None  # why the default yaw mode gave way to free mode
    default_mode = args.yaw is None and scene.yaw_mode is None

    def free_copy() -> Any:
        """The problem in free mode, sharing the guides found so far (``problem.cache``)."""
        return dataclasses.replace(PlanningProblem.from_scene(
            scene, jerk_max=parse_jerk_max(args.jerk_max), steering=args.steering, yaw="free",
            sampling=args.sampling), cache=problem.cache)

    def where_free(plan_yaw: tuple[float, bool]) -> str:
        return ("with a yaw per passage" if plan_yaw[1] else
                f"at yaw {_wrapped_deg(plan_yaw[0]):.1f} deg")

    if no_guide and proven_closed(problem):
        guide_s = time.perf_counter() - guide_started
        warnings.append(f"{CLOSED_REASON}; the planner stops at once")
        status.done()
        print(f"sensiplan plan: warning: {warnings[-1]}", file=sys.stderr)
    elif no_guide:
        # A goal or fixed yaw may be what blocks (a wall at 30 deg): free mode's own search
        # (a yaw held between two turns, or a yaw per passage) says whether a turn passes.
        if problem.yaw in ("goal", "fixed"):
            free_problem = free_copy()
            plan_yaw = free_mode_yaw_plan(free_problem)
            free_found = plan_yaw is not None
            where = where_free(plan_yaw) if free_found else ""
            other_yaw = plan_yaw[0] if free_found and not plan_yaw[1] else None
            if free_found and default_mode:
                # The default mode, not the user's choice, is what blocks: plan in free mode.
                switched = (f"the default {problem.yaw} mode finds no guide path for the robot "
                            f"box, free mode's search finds one {where}")
                warnings.append(
                    "the guide search found no free path for the robot box at the yaws the "
                    f"default {problem.yaw} mode allows, but free mode's search finds one "
                    f"{where}: planning with --yaw free (pass --yaw {problem.yaw} to keep the "
                    f"{problem.yaw} mode)")
                status.done()
                print(f"sensiplan plan: warning: {warnings[-1]}", file=sys.stderr)
                problem, no_guide, other_yaw, free_found = free_problem, False, None, None
        guide_s = time.perf_counter() - guide_started
        if no_guide:
            warnings.append(
                "the guide search found no free path for the robot box from start to goal "
                + (f"at the yaws the --yaw mode allows, but free mode's search finds one "
                   f"{where} (a turn the {problem.yaw} mode does not fly): --yaw free plans "
                   "through it"
                   if free_found else
                   "at any yaw it tries (the start and goal yaws, the yaws of rotated boxes, "
                   "steps of 22.5 deg" + (", a yaw per passage" if problem.yaw in (
                       "free", "goal", "fixed") else "")
                   + "): an opening on the way may be too small for it, or a corner may need "
                   "the robot to turn while it moves round it")
                + "; the planner searches without a guide until its limit")
            status.done()
            print(f"sensiplan plan: warning: {warnings[-1]}", file=sys.stderr)
    elif (guided and default_mode and problem.yaw in ("goal", "fixed")
          and (aligned_yaw_hint(problem) is not None
               or (problem.yaw == "goal" and aligned_yaws(problem.scene))
               or not _turns(problem))):
        # Rotated obstacles at yaws the default mode does not hold (a hatch turned 8 deg), or,
        # in goal mode, any rotated obstacles (also at yaws inside its turn, which the turn
        # need not hold where they are: doors at 30 deg on a turn from 0 to 90 deg, the turn
        # done before the first): its guide may pass with less room than free mode's, which
        # turns square to them (the rooms decide; a free-mode guide search more). With the
        # rotated obstacles' yaws inside the turn only, goal mode's room must be tighter
        # (PASSAGE_TRIGGER_ROOM_M): an L corridor turned 20 deg, 7.0 cm against free mode's
        # 9.1, planned in 0.2 s in goal mode and in 2.7-22 s with more yaw travel in free mode.
        # Without a turn, goal mode holds one yaw, and a gap square to no axis (between a pillar
        # and a window's corner) may want another: 3.8 cm at yaw 0 timed out, free mode's yaw
        # per passage (4.8 cm at -22.5 deg) planned in 0.2-1.2 s, its guide held at 22.5 deg
        # (7.4 cm; ``_probed_offsets``) in 0.14 s.
        room = guide_room_m(problem)
        tight = (ALIGNED_ENOUGH_ROOM_M if aligned_yaw_hint(problem) is not None
                 else PASSAGE_TRIGGER_ROOM_M)  # fmt: skip
        if room is not None and room < tight:
            free_problem = free_copy()
            free_room = guide_room_m(free_problem)
            if free_room is not None and free_room >= room + ALIGNED_PREFERENCE_M:
                where = where_free(free_mode_yaw_plan(free_problem))
                switched = (f"the default {problem.yaw} mode's guide path leaves the robot box "
                            f"{100 * room:.1f} cm of room at its narrowest point, free mode's "
                            f"{100 * free_room:.1f} cm {where}")
                warnings.append(f"{switched}: planning with --yaw free (pass --yaw "
                                f"{problem.yaw} to keep the {problem.yaw} mode)")
                status.done()
                print(f"sensiplan plan: warning: {warnings[-1]}", file=sys.stderr)
                problem = free_problem
        guide_s = time.perf_counter() - guide_started
    if exact is not None and args.steering == "ruckig":
        at_s = direct_edge_input_failure(exact, problem)
        if at_s is not None:
            warnings.append(
                f"--steering ruckig: the jerk-limited edge from start to goal leaves the input "
                f"bounds at {at_s:.2f} s on the exact robust check: ruckig steps the jerk, and "
                "the Lee feed-forward flies the snap of the interpolant across each step, so "
                f"{planner_name} probably refuses every such edge (use the default kinospline "
                "steering, or a much smaller --jerk-max)")
            status.done()
            print(f"sensiplan plan: warning: {warnings[-1]}", file=sys.stderr)
    result, planner = plan_once(
        planner_name,
        scene,
        problem,
        context,
        tubes=args.tubes,
        seed=args.seed,
        time_limit_s=time_limit,
        max_iterations=args.max_iterations,
        estimators=estimators,
        progress=status,
        parameter_overrides={"convergence_iterations": args.convergence_iterations},
    )
    status.done()
    if guided and "sampler" in result.stats:  # the search ran above, its cache hit inside
        result.stats["sampler"]["guide_time_s"] += guide_s
    verdict = None
    tubes = None
    verification_s = None
    if result.solved:
        print(f"verifying with {args.mc_runs} Monte Carlo runs ...", file=sys.stderr)
        exact = exact if exact is not None else _exact_estimator(context, estimators)
        verify_started = time.perf_counter()
        verdict, run_positions = judge_plan(
            result, context, scene, args.mc_runs, args.seed, exact, sampling=args.mc_sampling
        )
        verification_s = time.perf_counter() - verify_started
        # the earlier result.json goes first, so that a run stopped while writing leaves no
        # result.json beside files of two runs (it is written last, with their SHA-256)
        (out_dir / "result.json").unlink(missing_ok=True)
        tubes = _write_solution(out_dir, scene, exact, result, verdict, run_positions, args)
    else:
        remove_unchanged_outputs(out_dir, earlier_files, OUTPUT_FILES[1:])
    total = time.perf_counter() - started
    payload = _result_payload(args, scene, context, planner, result, verdict, compile_time, total)
    payload["verification_time_s"] = verification_s
    payload["warnings"] = warnings
    stall = None
    if not result.solved and exact is not None:
        stall = stall_diagnosis(problem, result, exact)
    payload["stall"] = stall
    refused = refusal_diagnosis(result, scene)
    payload["refusals"] = refused
    if tubes is not None:
        payload["max_position_radius_m"] = float(np.max(tubes.r_q[:, 0:3]))
        # max over samples of |x - x_d| of the nominal closed loop (the tubes' nominal states)
        error = np.linalg.norm(np.asarray(tubes.q)[:, 0:3] - result.trajectory.position, axis=1)
        payload["nominal_tracking_error_max_m"] = float(np.max(error))
    payload["files"] = file_manifest(out_dir, OUTPUT_FILES[1:]) if tubes is not None else {}
    # (not where free mode's search ran and found no guide either: it would contradict that)
    hint = aligned_yaw_hint(problem) if result.status == "timeout" and free_found is None else None
    if (hint is None and result.status == "timeout" and free_found is None and guided
            and switched is None and problem.yaw in ("goal", "fixed")):
        # a yaw mode the user chose timed out: where free mode's guide has more room, say so
        # (a review's slot with 2.4 cm at goal mode's yaws and 8.8 cm in free mode had read
        # "widen the opening or narrow delta_p" alone)
        room = guide_room_m(problem)
        free_problem = free_copy()
        free_room = guide_room_m(free_problem) if room is not None else None
        if free_room is not None and free_room >= room + ALIGNED_PREFERENCE_M:
            hint = (f"The {problem.yaw} yaw mode's guide path leaves the robot box "
                    f"{100 * room:.1f} cm of room at its narrowest point, free mode's "
                    f"{100 * free_room:.1f} cm {where_free(free_mode_yaw_plan(free_problem))}: "
                    "--yaw free may plan it.")
    if hint is not None:
        warnings.append(hint)
    write_json_atomic(out_dir / "result.json", payload)
    summary = _summary(planner_name, args, scene, result, verdict, compile_time, total, out_dir,
                       passing_yaw=other_yaw, free_found=free_found,
                       verification_s=verification_s)
    if refused is not None:
        summary = f"{summary} {refused}"
    if stall is not None:
        summary = f"{summary} {stall['text']}"
    if hint is not None:
        summary = f"{summary} {hint}"
    if switched is not None:
        summary = f"{summary} Planned with --yaw free: {switched}."
    print(summary)
    return 0 if result.solved else 1


def refusal_diagnosis(result: Any, scene: Any) -> str | None:
    """For a plan that timed out with a tree of the root alone: what refused every edge it
    tried (``stats["rejection_reasons"]`` and the yaw corridor's and steering's refusals,
    most frequent first) and, where the input bounds
    refused them, what widens that room (gains whose input tube leaves the bounds on every
    edge made a review's run end silently); None otherwise."""
    reasons = dict(result.stats.get("rejection_reasons") or {})
    # edges refused before any check: the yaw mode's corridor, the steering
    for key, name in (("yaw_rejections", "yaw corridor"), ("steer_failures", "steering")):
        if result.stats.get(key):
            reasons[name] = int(result.stats[key])
    total = sum(reasons.values())
    if result.status != "timeout" or result.tree_size > 1 or total == 0:
        return None
    ranked = sorted(reasons.items(), key=lambda item: -item[1])
    listed = ", ".join(f"{reason} {count}" for reason, count in ranked)
    text = f"No edge left the start: all {total} edges tried were refused ({listed})."
    if ranked[0][0] == "input bounds":
        gains = " (overrides.gains)" if scene.gains is not None else ""
        text += (" Their input tubes leave the input bounds: softer gains" + gains + ", a "
                 "narrower delta_p or wider input bounds give them room.")
    return text


def aligned_yaw_hint(problem: Any) -> str | None:
    """For a ``goal`` or ``fixed`` problem that timed out: where the scene's rotated boxes or
    meshes are drawn at yaws (``aligned_yaws``, modulo 90 deg) more than 2 deg outside the
    yaws the mode flies (the start yaw; in goal mode, the turn to the goal yaw), a sentence
    naming them and ``--yaw free`` (which turns the robot square to an opening in such a
    wall); None otherwise."""
    from sensiplan.planners.sampling import aligned_yaws
    from sensiplan.steering.kinospline import wrap_angle

    if problem.yaw not in ("goal", "fixed") or problem.scene is None:
        return None
    start_yaw = float(problem.start.vector[3])
    turn = float(wrap_angle(float(problem.goal.vector[3]) - start_yaw)) if (
        problem.yaw == "goal") else 0.0

    def held(yaw: float) -> bool:  # some quarter-turn equivalent within 2 deg of the turn
        offset = (yaw - start_yaw) % (math.pi / 2)
        low, high = min(0.0, turn) - math.radians(2.0), max(0.0, turn) + math.radians(2.0)
        return any(low <= offset + k * math.pi / 2 <= high for k in range(-5, 6))

    other = [y for y in aligned_yaws(problem.scene) if not held(y)]
    if not other:
        return None
    listed = ", ".join(f"{math.degrees(y):.1f}" for y in other[:3])
    return (f"The scene's rotated obstacles are drawn at yaw {listed} deg (modulo 90 deg), "
            f"which the {problem.yaw} yaw mode does not hold: --yaw free turns the robot "
            "square to an opening in such a wall.")


#: Planners whose every edge passes a robust check (the goal pre-check applies to them).
ROBUST_PLANNERS = ("r-sarrt", "r-sarrt-star")
#: How long the goal pre-check hovers at the goal [s]: the tube at rest grows to most of its
#: steady state (the position offset of a mass error) within it.
GOAL_HOVER_S = 2.0


#: ``stall_diagnosis``: how far past the tree's frontier along the guide it looks [m].
STALL_LOOKAHEAD_M = 0.6
#: ``stall_diagnosis``: the turns of the axes across the path it measures along [rad].
STALL_SPINS_RAD = (0.0, math.pi / 8, math.pi / 4, 3 * math.pi / 8)
#: ``stall_diagnosis``: the spacing of the points it measures along the guide [m].
STALL_STEP_M = 0.005
#: ``stall_diagnosis``: how finely it finds each end of the room [m] (the 2.5 mm search steps
#: alone read it up to a step short: a review's 3.25 cm read 3.0, below a 3.04 cm tube).
STALL_RESOLUTION_M = 1e-4


def _turns(problem: Any) -> bool:
    """Whether the problem's goal yaw differs from its start yaw by 1 deg or more (modulo a
    full turn; ``guide_yaws`` counts less as no turn)."""
    from sensiplan.steering.kinospline import wrap_angle

    turn = float(wrap_angle(float(problem.goal.vector[3] - problem.start.vector[3])))
    return abs(turn) >= math.radians(1.0)


def _hover(position: np.ndarray, yaw: float, seconds: float) -> Any:
    """A desired trajectory holding ``position`` (3,) [m] at ``yaw`` [rad] for ``seconds``."""
    from sensiplan.trajectory import DesiredTrajectory

    t = np.arange(0.0, seconds + 1e-9, 0.05)
    zeros = np.zeros((len(t), 3))
    return DesiredTrajectory(
        t_s=t, position=np.tile(np.asarray(position, float), (len(t), 1)), velocity=zeros,
        acceleration=zeros, jerk=zeros, yaw=np.full(len(t), float(yaw)),
        yaw_rate=np.zeros(len(t)), yaw_acceleration=np.zeros(len(t)),
    )


#: ``stall_diagnosis``: below this spare room [m] (room per side less the hover tube) a longer
#: time limit is not the only advice (a review's hatch with 0.9 cm to spare stalled the same at
#: 60 and 180 s).
STALL_LITTLE_SPARE_M = 0.015


def stall_diagnosis(problem: Any, result: Any, exact: Any) -> dict | None:
    """Where a robust planner that timed out on a guided problem stalled, and whether a tube
    fits there: the narrowest point along the guide, measured every STALL_STEP_M (exact free
    interval of the robot box across the path at the yaw the sampler gives the guide there:
    free mode's yaw plan, goal mode's turn, the fixed yaw; in velocity mode the grid's yaws;
    ``guide.free_interval_across``) within STALL_LOOKAHEAD_M past the tree's frontier
    (``stats["sampler"]["frontier_m"]``), and the exact position tube of a 2 s hover there from
    rest, at the grid yaw where it is smallest, projected on each axis across the path (sum_i
    |a_i| r_i): the point and axis with the least room to spare are reported, and whether the
    exact robust check (attitude tube included) refuses that hover (``hover_refusal``: a box
    turned 45 deg in a corridor had a position tube 0.8 cm narrower than its room and was
    refused after 0.55 s at rest, its corners swung by the yaw tube). The hover is a
    hint, not a bound: a trajectory flying
    through has a tube of its own (larger with tracking error, smaller where it has not yet
    built up). None without a guide, without frontier draws (the frontier is not tracked),
    or when nothing within the look-ahead is narrower than the interval search's reach."""
    from sensiplan.planners.guide import free_interval_across, interval_middle
    from sensiplan.planners.sampling import (
        free_yaw_schedule,
        mode_turn,
        problem_guide,
        turn_schedule,
    )

    sampler = result.stats.get("sampler", {})
    guide = problem_guide(problem)
    if (result.status != "timeout" or guide is None or "frontier_m" not in sampler
            or problem.sampling is None or problem.sampling.frontier_fraction <= 0):
        return None
    front = float(sampler["frontier_m"])
    # Every STALL_STEP_M along the guide between its points (5 cm apart): a wall crossed at 45
    # degrees is narrowest in its plane, which the guide's points straddle (a review measured
    # 6.0 cm of room at the points around a 4.6 cm crossing).
    arc = guide.arc_length_m
    first, last = max(front, arc[0] + 1e-9), min(front + STALL_LOOKAHEAD_M, arc[-1] - 1e-9)
    at_arc = np.arange(first, last, STALL_STEP_M) if last > first else np.zeros(0)
    points = np.stack([np.interp(at_arc, arc, guide.points[:, i]) for i in range(3)], axis=1)
    tangents = np.stack([np.interp(at_arc, arc, guide.tangents[:, i]) for i in range(3)], axis=1)
    reach_m, step_m = 0.4, 0.0025
    # The yaw the sampler gives the guide there: free mode's yaw plan (a yaw per passage: the
    # guide's grid is then the inscribed square's), goal mode's turn (placed, or with the
    # progress), the fixed yaw; velocity mode: the grid's yaws.
    schedule = free_yaw_schedule(problem)
    turn_plan = turn_schedule(problem) if problem.yaw == "goal" else None
    start_yaw = float(problem.start.vector[3])
    turn = mode_turn(problem)

    def yaws_at(arc_m: float) -> tuple[float, ...]:
        progress = float(np.clip(arc_m / max(float(guide.length_m), 1e-9), 0.0, 1.0))
        if schedule is not None:
            return (start_yaw + float(np.interp(progress, *schedule)),)
        if problem.yaw == "goal":
            fraction = progress if turn_plan is None else float(np.interp(progress, *turn_plan))
            return (start_yaw + turn * fraction,)
        if problem.yaw == "fixed":
            return (start_yaw,)
        return guide.grid.yaws

    candidates = []  # (room per side [m], axis, centre, arc length) of each closed interval
    for point, tangent, at in zip(points, tangents, at_arc, strict=True):
        # across axes turned about the path too: a hole turned in a slab is narrowest square
        # to its sides (a review's 45 deg hole read 4.2 cm of room along x and y for 3.0 cm)
        for spin in STALL_SPINS_RAD:
            axes, ends = free_interval_across(
                problem.scene, point, tangent / np.linalg.norm(tangent), yaws_at(float(at)),
                reach_m, step_m, resolution_m=STALL_RESOLUTION_M, spin_rad=spin)
            centre = interval_middle(point, axes, ends)
            for k in range(2):
                if np.all(ends[k] < reach_m - 1e-12):  # open on a side: no narrow interval
                    candidates.append((float(0.5 * ends[k].sum()), axes[k], centre, float(at)))
    if not candidates:
        return None

    def hover_tubes(centre: np.ndarray, at: float) -> list[np.ndarray]:
        return [np.abs(np.asarray(exact.tubes(_hover(centre, yaw, GOAL_HOVER_S)).r_pos))
                for yaw in yaws_at(at)]

    def reach_along(tubes: list[np.ndarray], axis: np.ndarray) -> float:
        # along the axis, the support sqrt(sum_i (a_i r_i)^2) of the ellipsoid with the tube's
        # radii as semi-axes (r_i itself on a world axis; the box bound sum_i |a_i| r_i would
        # read sqrt(2) r across a hole turned 45 deg), at the grid yaw where it is smallest
        return min(float(np.max(np.sqrt((r**2) @ (axis**2)))) for r in tubes)

    # The spare room decides, on both axes across the path: the narrower axis can hold the
    # smaller tube (a review: z with 4.0 cm of room and a 3.0 cm tube was reported, y with 4.0
    # cm and a 3.9 cm tube was the limit). The hover tube is taken at the narrowest point for
    # every candidate, then recomputed where the spare is least.
    tubes = hover_tubes(*min(candidates, key=lambda c: c[0])[2:])
    room, axis, centre, at = min(candidates, key=lambda c: c[0] - reach_along(tubes, c[1]))
    radius = reach_along(hover_tubes(centre, at), axis)
    refused = hover_refusal(exact, centre, yaws_at(at))
    events = bool(np.any(exact.context.event_margin))
    where = ", ".join(f"{v:.2f}" for v in centre)
    text = (f"The tree reached {front:.2f} m of the guide path's {guide.length_m:.2f} m; "
            f"{at - front:.2f} m further, at ({where}) m, the robot box has {100 * room:.1f} cm "
            f"of room on either side across the path, and held there at rest for "
            f"{GOAL_HOVER_S:g} s its position tube reaches {100 * radius:.1f} cm to either side "
            "(exact tubes over the planners' delta_p"
            + (", widened by the scene's events, which is conservative" if events else "") + ")")
    # the gains set the tube too: where the scene softened them, stiffer ones narrow it
    gains = " or stiffen overrides.gains" if problem.scene.gains is not None else ""
    if refused is not None:  # the exact check decides, the tube's reach says by how much
        # with the position tube inside the room the box may still not fit: the attitude tube
        # turns it into the walls (or the inputs leave their bounds)
        text += ((f", {100 * (room - radius):.1f} cm less than the room, but" if radius < room
                  else ", and") + f" the robust check refuses that hover after {refused[0]:.2f} s"
                 f" ({refused[1]})")
        text += ("; a robust trajectory is unlikely to pass there: widen the opening or narrow "
                 "delta_p" + (" or the events' changes" if events else "") + gains + ".")
    else:
        spare = room - radius
        text += ((f", {100 * spare:.1f} cm to spare" if spare > 0.0 else
                  ", wider than the room along that axis, but the robust check accepts that "
                  f"hover for {GOAL_HOVER_S:g} s")
                 + ": a longer --time-limit may find it"
                 + (" (with so little, a plan must fly that stretch nearly at rest and on its "
                    "centre line, which the tree rarely draws: a wider opening or a narrower "
                    "delta_p helps more)." if spare < STALL_LITTLE_SPARE_M else "."))
    return {"frontier_m": front, "guide_length_m": guide.length_m, "position_m": centre.tolist(),
            "arc_length_m": at, "room_per_side_m": room, "hover_tube_m": radius,
            "tube_fits": bool(radius < room),
            "hover_refused_s": None if refused is None else refused[0],
            "hover_refusal": None if refused is None else refused[1], "text": text}


def hover_refusal(
    exact: Any, position: np.ndarray, yaws: tuple[float, ...]
) -> tuple[float, str] | None:
    """(when [s] the exact robust check first refuses a GOAL_HOVER_S hover from rest at
    ``position`` (3,) [m], and why), at the yaw of ``yaws`` [rad] where it holds longest; None
    when it passes at one of them."""
    from sensiplan.planners.core import make_flat_state

    latest: tuple[float, str] | None = None
    for yaw in yaws:
        hover = _hover(position, yaw, GOAL_HOVER_S)
        flat = np.zeros(12)
        flat[0:3], flat[3] = position, yaw
        verdict = exact.evaluate([exact.root(make_flat_state(flat))], [hover])[0]
        if verdict.valid:
            return None
        at = float(hover.t_s[max(verdict.first_invalid_sample, 0)])
        if latest is None or at > latest[0]:
            latest = (at, verdict.reason)
    return latest


def goal_hover_failure(exact: Any, goal: Any) -> str | None:
    """Why the robot hovering at a goal at rest (from zero sensitivity) for GOAL_HOVER_S fails
    the exact robust check, or None when it passes or the goal is not at rest (a goal with a
    velocity or an acceleration is not held). A robust plan ends at such a goal at rest, where
    its tube is about this one, so a failure here means the goal is too close to an obstacle or
    the workspace boundary for the tubes."""
    from sensiplan.planners.core import flat_vector

    flat = flat_vector(goal)
    if np.any(flat[4:] != 0.0):
        return None
    hover = _hover(flat[0:3], flat[3], GOAL_HOVER_S)
    verdict = exact.evaluate([exact.root(goal)], [hover])[0]
    return None if verdict.valid else verdict.reason


def direct_edge_input_failure(exact: Any, problem: Any) -> float | None:
    """The time [s] at which the steering's direct edge from the start to the goal first fails
    the exact robust check on the inputs, or None (it passes, fails on a collision, or cannot
    be steered). A review found --steering ruckig planning nothing, silently: its jerk steps
    put the nominal rotor commands out of their bounds on every edge."""
    edge = problem.steering.steer(problem.start, problem.goal)
    if edge is None:
        return None
    verdict = exact.evaluate([exact.root(problem.start)], [edge])[0]
    if verdict.valid or verdict.reason != "input bounds":
        return None
    return float(edge.t_s[max(verdict.first_invalid_sample, 0)])


def _exact_estimator(context: Any, estimators: dict) -> Any:
    """The planner's exact estimator, or a new one (the tubes written and checked)."""
    exact = estimators.get("exact")
    if exact is None:
        from sensiplan.planners import make_estimator

        exact = make_estimator("exact", context)
    return exact


def _write_solution(
    out_dir: Path,
    scene: Any,
    exact: Any,
    result: Any,
    verdict: dict,
    run_positions: np.ndarray,
    args: argparse.Namespace,
) -> Any:
    """trajectory.csv, tubes.csv, plan.png and plan.html of a solved plan, drawing the verdict's
    own runs (run_positions (runs, T', 3) [m], scene events included); returns the tubes."""
    from sensiplan.experiments.benchmark import verification_trajectory
    from sensiplan.plots.plan import plot_plan
    from sensiplan.trajectory_io import write_desired_trajectory, write_tubes_csv

    traj = result.trajectory
    write_desired_trajectory(out_dir / "trajectory.csv", traj)
    tubes = exact.tubes(traj)
    write_tubes_csv(out_dir / "tubes.csv", tubes, r_rot=tubes.r_rot)
    flown = verification_trajectory(traj)
    first_times = verdict["first_collision_time_s"]
    success = [t is None for t in first_times]
    elapsed = flown.t_s - flown.t_s[0]
    first_index = [
        None if t is None else int(np.searchsorted(elapsed, t - 1e-9)) for t in first_times
    ]
    check = (
        "nominal check"
        if args.planner in ("rrt", "rrt-star")
        else ("20 particles" if args.planner == "randup-rrt" else f"{args.tubes} tubes")
    )
    plot_plan(
        out_dir / "plan.png",
        scene,
        traj.position,
        tubes.q[:, 0:3],
        tubes.r_q[:, 0:3],
        run_positions,
        success,
        title=(
            f"{args.planner} ({check}) on {scene.name}, seed {args.seed}: duration "
            f"{result.cost_s:.2f} s, Monte Carlo success {100 * verdict['success_rate']:.0f} % "
            f"of {verdict['runs']} (tube: exact, from the root)"
        ),
        runs_first_collision=first_index,
    )
    from sensiplan.plots.html import PlanView, write_plan_html

    write_plan_html(out_dir / "plan.html", PlanView(
        scene, traj.t_s, traj.position, np.asarray(tubes.q), np.asarray(tubes.r_q)[:, 0:3],
        run_positions, success, first_index,
        title=f"{args.planner} ({check}) on {scene.name}, seed {args.seed}: duration "
        f"{result.cost_s:.2f} s, Monte Carlo success {100 * verdict['success_rate']:.0f} % of "
        f"{verdict['runs']}"))  # fmt: skip
    return tubes


def _result_payload(args, scene, context, planner, result, verdict, compile_time, total) -> dict:
    meta = run_metadata(
        "plan",
        args,
        args.seed,
        {
            **planner.describe(),
            "tubes": args.tubes if args.planner in ("sarrt", "r-sarrt", "r-sarrt-star") else None,
            "steering": args.steering,
            "yaw": planner.problem.yaw,
            "sampling": sampling_name(planner.problem),
            "time_limit_s": args.time_limit,
            "max_iterations": args.max_iterations,
            "mc_runs": args.mc_runs,
            "steering_bounds": planner.problem.bounds.to_dict(),
            "scene_bounds": scene.bounds.to_dict(),
            "estimator_context": context.describe(),
            "scene": scene.name,
            "scene_source": scene.source,
            "scene_sha256": scene_digest(scene),
            "robot_box": {
                "half_extents_m": np.asarray(scene.robot.half_extents, float).tolist(),
                "center_m": np.asarray(scene.robot.center, float).tolist(),
                "perch_tip_m": None if scene.robot.perch_tip is None
                else np.asarray(scene.robot.perch_tip, float).tolist(),
            },
        },
    )
    summary = result.to_dict()
    return {
        "status": result.status,
        "reason": result.reason,
        "planner": args.planner,
        "scene": scene.name,
        "seed": args.seed,
        "planning_time_s": result.planning_time_s,
        "compile_time_s": compile_time,
        "total_time_s": total,
        "iterations": result.iterations,
        "tree_size": result.tree_size,
        "duration_s": summary["duration_s"],
        "verdict": verdict,
        "stats": summary["stats"],
        "cost_history": summary["cost_history"],
        **meta,
    }


def _count(n: int, noun: str) -> str:
    """'1 edge', '3 edges'."""
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"


def _iterations_text(result: Any) -> str:
    """'3 iterations'; a plan found before the first iteration says how (a review read "0
    iterations" as "no planning happened")."""
    if result.iterations > 0:
        return _count(result.iterations, "iteration")
    return "solved by the start's goal connection before any iteration"


def _wrapped_deg(yaw_rad: float) -> float:
    """A yaw [rad] in degrees, wrapped to [-180, 180)."""
    return (math.degrees(float(yaw_rad)) + 180.0) % 360.0 - 180.0


def _summary(
    planner_name, args, scene, result, verdict, compile_time, total, out_dir,
    passing_yaw: float | None = None, free_found: bool | None = None,
    verification_s: float | None = None,
) -> str:
    """The one-line summary; where the yaw mode found no guide, ``free_found``: whether free
    mode's search found one, ``passing_yaw`` [rad]: the yaw it holds at the guide's narrowest
    point (``free_mode_yaw_plan``; None for a yaw per passage); ``verification_s``: the Monte
    Carlo verdict's time [s]."""
    head = f"{planner_name} on scene {scene.name} (seed {args.seed}): "
    if not result.solved:
        sampler = result.stats.get("sampler", {})
        no_guide = (result.status == "timeout" and sampler.get("sampling") == "guided"
                    and sampler.get("guide_found") is False)
        # The guide's grid is conservative (grown by half a voxel), so no guide is a hint only.
        hint = (
            f" The guide search found no free path for the robot box at the yaws the "
            f"{sampler.get('yaw')} mode allows, but free mode's search found one "
            + (f"at yaw {_wrapped_deg(passing_yaw):.1f} deg" if passing_yaw is not None
               else "with a yaw per passage")
            + ": --yaw free plans through it."
            if no_guide and free_found else
            " The guide search found no free path for the robot box from start to goal ("
            + ("voxel grids at the start and goal yaws, the yaws of rotated boxes, steps of "
               "22.5 deg" + (" and a yaw per passage" if sampler.get("yaw") == "free" else "")
               + "): an opening on the way may be too small for the robot box at any yaw, or a "
               "corner may need the robot to turn while it moves round it."
               if sampler.get("yaw") in ("free", "velocity") else
               "voxel grid at the start yaw; with a goal-mode turn at every 22.5 deg of it, at "
               "the start or goal yaw with a stretch on the way where it can turn, or at a yaw "
               "inside the turn with two such stretches): an opening on the way may be too "
               "small for it, or the turn may not fit anywhere (--yaw fixed turns only at the "
               "goal) or only while the robot moves round a corner (the guide holds one yaw "
               "along each stretch)"
               + (", or the opening may need a yaw outside the start-to-goal turn; --yaw free "
                  "searched the guide at other yaws and found none either."
                  if sampler.get("yaw") in ("goal", "fixed") else "."))
            if no_guide
            else ""
        )
        return (
            head + f"no trajectory ({result.status}: {result.reason}) after "
            f"{_count(result.iterations, 'iteration')} and {result.planning_time_s:.1f} s of "
            f"planning, tree of {_count(result.tree_size, 'node')}.{hint} Wrote "
            f"{out_dir / 'result.json'}."
        )
    return (
        head + f"planned a {result.cost_s:.2f} s trajectory through "
        f"{_count(len(result.path) - 1, 'edge')} in {result.planning_time_s:.2f} s "
        f"({_iterations_text(result)}, tree of "
        f"{_count(result.tree_size, 'node')}; not counted: "
        + (
            f"a {guide_s:.1f} s guide path search, "
            if (guide_s := result.stats.get("sampler", {}).get("guide_time_s") or 0.0) >= 0.05
            else ""
        )
        + f"{compile_time:.1f} s of JIT compilation before"
        + (
            f" and {inside:.1f} s during planning"
            if (inside := result.stats.get("jit_compile_time_s", 0.0)) >= 0.05
            else ""
        )
        + f"; {total:.1f} s in all including "
        + (f"{verification_s:.1f} s of " if verification_s is not None else "")
        + "verification). Monte Carlo verdict: "
        f"{verdict['successes']}/{verdict['runs']} runs without collision "
        f"({100 * verdict['success_rate']:.1f} %), minimum clearance "
        f"{1000 * verdict['min_clearance_m']:.1f} mm, {verdict['saturated_runs']} runs with "
        f"input saturation.{_nominal_note(planner_name, verdict)}"
        f"{_tube_note(planner_name, verdict, args.tubes)} Files in {out_dir}: "
        f"{', '.join(OUTPUT_FILES)}."
    )


#: Planners that check edges without tubes (the desired states or the nominal closed loop).
NOMINAL_PLANNERS = ("rrt", "rrt-star")


def _tube_note(planner_name: str, verdict: dict, tubes: str = "exact") -> str:
    """A tube planner's plan that collides in some runs of a box-drawn verdict says why (a
    review's plan through a 4.6 cm opening: 19/20 runs, -0.07 mm): the ellipsoid tubes (paper
    eq. 4) bound the parameters in the ellipsoid inscribed in the delta_p box, the verdict draws
    from the whole box; box tubes planned the same scene with 100/100 runs."""
    from sensiplan.planners import planner_estimators

    if (tubes not in planner_estimators(planner_name, tubes).values()
            or verdict["successes"] == verdict["runs"]
            or verdict.get("tube_bound") != "ellipsoid" or verdict.get("sampling") != "box"):
        return ""
    contained = verdict.get("tube_containment")
    share = "" if contained is None else f" ({100 * contained:.1f} % of the poses inside the tube)"
    remedy = ("--tubes exact --tube-bound box" if tubes == "gru" else "--tube-bound box")
    return (" The ellipsoid tubes (paper eq. 4) bound the deviations of parameters inside the "
            "ellipsoid inscribed in the delta_p box, and the verdict draws from the whole box"
            f"{share}: {remedy} plans with tubes over the box (larger, so tight "
            "openings may not fit; both are first-order bounds, so a run may still leave "
            "them); --mc-sampling ellipsoid verifies against the ellipsoid.")


def _nominal_note(planner_name: str, verdict: dict) -> str:
    """A nominal planner's plan that collides in some Monte Carlo runs says why: it is not
    robust by design (review: rrt printed a plain "planned" at 1 of 30 runs collision-free)."""
    if planner_name not in NOMINAL_PLANNERS or verdict["successes"] == verdict["runs"]:
        return ""
    return (f" {planner_name} checks no uncertainty tubes, so its plan is not robust: "
            "r-sarrt plans with them.")
