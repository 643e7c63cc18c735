"""Nearest neighbours with the neighbour filter (issue 14, item 4; planners/neighbours.py).

The filter must be sound (its travel bound never exceeds the steering lower bound, for both
steering methods) and give exactly the sweep's answers: the same (bound, index) order, the same
nearest node and near sets on random trees with killed subtrees and goal nodes, and the same
planner tree for the same seed.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from sensiplan.planners import PlanningProblem, build_planner, planner_parameters
from sensiplan.planners.core import EdgeResult, Tree, TubeEstimator, time_reversed
from sensiplan.planners.neighbours import TravelBound, certified, lower_bound_order
from sensiplan.planners.rrt_star import RRTStar
from sensiplan.scenes import load_scene
from sensiplan.steering import StateSampler, make_steering


def _window_problem(yaw: str | None = None) -> PlanningProblem:
    return PlanningProblem.from_scene(load_scene("window"), yaw=yaw)


def _edge_states(bounds, rng: np.random.Generator, count: int) -> np.ndarray:
    """States on the bounds: velocities at +-v_max with zero acceleration, accelerations at
    +-a_max with the velocity that can still brake, equal positions, yaw near +-pi."""
    states = np.zeros((count, 12))
    states[:, 0:3] = rng.uniform(-2.0, 2.0, (count, 3))
    states[:, 3] = rng.choice([-math.pi, math.pi - 1e-12, 0.0, 3.0], count)
    kind = rng.integers(0, 3, count)
    signs = rng.choice([-1.0, 1.0], (count, 4))
    states[kind == 0, 4:8] = (signs * bounds.v_max)[kind == 0]
    states[kind == 1, 8:12] = (signs * bounds.a_max)[kind == 1]
    states[kind == 1, 4:8] = -(signs * 0.5 * bounds.v_max)[kind == 1]
    states[kind == 2, 0:3] = 0.0  # same position as other kind-2 states
    return states


@pytest.mark.parametrize("method", ["kinospline", "ruckig"])
def test_lower_bound_is_at_least_the_travel_bound(method: str) -> None:
    """LB(a -> b) >= (1 - 1e-9) travel(a -> b) (up to rounding) and >= the brief's speed bound
    (1 - 1e-9) max_i |dp_i| / v_max_i, on random pairs (the paper's sampler: any velocity and
    acceleration) and on bound states, in both directions the planners use (node -> target
    with both states time-reversed, source -> node); the travel bound is close to LB."""
    bounds = load_scene("window").bounds
    steering = make_steering(method, bounds)
    travel = TravelBound.for_steering(steering)
    assert travel is not None
    sampler = StateSampler(np.full(3, -3.0), np.full(3, 3.0), bounds, seed=0)
    # 30 m apart the double integrator cruises at v_max (the room never gets there)
    far = StateSampler(np.full(3, -30.0), np.full(3, 30.0), bounds, seed=1)
    rng = np.random.default_rng(0)
    sources = np.concatenate(
        [sampler.sample_many(3000), _edge_states(bounds, rng, 1000), far.sample_many(1000)])
    nodes = np.concatenate(
        [sampler.sample_many(3000), _edge_states(bounds, rng, 1000), far.sample_many(1000)])
    for towards in (False, True):
        pairs = zip(sources, nodes, strict=True)
        if towards:  # how _lower_bounds_to asks: duration(node -> source)
            lower = np.array([
                steering.duration_lower_bound(time_reversed(s), time_reversed(n[None]))[0]
                for s, n in pairs
            ])
        else:
            lower = np.array([steering.duration_lower_bound(s, n[None])[0] for s, n in pairs])
        states = travel.states(nodes)
        bound = np.array([travel.between(states[i : i + 1], travel.states(s)[0], towards)[0]
                          for i, s in enumerate(sources)])
        assert np.all(np.isfinite(lower)) and np.all(np.isfinite(bound))
        assert np.all(lower >= (1 - 1e-9) * bound * (1 - 1e-8))
        assert np.all(lower >= certified(bound))  # what the filter relies on
        speed = np.max(np.abs(nodes[:, 0:3] - sources[:, 0:3]) / bounds.v_max[:3], axis=1)
        assert np.all(lower >= (1 - 1e-9) * speed * (1 - 1e-12))
        random_pairs = slice(0, 3000)
        # within 0.1 % of LB in the median (v_max is not reached 3 m apart)
        assert np.median(bound[random_pairs] / lower[random_pairs]) > 0.999
    # the brief's bound without the factor fails: cruising at v_max, LB = (1 - 1e-9) d / v_max
    cruise = np.zeros((2, 12))
    cruise[:, 4] = bounds.v_max[0]
    cruise[1, 0] = 2.0
    lower = steering.duration_lower_bound(cruise[0], cruise[1:])[0]
    assert lower < 2.0 / bounds.v_max[0]
    assert lower >= certified(2.0 / bounds.v_max[0])


def test_the_travel_bound_is_not_combined_across_terms() -> None:
    """LB takes the double integrator's minimum and the acceleration change time separately:
    here the double integrator needs 0.33 s, the acceleration change 0.45 s, so LB = 0.45 s,
    though no profile of 0.45 s exists (the next feasible duration is 1.22 s). The travel bound
    must stay at LB (a bound that searched from 0.45 s gave 1.22 s and lost nodes)."""
    steering = make_steering("kinospline", load_scene("window").bounds)
    travel = TravelBound.for_steering(steering)
    a, b = np.zeros(12), np.zeros(12)
    a[4], b[0], b[4], b[8] = -0.828116, -0.197028, -0.348708, 1.5
    lower = steering.duration_lower_bound(a, b[None])[0]
    bound = travel.pair(a[None], b[None])[0]
    assert lower == pytest.approx(0.4472136, abs=1e-6)
    assert certified(bound) <= lower and bound == pytest.approx(lower, rel=1e-8)


def test_other_lower_bounds_are_swept() -> None:
    """A steering method with its own lower bound gets no travel bound (the proof is about the
    shared one), so the planner sweeps."""
    steering = make_steering("kinospline", load_scene("window").bounds)

    class Tighter(type(steering)):
        def duration_lower_bound(self, start, goals):  # noqa: ANN001, ANN201
            return super().duration_lower_bound(start, goals)

    assert TravelBound.for_steering(steering) is not None
    assert TravelBound.for_steering(Tighter(steering.bounds)) is None
    assert TravelBound.for_steering(object()) is None
    with pytest.raises(ValueError, match="neighbor_search"):
        planner_parameters("rrt", neighbor_search="octree")


class _NoEdges(TubeEstimator):
    """An estimator the neighbour queries never call."""

    name = "none"
    path_dependent = False

    def root(self, start):  # noqa: ANN001, ANN201
        return None

    def evaluate(self, parents, edges):  # noqa: ANN001, ANN201
        return [EdgeResult(True, None) for _ in edges]


class _Edge:
    duration_s = 0.5


def _random_tree(tree: Tree, flats: np.ndarray, rng: np.random.Generator) -> None:
    """Nodes with random parents; every 50th a goal node (not searchable)."""
    for i, flat in enumerate(flats):
        parent = int(rng.integers(0, i)) if i else -1
        tree.add(flat, parent, _Edge() if i else None, None, is_goal=(i % 50 == 49))


@pytest.mark.parametrize("yaw", ["goal", "free"])
def test_index_orders_like_the_sweep_on_random_trees(yaw: str) -> None:
    """Random flats from the problem's sampler, random parents, goal nodes, killed subtrees
    (as SARRT cuts them), queries while the tree grows: the filter yields the sweep's (node,
    bound) sequence exactly, for the first few (nearest) and for every node within a radius
    (RRT*'s near set), evaluating far fewer lower bounds."""
    problem = _window_problem(yaw)
    steering = problem.steering
    sampler = problem.make_sampler(1)
    flats = np.array([sampler.sample().vector for _ in range(3000)])
    targets = np.array([sampler.sample().vector for _ in range(120)])
    rng = np.random.default_rng(2)
    swept, indexed = Tree(), Tree(TravelBound.for_steering(steering))
    parents_rng = [np.random.default_rng(3), np.random.default_rng(3)]
    evaluated = [0, 0]
    queries = 0
    for stop in (200, 500, 1400, 2000, 3000):
        for which, tree in enumerate((swept, indexed)):
            start = len(tree)
            for i in range(start, stop):
                parent = int(parents_rng[which].integers(0, i)) if i else -1
                tree.add(flats[i], parent, _Edge() if i else None, None, is_goal=(i % 50 == 49))
        for victim in rng.choice(np.arange(1, stop), 3, replace=False):
            for tree in (swept, indexed):
                if tree.nodes[victim].alive:
                    tree.kill_subtree(int(victim))
        for target in targets[rng.choice(len(targets), 30, replace=False)]:
            for towards in (True, False):
                def lower(indices, which, target=target, towards=towards):  # noqa: ANN001, ANN202
                    evaluated[which] += len(indices)
                    flats_ = swept.flats(indices)
                    if towards:
                        return steering.duration_lower_bound(
                            time_reversed(target), time_reversed(flats_))
                    return steering.duration_lower_bound(target, flats_)

                for limit in (math.inf, 0.6, 2.0):
                    want = 4 if math.isinf(limit) else None
                    a = list(itertools.islice(swept.ordered_by_bound(
                        target, lambda i: lower(i, 0), towards, limit), want))
                    b = list(itertools.islice(indexed.ordered_by_bound(
                        target, lambda i: lower(i, 1), towards, limit), want))
                    assert a == b, (stop, towards, limit)
                    queries += 1
    assert swept.num_alive < len(swept)  # some nodes were killed
    assert indexed.neighbour_filter.stats["expansions"] > 0  # later pools were needed too
    assert evaluated[1] < 0.5 * evaluated[0]  # and the index evaluated far fewer bounds


def test_lower_bound_order_breaks_ties_by_index() -> None:
    indices = np.array([7, 3, 9, 1])
    bounds = np.array([0.5, 0.5, 0.2, 0.5])
    assert indices[lower_bound_order(indices, bounds)].tolist() == [9, 1, 3, 7]


def test_planner_nearest_and_near_sets_equal_the_sweep() -> None:
    """Planner level (exact durations after the bound order): ``_nearest`` and RRT*'s
    ``_near`` in both directions give the same node / the same (node, duration) lists."""
    problem = _window_problem()
    sampler = problem.make_sampler(4)
    flats = np.array([sampler.sample().vector for _ in range(2000)])
    planners = [
        RRTStar(problem, _NoEdges(), planner_parameters("rrt-star", neighbor_search=search))
        for search in ("sweep", "filter")
    ]
    rng = np.random.default_rng(5)
    for planner in planners:
        _random_tree(planner.tree, flats, np.random.default_rng(6))
        planner.tree.kill_subtree(17)
    assert planners[0].tree.neighbour_filter is None
    assert planners[1].tree.neighbour_filter is not None
    for _ in range(40):
        target = sampler.sample().vector
        if rng.random() < 0.3:  # a node's own state (bound 0 to itself)
            target = flats[rng.integers(0, len(flats))].copy()
        nearest = [p._nearest(target) for p in planners]
        assert nearest[0] == nearest[1] >= 0
        for towards in (True, False):
            near = [p._near(target, towards) for p in planners]
            assert near[0] == near[1]
    sweep, index = (p.stats["lower_bound_evaluations"] for p in planners)
    assert index < 0.5 * sweep


@pytest.mark.parametrize("name", ["rrt-star", "rrt"])
def test_planner_with_the_index_grows_the_same_tree(name: str) -> None:
    """Same seed, window scene, iteration limit: the filter planner's tree equals the
    sweep's node for node (flat state, parent, cost), with the same solution, found after
    iteration 0 (the tree, not the root's direct connection, reached the goal). RRT draws
    with the paper's uniform sampler: the guided one reaches the window's goal within one or
    two iterations, before the tree is big enough to compare searches."""
    from sensiplan.dynamics import make_quadrotor_system
    from sensiplan.planners import EstimatorContext

    scene = load_scene("window")
    problem = PlanningProblem.from_scene(scene, sampling="uniform" if name == "rrt" else "guided")
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
    cache: dict = {}
    runs = []
    for search in ("sweep", "filter"):
        extra = {"convergence_iterations": 10**6} if name == "rrt-star" else {}
        parameters = planner_parameters(name, seed=3, neighbor_search=search, **extra)
        planner = build_planner(name, problem, context, parameters=parameters, estimators=cache)
        result = planner.solve(time_limit_s=120.0, max_iterations=160)
        runs.append((planner, result))
    (sweep, first), (index, second) = runs
    assert index.tree.neighbour_filter is not None and sweep.tree.neighbour_filter is None
    assert first.solved and second.solved
    assert first.iterations == second.iterations
    if name == "rrt-star":
        assert first.stats["first_solution_iteration"] > 0
    else:
        assert first.iterations > 1
    assert len(sweep.tree) == len(index.tree)
    for a, b in zip(sweep.tree.nodes, index.tree.nodes, strict=True):
        assert (a.parent, a.alive, a.is_goal) == (b.parent, b.alive, b.is_goal)
        np.testing.assert_array_equal(a.flat, b.flat)
        assert a.cost_s == b.cost_s
    assert first.path == second.path and first.cost_s == second.cost_s
    filtered, swept = (r.stats["lower_bound_evaluations"] for r in (second, first))
    if name == "rrt-star":  # 160 iterations: the tree outgrows the filter's first pool
        assert filtered < 0.5 * swept
    else:  # the first solution comes within a few dozen nodes, all in the first pool
        assert filtered <= swept
