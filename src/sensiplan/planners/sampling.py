"""Where the tree planners draw their random states: yaw modes and guided sampling.

Only the draws change; every planner keeps its algorithm (paper Sect. VI-B): nearest neighbour,
extension, estimator checks, goal connection and stop rules are those of ``planners/core.py``.

Yaw modes (``YAW_MODES``; scene ``[planning] yaw``, CLI ``--yaw``):

* ``free``: yaw uniform in [-pi, pi] with random yaw rate and acceleration (``StateSampler``, the
  paper). Nothing limits how the yaw winds along a plan. Guided draws and waypoints without a yaw
  plan take, of the yaws that put the box on the same space (``robot_yaw_period``), the one nearest
  the ``goal`` yaw there (``ModeSampler._nearest_equivalent``). With guided sampling, where no
  guide exists at the start yaw (a slot only another yaw passes), the guide is searched at the goal
  yaw, at the yaws of the scene's rotated boxes (``aligned_yaws``) and at the start yaw +- k 22.5
  deg (``_free_yaw_guide``), and the guided draws and guide connections follow a yaw plan along it
  (``free_yaw_schedule``): a turn to that yaw where the box is free at every yaw of it, and a turn
  to the goal yaw after the narrow part. Where that guide (or the start yaw's) leaves less than 6
  cm of room, a yaw per passage is planned (``_passage_rival``: two rotated walls in series, each
  passed square to it) and taken when it has 1 cm more; where it still leaves less, guides held at
  other 22.5 deg steps, and the best of them turned by up to 10 deg, compete in turn
  (``_held_yaw_rival``: a gap between a pillar and a door's jamb is square to no axis).
  ``velocity`` mode takes the one-yaw guide for its positions.
* ``fixed``: every drawn state has the start yaw, yaw rate and acceleration 0; only the final
  connection turns to the goal yaw.
* ``goal`` (default): the yaw goes from the start yaw to the goal yaw with the progress p in [0, 1]
  of the drawn state (its arc-length fraction along the guide path, else its projection on the
  start-goal segment): yaw = yaw_s + p wrap(yaw_g - yaw_s), yaw rate = wrap(...) dp/dt (0 when
  moving backwards), yaw acceleration 0; a half turn turns the way the guide's heading does
  where it turns by 135 deg or more (``goal_mode_turn``: round a U corridor). When the turn
  fits only in the open (``turn_schedule``), p is mapped to the turn placed along the guide
  (on the stretch whose turn leaves the most room): 0 before that stretch, 1 after it; where only
  a yaw inside the turn passes (a slot at 90 deg on the way from 0 to 180 deg), the guide is
  searched at such yaws and the turn made in two parts, up to that yaw before the narrow part
  and on to the goal yaw after it (``_intermediate_yaw_guide``). Where the guide at every yaw
  of the turn exists but the turn spread along it leaves the box little room (a 90 deg turn in
  a 0.8 m corridor), the turn is placed where the box has room (``_roomy_turn``: the corner).
* ``velocity``: drawn states face the direction of travel where moving (|v_xy| >=
  ``VELOCITY_YAW_MIN_SPEED``; between them the yaw is steered on its own): yaw = atan2(v_y,
  v_x), yaw rate the heading rate (v_x a_y - v_y a_x) / |v_xy|^2, both within the corridor and
  the bounds; slower states take the ``goal`` yaw.

In every mode but ``free`` the planners' steering is held to a **yaw corridor**
(``YawCorridor.admits``, called by ``TreePlanner._steer``; a refused edge counts as a
``yaw_rejections`` in the stats): with d = wrap(yaw_g - yaw_s), ``fixed`` and ``goal`` keep every
sample's yaw within [yaw_s, yaw_s + d] and never turning against d (yaw and yaw rate samples,
1e-6 rad tolerance), so the total yaw change of a plan is |d| (on the 0.05 s samples the plan is
made of); ``velocity`` keeps the yaw within yaw_s + d / 2 +- (pi - 10 deg), so no plan winds a full
turn. A corridor constrains the problem, as the steering bounds do; it is not part of a planner.

Guided sampling (``SamplingOptions``; scene ``[planning] sampling``, CLI ``--sampling``;
``uniform`` = the paper's draws). The guide path (``planners/guide.py``: a clearance-weighted
A* path of the robot box through a voxel grid of the free space, moved to the middle of narrow
openings) is found once per problem. Each draw is then, with probability ``guide_fraction``
(0.7), a state near the guide: a point at an arc length drawn uniformly, moved by a Gaussian of
standard deviation clip(0.25 d, 3 mm, 0.3 m) per axis, d the smallest clearance of the guide
within ``narrow_window_m`` (0.5 m) of that point (so states are tight on the guide before and
in a narrow opening, loose in the open); velocity along the guide's tangent at 50-100 % of the
guide's speed profile (``guide_speed_profile``: at most ``speed_cap_fraction`` v_max = 2.5 m/s,
at least min(2.5 m/s, 0.9 v_max) for a slower robot (``guide_speed_cap``), slower where a turn
is tight and narrow, reachable from the start and down to the goal with
a_max / 2), plus isotropic noise of 10 % of the speed scaled down in narrow parts;
acceleration 0. With probability ``goal_fraction`` (0.1) it is the goal state itself
(goal-biased connection attempts, on top of the planners' own ``goal_bias``); otherwise a
``StateSampler`` draw (uniform position, velocity and acceleration). The yaw of every draw
follows the yaw mode. With ``informed`` and a solution of duration c (RRT* family), a draw is
kept only if lb(start -> x) + lb(x -> goal) < c (lb: the steering's vectorised duration lower
bound), the RRT*-style informed set in time; after 256 refused draws an unconstrained one is
used. ``speeds="clearance"`` (uniform up to sqrt(2 a_max d)), ``centre=False`` and
``narrow_window_m=0`` switch single parts off for ``benchmarks/hard_scenes.py``.

Three more parts make the tree march along the guide instead of filling the whole guide's
neighbourhood (planning time on hard scenes; ``frontier_fraction=0``, ``guide_connections=0``
and ``narrow_speed=None`` give the guided sampling before them):

* **Frontier draws** (``frontier_fraction``, 0.6 of the guided draws): the planner shows the
  sampler its tree before each draw (``observe``); the frontier s_f is the largest arc length of
  an alive node within the guide's clearance of its nearest guide point (so in the free space
  around the guide, not behind the wall next to it). A frontier draw is a guided draw at
  s_f + a U(-b, 1), a the look-ahead (the profile speed at s_f, at least 0.5 m/s, times
  ``frontier_horizon_s`` = 1 s), b = 0.25 plus one more look-ahead for every 10 frontier draws
  since the frontier last advanced (so a stuck frontier widens the draws back along the guide),
  uniform over the part of that window on the guide.
  Only until a solution exists (``inform``): the RRT* family then draws along the whole guide
  again, as before, to improve the plan everywhere.
* **Guide connections** (``guide_connections``, 32): after an iteration's extension adds a node
  near the frontier, the RRT family attempts connections from it towards a guide waypoint ahead
  (``connection_target``: on the guide, velocity along it at ``connect_speed_fraction`` = 0.75
  of the profile speed), each checked by the planner's estimator like an extension, each valid
  one followed by the goal connection; the chain stops at the first refused edge, after
  ``guide_connections`` edges or at the goal. These are connection attempts like the goal
  connection: the iteration's sample, nearest neighbour, extension and checks are the paper's.
  Three parts keep the chain cheap where the guide is long (the zig-zag corridor's is 15.4 m):

  - **fitted waypoints** (``fit_connections``): the waypoint is placed near 0.75 look-aheads
    ahead (the distance flown in 1 s at its speed; ``_fitted_waypoint`` searches 0.25-1) so
    that its steered edge lasts at most the extension range: the edge ends on it uncut and
    takes one 21-sample rollout chunk of the exact estimator. Unfitted (the earlier rule)
    the waypoint is one look-ahead ahead, the steered edge is mostly longer than the range
    and is cut at the last jerk-free sample within it, which can lie well before it, or, with
    none, kept whole (two chunks from 1.05 s on);
  - **screened goal connections** (``screen_goal_connections``): from a guide-connection node
    the goal connection is attempted only if every sample of its steered edge lies in a free
    voxel of the guide's grid (``goal_edge_free``; the paper's goal connection from extension
    nodes is never screened): in a corridor nearly every one of these attempts fails the
    nominal prescreen, which costs a steering and a nominal check each;
  - **long chains** (32 edges, 8 before): a chain that reaches the frontier goes on along the
    guide instead of waiting for the next iteration's extension to restart it.
  - **goal segments** (``screen_goal_segments``): before steering that goal edge, the
    straight segment from the node to the goal must lie in free voxels (``goal_segment_free``:
    one grid lookup instead of a steering solve for the many nodes behind a wall);
  - **prescreen ahead** (``prescreen_ahead`` = 4): the chain's desired edges do not depend
    on the verdicts, so the planner steers and prescreens the next 4 in one nominal call and
    checks them one by one (the same tree, fewer calls; ``TreePlanner._guide_chain``).
* **Guide arcs** (``guide_arcs``, on by default): the guide path is bent onto wider arcs inside
  the free space (``planners/guide.py``), lowering its curvature in turns behind wall ends, so
  its speed profile, the guided draws and the guide connections turn faster there.
* **Narrow speed** (``narrow_speed``, 0.5 m/s): the speed profile is capped at this speed where
  the clearance within ``narrow_window_m`` is 0.1 m or less (the full cap from 0.3 m, linear
  between): one constant speed through and around a narrow opening. A time-optimal edge between
  two guide states of different speeds accelerates, and in the slot an accelerating robot's
  tubes fill the 5 cm margins; at constant speed a chain of guide connections passes
  (docs/results.md).

Why these defaults: ``goal`` is what a user who writes a start and a goal yaw expects (the robot
turns once, the short way, and never spins: under ``free`` issue 11 saw a slalom plan turn a
full -360 deg, 12.6 s at the 0.5 rad/s yaw limit, and docs/results.md a full turn through the
two openings), and it keeps the robot box at the attitude the
scene's openings were drawn for (a 0.5 m square yawed 45 deg is 0.71 m wide). Guided sampling
is what lets the planners through narrow openings within seconds (docs/results.md); ``free``
with ``uniform`` keeps the paper's sampler for its Table II.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from sensiplan.planners.core import TreeSampler, flat_vector
from sensiplan.steering.kinospline import wrap_angle
from sensiplan.steering.sampler import StateSampler
from sensiplan.steering.state import FlatState

YAW_MODES = ("free", "fixed", "goal", "velocity")
DEFAULT_YAW_MODE = "goal"
SAMPLING_MODES = ("guided", "uniform")
DEFAULT_SAMPLING = "guided"
#: Below this horizontal speed [m/s] the ``velocity`` mode uses the ``goal`` yaw.
VELOCITY_YAW_MIN_SPEED = 0.3
#: The ``velocity`` corridor is yaw_s + d / 2 +- (pi - this) [rad].
VELOCITY_CORRIDOR_MARGIN = math.radians(10.0)
#: Tolerance of the corridor checks on yaw [rad] and yaw rate [rad/s] samples.
YAW_TOLERANCE = 1e-6
#: Informed sampling: draws per batch and batches before an unconstrained draw is used.
INFORMED_BATCH = 32
INFORMED_BATCHES = 8
#: How guided speeds are drawn: "profile" (a speed profile along the guide, see
#: guide_speed_profile), "clearance" (uniform up to sqrt(2 a_max clearance)).
GUIDE_SPEEDS = ("profile", "clearance")
#: Profile speeds: the tangential and lateral accelerations as fractions of a_max, the
#: clearance below which the lateral acceleration is scaled down [m] and the fraction of the
#: profile speed a draw takes at least.
PROFILE_ACCELERATION_FRACTION = 0.5
PROFILE_CLEARANCE_M = 0.3
PROFILE_MIN_FRACTION = 0.5
#: Guided positions: Gaussian of standard deviation clip(POSITION_SIGMA_FRACTION d, 0.003, 0.3) m
#: per axis, d the smallest guide clearance within ``SamplingOptions.narrow_window_m`` (so states
#: are tight on the guide before a narrow opening too); velocity noise 10 % of the speed times
#: clip(d / PROFILE_CLEARANCE_M, 0.05, 1).
POSITION_SIGMA_FRACTION = 0.25
#: Narrow speeds (``SamplingOptions.narrow_speed``): the profile's cap is the narrow speed where
#: the clearance within ``narrow_window_m`` is at most NARROW_TIGHT_M, the full cap from
#: NARROW_OPEN_M on, linear between [m].
NARROW_TIGHT_M = 0.1
NARROW_OPEN_M = 0.3
#: Frontier draws (``SamplingOptions.frontier_fraction``): a node counts towards the frontier
#: when within max(guide clearance, FRONTIER_MIN_TUBE_M) of its nearest guide point; the
#: look-ahead uses at least FRONTIER_MIN_SPEED [m/s]; draws reach FRONTIER_BACK look-aheads
#: behind the frontier, one more for every FRONTIER_STALL_DRAWS frontier draws without progress.
FRONTIER_MIN_TUBE_M = 0.05
FRONTIER_MIN_SPEED = 0.5
FRONTIER_BACK = 0.25
FRONTIER_STALL_DRAWS = 10.0
#: Guide connections (``SamplingOptions.guide_connections``): the waypoint's speed as a fraction
#: of the guide's profile speed there (default of ``SamplingOptions.connect_speed_fraction``).
CONNECT_SPEED_FRACTION = 0.75
#: Fitted guide connections (``SamplingOptions.fit_connections``): the waypoints tried lie
#: n + k CONNECT_FIT_STEP look-aheads ahead, k CONNECT_FIT_STEP <= CONNECT_FIT_SPAN, n the
#: look-aheads flown within the range at the waypoint's speed (0.75 for a 1 s range); the
#: steered duration is not monotone in the distance (a waypoint too near asks the robot to
#: brake, one too far to speed up), so the search starts at n (``_fitted_waypoint``).
CONNECT_FIT_STEP = 0.05
CONNECT_FIT_SPAN = 0.25
#: ... and down to CONNECT_FIT_BELOW look-aheads below n (a turn shortens what fits).
CONNECT_FIT_BELOW = 0.5


#: The guided speeds' cap (``guide_speed_cap``): at least ``SamplingOptions.speed_cap_floor_mps``
#: (default SPEED_CAP_FLOOR_MPS: the default bounds' cap, 0.5 x 5 m/s, on which the guided
#: sampling was tuned) where v_max allows it, and never above SPEED_CAP_MAX_FRACTION v_max
#: (room for the steering to change direction).
SPEED_CAP_FLOOR_MPS = 2.5
SPEED_CAP_MAX_FRACTION = 0.9


def guide_speed_cap(
    v_max_mps: float, cap_fraction: float, floor_mps: float = SPEED_CAP_FLOOR_MPS
) -> float:
    """The cap [m/s] of the guided speeds for a speed bound v_max_mps [m/s] (the smallest of
    x, y, z): cap_fraction v_max, raised to min(floor_mps, SPEED_CAP_MAX_FRACTION v_max) for
    a slow robot (floor_mps = 0: the fraction alone). With the default bounds (5 m/s) it is
    2.5 m/s either way; with a 1 m/s bound half of v_max made a review's 18 m hall take 36.3 s,
    0.9 m/s takes 25.7 s."""
    v_max_mps = float(v_max_mps)
    return max(cap_fraction * v_max_mps, min(floor_mps, SPEED_CAP_MAX_FRACTION * v_max_mps))


def guide_speed_profile(
    guide: Any, bounds: Any, cap_fraction: float, start_speed: float = 0.0,
    goal_speed: float = 0.0, narrow_clearance: np.ndarray | None = None,
    narrow_speed: float | None = None, cap_floor_mps: float = SPEED_CAP_FLOOR_MPS,
) -> np.ndarray:
    """Speeds (K,) [m/s] along the guide's points: at most ``guide_speed_cap`` (v_max,
    cap_fraction), at most
    sqrt(a_lat / curvature) with a_lat = PROFILE_ACCELERATION_FRACTION a_max scaled by
    clip(clearance / PROFILE_CLEARANCE_M, 0.1, 1) (slow where a turn is tight and narrow), and
    reachable from the start speed and down to the goal speed with PROFILE_ACCELERATION_FRACTION
    a_max along the path (forward and backward passes). With ``narrow_clearance`` (K,) [m] (the
    smallest clearance near each point) and ``narrow_speed`` [m/s], the cap falls linearly from
    that cap at NARROW_OPEN_M to narrow_speed at NARROW_TIGHT_M and below: one
    constant speed through and around a narrow opening, so states drawn there ask for no
    acceleration where the robust check leaves the least room."""
    s = np.asarray(guide.arc_length_m, float)
    a = PROFILE_ACCELERATION_FRACTION * float(np.min(bounds.a_max[:3]))
    cap = guide_speed_cap(float(np.min(bounds.v_max[:3])), cap_fraction, cap_floor_mps)
    if len(s) < 2:
        return np.zeros(len(s))
    curvature = np.linalg.norm(np.gradient(guide.tangents, s, axis=0), axis=1)
    lateral = a * np.clip(np.asarray(guide.clearance_m) / PROFILE_CLEARANCE_M, 0.1, 1.0)
    speed = np.minimum(cap, np.sqrt(lateral / np.maximum(curvature, 1e-9)))
    if narrow_clearance is not None and narrow_speed is not None:
        low = min(float(narrow_speed), cap)
        fraction = np.clip((np.asarray(narrow_clearance, float) - NARROW_TIGHT_M)
                           / (NARROW_OPEN_M - NARROW_TIGHT_M), 0.0, 1.0)
        speed = np.minimum(speed, low + (cap - low) * fraction)
    speed[0] = min(speed[0], start_speed)
    speed[-1] = min(speed[-1], goal_speed)
    step = np.diff(s)
    for i in range(1, len(s)):
        speed[i] = min(speed[i], math.sqrt(speed[i - 1] ** 2 + 2.0 * a * step[i - 1]))
    for i in range(len(s) - 2, -1, -1):
        speed[i] = min(speed[i], math.sqrt(speed[i + 1] ** 2 + 2.0 * a * step[i]))
    return speed


def check_yaw_mode(mode: str) -> str:
    if mode not in YAW_MODES:
        raise ValueError(f"unknown yaw mode {mode!r}; choose one of {', '.join(YAW_MODES)}")
    return mode


# ----------------------------------------------------------------------------- yaw corridor
@dataclass(frozen=True)
class YawCorridor:
    """The yaws an edge may take: every sample within [low, high] (+- YAW_TOLERANCE) and, if
    ``direction`` is not None, yaw never decreasing along ``direction`` (+1, -1; 0: constant)
    and yaw rate never against it."""

    mode: str
    low: float
    high: float
    direction: int | None

    def admits(self, trajectory: Any) -> bool:
        yaw = np.asarray(trajectory.yaw, float)
        tol = YAW_TOLERANCE
        if yaw.min() < self.low - tol or yaw.max() > self.high + tol:
            return False
        if self.direction is None:
            return True
        rate = np.asarray(trajectory.yaw_rate, float)
        if self.direction == 0:
            return bool(np.all(np.abs(rate) <= tol))
        return bool(
            np.all(self.direction * np.diff(yaw) >= -tol) and np.all(self.direction * rate >= -tol)
        )


def yaw_corridor(
    mode: str, start: Any, goal: Any, turn: float | None = None
) -> YawCorridor | None:
    """The corridor of a yaw mode between start and goal flat states (None for ``free``);
    ``turn`` [rad]: the turn from the start yaw to the goal yaw (default: the shortest,
    wrapped to [-pi, pi); the problem's ``mode_turn``: ``velocity_turn`` for velocity mode,
    ``goal_mode_turn`` for goal mode)."""
    check_yaw_mode(mode)
    if mode == "free":
        return None
    start_yaw = float(flat_vector(start)[3])
    if turn is None:
        turn = float(wrap_angle(float(flat_vector(goal)[3]) - start_yaw))
    if mode == "velocity":
        centre = start_yaw + turn / 2.0
        half = math.pi - VELOCITY_CORRIDOR_MARGIN
        return YawCorridor(mode, centre - half, centre + half, None)
    direction = 0 if abs(turn) <= YAW_TOLERANCE else (1 if turn > 0 else -1)
    return YawCorridor(mode, min(start_yaw, start_yaw + turn), max(start_yaw, start_yaw + turn),
                       direction)


#: ``velocity_turn``: guide tangents with less horizontal component than this have no heading.
HEADING_MIN_HORIZONTAL = 0.3


def velocity_turn(problem: Any) -> float:
    """The turn [rad] from the start yaw to the goal yaw that ``velocity`` mode's corridor is
    centred on: of wrap(goal - start) and the same turn a full turn either way, the one whose
    goal yaw is nearest the guide's last heading unwrapped along the guide from the start yaw
    (the travel direction the yaw follows); the wrapped turn without a guide. The corridor
    spans the turn's middle +- (180 - 10) deg, so a 180 deg turn wrapped the wrong way (a
    U-turn course flown anticlockwise, wrapped to -180 deg) left the heading through its middle
    gate in the corridor's gap: two review seeds timed out with 4,700-16,000 yaw refusals."""
    start_yaw = float(problem.start.vector[3])
    turn = float(wrap_angle(float(problem.goal.vector[3]) - start_yaw))
    guide = problem_guide(problem)
    if guide is None:
        return turn
    tangents = np.asarray(guide.tangents, float)
    horizontal = np.linalg.norm(tangents[:, :2], axis=1) >= HEADING_MIN_HORIZONTAL
    if not np.any(horizontal):
        return turn
    headings = np.unwrap(np.arctan2(tangents[horizontal, 1], tangents[horizontal, 0]))
    first = start_yaw + float(wrap_angle(headings[0] - start_yaw))
    last = first + float(headings[-1] - headings[0])
    # only turns whose corridor holds the start and the goal yaw (at most 340 deg): a full
    # turn more on a course whose heading ends behind the start refused every edge
    widest = 2.0 * (math.pi - VELOCITY_CORRIDOR_MARGIN)
    options = [t for t in (turn + k * 2.0 * math.pi for k in (0, -1, 1)) if abs(t) <= widest]
    return min(options, key=lambda t: abs(start_yaw + t - last))


#: ``goal_mode_turn``: a guide whose heading turns by less than this [rad] either way leaves a
#: half turn to the wrapped direction (an L corridor's one corner, heading 90 deg, planned
#: worse turned with it: 2 of 2 seeds timed out, against 4.8-6.8 s).
HALF_TURN_HEADING_MIN_RAD = 0.75 * math.pi


def goal_mode_turn(problem: Any) -> float:
    """The turn [rad] from the start yaw to the goal yaw that ``goal`` mode flies: the shortest
    (wrapped to [-pi, pi)), except for a half turn, both ways equally short, which turns the way
    the guide's heading turns (by HALF_TURN_HEADING_MIN_RAD or more; unwrapped along the guide at
    the wrapped turn's yaws, else the start yaw's): a square box carried round the two corners
    of a 0.8 m U corridor, heading +180 deg, turned -180 deg against it and passed each corner
    at 90 deg to the path, 45 deg halfway (2.7 s, 10.9 s and a 20 s timeout on three seeds;
    +180: 0.16-0.23 s). Only for a robot box
    that a half turn maps onto itself (``robot_yaw_period`` at most a half turn), whose guide
    grid is then the same either way. Cached."""
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    turn = float(wrap_angle(goal[3] - start[3]))
    if (abs(abs(turn) - math.pi) > 1e-9 or problem.scene is None or problem.sampling is None
            or not problem.sampling.guide
            or robot_yaw_period(problem.scene.robot) > math.pi + 1e-9):
        return turn
    key = _guide_cache_key(problem, "goal-mode-turn")
    if key not in problem.cache:
        guide = _cached_guide(problem, start, goal, guide_yaws("goal", start[3], goal[3]))
        if guide is None:
            guide = _cached_guide(problem, start, goal, (float(start[3]),))
        heading = 0.0
        if guide is not None:
            tangents = np.asarray(guide.tangents, float)
            horizontal = np.linalg.norm(tangents[:, :2], axis=1) >= HEADING_MIN_HORIZONTAL
            if np.count_nonzero(horizontal) >= 2:
                headings = np.unwrap(np.arctan2(tangents[horizontal, 1], tangents[horizontal, 0]))
                heading = float(headings[-1] - headings[0])
        problem.cache[key] = (math.copysign(math.pi, heading)
                              if abs(heading) >= HALF_TURN_HEADING_MIN_RAD else turn)  # fmt: skip
    return problem.cache[key]


#: ``_short_of_a_half_turn``: how far short of a half turn [rad] goal mode's drawn yaws stop.
HALF_TURN_SHORT_RAD = 1e-9


def _short_of_a_half_turn(offset: Any) -> np.ndarray:
    """Yaw offsets [rad] from the start yaw clipped to +-(pi - HALF_TURN_SHORT_RAD): steering
    unwraps a target's yaw to the shortest turn, wrapped to [-pi, pi), so a state a half turn
    from a node at the start yaw would be reached by turning -180 deg, against a +180 deg turn
    (round a U corridor that the heading turns anticlockwise: 1,110 edges refused by the yaw
    corridor in 1,773 iterations)."""
    limit = math.pi - HALF_TURN_SHORT_RAD
    return np.clip(np.asarray(offset, float), -limit, limit)


def mode_turn(problem: Any) -> float:
    """The turn [rad] from the start yaw to the goal yaw that the problem's yaw mode flies:
    ``velocity_turn``, ``goal_mode_turn``, else the shortest (wrapped)."""
    if problem.yaw == "velocity":
        return velocity_turn(problem)
    if problem.yaw == "goal":
        return goal_mode_turn(problem)
    return float(wrap_angle(float(problem.goal.vector[3]) - float(problem.start.vector[3])))


# ----------------------------------------------------------------------------- options
@dataclass(frozen=True)
class SamplingOptions:
    """Guided sampling (module docstring). guide: draw near the guide path (guide_fraction of the
    draws); goal_fraction: draws of the goal state; informed: informed sampling once a
    solution exists; resolution_m: the guide grid; speed_cap_fraction: cap of guided speeds as a
    fraction of v_max, raised to min(speed_cap_floor_mps, 0.9 v_max) for a slow robot
    (``guide_speed_cap``; 0: the fraction alone); speeds: "profile" or
    "clearance" (GUIDE_SPEEDS); centre: the guide is
    moved to the middle of narrow openings (guide.py); narrow_window_m: the position spread
    uses the smallest clearance within this arc length (0: the local clearance); speeds,
    centre and narrow_window_m exist to measure each part's effect (benchmarks/hard_scenes.py).
    frontier_fraction: share of the guided draws placed just ahead of the tree's frontier along
    the guide, frontier_horizon_s: the look-ahead in seconds of the profile speed;
    guide_connections: chained connection attempts along the guide from a new node (RRT
    family); narrow_speed [m/s]: the profile's cap in narrow parts (None: no cap). 0, 0 and
    None give the guided sampling without them (module docstring). fit_connections: a guide
    connection's waypoint is placed so that its steered edge fits the extension range
    (False: the waypoint one look-ahead ahead, the edge cut at the range);
    connect_speed_fraction: the waypoints' speed as a fraction of the profile speed;
    screen_goal_connections: goal connections from guide-connection nodes only where the
    guide's grid is free along the goal edge. guide_connections=8, fit_connections=False and
    screen_goal_connections=False give the guided sampling before those three
    (benchmarks/hard_scenes.py ``guided-v2``). screen_goal_segments: with
    screen_goal_connections, the goal edge from a guide-connection node is steered only if the
    straight segment from the node to the goal lies in free voxels (``goal_segment_free``);
    False: every such goal edge is steered and screened. prescreen_ahead: guide connections
    are steered and prescreened this many at a time (``TreePlanner._connect_along_guide``:
    the same edges and verdicts, fewer prescreen calls; 1: one at a time). guide_arcs: the
    guide is bent onto wider arcs where the free space has room (``guide.py``, ``_widen_arcs``;
    False: the centred voxel path as before)."""

    guide: bool = True
    guide_fraction: float = 0.7
    goal_fraction: float = 0.1
    informed: bool = True
    resolution_m: float = 0.04
    speed_cap_fraction: float = 0.5
    speed_cap_floor_mps: float = SPEED_CAP_FLOOR_MPS
    speeds: str = "profile"
    centre: bool = True
    narrow_window_m: float = 0.5
    frontier_fraction: float = 0.6
    frontier_horizon_s: float = 1.0
    guide_connections: int = 32
    narrow_speed: float | None = 0.5
    fit_connections: bool = True
    connect_speed_fraction: float = CONNECT_SPEED_FRACTION
    screen_goal_connections: bool = True
    screen_goal_segments: bool = True
    prescreen_ahead: int = 4
    guide_arcs: bool = True

    def __post_init__(self) -> None:
        for name in ("guide_fraction", "goal_fraction", "speed_cap_fraction",
                     "frontier_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"SamplingOptions.{name} must be in [0, 1], got {value}")
        if self.guide_fraction + self.goal_fraction > 1.0:
            raise ValueError("SamplingOptions: guide_fraction + goal_fraction must be <= 1")
        if self.narrow_speed is not None and not self.narrow_speed > 0:
            raise ValueError(
                f"SamplingOptions.narrow_speed must be > 0 m/s or None, got {self.narrow_speed}"
            )
        if not (self.speed_cap_floor_mps >= 0 and math.isfinite(self.speed_cap_floor_mps)):
            raise ValueError("SamplingOptions.speed_cap_floor_mps must be a finite number >= 0 "
                             f"m/s, got {self.speed_cap_floor_mps}")
        if self.prescreen_ahead < 1:
            raise ValueError(
                f"SamplingOptions.prescreen_ahead must be >= 1, got {self.prescreen_ahead}"
            )
        if self.guide_connections < 0:
            raise ValueError(
                f"SamplingOptions.guide_connections must be >= 0, got {self.guide_connections}"
            )
        if not self.frontier_horizon_s > 0:
            raise ValueError(
                f"SamplingOptions.frontier_horizon_s must be > 0, got {self.frontier_horizon_s}"
            )
        if not self.resolution_m > 0:
            raise ValueError(f"SamplingOptions.resolution_m must be > 0, got {self.resolution_m}")
        if self.speeds not in GUIDE_SPEEDS:
            raise ValueError(
                f"SamplingOptions.speeds must be one of {', '.join(GUIDE_SPEEDS)}, "
                f"got {self.speeds!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


def sampling_options(name: str) -> SamplingOptions | None:
    """``guided`` -> SamplingOptions(), ``uniform`` -> None (the paper's StateSampler)."""
    if name == "guided":
        return SamplingOptions()
    if name == "uniform":
        return None
    raise ValueError(f"unknown sampling {name!r}; choose one of {', '.join(SAMPLING_MODES)}")


def resolve_planning_modes(
    scene: Any, yaw: str | None, sampling: str | SamplingOptions | None
) -> tuple[str, SamplingOptions | None]:
    """(yaw mode, SamplingOptions or None) from explicit values, else the scene's ``[planning]``
    table (``scene.yaw_mode``, ``scene.sampling_mode``), else the defaults."""
    if yaw is None:
        yaw = scene.yaw_mode or DEFAULT_YAW_MODE
    check_yaw_mode(yaw)
    if sampling is None:
        sampling = scene.sampling_mode or DEFAULT_SAMPLING
    if isinstance(sampling, str):
        sampling = sampling_options(sampling)
    elif not isinstance(sampling, SamplingOptions):
        raise TypeError(
            f"sampling must be a name or SamplingOptions, got {type(sampling).__name__}"
        )
    return yaw, sampling


def guide_yaws(
    mode: str, start_yaw: float, goal_yaw: float, turn: float | None = None
) -> tuple[float, ...]:
    """The robot yaws the guide grid is built for: the start yaw, and for ``goal`` every
    22.5 deg of the turn to the goal yaw (free only if free at all of them); ``turn`` [rad]:
    the turn flown (default: the shortest, wrapped; ``goal_mode_turn``)."""
    if turn is None:
        turn = float(wrap_angle(goal_yaw - start_yaw))
    if mode != "goal" or abs(turn) < math.radians(1.0):
        return (float(start_yaw),)
    count = int(math.ceil(abs(turn) / (math.pi / 8))) + 1
    return tuple(float(y) for y in start_yaw + np.linspace(0.0, turn, count))


def problem_guide(problem: Any) -> Any:
    """The guide path of a PlanningProblem (computed once per start, goal and yaws, kept in
    ``problem.cache``); None when there is none or the problem has no scene. In ``goal`` mode
    with a turn the grid needs the robot box free at every yaw of the turn; where that grid
    connects nothing (a door that only the start and goal yaws pass), the guide is searched at
    the start yaw alone, then at the goal yaw alone, and the turn is placed along the first of
    them where it fits, else at a yaw inside the turn with the turn in two parts
    (``turn_schedule``). In ``free`` mode, ``_free_mode_guide`` (the start yaw's guide, or one
    at another yaw where it has more room or the start yaw has none); in ``velocity`` mode the
    start yaw's guide, else ``_free_yaw_guide``'s (its positions only: the yaw follows the
    travel direction, so the room at a held yaw does not choose between them)."""
    if problem.scene is None or problem.sampling is None or not problem.sampling.guide:
        return None
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    if problem.yaw == "free":
        placed = _free_mode_guide(problem)
        return None if placed is None else placed[0]
    turn = goal_mode_turn(problem) if problem.yaw == "goal" else None
    yaws = guide_yaws(problem.yaw, start[3], goal[3], turn)
    found = _cached_guide(problem, start, goal, yaws)
    if found is None and len(yaws) > 1:
        placed = _turn_guide(problem)
        found = None if placed is None else placed[0]
    if found is None and problem.yaw == "velocity":
        placed = _free_yaw_guide(problem)
        found = None if placed is None else placed[0]
    return found


#: ``ModeSampler.infeasibility`` where ``proven_closed`` holds.
CLOSED_REASON = (
    "no path exists for the robot box between the start and the goal at any attitude (proven "
    "on a voxel grid for a ball inside the box): the start or the goal is enclosed")


def proven_closed(problem: Any) -> bool:
    """Whether ``planners.guide.passes_nowhere`` proves that no path takes the robot box from
    the problem's start to its goal (cached in ``problem.cache``); False without a scene or
    guided sampling (the check is made only where a guide is sought). The ball: where the
    start and the goal have no acceleration (upright, so the box's centre is body origin +
    Rz(yaw) c, whatever their velocity),
    the one of radius min(half extents) about the box's centre, which the box contains at every
    attitude and whose centre moves continuously with it; otherwise, the one of radius
    min(half extents) - |c| about the body origin."""
    if problem.scene is None or problem.sampling is None or not problem.sampling.guide:
        return False
    start, goal = np.asarray(problem.start.vector, float), np.asarray(problem.goal.vector, float)
    key = ("closed", tuple(np.round(start, 9)), tuple(np.round(goal, 9)))
    if key not in problem.cache:
        from sensiplan.planners.guide import passes_nowhere
        from sensiplan.scenes.geometry import rotation_z

        robot = problem.scene.robot
        half, offset = np.asarray(robot.half_extents, float), np.asarray(robot.center, float)
        level = all(not np.any(s[8:11]) for s in (start, goal))  # no acceleration: upright
        if level:
            centres = [s[:3] + rotation_z(float(s[3])) @ offset for s in (start, goal)]
            radius = float(np.min(half))
        else:
            centres = [start[:3], goal[:3]]
            radius = float(np.min(half)) - float(np.linalg.norm(offset))
        problem.cache[key] = radius > 0.0 and passes_nowhere(problem.scene, *centres, radius)
    return problem.cache[key]


#: Obstacle axes within this of horizontal give ``aligned_yaws`` an alignment [rad of tilt].
ALIGNED_AXIS_TILT = math.radians(5.0)
#: ... and a mesh direction (to a degree) the share of its upright triangles' area it needs;
#: a mesh with more such directions than this (modulo 90 deg) gives none: it is round.
ALIGNED_MESH_SHARE = 0.1
ALIGNED_MESH_DIRECTIONS = 2


def aligned_yaws(scene: Any) -> tuple[float, ...]:
    """World yaws in (0, 90) deg [rad] that the scene's rotated boxes and meshes are drawn along:
    the azimuth, modulo a quarter turn, of every box axis within ALIGNED_AXIS_TILT of horizontal,
    and of a mesh's walls (its triangles' normals within ALIGNED_AXIS_TILT of horizontal, each
    direction that holds at least ALIGNED_MESH_SHARE of their area, none for a mesh with more than
    ALIGNED_MESH_DIRECTIONS such directions), most shared first (one per degree; axis-aligned ones
    give none: multiples of 90 deg are tried anyway). An opening in a rotated wall is square to it,
    so these are the yaws at which a robot box passes it with the most room."""
    counts: dict[int, list[float]] = {}

    def add(direction: np.ndarray) -> None:
        yaw = math.atan2(direction[1], direction[0]) % (math.pi / 2)
        if min(yaw, math.pi / 2 - yaw) >= math.radians(1.0):
            counts.setdefault(int(round(math.degrees(yaw))) % 90, []).append(yaw)

    for obstacle in scene.obstacles:
        if obstacle.kind == "box":
            for axis in np.asarray(obstacle.rotation, float).T:
                if abs(axis[2]) <= math.sin(ALIGNED_AXIS_TILT):
                    add(axis)
        elif obstacle.kind == "mesh":
            triangles = np.asarray(obstacle.triangles, float)
            normal = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
            area = np.linalg.norm(normal, axis=1)
            upright = (area > 0) & (np.abs(normal[:, 2]) <= math.sin(ALIGNED_AXIS_TILT) * area)
            if not np.any(upright):
                continue
            yaw = np.arctan2(normal[upright, 1], normal[upright, 0]) % (math.pi / 2)
            degree = np.round(np.degrees(yaw)).astype(int) % 90
            weight = np.bincount(degree, weights=area[upright], minlength=90)
            significant = np.flatnonzero(weight >= ALIGNED_MESH_SHARE * weight.sum())
            # a round mesh (a pillar of 16 faces: 4 directions modulo 90 deg) has no walls to be
            # square to; directions within 2 deg of each other are one (a wall's faces at 25.4
            # and 25.6 deg fall in two bins)
            gaps = np.diff(np.concatenate([significant, significant[:1] + 90]))
            if np.sum(gaps > 2) > ALIGNED_MESH_DIRECTIONS:
                continue
            for d in significant:
                mean = float(np.mean(yaw[degree == d]))
                add(np.array([math.cos(mean), math.sin(mean)]))
    ranked = sorted(counts.values(), key=lambda yaws: (-len(yaws), float(np.mean(yaws))))
    return tuple(float(np.mean(yaws)) for yaws in ranked)


#: ``free`` mode without a guide at the start yaw: the guide is searched at the goal yaw, then
#: at the start yaw plus k of these steps (k = +-1, +-2, ... up to half a turn) [rad].
FREE_GUIDE_YAW_STEP = math.pi / 8


def free_yaw_schedule(problem: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """``free`` mode where ``_free_mode_guide`` plans the yaw (a guide at another yaw than the
    start's: a slot that only another yaw passes, a rotated wall with more room at its yaw; a
    yaw per passage; or, where the start yaw's guide is tight, the yaw its room was measured
    at): (progress (M,), yaw offset from the start yaw (M,) [rad]) for np.interp, the yaw the
    guided draws and guide connections take along it; None otherwise (the draws take the
    paper's uniform yaw)."""
    if problem.yaw != "free" or problem.scene is None or problem.sampling is None:
        return None
    placed = _free_mode_guide(problem)
    return None if placed is None else placed[1]


def guide_room_m(problem: Any) -> float | None:
    """The robot box's room [m] (``_guide_room_m``) along the problem's guide at the yaws its
    mode gives the guide: free mode's yaw plan, goal mode's turn (placed, or with the
    progress), the start yaw in fixed mode; None without a guide or in velocity mode (its yaw
    follows the travel direction)."""
    guide = problem_guide(problem)
    if guide is None or problem.yaw == "velocity":
        return None
    start_yaw = float(problem.start.vector[3])
    if problem.yaw == "free":
        schedule = _free_mode_guide(problem)[1]
    elif problem.yaw == "goal":
        turn = goal_mode_turn(problem)
        placed = turn_schedule(problem)
        at, fraction = placed if placed is not None else (np.array([0.0, 1.0]),
                                                          np.array([0.0, 1.0]))
        schedule = (at, turn * np.asarray(fraction))
    else:
        schedule = None
    return _scheduled_room_m(problem.scene, guide, start_yaw, schedule)


def free_mode_yaw_plan(problem: Any) -> tuple[float, bool] | None:
    """For a ``free`` problem with a guide: (the yaw [rad] its yaw plan holds at the guide's
    narrowest point, whether the plan's yaw differs between the guide's narrow points
    (clearance below NARROW_OPEN_M; to 0.5 deg): a yaw per passage, or a turn inside a narrow
    stretch, as between a pillar and the window beyond it); None without a guide."""
    placed = _free_mode_guide(problem)
    if placed is None:
        return None
    guide, schedule = placed
    yaws = _scheduled_yaws(guide, float(problem.start.vector[3]), schedule)
    clearance = np.asarray(guide.clearance_m)
    narrow = clearance < NARROW_OPEN_M
    held = {round(float(np.degrees(wrap_angle(y))) * 2.0) / 2.0 for y in yaws[narrow]}
    return float(yaws[int(np.argmin(clearance))]), len(held) > 1


#: ``free`` mode: a guide at an aligned yaw (``aligned_yaws``) replaces the one at the start
#: yaw when its narrowest point has at least this much more room [m]
#: (``tests/scenes/slightly_rotated_wall.toml``: 3.7 cm per side at the start yaw, 6.5 cm at
#: the wall's 12 deg).
ALIGNED_PREFERENCE_M = 0.01
#: ... unless the start yaw's guide has this much room [m] anyway (a tube of the default
#: uncertainty box is 4-6 cm wide at hover), and at most this many alignments are tried, the
#: most shared first (a guide search each: a clutter of boxes at random yaws must not search
#: at every one of them).
ALIGNED_ENOUGH_ROOM_M = 0.1
ALIGNED_MAX_TRIED = 4


def _aligned_offsets(scene: Any, start_yaw: float) -> list[float]:
    """The ``aligned_yaws`` as offsets [rad] from start_yaw, each at its quarter-turn
    equivalent nearest to it (in [-45, 45) deg), in aligned_yaws' order."""
    return [(yaw - start_yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
            for yaw in aligned_yaws(scene)]  # fmt: skip


def _free_mode_guide(problem: Any) -> tuple[Any, tuple[np.ndarray, np.ndarray] | None] | None:
    """(guide, yaw schedule or None) of ``free`` mode: the guide at the start yaw (no
    schedule), unless it has less than ALIGNED_ENOUGH_ROOM_M of room and one at an aligned
    yaw (the nearest to the start yaw of each of the first ALIGNED_MAX_TRIED
    ``aligned_yaws``, and a quarter turn either side of it for a robot box that is not square)
    with its two turns placed has ALIGNED_PREFERENCE_M more room at its narrowest point (the
    one with the most); without a guide at the start yaw, ``_free_yaw_guide``. Where the guide
    so chosen (or none) has less than PASSAGE_TRIGGER_ROOM_M, a yaw-per-passage plan
    (``_passage_rival``: walls in series that need different yaws) replaces it when it has
    ALIGNED_PREFERENCE_M more room, or as much where the guide had no schedule (also in a scene
    without rotated boxes: a gap between a pillar and a window's corner is square to neither
    axis; ``tests/scenes/pillar_window.toml`` has 3.8 cm along the guide at yaw 0, 4.8 cm with
    the yaw plan's -22.5 deg there). Where that still leaves less than PASSAGE_TRIGGER_ROOM_M,
    guides held at other yaws (``_held_yaw_rival``) compete as the aligned ones do
    (pillar_window: 7.4 cm held at 22.5 deg; pillar_door, where no yaw per passage gave more:
    4.6 -> 6.6 cm; without a guide at the start yaw too). None if no guide exists. Cached in
    ``problem.cache``."""
    key = _guide_cache_key(problem, "free-mode")
    if key in problem.cache:
        return problem.cache[key]
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    start_yaw = float(start[3])
    scene = problem.scene
    at_start = _cached_guide(problem, start, goal, (start_yaw,))
    if at_start is None:
        chosen = _free_yaw_guide(problem)
        room = -math.inf if chosen is None else _scheduled_room_m(
            scene, chosen[0], start_yaw, chosen[1])  # fmt: skip
        if room < PASSAGE_TRIGGER_ROOM_M:
            chosen = _passage_rival(problem, chosen, room)
        if chosen is not None and chosen[1] is not None:
            room = _scheduled_room_m(scene, chosen[0], start_yaw, chosen[1])
            if room < PASSAGE_TRIGGER_ROOM_M:
                # the first yaw whose guide exists (quarter and eighth turns first) may not be
                # the roomiest: a door with a pillar before its jamb, closed at yaw 0, took 45
                # deg (1.6 cm) where -22.5 deg has 2.6 cm and -25 deg 3.4
                held = chosen[1][1][np.argmax(np.abs(chosen[1][1]))]
                chosen = _held_yaw_rival(problem, chosen, room, [0.0, float(held)])
    else:
        chosen = (at_start, None)
        offsets = _aligned_offsets(scene, start_yaw)[:ALIGNED_MAX_TRIED]
        half = np.asarray(scene.robot.half_extents, float)
        square = abs(half[0] - half[1]) < 1e-6 and np.allclose(scene.robot.center[:2], 0.0)
        if not square:
            offsets += [o + sign * math.pi / 2 for o in offsets for sign in (1.0, -1.0)]
        room = _guide_room_m(scene, at_start.points, np.full(len(at_start.points), start_yaw))
        if offsets and room < ALIGNED_ENOUGH_ROOM_M:
            best = room + ALIGNED_PREFERENCE_M
            for offset in offsets:
                other = _two_turn_guide(problem, f"aligned-yaw {offset:.9f}", [offset])
                if other is None:
                    continue
                other_room = _scheduled_room_m(scene, other[0], start_yaw, other[1])
                if other_room >= best:
                    chosen, best, room = other, other_room, other_room
        if room < PASSAGE_TRIGGER_ROOM_M:
            chosen = _passage_rival(problem, chosen, room)
            room = _scheduled_room_m(scene, chosen[0], start_yaw, chosen[1])
        if room < PASSAGE_TRIGGER_ROOM_M:
            # still tight: a gap square to no axis (a pillar behind a door's jamb: 4.6 cm at
            # yaw 0, no better yaw per passage along that guide; 6.6 cm on the guide at 22.5)
            chosen = _held_yaw_rival(problem, chosen, room, [0.0, *offsets])
    problem.cache[key] = chosen
    return chosen


def _held_yaw_rival(problem: Any, chosen: Any, room: float, tried: list[float]) -> Any:
    """``chosen`` (guide, schedule or None) of ``_free_mode_guide`` with ``room`` [m], or the
    guide held at another yaw (``_probed_offsets``, not the offsets ``tried`` [rad] from the
    start yaw; ``_two_turn_guide``) with the most room where it has ALIGNED_PREFERENCE_M
    more."""
    start_yaw = float(problem.start.vector[3])
    guide, schedule = chosen
    yaws = (np.full(len(guide.points), start_yaw) if schedule is None
            else _scheduled_yaws(guide, start_yaw, schedule))  # fmt: skip
    best = room + ALIGNED_PREFERENCE_M
    found = []  # (room [m], offset [rad], guide and schedule) of each held yaw searched
    for offset in _probed_offsets(problem.scene, guide, yaws, room, start_yaw, tried):
        other = _two_turn_guide(problem, f"aligned-yaw {offset:.9f}", [offset])
        if other is not None:
            found.append((_scheduled_room_m(problem.scene, other[0], start_yaw, other[1]),
                          offset, other))  # fmt: skip
    if not found:
        return chosen
    top_room, offset, other = max(found, key=lambda entry: entry[0])
    if top_room >= best:
        chosen, best = other, top_room
    # the gap's own yaw lies between the steps (a door's jamb and a pillar: about -26 deg,
    # where -22.5 deg leaves 2.6 cm and -25 deg 3.4): the held yaw is turned in
    # HELD_YAW_REFINE_STEPS_RAD along the guide found and searched again at the turn with the
    # most room there
    held = np.abs(other[1][1] - offset) < 1e-12
    shifted = []
    for step in HELD_YAW_REFINE_STEPS_RAD:
        schedule = (other[1][0], np.where(held, other[1][1] + step, other[1][1]))
        shifted.append((_scheduled_room_m(problem.scene, other[0], start_yaw, schedule), step))
    shifted_room, step = max(shifted)
    if shifted_room >= top_room + GUIDE_ROOM_RESOLUTION_M * 2:
        refined = _two_turn_guide(problem, f"aligned-yaw {offset + step:.9f}", [offset + step])
        if refined is not None:
            refined_room = _scheduled_room_m(problem.scene, refined[0], start_yaw, refined[1])
            if refined_room >= max(best, top_room + GUIDE_ROOM_RESOLUTION_M * 2):
                chosen = refined
    return chosen


#: ``_held_yaw_rival``: the turns [rad] of the best held yaw it measures along that yaw's guide.
HELD_YAW_REFINE_STEPS_RAD = tuple(math.radians(d) for d in np.arange(-10.0, 10.01, 1.25) if d)


#: ``_probed_offsets``: the radius [m] of the horizontal disc about a narrow guide point it
#: probes, the probe's step [m], the narrow points it probes at most, and the guide searches
#: it asks for at most (a second or two each on the reviews' scenes).
NARROW_PROBE_RADIUS_M = 0.05
NARROW_PROBE_STEP_M = 0.01
NARROW_PROBE_POINTS = 5
NARROW_PROBE_SEARCHES = 3


def _probed_offsets(
    scene: Any, guide: Any, yaws: np.ndarray, room: float, start_yaw: float, tried: list[float]
) -> list[float]:
    """Yaw offsets [rad] from start_yaw for guide searches of their own where ``guide``, at
    ``yaws`` (K,) [rad], has only ``room`` [m] and neither an aligned yaw nor a yaw per
    passage gave more: the FREE_GUIDE_YAW_STEP steps within one ``robot_yaw_period`` (not
    within 1 deg of ``tried`` modulo that period), at most NARROW_PROBE_SEARCHES of them (all
    three for a square box), those first at which the robot box has the most room
    (``_local_room_m``) somewhere within NARROW_PROBE_RADIUS_M of each of the guide's
    narrowest points (up to NARROW_PROBE_POINTS).
    The probe only orders them: a point's room is not a passage's (at ``pillar_window``'s
    narrowest point 22.5 deg has 2.0 cm within 5 cm, -22.5 deg 7.7, and the guide at 22.5 deg
    7.4 cm all along)."""
    from sensiplan.planners.guide import robot_blocked

    period = robot_yaw_period(scene.robot)
    steps = int(round(period / FREE_GUIDE_YAW_STEP))
    candidates = [k * FREE_GUIDE_YAW_STEP for k in range(-((steps - 1) // 2), steps // 2 + 1)]
    candidates = [c for c in candidates if all(
        abs((c - t + period / 2) % period - period / 2) > math.radians(1.0) for t in tried)]
    points, yaws = np.asarray(guide.points, float), np.asarray(yaws, float)
    keys = np.round(np.degrees(yaws) * 2.0) / 2.0
    margin = room + 2 * GUIDE_ROOM_RESOLUTION_M
    tight = np.zeros(len(points), dtype=bool)
    for key in np.unique(keys):
        at = keys == key
        tight[at] = robot_blocked(scene, points[at], math.radians(float(key)), margin)
    narrow = points[tight]
    if not candidates or not len(narrow):
        return []
    narrow_yaw = float(yaws[np.flatnonzero(tight)[0]])
    # where only boxes square to the yaw held there (and the workspace's walls) bound the
    # narrowest points, that yaw is the one that fits (slots and windows in axis-aligned walls:
    # the hard scenes spent 1-3 s more on searches that found nothing)
    unsquare = _unsquare_scene(scene, narrow_yaw)
    if unsquare is None or not np.any(robot_blocked(unsquare, narrow, narrow_yaw,
                                                    room + NARROW_PROBE_RADIUS_M)):
        return []
    narrow = narrow[np.unique(np.linspace(0, len(narrow) - 1, NARROW_PROBE_POINTS).astype(int))]
    rooms = [min(_local_room_m(scene, point, start_yaw + c) for point in narrow)
             for c in candidates]  # fmt: skip
    order = np.argsort(-np.asarray(rooms), kind="stable")
    return [float(candidates[j]) for j in order[:NARROW_PROBE_SEARCHES]]


def _unsquare_scene(scene: Any, yaw: float) -> Any:
    """The scene with only its obstacles that are not boxes square to ``yaw`` [rad] (an upright
    axis and the others within 1 deg of yaw modulo a quarter turn), its workspace unbounded
    where yaw is square to the world axes; None when it has no such obstacle."""
    import dataclasses

    def square(obstacle: Any) -> bool:
        if obstacle.kind != "box":
            return False
        axes = np.asarray(obstacle.rotation, float).T
        upright = [axis for axis in axes if abs(axis[2]) >= 1.0 - 1e-9]
        level = [axis for axis in axes if abs(axis[2]) <= 1e-9]
        if len(upright) != 1 or len(level) != 2:
            return False
        off = (math.atan2(level[0][1], level[0][0]) - yaw) % (math.pi / 2)
        return min(off, math.pi / 2 - off) <= math.radians(1.0)

    kept = tuple(o for o in scene.obstacles if not square(o))
    if not kept:
        return None
    off = yaw % (math.pi / 2)
    if min(off, math.pi / 2 - off) > math.radians(1.0):
        return dataclasses.replace(scene, obstacles=kept, obstacle_labels=())
    return dataclasses.replace(scene, obstacles=kept, obstacle_labels=(),
                               workspace_min=np.full(3, -1e9), workspace_max=np.full(3, 1e9))


def _local_room_m(scene: Any, point: np.ndarray, yaw: float) -> float:
    """The most room [m] (``_guide_room_m``'s margin, to 2 GUIDE_ROOM_RESOLUTION_M) the robot
    box at ``yaw`` [rad] has at some body-origin position within NARROW_PROBE_RADIUS_M of
    ``point`` (3,) in the horizontal plane, on a grid of NARROW_PROBE_STEP_M."""
    from sensiplan.planners.guide import robot_blocked

    ticks = np.arange(-NARROW_PROBE_RADIUS_M, NARROW_PROBE_RADIUS_M + 1e-9, NARROW_PROBE_STEP_M)
    dx, dy = (a.ravel() for a in np.meshgrid(ticks, ticks))
    inside = dx**2 + dy**2 <= NARROW_PROBE_RADIUS_M**2 + 1e-12
    positions = np.asarray(point, float) + np.stack(
        [dx[inside], dy[inside], np.zeros(int(inside.sum()))], axis=1)
    free = positions[~robot_blocked(scene, positions, yaw, 0.0)]
    if not len(free):
        return 0.0
    low, high = 0.0, GUIDE_ROOM_MAX_M
    while high - low > 2 * GUIDE_ROOM_RESOLUTION_M:
        middle = 0.5 * (low + high)
        ok = ~robot_blocked(scene, free, yaw, middle)
        if np.any(ok):
            low, free = middle, free[ok]
        else:
            high = middle
    return low


#: ``free`` mode: a yaw per passage is planned where the one-yaw guide has less room than this
#: [m] (measured as the robust check grows the box, along the world axes: a rotated wall's
#: opening with 10 cm per side at its yaw reads 7.3 cm at 30 deg).
PASSAGE_TRIGGER_ROOM_M = 0.06


def _passage_rival(problem: Any, chosen: Any, room: float) -> Any:
    """``chosen`` (guide, schedule or None; or None) of ``_free_mode_guide`` with ``room`` [m],
    or the yaw-per-passage plan with the most room where it has ALIGNED_PREFERENCE_M more: the
    plan along the inscribed square's guide (``_passage_yaw_guide``) and the one along
    ``chosen``'s own guide (whose positions keep the box's room around other obstacles, a
    pillar beside the path, where the square's path may pass closer). Where ``chosen`` has no
    schedule (its draws take the paper's uniform yaw), the plan along its own guide needs no
    more room than it: it holds the yaw its room was measured at where the guide is narrow (a
    rectangular box through a 0.5 m slot only yaw 0 and 180 deg pass, goal yaw 180 deg: the
    uniform yaws around the half turn's middle put nearly every draw in the slot across it,
    and every seed timed out)."""
    start_yaw, goal_yaw = float(problem.start.vector[3]), float(problem.goal.vector[3])
    needed = room + ALIGNED_PREFERENCE_M  # what the next rival must reach
    own = None if chosen is None else _place_passage_yaws(
        problem.scene, chosen[0], start_yaw, goal_yaw)  # fmt: skip
    square = _passage_yaw_guide(problem)
    square_room = -math.inf if square is None else _scheduled_room_m(
        problem.scene, square[0], start_yaw, square[1])  # fmt: skip
    if square_room >= needed:
        chosen, needed = square, square_room
    elif chosen is not None and chosen[1] is None:
        needed = room
    if own is not None and _scheduled_room_m(problem.scene, own[0], start_yaw, own[1]) >= needed:
        chosen = own
    return chosen


#: ``_guide_room_m``: the largest margin it looks for [m] and its resolution [m].
GUIDE_ROOM_MAX_M = 0.2
GUIDE_ROOM_RESOLUTION_M = 0.001


def _guide_room_m(scene: Any, points: np.ndarray, yaws: np.ndarray) -> float:
    """The largest margin [m] (to GUIDE_ROOM_RESOLUTION_M, at most GUIDE_ROOM_MAX_M) by which
    the robot box, at body-origin ``points`` (K, 3) with yaws (K,) [rad] (rounded to 0.5 deg),
    can grow (``robot_blocked``'s margin) and stay free at all of them: the room at the guide's
    narrowest point, which the voxel grid's clearance (steps of its resolution) cannot tell."""
    from sensiplan.planners.guide import robot_blocked

    keys = np.round(np.degrees(np.asarray(yaws, float)) * 2.0) / 2.0
    groups = [(math.radians(float(k)), points[keys == k]) for k in np.unique(keys)]

    def blocked(margin: float) -> list:
        """The groups' points blocked at ``margin`` (empty groups dropped)."""
        out = [(yaw, group[robot_blocked(scene, group, yaw, margin)]) for yaw, group in groups]
        return [(yaw, group) for yaw, group in out if len(group)]

    if blocked(0.0):
        return 0.0
    low, high = 0.0, GUIDE_ROOM_MAX_M
    while high - low > GUIDE_ROOM_RESOLUTION_M:
        middle = 0.5 * (low + high)
        hit = blocked(middle)
        if hit:  # the narrowest point is among those blocked here: only they are searched on
            high, groups = middle, hit
        else:
            low = middle
    return low


def _free_yaw_guide(problem: Any) -> tuple[Any, tuple[np.ndarray, np.ndarray]] | None:
    """(guide at a yaw psi, yaw schedule) for ``free`` and ``velocity`` mode without a guide at
    the start yaw: the first psi of the goal yaw, the ``aligned_yaws`` (the nearest to the start
    yaw, then a quarter turn either side), then the start yaw +- k FREE_GUIDE_YAW_STEP (half
    and quarter turns first), where a guide exists and two turns fit along it
    (``_two_turn_guide``; cached)."""
    start_yaw, goal_yaw = float(problem.start.vector[3]), float(problem.goal.vector[3])
    offsets = [float(wrap_angle(goal_yaw - start_yaw))]
    # the yaws the scene's rotated boxes are drawn along (the nearest to the start yaw first,
    # then a quarter turn either side of it, for a robot box that is not square) ...
    nearest = _aligned_offsets(problem.scene, start_yaw)
    offsets += nearest + [o + sign * math.pi / 2 for o in nearest for sign in (1.0, -1.0)]
    # ... then quarter turns (openings are mostly drawn along the axes), then finer steps
    steps = int(round(math.pi / FREE_GUIDE_YAW_STEP))
    order = sorted(range(1, steps + 1), key=lambda k: (-math.gcd(k, steps), k))
    for k in order:
        offsets += [k * FREE_GUIDE_YAW_STEP] + ([-k * FREE_GUIDE_YAW_STEP] if k < steps else [])
    return _two_turn_guide(problem, "free-yaw", offsets)


#: ``_passage_yaw_guide``: the margins [m] at which the robot box's room is measured at every
#: guide point and candidate yaw (its room: the largest of them at which it is free); a room
#: above the last counts as the last (the yaw plan turns as little as it can where every yaw
#: has that much).
PASSAGE_ROOM_MARGINS_M = (0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.035, 0.04, 0.045, 0.05,
                          0.055, 0.06, 0.065, 0.07, 0.075, 0.08, 0.09, 0.1)  # fmt: skip
#: ... and the cost, in radians of yaw travel, of a guide point with no room (falling with the
#: square of the room's shortfall from the last margin, to 0 there): of plans with the same
#: narrowest room the plan takes the roomier yaw through each passage (a rotated wall's 10 cm
#: per side at its own yaw against 3 cm at the start yaw outweighs a 40 deg turn there and back).
PASSAGE_TIGHT_COST_RAD = 2.0
#: ... and a turn is spread over points where every yaw of it leaves the box this much room
#: [m], or as much as the plan's own yaw there (a turn spread into a passage would narrow it).
PASSAGE_TURN_ROOM_M = 0.06


def _scheduled_room_m(scene: Any, guide: Any, start_yaw: float,
                      schedule: tuple[np.ndarray, np.ndarray] | None) -> float:
    """``_guide_room_m`` along ``guide`` at the yaws of ``schedule`` (progress, offset from
    start_yaw [rad]; None: start_yaw throughout)."""
    return _guide_room_m(scene, guide.points, _scheduled_yaws(guide, start_yaw, schedule))


def _scheduled_yaws(guide: Any, start_yaw: float,
                    schedule: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """The yaw (K,) [rad] of ``schedule`` (or start_yaw throughout) at the guide's points."""
    yaws = np.full(len(guide.points), float(start_yaw))
    if schedule is not None:
        yaws = yaws + np.interp(guide.arc_length_m / max(float(guide.length_m), 1e-9), *schedule)
    return yaws


def _passage_yaw_guide(problem: Any) -> tuple[Any, tuple[np.ndarray, np.ndarray]] | None:
    """``free`` mode where no one yaw passes every narrow part with room (two rotated walls in
    series, each square to its own yaw): (guide, yaw schedule) with a yaw per passage.

    The guide is the inscribed square's (``_inscribed_square_scene``: inside the robot box at
    every yaw), its clearance replaced by the robot box's room at the scheduled yaw where that
    is below the last PASSAGE_ROOM_MARGINS_M. The yaw plan holds at every guide point one of
    the candidate offsets from the start yaw (0, the goal yaw's, the ``aligned_yaws`` and a
    quarter turn either side, every 22.5 deg in [-180, 180] deg) and turns between two of them
    only between points where the box is free at every candidate between them with
    TURN_MARGIN_M (where no plan has such places: free at all); it ends on the goal yaw. Of
    those plans the one whose narrowest room (in PASSAGE_ROOM_MARGINS_M steps, turns
    included) is largest, and of those the one of least yaw travel plus
    PASSAGE_TIGHT_COST_RAD per point by its want of room, squared (``passage_yaw_path``). Each
    turn is spread over the points around it where it may happen, at most halfway to the
    turns before and after it. None when the square has no guide or no plan keeps the box free
    at every point. Cached."""
    key = _guide_cache_key(problem, "passage-yaw")
    if key in problem.cache:
        return problem.cache[key]
    from sensiplan.planners.guide import guide_path

    placed = None
    square = _inscribed_square_scene(problem.scene)
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    if square is not None:
        guide = guide_path(square, start[:3], goal[:3], (0.0,), problem.sampling.resolution_m,
                           centre=problem.sampling.centre,
                           widen_arcs=problem.sampling.guide_arcs)  # fmt: skip
        if guide is not None:
            placed = _place_passage_yaws(problem.scene, guide, float(start[3]), float(goal[3]))
    problem.cache[key] = placed
    return placed


def _passage_candidates(scene: Any, start_yaw: float, goal_yaw: float) -> np.ndarray:
    """The candidate yaw offsets [rad] of ``_passage_yaw_guide``, ascending, in [-pi, pi]."""
    turn = float(wrap_angle(goal_yaw - start_yaw))
    nearest = _aligned_offsets(scene, start_yaw)
    aligned = nearest + [o + sign * math.pi / 2 for o in nearest for sign in (1.0, -1.0)]
    steps = int(round(math.pi / FREE_GUIDE_YAW_STEP))
    grid = [k * FREE_GUIDE_YAW_STEP for k in range(-steps, steps + 1)]
    # with each its equivalents (``robot_yaw_period``): a turn between two candidates needs room
    # at those between them, and where an equivalent was missing (168.75 deg for -11.25) the plan
    # took the gap, turning a square box 0 -> 157.5 -> 180 deg instead of 0 -> -22.5 -> 0 deg
    period = robot_yaw_period(scene.robot)
    shifts = [k * period for k in range(-int(2 * math.pi / period), int(2 * math.pi / period) + 1)]
    offsets: list[float] = []
    for value in [0.0, turn] + [float(wrap_angle(o)) for o in aligned] + grid:
        for shifted in (value + shift for shift in shifts):
            if (abs(shifted) <= math.pi + 1e-9
                    and all(abs(shifted - o) > math.radians(0.5) for o in offsets)):
                offsets.append(shifted)
    return np.array(sorted(offsets))


def passage_yaw_path(
    level: np.ndarray, offsets: np.ndarray, first: int, last: int | Sequence[int],
    turn_level: int, top: int, direction: float = 0.0,
) -> tuple[np.ndarray, int, int] | None:
    """The dynamic programmes of ``_passage_yaw_guide`` over rooms already measured.

    level (J, K): at guide point k, the room of the robot box at candidate offset j, as the
    index of the largest free margin of an ascending list (-1: blocked; ``top`` and above:
    room enough); offsets (J,) ascending [rad]; first, last: the candidates
    of the start and goal yaw (last: one, or several that are the same yaw, as -180 and 180
    deg). A plan holds one candidate per point, starts at ``first`` and ends at one of
    ``last`` (the best); it may change from a to b between points k-1 and k only, and that step's
    room is the least level of the candidates from a to b at both points (it must be at least
    ``turn_level``; where no plan has that, at least 0); with ``direction`` +1 (-1) it never
    changes to a smaller (larger) offset (``goal`` mode's turn). Returns (plan (K,) candidates,
    its bottleneck level, the least room of a turn it allowed), the plan being one whose
    least room over held points and turn steps is largest, and of those one of least
    sum |offset change| + PASSAGE_TIGHT_COST_RAD ((top - level) / top)^2 over its points;
    None if no plan keeps every point free."""
    level = np.minimum(np.asarray(level, int), top)
    ends = np.atleast_1d(np.asarray(last, int))
    n_yaws, n_points = level.shape
    # span[a, b, k]: the least level at point k of the candidates a..b (a <= b), what a turn
    # between candidates a and b leaves there
    span = np.full((n_yaws, n_yaws, n_points), -1)
    for a in range(n_yaws):
        span[a, a:] = np.minimum.accumulate(level[a:], axis=0)
    span = np.maximum(span, np.swapaxes(span, 0, 1))
    value = np.where(level < 0, -np.inf, level.astype(float))
    # the room a turn leaves on the step from point k-1 to k (the bottleneck counts it too: a
    # turn next to a wall is as tight as a yaw held there)
    step_room = np.minimum(span[:, :, :-1], span[:, :, 1:]).astype(float)
    step_room[np.eye(n_yaws, dtype=bool)] = np.inf
    if direction:
        step_room[(offsets[None, :] - offsets[:, None]) * direction < 0] = -np.inf
    for needed in (turn_level, 0):
        room = np.where(step_room >= needed, step_room, -np.inf)
        best = np.full(n_yaws, -np.inf)
        best[first] = value[first, 0]
        for k in range(1, n_points):
            reach = np.max(np.minimum(best[:, None], room[:, :, k - 1]), axis=0)
            best = np.minimum(reach, value[:, k])
        if np.max(best[ends]) >= 0:
            break
    else:
        return None
    bottleneck = int(np.max(best[ends]))
    allowed = room >= bottleneck
    cost = np.where(value >= bottleneck,
                    PASSAGE_TIGHT_COST_RAD * ((top - level) / top) ** 2, np.inf)  # fmt: skip
    travel = np.abs(offsets[:, None] - offsets[None, :])
    total = np.full(n_yaws, np.inf)
    total[first] = cost[first, 0]
    back = np.zeros((n_points, n_yaws), dtype=int)
    for k in range(1, n_points):
        step = np.where(allowed[:, :, k - 1], total[:, None] + travel, np.inf)
        back[k] = np.argmin(step, axis=0)
        total = step[back[k], np.arange(n_yaws)] + cost[:, k]
    path = np.empty(n_points, dtype=int)
    path[-1] = ends[int(np.argmin(total[ends]))]
    for k in range(n_points - 1, 0, -1):
        path[k - 1] = back[k, path[k]]
    return path, bottleneck, max(needed, bottleneck)


def _place_passage_yaws(
    scene: Any, guide: Any, start_yaw: float, goal_yaw: float
) -> tuple[Any, tuple[np.ndarray, np.ndarray]] | None:
    """The yaw plan of ``_passage_yaw_guide`` along ``guide``: (guide with the box's
    clearance, (progress (M,), offset from start_yaw (M,) [rad])), or None. The guide's
    passages are then aligned for the box at the planned yaws (``align_guide_passages``: the
    inscribed square's path crosses a rotated wall skewed, which leaves the box less room at
    the wall's yaw than at one nearer the path's heading), and the yaws planned again along
    the aligned guide."""
    import dataclasses

    from sensiplan.planners.guide import align_guide_passages

    offsets = _passage_candidates(scene, start_yaw, goal_yaw)
    turn = float(wrap_angle(goal_yaw - start_yaw))
    margins = np.asarray(PASSAGE_ROOM_MARGINS_M)
    top = len(margins) - 1

    def plan(path_guide: Any) -> tuple | None:
        level, found = _plan_passage_yaws(scene, path_guide, start_yaw, offsets, turn)
        if found is None:
            return None
        return _passage_schedule(path_guide, level, offsets, found[0], found[2], turn)

    placed = plan(guide)
    if placed is None:
        return None
    progress = guide.arc_length_m / max(float(guide.length_m), 1e-9)
    yaws = start_yaw + np.interp(progress, placed[0], placed[1])
    aligned = align_guide_passages(scene, guide, yaws, placed[2] < top)
    again = None if aligned is None else plan(aligned)
    if again is not None:
        guide, placed = aligned, again
    at, offset, held = placed
    clearance = np.where(held < top, margins[np.maximum(held, 0)], guide.clearance_m)
    clearance = np.minimum(clearance, guide.clearance_m)
    return dataclasses.replace(guide, clearance_m=clearance), (at, offset)


def _plan_passage_yaws(
    scene: Any, guide: Any, start_yaw: float, offsets: np.ndarray, turn: float,
    direction: float = 0.0,
) -> tuple[np.ndarray, tuple[np.ndarray, int, int] | None]:
    """(rooms ``_passage_levels`` measured along ``guide``, ``passage_yaw_path``'s plan from
    the start yaw's candidate to the goal yaw's or None), turns with TURN_MARGIN_M of room."""
    margins = np.asarray(PASSAGE_ROOM_MARGINS_M)
    level = _passage_levels(scene, guide.points, start_yaw, offsets)
    last = [int(np.argmin(np.abs(offsets - turn)))]
    if not direction:
        # a half turn ends as well at +180 as at -180 deg: the plan takes the end that needs
        # less travel (a rectangular offset box's slot at 110-157 deg and a goal at 180 deg was
        # planned 0 -> 157.5 -> 67.5 -> -112.5 -> -180 deg, 495 deg of travel in the plan)
        # (the goal yaw itself may be no candidate: within 0.5 deg of one it is left out)
        away = np.abs(wrap_angle(offsets - turn))
        last = [int(j) for j in np.flatnonzero(away <= away.min() + 1e-9)]
    found = passage_yaw_path(
        level, offsets, int(np.argmin(np.abs(offsets))), last,
        int(np.searchsorted(margins, TURN_MARGIN_M - 1e-12)), len(margins) - 1, direction)
    return level, found


def _passage_levels(
    scene: Any, points: np.ndarray, start_yaw: float, offsets: np.ndarray
) -> np.ndarray:
    """(J, K): the room of the robot box at each of the points (K, 3) and yaw start_yaw +
    offsets (J,), as the index of the largest PASSAGE_ROOM_MARGINS_M at which ``robot_blocked``
    finds it free (-1: blocked)."""
    from sensiplan.planners.guide import robot_blocked

    level = np.full((len(offsets), len(points)), -1)
    # equivalent yaws (a half turn on, a quarter for a square box) put the box on the same
    # space: their rooms are measured once
    same = np.round(equivalent_yaws(scene.robot, start_yaw + np.asarray(offsets, float)), 9)
    for j, offset in enumerate(offsets):
        earlier = np.flatnonzero(same[:j] == same[j])
        if len(earlier):
            level[j] = level[earlier[0]]
            continue
        free = np.arange(len(points))
        for m, margin in enumerate(PASSAGE_ROOM_MARGINS_M):
            ok = ~robot_blocked(scene, points[free], start_yaw + offset, float(margin))
            level[j, free[ok]] = m
            free = free[ok]
            if not len(free):
                break
    return level


def _passage_schedule(
    guide: Any, level: np.ndarray, offsets: np.ndarray, path: np.ndarray, needed: int,
    turn: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(progress (M,), offset (M,) [rad], room level at each guide point (K,)) of a plan of
    ``passage_yaw_path`` along ``guide``. A turn may cover a point where the box has, at every
    candidate between its first and last yaw, the turn room ``needed`` and the room of the
    plan's own yaw there, up to PASSAGE_TURN_ROOM_M. Consecutive changes of candidate are
    one turn where it may cover every point between them (a 90 deg turn through 22.5 and 45 deg
    in one go); each turn is spread over the points around it that it may cover, at most
    halfway to the turns before and after it, the sixth of that stretch at either end held at
    the yaw before or after it."""
    arc, n_points = guide.arc_length_m, len(guide.points)
    span = lambda a, b, k: int(np.min(level[min(a, b):max(a, b) + 1, k]))  # noqa: E731
    held = level[path, np.arange(n_points)]
    # a turn may cover a point where the box has, at every yaw of the turn, the turn room and
    # the room of the plan's own yaw there up to PASSAGE_TURN_ROOM_M (a turn spread into a
    # passage would narrow it)
    comfortable = int(np.searchsorted(PASSAGE_ROOM_MARGINS_M, PASSAGE_TURN_ROOM_M - 1e-12))
    floor = np.maximum(needed, np.minimum(held, comfortable))
    fits = lambda a, b, k: span(a, b, k) >= floor[k]  # noqa: E731
    turns: list[list[int]] = []  # [first point after the first change, last change's point]
    for k in (int(k) for k in np.flatnonzero(path[1:] != path[:-1]) + 1):
        if turns:
            first = turns[-1][0]
            a, b = int(path[first - 1]), int(path[k])
            if all(fits(a, b, j) for j in range(first - 1, k + 1)):
                turns[-1][1] = k
                continue
        turns.append([k, k])
    knots = [(0.0, 0.0)]
    for i, (k_first, k_last) in enumerate(turns):
        a, b = int(path[k_first - 1]), int(path[k_last])
        low = 0 if i == 0 else (turns[i - 1][1] + k_first) // 2
        high = n_points - 1 if i == len(turns) - 1 else (k_last + turns[i + 1][0] - 1) // 2
        lo, hi = k_first - 1, k_last
        while lo > low and fits(a, b, lo - 1):
            lo -= 1
        while hi < high and fits(a, b, hi + 1):
            hi += 1
        held[lo:hi + 1] = [span(a, b, j) for j in range(lo, hi + 1)]
        inset = (arc[hi] - arc[lo]) / 6.0
        knots += [(arc[lo] + inset, offsets[a]), (arc[hi] - inset, offsets[b])]
    end = float(offsets[path[-1]])  # the goal yaw, unwrapped next to the plan's last candidate
    knots.append((float(guide.length_m), end + float(wrap_angle(turn - end))))
    length = max(float(guide.length_m), 1e-9)
    at, offset = [], []
    for where, yaw_offset in knots:  # strictly increasing progress for np.interp
        progress = where / length
        if at and progress <= at[-1]:
            if yaw_offset == offset[-1]:
                continue
            progress = at[-1] + 1e-9  # a knot at the same place: a step, both values kept
        at.append(progress)
        offset.append(float(yaw_offset))
    return np.asarray(at), np.asarray(offset), held


def _goal_yaw_offsets(
    start_yaw: float, turn: float, aligned: tuple[float, ...] = ()
) -> list[float]:
    """The yaws strictly inside a ``goal``-mode turn (offsets from the start yaw, in (0, turn)
    or (turn, 0)) where ``_intermediate_yaw_guide`` looks for a guide: the world yaws that are
    multiples of 90 deg, then those of the ``aligned`` yaws (``aligned_yaws``: rotated walls)
    plus multiples of 90 deg, then multiples of 45 deg, then the turn cut into
    ceil(|turn| / 22.5 deg) equal steps, from its middle outwards (openings are mostly drawn
    along the axes)."""

    def inside(offset: float) -> bool:  # strictly inside, 1 deg from either end
        return 0.0 < offset / turn < 1.0 and abs(offset) >= math.radians(1.0) and (
            abs(turn - offset) >= math.radians(1.0))

    offsets: list[float] = []
    low, high = sorted((start_yaw, start_yaw + turn))
    for base, step in ((0.0, math.pi / 2), *((a, math.pi / 2) for a in aligned),
                       (0.0, math.pi / 4)):  # fmt: skip
        k = math.ceil((low - base) / step - 1e-9)
        while base + k * step <= high + 1e-9:
            offset = base + k * step - start_yaw
            if inside(offset) and all(abs(offset - o) > 1e-9 for o in offsets):
                offsets.append(offset)
            k += 1
    count = int(math.ceil(abs(turn) / FREE_GUIDE_YAW_STEP))
    grid = [turn * j / count for j in range(1, count)]
    for offset in sorted(grid, key=lambda o: abs(o - turn / 2)):
        if inside(offset) and all(abs(offset - o) > math.radians(1.0) for o in offsets):
            offsets.append(offset)
    return offsets


def _intermediate_yaw_guide(problem: Any) -> tuple[Any, tuple[np.ndarray, np.ndarray]] | None:
    """``goal`` mode where no guide passes at the start or the goal yaw with one turn (a slot
    that only a yaw inside the turn passes, e.g. yaw 90 deg on the way from 0 to 180 deg):
    (guide at a yaw psi inside the turn, yaw schedule) with a turn from the start yaw to psi
    before the narrow part and from psi to the goal yaw after it (``_two_turn_guide``); the
    schedule's yaw never leaves the turn nor turns against it, as the mode's corridor asks."""
    start_yaw = float(problem.start.vector[3])
    turn = goal_mode_turn(problem)
    offsets = _goal_yaw_offsets(start_yaw, turn, aligned_yaws(problem.scene)) if abs(turn) >= (
        math.radians(1.0)) else []
    return _two_turn_guide(problem, "goal-yaw", offsets) if offsets else None


def _two_turn_guide(
    problem: Any, tag: str, offsets: list[float]
) -> tuple[Any, tuple[np.ndarray, np.ndarray]] | None:
    """(guide at a yaw psi, yaw schedule) for the first psi = start yaw + offset where a guide
    exists and two turns fit along it: from the start yaw to psi on a stretch free at every yaw
    between them (every point before it free at the start yaw), and from psi to the goal yaw
    (the short way) on a later stretch (every point after it free at the goal yaw), each the
    longest such stretch, each turn made within TURN_SETTLE_FRACTION of it (the first at its
    start, the second at its end); None if no offset has both. The schedule is (progress
    (M,), yaw offset from the start yaw (M,) [rad]) for np.interp. Cached under ``tag``."""
    key = _guide_cache_key(problem, tag)
    if key in problem.cache:
        return problem.cache[key]
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    if not _connected_at_some_yaw(problem, start, goal):
        problem.cache[key] = None
        return None
    start_yaw, goal_yaw = float(start[3]), float(goal[3])
    placed = None
    for offset in offsets:
        if abs(float(wrap_angle(offset))) < math.radians(1.0):
            continue  # the start yaw itself was tried
        yaw = start_yaw + offset
        guide = _cached_guide(problem, start, goal, (yaw,))
        schedule = None if guide is None else _place_two_turns(
            problem.scene, guide, start_yaw, yaw, start_yaw + offset
            + float(wrap_angle(goal_yaw - yaw)))  # fmt: skip
        if schedule is not None:
            placed = (guide, schedule)
            break
    problem.cache[key] = placed
    return placed


def _connected_at_some_yaw(problem: Any, start: np.ndarray, goal: np.ndarray) -> bool:
    """A necessary condition for a guide at any yaw, searched once instead of at every yaw of
    ``_free_yaw_guide`` (a closed scene took 24 s): a guide for the square of half side
    (min(a, b) - |c_xy|) / sqrt(2) about the body origin (a, b the box's half extents in x, y,
    c its centre offset), which lies inside the robot box at every yaw, so wherever the box is
    free at some yaw the square is free too. True when that square would be empty."""
    from sensiplan.planners.guide import guide_connects

    scene = _inscribed_square_scene(problem.scene)
    if scene is None:
        return True
    return guide_connects(scene, start[:3], goal[:3], (0.0,), problem.sampling.resolution_m)


def _inscribed_square_scene(scene: Any) -> Any:
    """The scene with the robot box replaced by the square of half side
    (min(a, b) - |c_xy|) / sqrt(2) about the body origin (a, b the box's half extents in x, y,
    c its centre offset), which lies inside the robot box at every yaw; None when that square
    would be empty."""
    import dataclasses

    robot = scene.robot
    half = np.asarray(robot.half_extents, float)
    center = np.asarray(robot.center, float)
    radius = min(half[0], half[1]) - float(np.hypot(center[0], center[1]))
    if radius <= 0.0:
        return None
    side = radius / math.sqrt(2.0)
    square = dataclasses.replace(robot, half_extents=np.array([side, side, half[2]]),
                                 center=np.array([0.0, 0.0, center[2]]))  # fmt: skip
    return dataclasses.replace(scene, robot=square)


def _turn_yaws(first: float, last: float) -> np.ndarray:
    """Yaws every <= 22.5 deg from ``first`` to ``last`` [rad], both included."""
    count = int(math.ceil(abs(last - first) / (math.pi / 8))) + 1
    return np.linspace(first, last, max(count, 2))


#: ``_place_two_turns``: the share of a turn's stretch the turn takes (the first turn at its
#: start, the second at its end); the rest is flown at the yaw of the narrow part.
TURN_SETTLE_FRACTION = 2.0 / 3.0


def _place_two_turns(
    scene: Any, guide: Any, start_yaw: float, yaw: float, goal_yaw: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """The yaw schedule of ``_two_turn_guide`` (``free`` mode's ``_free_yaw_guide`` and
    ``goal`` mode's ``_intermediate_yaw_guide``) along ``guide`` (built at ``yaw``), or None;
    goal_yaw here is unwrapped relative to ``yaw`` (the second turn is the short way)."""
    from sensiplan.planners.guide import robot_blocked

    points, arc = guide.points, guide.arc_length_m

    def free_at_all(yaws: np.ndarray, margin: float) -> np.ndarray:
        free = np.ones(len(points), dtype=bool)
        for value in yaws:
            free &= ~robot_blocked(scene, points, float(value), margin)
        return free

    def runs(mask: np.ndarray) -> list[tuple[int, int]]:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
        return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]

    at_start = ~robot_blocked(scene, points, start_yaw)
    at_goal = ~robot_blocked(scene, points, goal_yaw)
    first_turn = abs(yaw - start_yaw) >= math.radians(1.0)
    second_turn = abs(goal_yaw - yaw) >= math.radians(1.0)
    for margin in (TURN_MARGIN_M, 0.0):
        one = [(0, 0)] if not first_turn else [
            (a, b) for a, b in runs(free_at_all(_turn_yaws(start_yaw, yaw), margin))
            if b > a and np.all(at_start[:a])]  # fmt: skip
        two = [(len(points) - 1, len(points) - 1)] if not second_turn else [
            (a, b) for a, b in runs(free_at_all(_turn_yaws(yaw, goal_yaw), margin))
            if b > a and np.all(at_goal[b + 1:])]  # fmt: skip
        pairs = [(u, v) for u in one for v in two if v[0] >= u[1]]
        if pairs:
            u, v = max(pairs, key=lambda p: (arc[p[0][1]] - arc[p[0][0]])
                       + (arc[p[1][1]] - arc[p[1][0]]))  # fmt: skip
            total = max(guide.length_m, 1e-9)
            d1, d2 = yaw - start_yaw, goal_yaw - yaw
            # each turn done within TURN_SETTLE_FRACTION of its stretch, the rest of the stretch
            # held at psi: nodes reach the narrow part with their yaw settled on psi
            settle = lambda a, b: arc[a] + TURN_SETTLE_FRACTION * (arc[b] - arc[a])
            unsettle = lambda a, b: arc[b] - TURN_SETTLE_FRACTION * (arc[b] - arc[a])
            knots = [(0.0, 0.0), (arc[u[0]], 0.0), (settle(*u), d1), (unsettle(*v), d1),
                     (arc[v[1]], d1 + d2), (total, d1 + d2)]  # fmt: skip
            at, offset = [], []
            for where, value in knots:  # strictly increasing progress for np.interp
                if at and where / total <= at[-1]:
                    offset[-1] = value
                    continue
                at.append(where / total)
                offset.append(value)
            return np.asarray(at), np.asarray(offset)
    return None


def _guide_cache_key(problem: Any, *tag: Any) -> tuple:
    """The ``problem.cache`` key of a guide-derived result: the tag, the start and goal, and
    the sampling options the guide depends on."""
    return (*tag, tuple(np.round(problem.start.vector, 9)),
            tuple(np.round(problem.goal.vector, 9)), problem.sampling.resolution_m,
            problem.sampling.centre, problem.sampling.guide_arcs)  # fmt: skip


def robot_yaw_period(robot: Any) -> float:
    """The yaw turn [rad] after which the robot box covers the same space: a quarter turn for a
    box square in x-y about its body origin, a half turn for any other box centred there in
    x-y, else a full turn."""
    half = np.asarray(robot.half_extents, float)
    if not np.allclose(np.asarray(robot.center, float)[:2], 0.0):
        return 2.0 * math.pi
    return math.pi / 2 if abs(half[0] - half[1]) < 1e-12 else math.pi


def equivalent_yaws(robot: Any, yaws: Any) -> np.ndarray:
    """``yaws`` [rad] modulo ``robot_yaw_period``, in [0, period) (within 1e-9 rad of the
    period: 0), not rounded (-90 deg is pi / 2 exactly, which the grid's exact contacts need);
    equal values put the robot box on the same space (compare them rounded)."""
    period = robot_yaw_period(robot)
    reduced = np.mod(np.asarray(yaws, float), period)
    return np.where(reduced >= period - 1e-9, 0.0, reduced)


def _cached_guide(problem: Any, start: np.ndarray, goal: np.ndarray, yaws: tuple) -> Any:
    """``guide_path`` for the problem's scene at ``yaws``, cached. Yaws are taken modulo
    ``robot_yaw_period`` (the yaw searches of free mode would otherwise build the same grid at
    yaw, yaw + 90 and yaw + 180 deg for a square box)."""
    reduced = equivalent_yaws(problem.scene.robot, yaws)
    _, first = np.unique(np.round(reduced, 9), return_index=True)
    yaws = tuple(float(y) for y in reduced[first])  # ascending, as np.unique sorts
    key = ("guide", tuple(np.round(start[:3], 9)), tuple(np.round(goal[:3], 9)),
           tuple(np.round(yaws, 9)), problem.sampling.resolution_m, problem.sampling.centre,
           problem.sampling.guide_arcs)
    if key not in problem.cache:
        from sensiplan.planners.guide import guide_path

        problem.cache[key] = guide_path(
            problem.scene, start[:3], goal[:3], yaws, problem.sampling.resolution_m,
            centre=problem.sampling.centre, widen_arcs=problem.sampling.guide_arcs,
        )
    return problem.cache[key]


#: ``turn_schedule``: the margin [m] the robot box needs, at every yaw of the turn, where the
#: schedule turns it (room for the tracking error while it turns).
TURN_MARGIN_M = 0.03


def turn_schedule(problem: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """Where a ``goal``-mode turn happens along a guide found at the start yaw alone (or, where
    that guide passes nowhere or leaves no place for the turn, at the goal yaw alone, or at a
    yaw inside the turn, ``_intermediate_yaw_guide``): (progress (M,), turn fraction (M,)),
    nondecreasing, for np.interp; where the guide at every yaw of the turn exists, the turn
    placed where the box has room (``_roomy_turn``), else None (the turn then follows the
    progress); None when no place fits.

    The turn must happen on one stretch of guide points where the robot box is free at every
    yaw of the turn with TURN_MARGIN_M (without it if no stretch has that room), with every
    point before it free at the start yaw and every point after it free at the goal yaw; of
    those stretches the one whose turn leaves the most room along the guide, then the
    longest, is taken (``_place_turn``), and the turn fraction rises linearly in arc length
    across it (0 before, 1 after). With the guide at a yaw inside the turn, the fraction rises
    to that yaw's within the first two thirds of a stretch before the narrow part and to 1
    within the last two thirds of one after it (``_place_two_turns``)."""
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    yaws = guide_yaws(problem.yaw, start[3], goal[3], goal_mode_turn(problem))
    if len(yaws) < 2:
        return None
    every = _cached_guide(problem, start, goal, yaws)
    if every is not None:
        return _roomy_turn(problem, every)
    placed = _turn_guide(problem)
    return None if placed is None else placed[1]


#: ``_roomy_turn``: how much smaller its sum of squared want of room (in points without room)
#: must be than the base turn's.
PLACED_TURN_GAIN = 0.25


def _roomy_turn(problem: Any, guide: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """``goal`` mode with the guide at every yaw of the turn: (progress, turn fraction) placing
    the turn along ``guide`` where the robot box has the most room (``passage_yaw_path`` over
    the guide's points with the turn's yaws every 22.5 deg as candidates, never turning back),
    when the turn spread along the whole guide leaves less than ALIGNED_ENOUGH_ROOM_M and this
    one is better by the programmes' own measure: no less room at its narrowest point, and the
    sum over the points of their squared want of room (``passage_yaw_path``'s cost, the spread
    turn's room at a point taken as the lesser of the two candidate yaws around its yaw)
    smaller by PLACED_TURN_GAIN (a 90 deg turn in a 0.8 m
    corridor: 4.6 cm per side at 45 deg in the corridor, 15 cm at the corner; a start at 45 deg
    in a 0.8 m corridor, tight for every plan, turned at once); None otherwise. Cached."""
    key = _guide_cache_key(problem, "roomy-turn")
    if key in problem.cache:
        return problem.cache[key]
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    start_yaw = float(start[3])
    turn = goal_mode_turn(problem)
    spread = (np.array([0.0, 1.0]), np.array([0.0, turn]))
    placed = None
    linear = _scheduled_room_m(problem.scene, guide, start_yaw, spread)
    if linear < ALIGNED_ENOUGH_ROOM_M:
        offsets = np.sort(np.asarray(guide_yaws(problem.yaw, start_yaw, goal[3], turn)) - start_yaw)
        level, found = _plan_passage_yaws(problem.scene, guide, start_yaw, offsets, turn,
                                          direction=math.copysign(1.0, turn))  # fmt: skip
        if found is not None:
            at, offset, held = _passage_schedule(guide, level, offsets, found[0], found[2], turn)
            # the spread turn's room at each point: the lesser of the candidates around its yaw
            # (the programmes' own measure, so a quick turn cannot slip between the points)
            base_offset = _scheduled_yaws(guide, 0.0, spread)
            above = np.clip(np.searchsorted(offsets, base_offset - 1e-9), 0, len(offsets) - 1)
            below = np.clip(np.searchsorted(offsets, base_offset + 1e-9) - 1, 0,
                            len(offsets) - 1)  # fmt: skip
            columns = np.arange(len(guide.points))
            base_held = np.minimum(level[above, columns], level[below, columns])
            top = len(PASSAGE_ROOM_MARGINS_M) - 1
            cost = lambda rooms: float(np.sum(  # noqa: E731
                ((top - np.clip(rooms, 0, top)) / top) ** 2))
            if (held.min() >= base_held.min() and cost(held) + PLACED_TURN_GAIN
                    <= cost(base_held)):
                fraction = np.clip(offset / turn, 0.0, 1.0)
                fraction[0], fraction[-1] = 0.0, 1.0
                placed = (at, fraction)
    problem.cache[key] = placed
    return placed


def _turn_guide(problem: Any) -> tuple[Any, tuple[np.ndarray, np.ndarray]] | None:
    """(guide, turn schedule) of ``turn_schedule``: the guide at the start yaw if the turn fits
    along it, else the guide at the goal yaw if it fits there, else a guide at a yaw inside the
    turn with the turn in two parts (``_intermediate_yaw_guide``); None if none (cached)."""
    key = _guide_cache_key(problem, "turn", problem.yaw)
    if key in problem.cache:
        return problem.cache[key]
    start, goal = np.asarray(problem.start.vector), np.asarray(problem.goal.vector)
    yaws = guide_yaws(problem.yaw, start[3], goal[3], goal_mode_turn(problem))
    placed = None
    for alone in (yaws[:1], yaws[-1:]):
        guide = _cached_guide(problem, start, goal, alone)
        schedule = None if guide is None else _place_turn(problem.scene, guide, yaws)
        if schedule is not None:
            placed = (guide, schedule)
            break
    if placed is None:
        two = _intermediate_yaw_guide(problem)
        if two is not None:  # yaw offsets -> fractions of the turn (monotone, within [0, 1])
            turn = goal_mode_turn(problem)
            at, offset = two[1]
            fraction = np.clip(offset / turn, 0.0, 1.0)
            fraction[0], fraction[-1] = 0.0, 1.0  # exact ends (the division may miss by an ulp)
            placed = (two[0], (at, fraction))
    problem.cache[key] = placed
    return placed


def _place_turn(scene: Any, guide: Any, yaws: tuple) -> tuple[np.ndarray, np.ndarray] | None:
    """``turn_schedule``'s turn through ``yaws`` [rad] (start yaw first, goal yaw last) along
    ``guide``: (progress (4,), turn fraction (4,)) rising linearly across a stretch of points
    (of more than one point) where the box is free at every yaw with TURN_MARGIN_M (without it
    where none is), every point before it free at the start yaw and every point after it at
    the goal yaw; of those stretches the one whose turn leaves the box the most room along the
    guide (``_scheduled_room_m``, to the millimetre), then the longest. None if none fits."""
    from sensiplan.planners.guide import robot_blocked

    points, arc = guide.points, guide.arc_length_m
    at_start = ~robot_blocked(scene, points, yaws[0])
    at_goal = ~robot_blocked(scene, points, yaws[-1])
    total = max(guide.length_m, 1e-9)
    fraction = np.array([0.0, 0.0, 1.0, 1.0])
    best = None  # (room [m] to the millimetre, length [m], progress (4,))
    for margin in (TURN_MARGIN_M, 0.0):  # no room with the margin: the robust check decides
        turnable = np.ones(len(points), dtype=bool)
        for yaw in yaws:
            turnable &= ~robot_blocked(scene, points, yaw, margin)
        edges = np.flatnonzero(np.diff(np.concatenate([[0], turnable.astype(int), [0]])))
        for first, stop in zip(edges[::2], edges[1::2], strict=True):
            last = stop - 1
            if arc[last] <= arc[first] or not (np.all(at_start[:first])
                                                and np.all(at_goal[last + 1 :])):
                continue
            progress = np.array([0.0, arc[first], arc[last], total]) / total
            # of the stretches, the one whose turn leaves the most room (a slot passed at the
            # start yaw, 4.9 cm, rather than at a goal yaw 5 deg off its axis, 1.7 cm, the turn
            # done before it), then the longest
            room = round(_scheduled_room_m(scene, guide, float(yaws[0]), (
                progress, (float(yaws[-1]) - float(yaws[0])) * fraction)), 3)
            entry = (room, float(arc[last] - arc[first]), progress)
            if best is None or entry[:2] > best[:2]:
                best = entry
        if best is not None:
            break
    if best is None:
        return None
    return best[2], fraction


#: Turn stations: a piece of goal mode's placed turn that turns its yaw change over so little
#: guide that flying it takes the robot below
#: this speed [m/s] (at TURN_RATE_FRACTION of the yaw rate bound) is turned at rest at the
#: piece's middle point (``ModeSampler``: draws and guide waypoints there are that point at
#: rest, at the schedule's yaw).
STATION_SPEED_MPS = 0.1
#: ... the fraction of the yaw rate bound the schedule's turns are planned at (the drawn yaw
#: rates are clipped to it as well).
TURN_RATE_FRACTION = 0.9
#: ... and a station covers at least this much guide either side of its middle [m] (half the
#: guide's point spacing).
STATION_HALF_M = 0.025


# ----------------------------------------------------------------------------- the sampler
class ModeSampler(TreeSampler):
    """Random flat states for a PlanningProblem: its yaw mode and, when ``problem.sampling`` is
    set, guided draws, goal draws and informed sampling (module docstring). ``sample()`` ->
    FlatState, ``inform(best_cost_s)`` (the planner calls it before each draw), ``stats``."""

    def __init__(self, problem: Any, seed: int) -> None:
        self.problem = problem
        self.mode = check_yaw_mode(problem.yaw)
        self.options: SamplingOptions | None = problem.sampling
        self.bounds = problem.bounds
        self.start = np.array(problem.start.vector, float)
        self.goal = np.array(problem.goal.vector, float)
        self.turn = mode_turn(problem)
        self.corridor = yaw_corridor(self.mode, self.start, self.goal, self.turn)
        self._rng = np.random.default_rng(seed)
        self._uniform = StateSampler(
            problem.workspace_min, problem.workspace_max, problem.bounds,
            seed=int(self._rng.integers(2**31 - 1)),
        )
        started = time.perf_counter()
        self.guide = problem_guide(problem)
        self._turn = turn_schedule(problem) if self.guide is not None else None
        # free mode whose guide needs another yaw: the guided draws follow this yaw plan
        self._yaw_plan = free_yaw_schedule(problem) if self.guide is not None else None
        # without a guide, whether the scene is closed for the robot box (a proof, at once)
        self._closed = self.guide is None and proven_closed(problem)
        self.best_cost_s = math.inf
        self.stats: dict[str, Any] = {
            "yaw": self.mode,
            "sampling": "uniform" if self.options is None else "guided",
            "guide_found": self.guide is not None,
            "turn_placed": self._turn is not None or self._yaw_plan is not None,
            "proven_closed": self._closed,
            "guide_length_m": None if self.guide is None else self.guide.length_m,
            "guide_time_s": time.perf_counter() - started,
            "draws_guided": 0,
            "draws_goal": 0,
            "draws_uniform": 0,
            "draws_frontier": 0,
            "connection_targets": 0,
            "connections_fitted": 0,
            "connections_pulled_back": 0,
            "goal_edges_screened_out": 0,
            "goal_segments_screened_out": 0,
            "informed_refused": 0,
            "informed_fallbacks": 0,
            "frontier_m": 0.0,
        }
        self._seen = 0  # tree nodes observed (observe)
        self._node_progress = np.zeros(0)  # their arc length along the guide, -inf off it
        self._frontier = 0.0
        self._stall = 0
        self._profile = None
        self._window_clearance = None
        if self.guide is not None:
            arc = self.guide.arc_length_m
            near = np.abs(arc[:, None] - arc[None, :]) <= self.options.narrow_window_m
            self._window_clearance = np.min(
                np.where(near, self.guide.clearance_m[None, :], np.inf), axis=1
            )
        if self.guide is not None and self.options.speeds == "profile":
            self._profile = guide_speed_profile(
                self.guide, self.bounds, self.options.speed_cap_fraction,
                float(np.linalg.norm(self.start[4:7])), float(np.linalg.norm(self.goal[4:7])),
                self._window_clearance, self.options.narrow_speed,
                self.options.speed_cap_floor_mps,
            )
        segment = self.goal[:3] - self.start[:3]
        self._segment = segment
        self._segment_length = float(np.linalg.norm(segment))
        self._stations = self._turn_stations()
        self.stats["turn_stations"] = len(self._stations)

    def _schedule_offsets(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Goal mode's placed turn as (progress (M,), yaw offset from the start yaw (M,)
        [rad]); None without one (or in another mode)."""
        if self.guide is None or self.mode != "goal" or self._turn is None:
            return None
        return (np.asarray(self._turn[0], float),
                _short_of_a_half_turn(self.turn * np.asarray(self._turn[1], float)))

    def _turn_stations(self) -> list[tuple[float, float, np.ndarray]]:
        """(first arc, last arc [m], station point (3,)) of each piece of goal mode's placed
        turn whose yaw change, at TURN_RATE_FRACTION of the yaw rate bound, takes longer
        than flying its guide at STATION_SPEED_MPS (a 67.5 deg turn placed on 3.4 cm of
        guide in the corner of an L corridor, where only the corner has room for it): the
        turn is made at rest at the piece's middle point. Draws and guide waypoints on the
        piece (at least STATION_HALF_M either side of its middle) are that point at rest with
        the schedule's yaw there, so the tree arrives,
        turns in place and leaves; drawn on the move, they had asked for yaw rates the
        robot cannot fly and left nodes turning that no edge could take into the next leg.
        Not for free mode's yaw plans: in a review's rotated apartment (a yaw per door) they
        took planning from 0.6 to 27 s."""
        schedule = self._schedule_offsets()
        if schedule is None:
            return []
        length = float(self.guide.length_m)
        rate = TURN_RATE_FRACTION * float(self.bounds.v_max[3])
        at, offset = schedule
        stations = []
        for k in range(len(at) - 1):
            change = abs(float(offset[k + 1] - offset[k]))
            arc_lo, arc_hi = float(at[k]) * length, float(at[k + 1]) * length
            if change > 1e-9 and (arc_hi - arc_lo) * rate < STATION_SPEED_MPS * change:
                middle = 0.5 * (arc_lo + arc_hi)
                point = self.guide.at(np.array([middle]))[0][0]
                # at least STATION_HALF_M either side of the middle, so that draws and
                # waypoints reach a short piece too (a placed turn may step the yaw at a
                # point: a piece of 1e-9 of the guide); there the schedule gives the yaw
                # before or after the step
                stations.append((min(arc_lo, middle - STATION_HALF_M),
                                 max(arc_hi, middle + STATION_HALF_M),
                                 np.asarray(point, float)))  # fmt: skip
        return stations

    def _station_state(self, s: float) -> np.ndarray | None:
        """The state (12,) at rest at the turn station whose piece holds arc length s [m],
        at the schedule's yaw at s; None off the stations."""
        for arc_lo, arc_hi, point in self._stations:
            if arc_lo <= s <= arc_hi:
                state = np.zeros(12)
                state[0:3] = point
                at, offset = self._schedule_offsets()
                progress = s / max(float(self.guide.length_m), 1e-9)
                state[3] = self.start[3] + float(np.interp(progress, at, offset))
                return state
        return None

    # -- planner hook ------------------------------------------------------------------------
    def infeasibility(self) -> str | None:
        return CLOSED_REASON if self._closed else None

    def guide_connections(self) -> tuple[int, int]:
        """(SamplingOptions.guide_connections, .prescreen_ahead); (0, 1) without options."""
        if self.options is None:
            return 0, 1
        return int(self.options.guide_connections), int(self.options.prescreen_ahead)

    def statistics(self) -> dict[str, Any]:
        return self.stats

    def inform(self, best_cost_s: float) -> None:
        """The duration of the best solution so far [s] (inf: none)."""
        self.best_cost_s = float(best_cost_s)

    def observe(self, tree: Any) -> None:
        """The tree before a draw (the planner calls it): the frontier is the largest arc length
        along the guide of an alive node that lies within the guide's clearance of its nearest
        guide point (so in the free space around the guide, not behind a wall next to it)."""
        if self.guide is None or self.options is None or self.options.frontier_fraction <= 0:
            return
        n = len(tree.nodes)
        if n > self._seen:
            flats = tree.flats(np.arange(self._seen, n))
            arc, distance, clearance = self.guide.locate(flats[:, 0:3])
            near = distance <= np.maximum(clearance, FRONTIER_MIN_TUBE_M)
            self._node_progress = np.concatenate(
                [self._node_progress, np.where(near, arc, -np.inf)]
            )
            self._seen = n
        usable = tree.searchable_indices()
        front = float(np.max(self._node_progress[usable], initial=0.0))
        if front > self._frontier + 1e-9:
            self._stall = 0
        self._frontier = front
        self.stats["frontier_m"] = front

    # -- draws -------------------------------------------------------------------------------
    def sample(self) -> FlatState:
        options = self.options
        informed = options is not None and options.informed and math.isfinite(self.best_cost_s)
        if not informed:
            return FlatState(self._draw())
        steering = self.problem.steering
        from sensiplan.planners.core import time_reversed

        for _ in range(INFORMED_BATCHES):
            candidates = np.stack([self._draw() for _ in range(INFORMED_BATCH)])
            to = np.asarray(steering.duration_lower_bound(self.start, candidates), float)
            back = np.asarray(
                steering.duration_lower_bound(time_reversed(self.goal), time_reversed(candidates)),
                float,
            )
            keep = np.flatnonzero(to + back < self.best_cost_s)
            self.stats["informed_refused"] += int(keep[0]) if len(keep) else INFORMED_BATCH
            if len(keep):
                return FlatState(candidates[keep[0]])
        self.stats["informed_fallbacks"] += 1
        return FlatState(self._draw())

    def _draw(self) -> np.ndarray:
        options = self.options
        u = self._rng.random()
        if options is not None and u < options.goal_fraction:
            self.stats["draws_goal"] += 1
            return self.goal.copy()
        if (
            options is not None
            and self.guide is not None
            and u < options.goal_fraction + options.guide_fraction
        ):
            self.stats["draws_guided"] += 1
            if (
                options.frontier_fraction > 0
                and self._rng.random() < options.frontier_fraction
                and not math.isfinite(self.best_cost_s)  # RRT* after a solution: everywhere
            ):
                self.stats["draws_frontier"] += 1
                return self._guided(self._frontier_arc())
            return self._guided()
        self.stats["draws_uniform"] += 1
        state = np.array(self._uniform.sample_many(1)[0])
        if self.mode != "free":
            progress, rate = self._progress(state[0:3], state[4:7])
            self._set_yaw(state, progress, rate)
        return state

    def _look_ahead_m(self, s: float) -> float:
        speed = FRONTIER_MIN_SPEED
        if self._profile is not None:
            speed = max(speed, float(np.interp(s, self.guide.arc_length_m, self._profile)))
        return speed * self.options.frontier_horizon_s

    def connection_target(
        self, flat: np.ndarray, range_s: float | None = None
    ) -> np.ndarray | None:
        """The guide waypoint a new node at ``flat`` (12,) tries to connect to (the planners'
        guide connections, ``SamplingOptions.guide_connections``): the guide state one
        look-ahead beyond the node's nearest guide point, on the guide, with velocity along it at
        CONNECT_SPEED_FRACTION of the profile speed; None when the node is off the guide, behind
        the frontier by more than a look-ahead, or within a look-ahead of the goal (the goal
        connection covers that).

        range_s [s]: the planner's extension range. With ``fit_connections`` the waypoint is
        placed, between 0.25 and 1 look-aheads ahead for the defaults (``_fitted_waypoint``),
        so that the steered edge from ``flat`` lasts at most ``range_s``: the edge then reaches
        its waypoint uncut and fills one rollout chunk of the exact estimator (a 1 s edge is one
        21-sample chunk, a 1.05 s one two), instead of being cut at a jerk-free sample, which
        can lie well before the range, or, with none, kept whole beyond it. If none fits, the
        waypoint one look-ahead ahead (the edge is then cut at the range, as without the fit)."""
        options = self.options
        if self.guide is None or options is None or options.guide_connections <= 0:
            return None
        arc, distance, clearance = (float(a[0]) for a in self.guide.locate(flat[None, 0:3]))
        if distance > max(clearance, FRONTIER_MIN_TUBE_M):
            return None
        ahead = self._look_ahead_m(arc)
        if arc < self._frontier - ahead or arc + ahead >= self.guide.length_m:
            return None
        self.stats["connection_targets"] += 1
        if range_s is None or not options.fit_connections:
            return self._waypoints(np.array([arc + ahead]), flat)[0]
        return self._fitted_waypoint(flat, arc, ahead, float(range_s))

    def _fitted_waypoint(
        self, flat: np.ndarray, arc: float, ahead: float, range_s: float
    ) -> np.ndarray:
        """The fitted guide waypoint (``connection_target``): candidates at n + k
        CONNECT_FIT_STEP look-aheads ahead, -CONNECT_FIT_BELOW <= k CONNECT_FIT_STEP <=
        CONNECT_FIT_SPAN, n the look-aheads flown within ``range_s`` at the waypoint speed.
        The first candidate that fits in the order k = 0, 1, -1, 2, -2, ... (then further
        below), then the farthest of the unbroken run of fitting ones beyond it (the fitting
        candidates form about one interval of k: a waypoint too near asks the robot to brake,
        one too far to speed up); else the unfitted waypoint (one look-ahead ahead)."""
        options = self.options
        natural = options.connect_speed_fraction * range_s / options.frontier_horizon_s
        steps = int(round(CONNECT_FIT_SPAN / CONNECT_FIT_STEP))
        below = int(round(CONNECT_FIT_BELOW / CONNECT_FIT_STEP))
        base = self._waypoint_base(
            arc + (natural + np.arange(-below, steps + 1) * CONNECT_FIT_STEP) * ahead
        )
        duration = self.problem.steering.duration
        limit = range_s + 1e-9
        states: dict[int, np.ndarray] = {}

        def fits(k: int) -> bool:
            states[k] = self._waypoint_state(base, k + below, flat)
            return duration(flat, states[k]) <= limit

        order = [0] + [sign * k for k in range(1, steps + 1) for sign in (1, -1)]
        order += list(range(-steps - 1, -below - 1, -1))
        first = next((k for k in order if fits(k)), None)
        if first is None:
            return self._waypoints(np.array([arc + ahead]), flat)[0]
        best = first
        while best < steps and fits(best + 1):
            best += 1
        self.stats["connections_fitted"] += 1
        self.stats["connections_pulled_back"] += int(best < 0)
        return states[best]

    def goal_edge_free(self, edge: Any) -> bool:
        """Whether a goal connection from a guide-connection node is worth attempting
        (``SamplingOptions.screen_goal_connections``; the planners' ``_try_connect_goal`` with
        ``screened``): False when a sample of the steered goal edge (a ``DesiredTrajectory``)
        lies in a voxel of the guide's free-space grid where the robot box, grown by the
        grid's margin, touches an obstacle, except samples within one voxel of the edge's ends
        (the node and the goal, free at rest but maybe not with the margin). A cheap geometric
        screen, not a proof: an edge grazing an obstacle by less than the margin plus half a
        voxel is screened out too (the chain then goes on along the guide)."""
        options = self.options
        if self.guide is None or options is None or not options.screen_goal_connections:
            return True
        positions = np.asarray(edge.position, float)
        grid = self.guide.grid
        near_end = (np.linalg.norm(positions - positions[0], axis=1) <= grid.resolution_m) | (
            np.linalg.norm(positions - positions[-1], axis=1) <= grid.resolution_m
        )
        free = bool(np.all(grid.is_free(positions) | near_end))
        self.stats["goal_edges_screened_out"] += int(not free)
        return free

    def goal_segment_free(self, flat: np.ndarray) -> bool:
        """Whether the goal edge from a guide-connection node at ``flat`` (12,) is worth
        steering (``SamplingOptions.screen_goal_segments``, before ``goal_edge_free``; the
        planners' ``_try_connect_goal`` with ``screened``): False when a point of the straight
        segment from the node's position to the goal's, every half voxel, lies in a blocked
        voxel of the guide's grid, except points within one voxel of its ends. Cheaper than
        steering the edge (one vectorised grid lookup); like ``goal_edge_free`` a screen, not
        a proof: a goal edge that curves around an obstacle on the segment is not attempted
        from this node (the chain goes on along the guide)."""
        options = self.options
        if (self.guide is None or options is None or not options.screen_goal_connections
                or not options.screen_goal_segments):
            return True
        grid = self.guide.grid
        start, goal = np.asarray(flat[0:3], float), self.goal[0:3]
        length = float(np.linalg.norm(goal - start))
        count = max(2, int(math.ceil(length / (0.5 * grid.resolution_m))) + 1)
        fraction = np.linspace(0.0, 1.0, count)[:, None]
        points = start + fraction * (goal - start)
        along = fraction[:, 0] * length
        near_end = (along <= grid.resolution_m) | (along >= length - grid.resolution_m)
        free = bool(np.all(grid.is_free(points) | near_end))
        self.stats["goal_segments_screened_out"] += int(not free)
        return free

    def _waypoints(self, s: np.ndarray, flat: np.ndarray) -> np.ndarray:
        """The guide states (K, 12) at arc lengths s (K,): on the guide, velocity along it at
        ``connect_speed_fraction`` of the profile speed, acceleration 0, the yaw mode's yaw (for
        ``free``: the yaw of ``flat``, rate 0)."""
        base = self._waypoint_base(s)
        return np.stack([self._waypoint_state(base, k, flat) for k in range(len(s))])

    def _waypoint_base(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """(arc lengths, points, tangents, speeds) of guide waypoints at arc lengths s (K,)."""
        s = np.asarray(s, float)
        points, tangents, _ = self.guide.at(s)
        speeds = self.options.connect_speed_fraction * (
            np.interp(s, self.guide.arc_length_m, self._profile)
            if self._profile is not None else np.full(len(s), FRONTIER_MIN_SPEED)
        )
        return s, points, tangents, speeds

    def _waypoint_state(self, base: tuple[np.ndarray, ...], k: int, flat: np.ndarray) -> np.ndarray:
        """The flat state (12,) of waypoint k of ``_waypoint_base``."""
        s, points, tangents, speeds = base
        station = self._station_state(float(s[k]))
        if station is not None:
            return station
        state = np.zeros(12)
        state[0:3] = points[k]
        state[4:7] = speeds[k] * tangents[k]
        if self.mode == "free" and self._yaw_plan is None:
            state[3] = self._nearest_equivalent(float(flat[3]), float(s[k]))
        else:
            length = max(self.guide.length_m, 1e-9)
            self._set_yaw(state, float(s[k]) / length, float(speeds[k]) / length)
        return state

    def _frontier_arc(self) -> float:
        """An arc length just ahead of the frontier: s_f + a U(-b, 1) with a the guide's
        profile speed at s_f (at least FRONTIER_MIN_SPEED) times frontier_horizon_s, b =
        FRONTIER_BACK + (draws since the frontier last advanced) / FRONTIER_STALL_DRAWS, drawn
        uniformly over the part of that window on the guide. (Clipping a draw to the guide's ends
        instead piled the draws of a long stall onto the start: 41 % of a 1,678-node tree sat
        at rest within 10 cm of it on a scene with three openings in series.)"""
        guide = self.guide
        front = self._frontier
        ahead = self._look_ahead_m(front)
        back = FRONTIER_BACK + self._stall / FRONTIER_STALL_DRAWS
        self._stall += 1
        low = max(front - back * ahead, 0.0)
        high = min(front + ahead, guide.length_m)
        return float(self._rng.uniform(low, max(high, low)))

    def _guided(self, s: float | None = None) -> np.ndarray:
        guide, bounds = self.guide, self.bounds
        if s is None:
            s = self._rng.uniform(0.0, guide.length_m)
        station = self._station_state(s)
        if station is not None:
            return station
        point, tangent, clearance = (a[0] for a in guide.at(np.array([s])))
        narrow = float(np.interp(s, guide.arc_length_m, self._window_clearance))
        sigma = float(np.clip(POSITION_SIGMA_FRACTION * narrow, 0.003, 0.3))
        position = point + self._rng.normal(0.0, sigma, 3)
        position = np.clip(position, self.problem.workspace_min, self.problem.workspace_max)
        if self._profile is not None:
            top = float(np.interp(s, guide.arc_length_m, self._profile))
            speed = top * self._rng.uniform(PROFILE_MIN_FRACTION, 1.0)
        else:
            a_max = float(np.min(bounds.a_max[:3]))
            cap = guide_speed_cap(float(np.min(bounds.v_max[:3])), self.options.speed_cap_fraction,
                                  self.options.speed_cap_floor_mps)
            speed = self._rng.uniform(0.0, min(cap, math.sqrt(2.0 * a_max * max(clearance, 0.0))))
        noise = 0.1 * speed * float(np.clip(narrow / PROFILE_CLEARANCE_M, 0.05, 1.0))
        velocity = speed * tangent + self._rng.normal(0.0, noise + 1e-12, 3)
        velocity = np.clip(velocity, -bounds.v_max[:3], bounds.v_max[:3])
        state = np.zeros(12)
        state[0:3] = position
        state[4:7] = velocity
        if self.mode == "free" and self._yaw_plan is None:
            yaw = self._uniform.sample_many(1)[0]  # the paper's yaw DOF draw
            state[3], state[7], state[11] = self._nearest_equivalent(yaw[3], s), yaw[7], yaw[11]
        else:
            length = max(guide.length_m, 1e-9)
            rate = float(velocity @ tangent) / length
            self._set_yaw(state, s / length, rate)
        return state

    def _progress(self, position: np.ndarray, velocity: np.ndarray) -> tuple[float, float]:
        """Progress in [0, 1] of a position and its rate [1/s] for a velocity."""
        if self.guide is not None:
            progress = float(self.guide.progress(position[None])[0])
            _, tangent, _ = self.guide.at(np.array([progress * self.guide.length_m]))
            return progress, float(velocity @ tangent[0]) / max(self.guide.length_m, 1e-9)
        if self._segment_length < 1e-9:
            return 1.0, 0.0
        direction = self._segment / self._segment_length
        progress = float((position - self.start[:3]) @ direction) / self._segment_length
        return float(np.clip(progress, 0.0, 1.0)), float(velocity @ direction) / (
            self._segment_length)

    def _nearest_equivalent(self, yaw: float, s: float) -> float:
        """The yaw [rad] that puts the robot box on the same space as ``yaw`` (a quarter turn on
        for a square box, ``robot_yaw_period``) nearest to goal mode's yaw at arc length ``s``
        along the guide: free mode's guided draws keep the paper's uniform yaw of the box's
        footprint without turning the robot further for it (a review's square box turned to -73
        deg where +17 deg is the same box, 150 deg of yaw travel for a 34 deg need)."""
        period = robot_yaw_period(self.problem.scene.robot)
        if period >= 2.0 * math.pi - 1e-9:
            return float(yaw)
        progress = float(np.clip(s / max(self.guide.length_m, 1e-9), 0.0, 1.0))
        reference = float(self.start[3]) + self.turn * progress
        return reference + float(np.mod(yaw - reference + period / 2.0, period)) - period / 2.0

    def _set_yaw(self, state: np.ndarray, progress: float, progress_rate: float) -> None:
        """Yaw, yaw rate and yaw acceleration of ``state`` (12,) for the yaw mode."""
        yaw_max_rate = TURN_RATE_FRACTION * float(self.bounds.v_max[3])
        start_yaw = self.start[3]
        progress = float(np.clip(progress, 0.0, 1.0))
        if self.mode == "free" and self._yaw_plan is not None:
            at, offset = self._yaw_plan
            piece = int(np.clip(np.searchsorted(at, progress, side="right") - 1, 0, len(at) - 2))
            slope = (offset[piece + 1] - offset[piece]) / max(at[piece + 1] - at[piece], 1e-12)
            rate = float(slope) * max(progress_rate, 0.0) if 0.0 < progress < 1.0 else 0.0
            state[3] = start_yaw + float(np.interp(progress, at, offset))
            state[7] = float(np.clip(rate, -yaw_max_rate, yaw_max_rate))
            state[11] = 0.0
            return
        if self._turn is not None:  # the turn placed along the guide (turn_schedule)
            at, fraction = self._turn
            piece = int(np.clip(np.searchsorted(at, progress, side="right") - 1, 0, len(at) - 2))
            slope = (fraction[piece + 1] - fraction[piece]) / max(at[piece + 1] - at[piece], 1e-12)
            progress = float(np.interp(progress, at, fraction))
            progress_rate *= float(slope)
        yaw = start_yaw + (float(_short_of_a_half_turn(self.turn * progress))
                           if self.mode == "goal" else self.turn * progress)
        rate = self.turn * max(progress_rate, 0.0) if 0.0 < progress < 1.0 else 0.0
        if self.mode == "fixed":
            yaw, rate = start_yaw, 0.0
        elif self.mode == "velocity":
            vx, vy = state[4], state[5]
            speed2 = vx * vx + vy * vy
            if speed2 >= VELOCITY_YAW_MIN_SPEED**2:
                heading = math.atan2(vy, vx)
                centre = start_yaw + self.turn / 2.0
                heading = centre + float(wrap_angle(heading - centre))
                yaw = float(np.clip(heading, self.corridor.low, self.corridor.high))
                rate = (vx * state[9] - vy * state[8]) / speed2
        state[3] = yaw
        state[7] = float(np.clip(rate, -yaw_max_rate, yaw_max_rate))
        state[11] = 0.0
