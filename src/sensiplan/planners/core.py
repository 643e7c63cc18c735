"""The tree-planner core shared by every planner of this package.

A planner grows a tree of flat states (steering states, ``FlatState`` 12-vectors) joined by
steered desired trajectories (``DesiredTrajectory`` edges). It never looks at dynamics, tubes or
obstacles itself: it asks a :class:`TubeEstimator` whether an edge is valid when flown from its
parent node, and stores the opaque :data:`NodeState` the estimator hands back (nothing, a
``RolloutState`` with Pi, a stack of particle states, a GRU hidden state ...) so that the next edge
continues exactly where the parent ended.

Conventions (paper Sect. VI-B): extension range 1 s of spline time (a longer steered edge is cut at
1 s and its desired state there becomes the new node), goal bias 0.05, an exact connection to the
goal state attempted from every new node, stop at the first solution (RRT family) or at a time or
iteration limit. Every random draw comes from generators seeded from ``Parameters.seed``.

Nearest neighbour under the steering distance (the time-optimal spline duration): nodes are ranked
by the vectorised ``duration_lower_bound`` of the steering, in (bound, node index) order, then the
exact duration is computed for the ``nearest_candidates`` first ones and the smallest exact
duration wins (the first in that order among equal ones). The lower bound is computed from the
random state to the nodes with both states' velocities negated (time reversal: duration(a -> b) =
duration(rev(b) -> rev(a)) under symmetric bounds, since reversing time negates velocity and jerk
and keeps position and acceleration). The ranking comes from a filter (``planners/neighbours.py``,
``TreeParameters.neighbor_search = "filter"``) that returns exactly the nodes and order of a sweep
over all nodes (``"sweep"``) while evaluating the bound only on nodes a cheaper, provably smaller
bound cannot rule out.
"""

from __future__ import annotations

import abc
import itertools
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from typing import Any, ClassVar

import numpy as np

from sensiplan.jax_config import compile_seconds
from sensiplan.planners.neighbours import (
    LowerBounds,
    NeighbourFilter,
    TravelBound,
    lower_bound_order,
)
from sensiplan.planners.termination import (
    AnyOf,
    IterationLimit,
    PlannerProgress,
    SolutionFound,
    TerminationCondition,
    TimeLimit,
)
from sensiplan.steering import FlatState
from sensiplan.trajectory import DesiredTrajectory

#: What an estimator stores in a node: any pytree (or None). The planner never looks inside.
NodeState = Any

FLAT_DIM = 12
#: Sample spacing [s] of every planned trajectory (the estimators' edge checks are built for it).
PLANNING_SAMPLE_TIME_S = 0.05
#: Index ranges of the flat 12-vector [x, y, z, yaw, vx, vy, vz, yaw_rate, ax, ay, az, yaw_acc].
FLAT_POSITION = slice(0, 3)
FLAT_YAW = 3
FLAT_VELOCITY = slice(4, 7)
FLAT_YAW_RATE = 7
FLAT_ACCELERATION = slice(8, 11)
FLAT_YAW_ACC = 11
_VELOCITY_COMPONENTS = np.array([4, 5, 6, 7])


# ----------------------------------------------------------------------------------------------
# Estimator interface
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class EdgeResult:
    """Verdict on one edge flown from its parent node.

    valid: the whole edge, from its first sample on, passed the estimator's check.
    child: the estimator's state at the edge's last sample (stored in the child node); None when
        invalid (or for stateless estimators).
    reason: empty when valid, else a short human-readable cause ("collision", "inputs", ...).
    first_invalid_sample: index of the first failing sample of the edge, -1 when valid.
    """

    valid: bool
    child: NodeState | None
    reason: str = ""
    first_invalid_sample: int = -1


class TubeEstimator(abc.ABC):
    """What a planner asks about edges (abstract). Implementations, registered by name in
    ``planners.estimators``: nominal, exact, particles, gru.

    ``name``: the registry name; ``path_dependent`` is False when a node's state does not
    depend on how the node was reached (the nominal check): then a rewire needs no
    re-simulation of the subtree.
    """

    name: ClassVar[str]
    path_dependent: ClassVar[bool]

    @abc.abstractmethod
    def root(self, start: Any) -> NodeState:
        """The state of the tree's root, the robot resting on the desired start state."""

    @abc.abstractmethod
    def evaluate(
        self, parents: Sequence[NodeState], edges: Sequence[DesiredTrajectory]
    ) -> list[EdgeResult]:
        """Check each edge flown from the matching parent state (batched where possible)."""

    def warmup(self, batches: Sequence[int] | None = None) -> None:  # noqa: B027 (a no-op)
        """Compile what ``evaluate`` runs for these batch sizes (None: every bucket) before a
        planner's clock starts; an estimator with nothing to compile keeps this no-op."""


# ----------------------------------------------------------------------------------------------
# Flat states (adapter around steering.FlatState so the core only handles 12-vectors)
# ----------------------------------------------------------------------------------------------


def flat_vector(state: Any) -> np.ndarray:
    """The 12-vector of a FlatState (or of anything array-like of length 12)."""
    vector = state.vector if isinstance(state, FlatState) else state
    array = np.asarray(vector, dtype=float).reshape(-1)
    if array.shape != (FLAT_DIM,):
        raise ValueError(f"a flat state has 12 components, got shape {array.shape}")
    return array


def make_flat_state(vector: np.ndarray) -> Any:
    """A steering FlatState built from a 12-vector."""
    return FlatState(np.asarray(vector, dtype=float))


def same_flat_state(a: np.ndarray, b: np.ndarray, atol: float = 1e-9) -> bool:
    """Equal flat states, yaw compared modulo 2 pi (steering unwraps to the shortest turn)."""
    difference = np.asarray(a, float) - np.asarray(b, float)
    difference[FLAT_YAW] = (difference[FLAT_YAW] + np.pi) % (2.0 * np.pi) - np.pi
    return bool(np.all(np.abs(difference) <= atol))


def flat_vector_at(trajectory: DesiredTrajectory, index: int) -> np.ndarray:
    """The 12-vector flat state of a desired trajectory at sample ``index``."""
    vector = np.empty(FLAT_DIM)
    vector[FLAT_POSITION] = trajectory.position[index]
    vector[FLAT_YAW] = trajectory.yaw[index]
    vector[FLAT_VELOCITY] = trajectory.velocity[index]
    vector[FLAT_YAW_RATE] = trajectory.yaw_rate[index]
    vector[FLAT_ACCELERATION] = trajectory.acceleration[index]
    vector[FLAT_YAW_ACC] = trajectory.yaw_acceleration[index]
    return vector


def time_reversed(vectors: np.ndarray) -> np.ndarray:
    """Flat states with velocities negated (time reversal), shape (..., 12)."""
    reversed_ = np.array(vectors, dtype=float, copy=True)
    reversed_[..., _VELOCITY_COMPONENTS] *= -1.0
    return reversed_


def truncate_edge(
    trajectory: DesiredTrajectory, range_s: float, allowed: np.ndarray | None = None
) -> tuple[DesiredTrajectory, np.ndarray, bool]:
    """Cut a steered edge at ``range_s`` of spline time.

    Returns (edge, end flat 12-vector, truncated). The cut is made at the last sample whose time
    is at most ``range_s`` (1e-9 s tolerance); with 0.05 s samples and a 1 s range that is exactly
    t = 1 s, so the new node is the spline's desired state at 1 s and the edge ends on it.

    allowed (T,) bool: where a cut may be made (``SteeringMethod.cut_points``: with snap-bounded
    steering, whose edges start and end with jerk 0, samples with zero x, y, z jerk from which a
    new edge can start); the cut is the last such sample within ``range_s``, else the first after
    it, else none. So the jerk, which the feed-forward body rate follows, stays continuous
    through the new node. (Yaw's jerk may step there; the feed-forward uses yaw rate and yaw
    acceleration, which stay continuous.)
    """
    last = trajectory.cut_index(range_s, allowed)
    if last is None:
        return trajectory, flat_vector_at(trajectory, trajectory.num_samples - 1), False
    edge = trajectory.slice(0, last + 1)
    return edge, flat_vector_at(trajectory, last), True


# ----------------------------------------------------------------------------------------------
# Problem, tree, result
# ----------------------------------------------------------------------------------------------


@dataclass
class PlanningProblem:
    """Start and goal flat states, the steering function and the sampling box.

    steering: a ``sensiplan.steering.SteeringMethod`` (``steer``, ``duration``,
    ``duration_lower_bound``, ``snap_bounded``).
    workspace_min/max (3,) [m]: where random states are drawn (``StateSampler``).
    yaw: the yaw mode ("free": the paper's; "fixed", "goal", "velocity": drawn states and a yaw
    corridor every edge keeps to), sampling: ``SamplingOptions`` of guided sampling or None (the
    paper's uniform draws), scene: the scene the guide path is searched in; see
    ``planners/sampling.py``. cache: the guide paths found for this problem.
    """

    start: Any
    goal: Any
    steering: Any
    workspace_min: np.ndarray
    workspace_max: np.ndarray
    bounds: Any
    sampler_factory: Callable[[int], Any] | None = None
    yaw: str = "free"
    sampling: Any = None
    scene: Any = None
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_scene(
        cls,
        scene: Any,
        sample_time_s: float = 0.05,  # PLANNING_SAMPLE_TIME_S
        jerk_max: float | None = None,
        steering: str = "kinospline",
        yaw: str | None = None,
        sampling: str | Any = None,
    ) -> PlanningProblem:
        """The scene's start, goal, steering bounds and workspace.

        yaw: a yaw mode, sampling: "guided", "uniform" or ``SamplingOptions``; None takes the
        scene's ``[planning]`` value, else the defaults (``DEFAULT_YAW_MODE`` "goal",
        ``DEFAULT_SAMPLING`` "guided"; planners/sampling.py says why).

        jerk_max [m/s^3]: if given, replaces the x, y, z jerk bound of the steering (and of the
        sampler) by min(scene bound, jerk_max); yaw keeps the scene's bound. steering: a name
        of ``sensiplan.steering.STEERING_METHODS`` ("kinospline", snap-bounded, the default;
        "ruckig", jerk-limited). sample_time_s [s]: the trajectories' sample spacing; the
        estimators check edges of 0.05 s samples (their RK4 substeps and 21-sample chunks are
        set for it, the GRU was trained on it), so any other value is refused.
        """
        from sensiplan.planners.sampling import resolve_planning_modes
        from sensiplan.steering import SteeringBounds, make_steering

        if abs(float(sample_time_s) - PLANNING_SAMPLE_TIME_S) > 1e-12:
            raise ValueError(
                f"PlanningProblem.from_scene: sample_time_s must be {PLANNING_SAMPLE_TIME_S} s "
                f"(the estimators' edge checks are built for it), got {sample_time_s!r}"
            )

        yaw, sampling = resolve_planning_modes(scene, yaw, sampling)
        bounds = scene.bounds
        if jerk_max is not None:
            if not jerk_max > 0:
                raise ValueError(f"jerk_max must be > 0 m/s^3, got {jerk_max}")
            j_max = np.array(bounds.j_max, dtype=float)
            j_max[:3] = np.minimum(j_max[:3], float(jerk_max))
            bounds = SteeringBounds(bounds.v_max, bounds.a_max, j_max, bounds.s_max)
        return cls(
            start=scene.start,
            goal=scene.goal,
            steering=make_steering(steering, bounds, sample_time_s=sample_time_s),
            workspace_min=np.asarray(scene.workspace_min, dtype=float),
            workspace_max=np.asarray(scene.workspace_max, dtype=float),
            bounds=bounds,
            yaw=yaw,
            sampling=sampling,
            scene=scene,
        )

    def make_sampler(self, seed: int) -> Any:
        """A seeded random-state sampler: ``StateSampler`` over the workspace box for the paper's
        draws (yaw "free", sampling None), else ``planners.sampling.ModeSampler``."""
        if self.sampler_factory is not None:
            return self.sampler_factory(seed)
        if self.yaw != "free" or self.sampling is not None:
            from sensiplan.planners.sampling import ModeSampler

            return ModeSampler(self, seed)
        from sensiplan.steering import StateSampler

        return StateSampler(self.workspace_min, self.workspace_max, self.bounds, seed=seed)

    def yaw_corridor(self) -> Any:
        """The yaw corridor every edge keeps to (None for "free"; planners/sampling.py)."""
        from sensiplan.planners.sampling import mode_turn, yaw_corridor

        turn = mode_turn(self) if self.yaw in ("velocity", "goal") else None
        return yaw_corridor(self.yaw, self.start, self.goal, turn)


class TreeSampler(abc.ABC):
    """Where a tree planner draws its random states. Only ``sample`` is required; the other
    methods are the hooks of guided sampling (``planners.sampling.ModeSampler``), and their
    defaults leave a planner exactly as the paper states it. A sampler that is not a
    TreeSampler (the paper's ``steering.StateSampler``, a ``sampler_factory``'s) is wrapped in
    ``PlainSampler``."""

    @abc.abstractmethod
    def sample(self) -> Any:
        """One random state: a FlatState or a 12-vector."""

    def inform(self, best_cost_s: float) -> None:  # noqa: B027 (a hook: nothing by default)
        """The best solution's duration [s] (inf without one), before each draw."""

    def observe(self, tree: Tree) -> None:  # noqa: B027 (a hook: nothing by default)
        """The tree, before each draw (frontier draws)."""

    def guide_connections(self) -> tuple[int, int]:
        """(edges per chain of guide connections, edges prescreened ahead); (0, 1): none."""
        return 0, 1

    def infeasibility(self) -> str | None:
        """Why no path from the start to the goal can exist, where the sampler has proven it
        (``ModeSampler``: ``planners.guide.passes_nowhere``); None otherwise. The planner then
        returns ``infeasible`` before its first iteration."""
        return None

    def connection_target(self, flat: np.ndarray, range_s: float | None = None
                          ) -> np.ndarray | None:
        """The guide waypoint a node at ``flat`` (12,) connects to, None for none."""
        return None

    def goal_segment_free(self, flat: np.ndarray) -> bool:
        """Whether a screened goal connection from ``flat`` is worth steering."""
        return True

    def goal_edge_free(self, edge: DesiredTrajectory) -> bool:
        """Whether a screened, steered goal edge is worth checking."""
        return True

    def statistics(self) -> dict[str, Any] | None:
        """Counters for the planner's stats["sampler"], None for none."""
        return None


@dataclass(frozen=True)
class PlainSampler(TreeSampler):
    """Any object with ``sample()`` as a TreeSampler without guided-sampling hooks."""

    states: Any

    def sample(self) -> Any:
        return self.states.sample()


@dataclass
class Node:
    """A tree node: a flat state, its parent and the edge that reaches it.

    index: position in the tree; parent: parent index (-1 at the root); edge: the desired
    trajectory from the parent (None at the root); cost_s: spline time from the root [s];
    state: the estimator's opaque NodeState at this node; children: child indices; alive: False
    once pruned (SARRT cuts) - dead nodes are never neighbours again.
    """

    index: int
    flat: np.ndarray
    parent: int
    edge: DesiredTrajectory | None
    cost_s: float
    state: NodeState
    children: list[int] = field(default_factory=list)
    alive: bool = True
    is_goal: bool = False


class Tree:
    """Nodes plus a growing (N, 12) array of their flat states for vectorised neighbour queries.

    bound: the steering's ``TravelBound``, for a ``NeighbourFilter`` (``ordered_by_bound``);
    None sweeps every node instead. Both give the same answers.
    """

    def __init__(self, bound: TravelBound | None = None) -> None:
        self.nodes: list[Node] = []
        self._flats = np.zeros((64, FLAT_DIM))
        self._alive = np.zeros(64, dtype=bool)
        self._searchable = np.zeros(64, dtype=bool)
        self.neighbour_filter = NeighbourFilter(bound) if bound is not None else None

    def __len__(self) -> int:
        return len(self.nodes)

    @property
    def num_alive(self) -> int:
        return int(self._alive[: len(self.nodes)].sum())

    def add(
        self,
        flat: np.ndarray,
        parent: int,
        edge: DesiredTrajectory | None,
        state: NodeState,
        *,
        is_goal: bool = False,
    ) -> Node:
        """Append a node (searchable as a neighbour unless it is the goal)."""
        index = len(self.nodes)
        if index >= len(self._flats):
            grow = len(self._flats)
            self._flats = np.concatenate([self._flats, np.zeros((grow, FLAT_DIM))])
            self._alive = np.concatenate([self._alive, np.zeros(grow, dtype=bool)])
            self._searchable = np.concatenate([self._searchable, np.zeros(grow, dtype=bool)])
        cost = 0.0 if parent < 0 else self.nodes[parent].cost_s + float(edge.duration_s)
        node = Node(index, np.asarray(flat, float), parent, edge, cost, state, is_goal=is_goal)
        self.nodes.append(node)
        self._flats[index] = node.flat
        self._alive[index] = True
        self._searchable[index] = not is_goal
        if parent >= 0:
            self.nodes[parent].children.append(index)
        return node

    def searchable_indices(self) -> np.ndarray:
        """Indices of alive, non-goal nodes."""
        n = len(self.nodes)
        return np.flatnonzero(self._alive[:n] & self._searchable[:n])

    def ordered_by_bound(
        self,
        query: np.ndarray,
        lower_bounds: LowerBounds,
        towards: bool,
        limit: float = math.inf,
    ) -> Iterator[tuple[int, float]]:
        """(node, lower bound) of the alive, non-goal nodes whose lower bound is <= ``limit``,
        in (bound, node index) order, lazily.

        query (12,): the flat state the bounds are taken to (``towards``: duration(node ->
        query)) or from (duration(query -> node)). lower_bounds: node indices -> their lower
        bounds [s] in that direction. With the filter only nodes near the query are
        evaluated; without it every node is (the sweep); same sequence.
        """
        n = len(self.nodes)
        if self.neighbour_filter is None:
            indices = self.searchable_indices()
            bounds = lower_bounds(indices) if len(indices) else np.zeros(0)
            inside = bounds <= limit
            indices, bounds = indices[inside], bounds[inside]
            for position in lower_bound_order(indices, bounds):
                yield int(indices[position]), float(bounds[position])
            return
        self.neighbour_filter.sync(self._flats, n)
        usable = self._alive[:n] & self._searchable[:n]
        yield from self.neighbour_filter.ordered(query, usable, lower_bounds, towards, limit)

    def flats(self, indices: np.ndarray) -> np.ndarray:
        return self._flats[indices]

    def path_to(self, index: int) -> list[int]:
        """Node indices from the root to ``index``."""
        path = []
        while index >= 0:
            path.append(index)
            index = self.nodes[index].parent
        return path[::-1]

    def subtree(self, index: int) -> list[int]:
        """``index`` and its alive descendants, parents before children (breadth first)."""
        order = [index]
        head = 0
        while head < len(order):
            order.extend(c for c in self.nodes[order[head]].children if self.nodes[c].alive)
            head += 1
        return order

    def kill_subtree(self, index: int) -> int:
        """Prune ``index`` and its subtree; returns how many nodes were removed."""
        removed = self.subtree(index)
        parent = self.nodes[index].parent
        if parent >= 0:
            self.nodes[parent].children.remove(index)
        for i in removed:
            self.nodes[i].alive = False
            self._alive[i] = False
        return len(removed)

    def reparent(self, index: int, parent: int, edge: DesiredTrajectory, state: NodeState) -> None:
        """Give ``index`` a new parent and edge, and update the costs of its subtree."""
        node = self.nodes[index]
        if node.parent >= 0:
            self.nodes[node.parent].children.remove(index)
        node.parent = parent
        node.edge = edge
        node.state = state
        self.nodes[parent].children.append(index)
        for i in self.subtree(index):
            n = self.nodes[i]
            n.cost_s = self.nodes[n.parent].cost_s + float(n.edge.duration_s)


class PlannerStatus(StrEnum):
    """How a ``solve`` ended, in the words of OMPL's ``ompl::base::PlannerStatus`` (README).

    exact_solution: a path reaching the goal state exactly; timeout: the time or iteration
    limit came first; invalid_start / invalid_goal: the start / goal state itself fails the
    planner's stateless check; infeasible: the sampler proved before the first iteration that
    no path for the robot box exists (``TreeSampler.infeasibility``; guided sampling only,
    where no guide was found: ``planners.guide.passes_nowhere``). approximate_solution is never
    returned by these planners (the goal connection is exact) but belongs to the vocabulary,
    e.g. of OMPL benchmark logs.
    """

    EXACT_SOLUTION = "exact_solution"
    APPROXIMATE_SOLUTION = "approximate_solution"
    TIMEOUT = "timeout"
    INVALID_START = "invalid_start"
    INVALID_GOAL = "invalid_goal"
    INFEASIBLE = "infeasible"


#: Status words of earlier result files and the status each one now is.
LEGACY_STATUS: dict[str, PlannerStatus] = {
    "solved": PlannerStatus.EXACT_SOLUTION,
    "failed": PlannerStatus.TIMEOUT,  # the iteration limit (OMPL: any termination condition)
}


def planner_status(word: str) -> PlannerStatus:
    """The PlannerStatus of a status word, today's or a legacy one (ValueError otherwise)."""
    return LEGACY_STATUS.get(word) or PlannerStatus(word)


@dataclass
class PlannerResult:
    """What ``solve`` returns.

    status: a ``PlannerStatus`` (exact_solution, timeout, invalid_start, invalid_goal,
    infeasible).
    trajectory: the desired trajectory from start to goal (None unless solved).
    path: node indices root -> goal; edges: the desired trajectory of each path edge.
    planning_time_s: wall time of ``solve`` [s] less the JIT compilation inside it (in
    ``stats["jit_compile_time_s"]``); cost_s: trajectory duration [s] (inf if unsolved).
    stats: counters (edge evaluations, estimator time, rewires, cuts, ...).
    """

    status: str
    trajectory: DesiredTrajectory | None
    path: list[int]
    edges: list[DesiredTrajectory]
    iterations: int
    tree_size: int
    planning_time_s: float
    cost_s: float
    reason: str
    stats: dict[str, Any] = field(default_factory=dict)
    cost_history: list[tuple[float, float]] = field(default_factory=list)

    @property
    def solved(self) -> bool:
        return self.status == PlannerStatus.EXACT_SOLUTION

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no arrays)."""
        return {
            "status": self.status,
            "reason": self.reason,
            "planning_time_s": self.planning_time_s,
            "iterations": self.iterations,
            "tree_size": self.tree_size,
            # rounded to 1e-9 s: a sum of sample intervals carries float noise (15.799999...)
            "duration_s": round(self.cost_s, 9) if math.isfinite(self.cost_s) else None,
            "path_nodes": len(self.path),
            "stats": self.stats,
            "cost_history": [[t, c] for t, c in self.cost_history],
        }


#: Progress callback: (iterations, alive tree size, elapsed seconds, best cost or inf).
ProgressCallback = Callable[[int, int, float, float], None]


# ----------------------------------------------------------------------------------------------
# The planner base class
# ----------------------------------------------------------------------------------------------


#: ``TreeParameters.neighbor_search`` values.
NEIGHBOR_SEARCHES = ("filter", "sweep")


@dataclass(frozen=True)
class TreeParameters:
    """Parameters shared by the tree planners.

    range_s: extension range, spline time [s] (paper: 1 s). goal_bias: probability of sampling the
    goal (paper: 0.05). nearest_candidates: nodes whose exact steering duration is computed after
    the lower-bound prefilter. connect_goal: attempt the exact goal connection from every new node.
    max_goal_connection_s: goal connections longer than this spline time [s] are not attempted.
    prescreen: screen edges with the cheap nominal check (desired states, robot shape) before the
    estimator runs; it only ever rejects, so robustness is unaffected. seed: all random draws.
    neighbor_search: "filter" ranks nodes by the steering lower bound evaluated only where a
    cheaper travel bound cannot rule them out (``planners/neighbours.py``; steering methods with
    another lower bound are swept), "sweep" evaluates it on every node; both return the same
    neighbours, so the same tree.
    """

    range_s: float = 1.0
    goal_bias: float = 0.05
    nearest_candidates: int = 4
    connect_goal: bool = True
    max_goal_connection_s: float = 12.0
    prescreen: bool = True
    seed: int = 0
    neighbor_search: str = "filter"

    def __post_init__(self) -> None:
        if not self.range_s > 0:
            raise ValueError(f"range_s must be > 0 s, got {self.range_s}")
        if not 0.0 <= self.goal_bias <= 1.0:
            raise ValueError(f"goal_bias must be in [0, 1], got {self.goal_bias}")
        if self.nearest_candidates < 1:
            raise ValueError(f"nearest_candidates must be >= 1, got {self.nearest_candidates}")
        if self.neighbor_search not in NEIGHBOR_SEARCHES:
            raise ValueError(
                f"neighbor_search must be one of {', '.join(NEIGHBOR_SEARCHES)}, "
                f"got {self.neighbor_search!r}"
            )


class TreePlanner:
    """Shared machinery: tree, sampling, nearest neighbour, extension, goal connection.

    Subclasses implement ``_iterate`` (one planner iteration) and may override ``_on_goal``.
    """

    name: ClassVar[str] = "tree"
    Parameters: ClassVar[type] = TreeParameters
    Node: ClassVar[type] = Node

    def __init__(
        self,
        problem: PlanningProblem,
        estimator: TubeEstimator,
        parameters: TreeParameters | None = None,
        *,
        prescreen_estimator: TubeEstimator | None = None,
    ) -> None:
        self.problem = problem
        self.estimator = estimator
        self.parameters = parameters if parameters is not None else self.Parameters()
        if not isinstance(self.parameters, self.Parameters):
            raise TypeError(
                f"{type(self).__name__} takes {self.Parameters.__name__}, "
                f"got {type(self.parameters).__name__}"
            )
        same = prescreen_estimator is None or prescreen_estimator is estimator
        self.prescreen_estimator = (
            None if same or not self.parameters.prescreen else (prescreen_estimator)
        )
        self._start = flat_vector(problem.start)
        self._goal = flat_vector(problem.goal)
        self._yaw_corridor = problem.yaw_corridor()
        self.clear()

    # -- state ---------------------------------------------------------------------------------

    def clear(self) -> None:
        """Forget the tree and restart every random generator from the seed."""
        bound = None
        if self.parameters.neighbor_search == "filter":
            bound = TravelBound.for_steering(self.problem.steering)
        self.tree = Tree(bound)
        seed = int(self.parameters.seed)
        seeds = np.random.SeedSequence(seed).generate_state(2)
        self.rng = np.random.default_rng(int(seeds[0]))
        sampler = self.problem.make_sampler(int(seeds[1]))
        self.sampler: TreeSampler = (
            sampler if isinstance(sampler, TreeSampler) else PlainSampler(sampler))
        self.goal_index = -1
        self.iterations = 0
        self._best_by_iteration: list[float] = []  # best cost [s] after every iteration
        self.stats: dict[str, Any] = {
            "edge_evaluations": 0,
            "estimator_calls": 0,
            "estimator_time_s": 0.0,
            "prescreen_rejections": 0,
            "steer_failures": 0,
            "yaw_rejections": 0,
            "rejection_reasons": {},
            "goal_attempts": 0,
            "goal_screened": 0,
            "guide_connections": 0,
            "guide_connections_valid": 0,
            "lower_bound_evaluations": 0,
        }
        self.cost_history: list[tuple[float, float]] = []
        self._root_ready = False
        self._planned_before_s = 0.0  # planning time of the earlier solve calls on this tree
        self._solving = False
        self._in_iteration = False  # False: the start's connection to the goal before them

    def _ensure_root(self) -> None:
        if not self._root_ready:
            self.tree.add(self._start, -1, None, self.estimator.root(self.problem.start))
            self._root_ready = True

    # -- estimator access ----------------------------------------------------------------------

    def _evaluate(
        self,
        parents: Sequence[int],
        edges: Sequence[DesiredTrajectory],
        states: Sequence[NodeState] | None = None,
        prescreened: Sequence[EdgeResult] | None = None,
    ) -> list[EdgeResult]:
        """Evaluate edges from tree nodes (or from given parent states), with the prescreen
        (``prescreened``: its verdicts on these edges, computed beforehand)."""
        if not edges:
            return []
        parent_states = (
            [self.tree.nodes[p].state for p in parents] if states is None else list(states)
        )
        results: list[EdgeResult | None] = [None] * len(edges)
        todo = list(range(len(edges)))
        if self.prescreen_estimator is not None:
            screened = (
                self.prescreen_estimator.evaluate([None] * len(edges), list(edges))
                if prescreened is None else list(prescreened)
            )
            todo = []
            for i, verdict in enumerate(screened):
                if verdict.valid:
                    todo.append(i)
                else:
                    results[i] = EdgeResult(
                        False, None, "prescreen:" + verdict.reason, verdict.first_invalid_sample
                    )
                    self.stats["prescreen_rejections"] += 1
        if todo:
            started = time.perf_counter()
            verdicts = self.estimator.evaluate(
                [parent_states[i] for i in todo], [edges[i] for i in todo]
            )
            self.stats["estimator_time_s"] += time.perf_counter() - started
            self.stats["estimator_calls"] += 1
            self.stats["edge_evaluations"] += len(todo)
            for i, verdict in zip(todo, verdicts, strict=True):
                results[i] = verdict
        reasons = self.stats["rejection_reasons"]
        for result in results:
            if not result.valid:  # what refuses the edges (a stall's diagnosis)
                reasons[result.reason] = reasons.get(result.reason, 0) + 1
        return results  # type: ignore[return-value]

    # -- sampling and neighbours ---------------------------------------------------------------

    def _sample(self) -> np.ndarray:
        if self.rng.random() < self.parameters.goal_bias:
            return self._goal.copy()
        self.sampler.inform(self._best_cost())  # informed sampling needs the best cost
        self.sampler.observe(self.tree)  # frontier draws read the tree's nodes
        return flat_vector(self.sampler.sample())

    def _lower_bounds_to(self, target: np.ndarray, indices: np.ndarray) -> np.ndarray:
        """Lower bounds of duration(node -> target) for the given nodes (time-reversal trick)."""
        steering = self.problem.steering
        self.stats["lower_bound_evaluations"] += len(indices)
        return np.asarray(
            steering.duration_lower_bound(
                time_reversed(target), time_reversed(self.tree.flats(indices))
            ),
            dtype=float,
        )

    def _lower_bounds_from(self, source: np.ndarray, indices: np.ndarray) -> np.ndarray:
        """Lower bounds of duration(source -> node) for the given nodes."""
        self.stats["lower_bound_evaluations"] += len(indices)
        return np.asarray(
            self.problem.steering.duration_lower_bound(source, self.tree.flats(indices)),
            dtype=float,
        )

    def _duration(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(self.problem.steering.duration(a, b))

    def _by_lower_bound(
        self, point: np.ndarray, towards: bool, limit: float = math.inf
    ) -> Iterator[tuple[int, float]]:
        """(node, lower bound) in (bound, index) order, bound <= limit, lazily: bounds of
        duration(node -> point) if ``towards``, else of duration(point -> node)."""
        if towards:
            return self.tree.ordered_by_bound(
                point, lambda indices: self._lower_bounds_to(point, indices), True, limit
            )
        return self.tree.ordered_by_bound(
            point, lambda indices: self._lower_bounds_from(point, indices), False, limit
        )

    def _nearest(self, target: np.ndarray) -> int:
        """The alive node with the smallest steering duration to ``target`` (-1 if none): exact
        durations of the ``nearest_candidates`` first nodes in (lower bound, index) order, the
        first smallest wins (steering durations lie on the 0.05 s grid, so ties are common and
        must fall the same way with the sweep and the index)."""
        k = self.parameters.nearest_candidates
        candidates = [i for i, _ in itertools.islice(self._by_lower_bound(target, True), k)]
        if not candidates:
            return -1
        durations = [self._duration(self.tree.nodes[i].flat, target) for i in candidates]
        best = int(np.argmin(durations))
        if not math.isfinite(durations[best]):
            return -1
        return int(candidates[best])

    def _steer(self, a: np.ndarray, b: np.ndarray) -> DesiredTrajectory | None:
        trajectory = self.problem.steering.steer(a, b)
        if trajectory is None or trajectory.num_samples < 2:
            self.stats["steer_failures"] += 1
            return None
        if self._yaw_corridor is not None and not self._yaw_corridor.admits(trajectory):
            self.stats["yaw_rejections"] += 1  # the yaw mode's corridor (planners/sampling.py)
            return None
        return trajectory

    # -- goal ----------------------------------------------------------------------------------

    def _goal_edge(self, index: int) -> DesiredTrajectory | None:
        """The exact steered edge from node ``index`` to the goal, or None."""
        node = self.tree.nodes[index]
        if same_flat_state(node.flat, self._goal):
            return None
        edge = self._steer(node.flat, self._goal)
        if edge is None or edge.duration_s > self.parameters.max_goal_connection_s:
            return None
        return edge

    def _try_connect_goal(self, indices: Sequence[int], screened: bool = False) -> bool:
        """Attempt the exact goal connection from each node (one batched evaluation).

        The shortest valid connection becomes the goal node; True when one was found.
        screened: the nodes come from guide connections (``_connect_along_guide``), and a
        goal edge that the sampler's ``goal_segment_free`` (the straight segment, before
        steering) or ``goal_edge_free`` refuses (a sample of it in a blocked voxel of the
        guide's free-space grid) is not attempted (``stats["goal_screened"]``);
        the paper's goal connection from extension nodes is never screened.
        """
        for index in indices:
            if same_flat_state(self.tree.nodes[index].flat, self._goal):
                self._set_goal(index)
                return True
        if screened:  # before steering: the straight segment to the goal
            kept_indices = [i for i in indices
                            if self.sampler.goal_segment_free(self.tree.nodes[i].flat)]
            self.stats["goal_screened"] += len(indices) - len(kept_indices)
            indices = kept_indices
        candidates = [(i, e) for i in indices if (e := self._goal_edge(i)) is not None]
        if screened and candidates:
            kept = [(i, e) for i, e in candidates if self.sampler.goal_edge_free(e)]
            self.stats["goal_screened"] += len(candidates) - len(kept)
            candidates = kept
        if not candidates:
            return False
        self.stats["goal_attempts"] += len(candidates)
        verdicts = self._evaluate([i for i, _ in candidates], [e for _, e in candidates])
        valid = [
            (self.tree.nodes[i].cost_s + e.duration_s, i, e, v.child)
            for (i, e), v in zip(candidates, verdicts, strict=True)
            if v.valid
        ]
        if not valid:
            return False
        _, parent, edge, child = min(valid, key=lambda item: item[0])
        goal = self.tree.add(self._goal, parent, edge, child, is_goal=True)
        self._set_goal(goal.index)
        return True

    def _set_goal(self, index: int) -> None:
        self.goal_index = index
        self.tree.nodes[index].is_goal = True
        self.tree._searchable[index] = False

    # -- the loop ------------------------------------------------------------------------------

    def _extension_edge(
        self, target: np.ndarray
    ) -> tuple[int, DesiredTrajectory, np.ndarray] | None:
        """Nearest node, the steered edge towards ``target`` cut at the range, and its end."""
        near = self._nearest(target)
        if near < 0:
            return None
        start = self.tree.nodes[near].flat
        trajectory = self._steer(start, target)
        if trajectory is None:
            return None
        edge, end, _ = truncate_edge(
            trajectory, self.parameters.range_s, self.problem.steering.cut_points(trajectory)
        )
        return near, edge, end

    def _extend_many(self, targets: Sequence[np.ndarray]) -> list[int]:
        """RRT extensions towards each target (all edges in one batched evaluation, nearest
        neighbours taken in the tree as it was before this batch). New node indices."""
        candidates = [c for t in targets if (c := self._extension_edge(t)) is not None]
        if not candidates:
            return []
        verdicts = self._evaluate([c[0] for c in candidates], [c[1] for c in candidates])
        added = []
        for (near, edge, end), verdict in zip(candidates, verdicts, strict=True):
            if verdict.valid:
                node = self.tree.add(end, near, edge, verdict.child)
                if same_flat_state(end, self._goal) and self.goal_index < 0:
                    self._set_goal(node.index)
                added.append(node.index)
        return added

    def _connect_along_guide(self, index: int) -> list[int]:
        """Connection attempts from a new node along the sampler's guide (guided sampling,
        ``SamplingOptions.guide_connections``; planners/sampling.py): up to that many times,
        steer from the newest node towards ``sampler.connection_target`` (a guide waypoint
        ahead of it), cut at the range, evaluate it like an extension and, if valid, add the
        node and attempt the goal connection from it; stop at the first refused edge, at no
        target or at the goal. Returns the nodes added (the goal node excluded).

        The desired edges of a chain do not depend on the estimator's verdicts, so with a
        prescreen and ``SamplingOptions.prescreen_ahead`` = k > 1 the next k edges are steered
        ahead and prescreened in one batched call (``_guide_chain``), then evaluated one by
        one as before: the same edges, checks and tree, fewer prescreen calls (the edges
        steered beyond where the chain stops are dropped)."""
        target_of = self.sampler.connection_target
        count, ahead = self.sampler.guide_connections()
        added: list[int] = []
        if count <= 0:
            return added
        ahead = ahead if self.prescreen_estimator is not None and ahead > 1 else 1
        queue: list[tuple[DesiredTrajectory, np.ndarray, EdgeResult | None]] = []
        ended = False  # the chain's edges ahead stopped at no target or a steering failure
        for attempt in range(count):
            if self.goal_index >= 0:
                break
            if not queue:
                if ended:
                    break
                queue, ended = self._guide_chain(
                    self.tree.nodes[index].flat, min(ahead, count - attempt), target_of
                )
                if not queue:
                    break
            edge, end, screen = queue.pop(0)
            self.stats["guide_connections"] += 1
            verdict = self._evaluate(
                [index], [edge], prescreened=None if screen is None else [screen]
            )[0]
            if not verdict.valid:
                break
            self.stats["guide_connections_valid"] += 1
            index = self.tree.add(end, index, edge, verdict.child).index
            added.append(index)
            if self.parameters.connect_goal and self._try_connect_goal([index], screened=True):
                break
        return added

    def _guide_chain(
        self, flat: np.ndarray, count: int, target_of: Callable[..., Any]
    ) -> tuple[list[tuple[DesiredTrajectory, np.ndarray, EdgeResult | None]], bool]:
        """The next ``count`` edges of a guide-connection chain from ``flat`` (each steered
        towards ``target_of(end of the previous one)``, cut at the range) with their prescreen
        verdicts (one batched call; None for a single edge, which ``_evaluate`` prescreens),
        and whether the chain ended before ``count`` edges (no target, steering refused)."""
        chain: list[tuple[DesiredTrajectory, np.ndarray]] = []
        ended = False
        for _ in range(count):
            target = target_of(flat, self.parameters.range_s)
            trajectory = None if target is None else self._steer(flat, target)
            if trajectory is None:
                ended = True
                break
            edge, flat, _ = truncate_edge(
                trajectory, self.parameters.range_s, self.problem.steering.cut_points(trajectory)
            )
            chain.append((edge, flat))
        if len(chain) <= 1 or self.prescreen_estimator is None:
            return [(edge, end, None) for edge, end in chain], ended
        verdicts = self.prescreen_estimator.evaluate([None] * len(chain), [e for e, _ in chain])
        self.stats["guide_prescreen_batches"] = self.stats.get("guide_prescreen_batches", 0) + 1
        return [(edge, end, v) for (edge, end), v in zip(chain, verdicts, strict=True)], ended

    def _iterate(self) -> None:
        raise NotImplementedError

    def _solution_ready(self) -> bool:
        """Whether the tree holds a solution the planner accepts (the goal is in it; SARRT also
        checks it robustly here)."""
        return self.goal_index >= 0

    def _best_cost(self) -> float:
        return self.tree.nodes[self.goal_index].cost_s if self.goal_index >= 0 else math.inf

    def solve(
        self,
        time_limit_s: float = 120.0,
        max_iterations: int | None = None,
        progress: ProgressCallback | None = None,
        stop: TerminationCondition | None = None,
    ) -> PlannerResult:
        """Grow the tree until a termination condition holds: the planner's own rule
        (``default_stop``), ``stop`` (any composition of `planners.termination` conditions),
        ``time_limit_s`` [s] of planning time or ``max_iterations`` iterations, checked in that
        order before every iteration. Planning time is wall time less the JAX compilation
        inside ``solve`` (a shape no warm-up compiled; reported as
        ``stats["jit_compile_time_s"]``), the same measure as the result's planning_time_s, so
        a compilation never uses the limit up. Calling it again continues the same tree:
        ``time_limit_s`` is this call's planning time, ``max_iterations`` the tree's iterations
        over all calls (``iterations`` of the result), and ``cost_history`` keeps its times on
        the tree's planning clock (``planning_clock_s``)."""
        if not time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0, got {time_limit_s}")
        rules: list[TerminationCondition] = [self.default_stop()]
        if stop is not None:
            rules.append(stop)
        rules.append(TimeLimit(float(time_limit_s)))
        if max_iterations is not None:
            rules.append(IterationLimit(int(max_iterations)))
        stop_rule = AnyOf(tuple(rules))
        compiled_before = compile_seconds()
        started = time.perf_counter()
        self._solve_started = started
        self._compiled_before = compiled_before
        self._solving = True
        self._time_limit_s = float(time_limit_s)
        if not self._root_ready:
            invalid = self._invalid_endpoint()
            reason = self.sampler.infeasibility() if invalid is None else None
            if reason is not None:
                invalid = (PlannerStatus.INFEASIBLE, reason)
            if invalid is not None:
                compiled = compile_seconds() - compiled_before
                self._solving = False
                return self._result(*invalid, time.perf_counter() - started - compiled)
        self._ensure_root()
        last_report = -1.0
        if self.parameters.connect_goal and self.goal_index < 0 and len(self.tree) == 1:
            self._try_connect_goal([0])
            self._after_iteration()
        while True:
            elapsed = time.perf_counter() - started - (compile_seconds() - compiled_before)
            state = PlannerProgress(
                self.iterations, elapsed, self._solution_ready(), self._best_by_iteration
            )
            condition, reason = stop_rule.first(state)
            if condition is not None:
                status = (
                    self._status_at_limit() if condition.is_limit else PlannerStatus.EXACT_SOLUTION
                )
                break
            self._in_iteration = True
            self._iterate()
            self._in_iteration = False
            self.iterations += 1
            self._after_iteration()
            self._best_by_iteration.append(self._best_cost())
            if progress is not None and elapsed - last_report >= 0.2:
                last_report = elapsed
                progress(self.iterations, self.tree.num_alive, elapsed, self._best_cost())
        # JIT compilation inside the loop (a shape no warm-up compiled) is reported, not counted.
        compiled = compile_seconds() - compiled_before
        self.stats["jit_compile_time_s"] = self.stats.get("jit_compile_time_s", 0.0) + compiled
        planning_time = time.perf_counter() - started - compiled
        self._planned_before_s += planning_time
        self._solving = False
        if progress is not None:
            progress(self.iterations, self.tree.num_alive, planning_time, self._best_cost())
        return self._result(status, reason, planning_time)

    def planning_clock_s(self) -> float:
        """Planning time of this tree so far [s]: the earlier ``solve`` calls' and this one's,
        JAX compilation inside them excluded (the clock of ``cost_history`` and of the first
        solution's time, which so never go back when ``solve`` is called again)."""
        if not self._solving:
            return self._planned_before_s
        compiled = compile_seconds() - self._compiled_before
        return self._planned_before_s + time.perf_counter() - self._solve_started - compiled

    def default_stop(self) -> TerminationCondition:
        """The planner's own termination rule (RRT family: the first solution)."""
        return SolutionFound()

    def _status_at_limit(self) -> PlannerStatus:
        """At a time or iteration limit: an exact solution if the goal is in the tree (RRT*
        family), else timeout (OMPL's word for any termination condition)."""
        return PlannerStatus.EXACT_SOLUTION if self.goal_index >= 0 else PlannerStatus.TIMEOUT

    def _invalid_endpoint(self) -> tuple[PlannerStatus, str] | None:
        """(invalid_start or invalid_goal, reason) when the start or the goal state fails the
        stateless check (the prescreen, else the planner's own estimator when it is not path
        dependent: the robot shape at that desired state collides or leaves the workspace);
        None when both pass or the planner has no stateless check."""
        checker = self.prescreen_estimator
        if checker is None and not self.estimator.path_dependent:
            checker = self.estimator
        if checker is None:
            return None
        for status, flat in (
            (PlannerStatus.INVALID_START, self._start),
            (PlannerStatus.INVALID_GOAL, self._goal),
        ):
            verdict = checker.evaluate([None], [_state_trajectory(flat)])[0]
            if not verdict.valid:
                where = "start" if status == PlannerStatus.INVALID_START else "goal"
                return status, f"the {where} state fails the {checker.name} check " + (
                    f"({verdict.reason})")
        return None

    def _after_iteration(self) -> None:
        cost = self._best_cost()
        if math.isfinite(cost) and (not self.cost_history or cost < self.cost_history[-1][1]):
            self.cost_history.append((self.planning_clock_s(), cost))

    def _result(self, status: str, reason: str, planning_time: float) -> PlannerResult:
        path: list[int] = []
        edges: list[DesiredTrajectory] = []
        trajectory = None
        if status == PlannerStatus.EXACT_SOLUTION:
            path = self.tree.path_to(self.goal_index)
            edges = [self.tree.nodes[i].edge for i in path[1:]]
            trajectory = (
                DesiredTrajectory.concatenate(edges) if edges else _resting_trajectory(self._start)
            )
        stats = dict(self.stats)
        stats["nodes_created"] = len(self.tree)
        sampler_stats = self.sampler.statistics()
        if sampler_stats is not None:
            stats["sampler"] = dict(sampler_stats)
        if self.tree.neighbour_filter is not None:
            stats["neighbor_filter"] = dict(self.tree.neighbour_filter.stats)
        return PlannerResult(
            status=status,
            trajectory=trajectory,
            path=path,
            edges=edges,
            iterations=self.iterations,
            tree_size=self.tree.num_alive,
            planning_time_s=planning_time,
            cost_s=self._best_cost() if status == PlannerStatus.EXACT_SOLUTION else math.inf,
            reason=reason,
            stats=stats,
            cost_history=list(self.cost_history),
        )

    def describe(self) -> dict[str, Any]:
        """Planner name, estimator name and parameters, for result files."""
        return {
            "planner": self.name,
            "estimator": self.estimator.name,
            "parameters": asdict(self.parameters),
        }


def _state_trajectory(flat: np.ndarray) -> DesiredTrajectory:
    """Two samples 0.05 s apart, both the flat state ``flat`` (velocity, acceleration and yaw
    rate kept, zero jerk): what a per-sample check sees of that one state."""
    t = np.array([0.0, 0.05])
    return DesiredTrajectory(
        t_s=t,
        position=np.tile(flat[FLAT_POSITION], (2, 1)),
        velocity=np.tile(flat[FLAT_VELOCITY], (2, 1)),
        acceleration=np.tile(flat[FLAT_ACCELERATION], (2, 1)),
        jerk=np.zeros((2, 3)),
        yaw=np.full(2, flat[FLAT_YAW]),
        yaw_rate=np.full(2, flat[FLAT_YAW_RATE]),
        yaw_acceleration=np.full(2, flat[FLAT_YAW_ACC]),
    )


def _resting_trajectory(flat: np.ndarray) -> DesiredTrajectory:
    """Two samples 0.05 s apart at rest on ``flat`` (start already equals goal)."""
    t = np.array([0.0, 0.05])
    zeros = np.zeros((2, 3))
    return DesiredTrajectory(
        t_s=t,
        position=np.tile(flat[FLAT_POSITION], (2, 1)),
        velocity=zeros,
        acceleration=zeros,
        jerk=zeros,
        yaw=np.full(2, flat[FLAT_YAW]),
        yaw_rate=np.zeros(2),
        yaw_acceleration=np.zeros(2),
    )
