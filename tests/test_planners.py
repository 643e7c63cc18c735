"""Tree planners and tube estimators (issue 4): every planner on an open and a wall-with-gap
scene, trajectory continuity and bounds, robust re-evaluation from scratch, rewire states, seeds.

Estimators are built once per scene (module cache) so each jitted edge check is traced once.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers import assert_close

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.planners import (
    PLANNERS,
    RRT,
    EstimatorContext,
    PlanningProblem,
    TubeEstimator,
    build_planner,
    make_estimator,
    planner_parameters,
)
from sensiplan.planners.core import time_reversed, truncate_edge
from sensiplan.scenes import scene_from_dict

JERK_MAX = None  # the scene bound (15 m/s^3 by default)


def _scene_dict(obstacles: list[dict], start: list[float], goal: list[float]) -> dict:
    return {
        "name": "test",
        "workspace": {"min": [-1.6, -1.2, 0.0], "max": [1.6, 1.2, 2.2]},
        "start": {"position": start},
        "goal": {"position": goal},
        "obstacles": obstacles,
    }


def _wall_with_gap(gap_z: tuple[float, float]) -> list[dict]:
    """A wall at x in [-0.05, 0.05] across the room, open for y in [-0.45, 0.45] and gap_z."""
    lo, hi = gap_z
    return [
        {"kind": "box", "center": [0.0, -0.825, 1.1], "half_extents": [0.05, 0.375, 1.1]},
        {"kind": "box", "center": [0.0, 0.825, 1.1], "half_extents": [0.05, 0.375, 1.1]},
        {"kind": "box", "center": [0.0, 0.0, lo / 2], "half_extents": [0.05, 0.45, lo / 2]},
        {"kind": "box", "center": [0.0, 0.0, (hi + 2.2) / 2],
         "half_extents": [0.05, 0.45, (2.2 - hi) / 2]},
    ]


SCENES = {
    "open": _scene_dict([], [-0.9, -0.3, 1.0], [0.9, 0.3, 1.1]),
    # start and goal behind the wall (y = 0.8): the direct edge hits it, so a tree through the
    # gap is needed (the solve test asserts iterations > 0)
    "gap": _scene_dict(_wall_with_gap((0.6, 1.5)), [-1.0, 0.8, 1.0], [1.0, 0.8, 1.1]),
}
_CACHE: dict[str, tuple] = {}


def setup(scene_name: str):
    """(scene, problem, context, estimator cache) of a test scene, built once."""
    if scene_name not in _CACHE:
        scene = scene_from_dict(SCENES[scene_name], f"<{scene_name}>")
        problem = PlanningProblem.from_scene(scene, jerk_max=JERK_MAX)
        context = EstimatorContext.from_scene(scene, system=make_quadrotor_system(), seed=0)
        _CACHE[scene_name] = (scene, problem, context, {})
    return _CACHE[scene_name]


def plan(name: str, scene_name: str, seed: int = 0, iterations: int = 400, **overrides):
    _, problem, context, estimators = setup(scene_name)
    if name.endswith("star"):
        overrides.setdefault("convergence_iterations", 15)
    parameters = planner_parameters(name, seed=seed, **overrides)
    planner = build_planner(name, problem, context, parameters=parameters, estimators=estimators)
    if "particles" in estimators:
        estimators["particles"].reseed(seed)
    # The iteration count is the budget; the time limit only guards against a hang (the first
    # plan of a cold compilation cache compiles its estimators inside the clock).
    return planner, planner.solve(time_limit_s=300.0, max_iterations=iterations)


def check_trajectory(traj, problem, edges) -> None:
    """Continuous through the edge junctions, from start to goal, within the steering bounds."""
    bounds = problem.bounds
    tol = 1e-6
    assert np.all(np.diff(traj.t_s) > 0) and np.all(np.diff(traj.t_s) <= 0.05 + 1e-9)
    assert_close(traj.position[0], problem.start.position, atol=1e-9, what="starts at start")
    assert_close(traj.position[-1], problem.goal.position, atol=1e-9, what="ends at goal")
    for previous, following in zip(edges[:-1], edges[1:], strict=True):
        for field in ("position", "velocity", "acceleration", "yaw", "yaw_rate"):
            assert_close(getattr(following, field)[0], getattr(previous, field)[-1], atol=1e-9,
                         what=f"{field} continuous at an edge junction")
    assert np.all(np.abs(traj.velocity) <= bounds.v_max[:3] * (1 + tol) + tol)
    assert np.all(np.abs(traj.acceleration) <= bounds.a_max[:3] * (1 + tol) + tol)
    assert np.all(np.abs(traj.jerk) <= bounds.j_max[:3] * (1 + tol) + tol)
    assert np.all(np.abs(traj.yaw_rate) <= bounds.v_max[3] * (1 + tol) + tol)
    # positions integrate the velocities (no jumps inside edges either)
    steps = np.linalg.norm(np.diff(traj.position, axis=0), axis=1)
    assert np.all(steps <= np.linalg.norm(bounds.v_max[:3]) * 0.05 + 1e-9)


@pytest.mark.parametrize("scene_name", ["open", "gap"])
@pytest.mark.parametrize("name", list(PLANNERS))
def test_planner_solves_and_trajectory_is_feasible(name: str, scene_name: str) -> None:
    _, problem, context, estimators = setup(scene_name)
    planner, result = plan(name, scene_name, iterations=40 if name.endswith("star") else 600)
    assert result.status == "exact_solution", result.reason
    if scene_name == "gap":
        assert result.iterations > 0, "the gap scene is solved by a search, not at once"
    assert result.cost_s == pytest.approx(result.trajectory.duration_s, abs=1e-9)
    check_trajectory(result.trajectory, problem, result.edges)
    # every planner's desired states avoid the wall with the real robot shape
    assert estimators["nominal"].evaluate([None], [result.trajectory])[0].valid


@pytest.mark.parametrize("name", ["r-sarrt", "sarrt", "r-sarrt-star"])
def test_robust_plan_passes_exact_check_from_scratch(name: str) -> None:
    _, problem, context, estimators = setup("gap")
    _, result = plan(name, "gap", seed=1, iterations=60 if name.endswith("star") else 600)
    assert result.solved, result.reason
    exact = estimators["exact"]
    whole = exact.evaluate([exact.root(problem.start)], [result.trajectory])[0]
    assert whole.valid, whole.reason
    # edge by edge from the root gives the same final state as the whole trajectory
    state = exact.root(problem.start)
    for edge in result.edges:
        verdict = exact.evaluate([state], [edge])[0]
        assert verdict.valid
        state = verdict.child
    assert_close(state.q, whole.child.q, rtol=1e-9, atol=1e-12, what="chained final state")
    assert_close(state.Pi, whole.child.Pi, rtol=1e-8, atol=1e-12, what="chained final Pi")


def test_randup_plan_passes_particle_check_from_scratch() -> None:
    _, problem, context, estimators = setup("gap")
    _, result = plan("randup-rrt", "gap", seed=2)
    assert result.solved
    particles = estimators["particles"]
    verdict = particles.evaluate([particles.root(problem.start)], [result.trajectory])[0]
    assert verdict.valid, verdict.reason
    assert verdict.child.q.shape == (particles.num_particles, 13)


def _rest_at(problem, offset) -> np.ndarray:
    state = problem.start.vector.copy()
    state[0:3] += np.asarray(offset, float)
    return state


def test_rewired_node_states_equal_fresh_resimulation() -> None:
    """A detour root -> A -> B -> D, then C near the root offers B a shorter way: the rewire is
    kept, and B's and D's stored states equal a fresh re-simulation from the root through C."""
    _, problem, context, estimators = setup("open")
    parameters = planner_parameters("r-sarrt-star", seed=0, neighbor_radius_s=4.0,
                                    max_neighbors=10)
    planner = build_planner("r-sarrt-star", problem, context, parameters=parameters,
                            estimators=estimators)
    planner._ensure_root()
    exact = estimators["exact"]
    tree = planner.tree

    def add(parent: int, offset) -> int:
        target = _rest_at(problem, offset)
        edge = problem.steering.steer(tree.nodes[parent].flat, target)
        verdict = exact.evaluate([tree.nodes[parent].state], [edge])[0]
        assert verdict.valid
        return tree.add(target, parent, edge, verdict.child).index

    a = add(0, [0.0, 0.5, 0.3])
    b = add(a, [0.5, 0.0, 0.0])
    d = add(b, [0.8, 0.1, 0.0])
    c = add(0, [0.25, 0.0, 0.0])
    old_state = tree.nodes[d].state
    planner._rewire(c)
    assert planner.stats["rewires_accepted"] >= 1
    assert tree.nodes[b].parent == c and tree.nodes[d].parent == b
    assert planner.rewired_nodes >= {b, d}
    assert np.max(np.abs(old_state.Pi - tree.nodes[d].state.Pi)) > 0, "states were updated"
    for index in (b, d):
        state = exact.root(problem.start)
        for i in tree.path_to(index)[1:]:
            verdict = exact.evaluate([state], [tree.nodes[i].edge])[0]
            assert verdict.valid
            state = verdict.child
        assert_close(tree.nodes[index].state.q, state.q, rtol=1e-9, atol=1e-12,
                     what=f"node {index} q")
        assert_close(tree.nodes[index].state.Pi, state.Pi, rtol=1e-8, atol=1e-12,
                     what=f"node {index} Pi")
        total = sum(tree.nodes[i].edge.duration_s for i in tree.path_to(index)[1:])
        assert tree.nodes[index].cost_s == pytest.approx(total, abs=1e-9)


def test_same_seed_same_plan() -> None:
    _, first = plan("r-sarrt", "gap", seed=5)
    _, second = plan("r-sarrt", "gap", seed=5)
    assert first.solved and second.solved
    assert first.iterations == second.iterations
    np.testing.assert_array_equal(first.trajectory.position, second.trajectory.position)
    _, other = plan("rrt", "open", seed=6)
    _, again = plan("rrt", "open", seed=6)
    np.testing.assert_array_equal(other.trajectory.position, again.trajectory.position)


def test_batched_evaluation_equals_single_edges() -> None:
    _, problem, context, estimators = setup("gap")
    exact = estimators.setdefault("exact", make_estimator("exact", context))
    steering = problem.steering
    start = problem.start.vector
    rng = np.random.default_rng(0)
    edges = []
    for _ in range(5):
        goal = start.copy()
        goal[0:3] += rng.uniform(-0.4, 0.4, 3)
        edges.append(steering.steer(start, goal))
    root = exact.root(problem.start)
    batched = exact.evaluate([root] * len(edges), edges)
    for edge, verdict in zip(edges, batched, strict=True):
        single = exact.evaluate([root], [edge])[0]
        assert single.valid == verdict.valid
        if single.valid:
            assert_close(verdict.child.q, single.child.q, rtol=1e-10, atol=1e-13)


def test_lazy_choose_parent_grows_the_same_tree_as_evaluating_every_candidate() -> None:
    """Candidates in cost order, the cheapest alone then 8 at a time (the default), choose the
    same parents as one batch of all of them: same nodes, parents and costs, fewer edges."""
    trees = {}
    for batches in ((1, 8), (16,)):
        planner, result = plan("r-sarrt-star", "gap", seed=2, iterations=40,
                               parent_batches=batches)  # fmt: skip
        nodes = planner.tree.nodes
        trees[batches] = (
            [n.parent for n in nodes], np.array([n.flat for n in nodes]),
            [n.cost_s for n in nodes], planner.stats, result,
        )  # fmt: skip
    lazy, full = trees[(1, 8)], trees[(16,)]
    assert lazy[0] == full[0] and lazy[2] == full[2]
    np.testing.assert_array_equal(lazy[1], full[1])
    assert lazy[4].cost_s == full[4].cost_s
    assert lazy[3]["choose_parent_candidates"] == full[3]["choose_parent_candidates"]
    assert full[3]["choose_parent_evaluated"] == full[3]["choose_parent_candidates"]
    assert lazy[3]["choose_parent_evaluated"] < full[3]["choose_parent_evaluated"]


def test_truncation_and_nearest_lower_bound() -> None:
    _, problem, _, _ = setup("open")
    steering = problem.steering
    start = problem.start.vector
    far = start.copy()
    far[0] += 2.0
    traj = steering.steer(start, far)
    edge, end, truncated = truncate_edge(traj, 1.0)
    assert truncated and edge.duration_s == pytest.approx(1.0, abs=1e-9)
    assert_close(end[0:3], traj.position[20], what="new node is the spline state at 1 s")
    # the time-reversal lower bound never exceeds the exact node -> target duration
    nodes = np.array([problem.make_sampler(i).sample().vector for i in range(8)])
    target = problem.make_sampler(99).sample().vector
    bounds = steering.duration_lower_bound(time_reversed(target), time_reversed(nodes))
    exact = np.array([steering.duration(n, target) for n in nodes])
    assert np.all(bounds <= exact + 1e-9)


def test_jerk_free_truncation_keeps_the_jerk_continuous() -> None:
    """Snap-bounded edges start and end with jerk 0; a cut at range_s with jerk != 0 would step
    it. The jerk-free cut lands on a zero-jerk sample at most range_s in (or the first after)."""
    from sensiplan.steering import StateSampler

    _, problem, _, _ = setup("open")
    steering = problem.steering
    assert steering.snap_bounded
    states = StateSampler([-2, -1, 0.5], [2, 1, 2], problem.bounds, seed=5).sample_many(200)
    lengths = []
    for start, goal in zip(states[:-1], states[1:], strict=True):
        traj = steering.steer(start, goal)
        edge, end, truncated = truncate_edge(traj, 1.0, steering.cut_points(traj))
        assert truncated  # all these motions last longer than 1 s
        assert np.all(np.abs(edge.jerk[-1]) <= 1e-12), "cut where the jerk is 0"
        assert_close(end[0:3], edge.position[-1], what="the node is the edge's last sample")
        lengths.append(edge.duration_s)
        # a child edge starts with jerk 0: the path's jerk moves by at most s_max * dt
        child = steering.steer(end, states[0])
        joined = np.concatenate([edge.jerk, child.jerk[1:]])
        assert np.all(np.abs(np.diff(joined, axis=0)) <= problem.bounds.s_max[:3] * 0.05 + 1e-9)
    lengths = np.array(lengths)
    assert np.median(lengths) == pytest.approx(1.0) and np.mean(lengths <= 1.0 + 1e-9) > 0.9


def test_unknown_estimator_is_refused() -> None:
    _, _, context, _ = setup("open")
    with pytest.raises(ValueError, match="unknown tube estimator"):
        make_estimator("tea-leaves", context)


class _RejectFirstEdges(TubeEstimator):
    """Wraps an estimator; its first ``count`` evaluate calls declare every edge non-robust."""

    name = "reject-first"
    path_dependent = True

    def __init__(self, inner, count: int) -> None:
        self.inner, self.count = inner, count

    def root(self, start):
        return self.inner.root(start)

    def evaluate(self, parents, edges):
        if self.count > 0:
            self.count -= 1
            from sensiplan.planners import EdgeResult

            return [EdgeResult(False, None, "collision", 0) for _ in edges]
        return self.inner.evaluate(parents, edges)


def test_sarrt_cuts_non_robust_nodes_and_continues() -> None:
    from sensiplan.planners import SARRT

    _, problem, context, estimators = setup("open")
    exact = estimators.setdefault("exact", make_estimator("exact", context))
    path_estimator = _RejectFirstEdges(exact, count=2)
    nominal = estimators.setdefault("nominal", make_estimator("nominal", context))
    planner = SARRT(problem, nominal, planner_parameters("sarrt", seed=3),
                    path_estimator=path_estimator)
    result = planner.solve(time_limit_s=60.0, max_iterations=2000)
    assert result.solved
    assert planner.stats["cuts"] == 2 and planner.stats["cut_nodes"] >= 2
    dead = [n.index for n in planner.tree.nodes if not n.alive]
    assert len(dead) == planner.stats["cut_nodes"]
    assert not set(dead) & set(result.path), "cut nodes never come back into a solution"
    verdict = exact.evaluate([exact.root(problem.start)], [result.trajectory])[0]
    assert verdict.valid
    # issue 11: the cut (non-robust) solutions are not in the cost history, the robust one is
    assert len(result.cost_history) == 1
    assert result.cost_history[0][1] == pytest.approx(result.cost_s)


@pytest.mark.parametrize("name", ["rrt", "r-sarrt"])
def test_start_or_goal_inside_an_obstacle_is_reported_in_ompl_words(name: str) -> None:
    import dataclasses

    from sensiplan.planners import PlannerStatus
    from sensiplan.planners.core import make_flat_state

    _, problem, context, estimators = setup("gap")
    in_wall = problem.goal.vector.copy()
    in_wall[0:3] = [0.0, -0.825, 1.1]  # the centre of a wall box
    for field, status in (("goal", PlannerStatus.INVALID_GOAL),
                          ("start", PlannerStatus.INVALID_START)):
        bad = dataclasses.replace(problem, **{field: make_flat_state(in_wall)})
        planner = build_planner(name, bad, context, parameters=planner_parameters(name),
                                estimators=estimators)
        result = planner.solve(time_limit_s=10.0, max_iterations=50)
        assert result.status == status and result.status == status.value
        assert not result.solved and result.trajectory is None and result.iterations == 0
        assert field in result.reason and "collision" in result.reason


def test_status_words_are_ompls_and_legacy_words_map() -> None:
    from sensiplan.planners import PlannerStatus, planner_status

    assert [s.value for s in PlannerStatus] == [
        "exact_solution", "approximate_solution", "timeout", "invalid_start", "invalid_goal",
        "infeasible"]
    assert planner_status("solved") is PlannerStatus.EXACT_SOLUTION
    assert planner_status("failed") is PlannerStatus.TIMEOUT
    assert planner_status("timeout") is PlannerStatus.TIMEOUT
    with pytest.raises(ValueError):
        planner_status("great success")


def test_estimators_of_other_scenes_share_their_traced_edge_checks() -> None:
    """The scene is an argument of the jitted checks, so a second scene with obstacles of the
    same padded sizes reuses the first one's traced programs (no new trace or compile)."""
    system = make_quadrotor_system()
    narrow = scene_from_dict(_scene_dict(_wall_with_gap((0.9, 1.2)), [-1.0, 0.8, 1.0],
                                         [1.0, 0.8, 1.1]), "<narrow>")  # fmt: skip
    wide = setup("gap")[0]
    contexts = [EstimatorContext.from_scene(s, system=system, seed=0) for s in (wide, narrow)]
    problem = setup("gap")[1]
    edge = truncate_edge(problem.steering.steer(problem.start, problem.goal), 1.0)[0]
    for name in ("nominal", "exact", "particles"):
        first, second = (make_estimator(name, c) for c in contexts)
        assert first._batch is second._batch, name
        first.evaluate([first.root(problem.start)], [edge])
        programs = first._batch._cache_size()
        second.evaluate([second.root(problem.start)], [edge])
        assert second._batch._cache_size() == programs, name


def test_a_problem_with_another_sample_time_is_refused() -> None:
    """The estimators integrate and chunk edges of 0.05 s samples: a 0.1 s problem would have
    been checked with RK4 steps twice as long as the --max-step it asked for (a review)."""
    from sensiplan.scenes import load_scene

    with pytest.raises(ValueError, match="sample_time_s must be 0.05 s"):
        PlanningProblem.from_scene(load_scene("window"), sample_time_s=0.1)


def test_compilation_inside_solve_does_not_use_up_the_time_limit(monkeypatch) -> None:
    """The time limit counts planning time, the measure planning_time_s reports: wall time
    less the JAX compilation inside solve (a review: optimise legs with --time-limit 3 ended
    after 0 iterations, their limit spent compiling). Here every second inside solve counts
    as compilation, so a 1 ms limit never fires and the iteration limit ends the run."""
    import time

    import sensiplan.planners.core as core

    _, problem, context, estimators = setup("gap")
    planner = build_planner("rrt", problem, context, parameters=planner_parameters(
        "rrt", seed=0, goal_bias=0.0, connect_goal=False), estimators=estimators)  # fmt: skip
    monkeypatch.setattr(core, "compile_seconds", time.perf_counter)
    result = planner.solve(time_limit_s=1e-3, max_iterations=3)
    assert "time limit" not in result.reason and planner.iterations == 3, result.reason
    monkeypatch.undo()
    assert "time limit" in planner.solve(time_limit_s=1e-9, max_iterations=10).reason


class _CompilingEstimator(TubeEstimator):
    """Wraps an estimator; every evaluate call also 'compiles' for 0.05 s: it sleeps and adds
    the time to a fake compile clock (``planners.core.compile_seconds``, patched)."""

    name = "compiling"
    path_dependent = False

    def __init__(self, inner, clock: list[float]) -> None:
        self.inner, self.clock = inner, clock

    def root(self, start):
        return self.inner.root(start)

    def evaluate(self, parents, edges):
        time.sleep(0.05)
        self.clock[0] += 0.05
        return self.inner.evaluate(parents, edges)


def test_cost_history_is_on_the_planning_clock(monkeypatch) -> None:
    # JAX compilation inside solve is left out of planning_time_s; the cost history's times
    # left it in, so the first solution came "after" the whole plan (a review: 0.661 s against
    # 0.357 s of planning)
    from sensiplan.planners import core

    clock = [0.0]
    monkeypatch.setattr(core, "compile_seconds", lambda: clock[0])
    _, problem, context, estimators = setup("open")
    nominal = estimators.setdefault("nominal", make_estimator("nominal", context))
    planner = RRT(problem, _CompilingEstimator(nominal, clock), planner_parameters("rrt", seed=1))
    result = planner.solve(time_limit_s=30.0, max_iterations=50)
    assert result.solved and clock[0] >= 0.05
    assert result.cost_history and all(
        0.0 <= t <= result.planning_time_s + 1e-9 for t, _ in result.cost_history
    ), (result.cost_history, result.planning_time_s)


def test_rrt_star_first_solution_and_continued_solves_stay_on_the_planning_clock(
    monkeypatch,
) -> None:
    # A review: first_solution_time_s counted the compilation inside solve (5.9 s against 1.4 s
    # of planning), and a second solve call restarted the clock, so cost_history went back.
    from sensiplan.planners import core

    clock = [0.0]
    monkeypatch.setattr(core, "compile_seconds", lambda: clock[0])
    _, problem, context, estimators = setup("open")
    nominal = estimators.setdefault("nominal", make_estimator("nominal", context))
    planner = PLANNERS["rrt-star"](problem, _CompilingEstimator(nominal, clock),
                                   planner_parameters("rrt-star", seed=1))
    assert planner.planning_clock_s() == 0.0
    first = planner.solve(time_limit_s=30.0, max_iterations=6)
    assert first.solved and clock[0] >= 0.05
    # the same clock (read moments apart: within one 0.05 s "compilation")
    assert first.stats["first_solution_time_s"] == pytest.approx(first.cost_history[0][0], abs=0.02)
    assert first.stats["first_solution_time_s"] <= first.planning_time_s + 1e-9
    assert planner.planning_clock_s() == pytest.approx(first.planning_time_s)  # idle: stopped
    second = planner.solve(time_limit_s=30.0, max_iterations=12)
    assert second.iterations == 12  # the iteration limit counts the tree's iterations
    times = [t for t, _ in second.cost_history]
    assert times == sorted(times) and times[:len(first.cost_history)] == [
        t for t, _ in first.cost_history]
    assert times[-1] <= first.planning_time_s + second.planning_time_s + 1e-9


def test_rrt_star_counts_the_first_solution_iteration_from_one() -> None:
    # A review: the first solution found in the 5th iteration read 4 while the stop rules
    # count from 1, and a start connected to the goal before any iteration read 0 too.
    from sensiplan.planners import SolutionFound

    _, problem, context, estimators = setup("gap")
    nominal = estimators.setdefault("nominal", make_estimator("nominal", context))
    planner = PLANNERS["rrt-star"](problem, nominal, planner_parameters("rrt-star", seed=0))
    result = planner.solve(time_limit_s=30.0, max_iterations=300, stop=SolutionFound())
    assert result.solved and result.iterations >= 1
    assert result.stats["first_solution_iteration"] == result.iterations  # the last one run


def test_a_user_sampler_is_a_tree_sampler_and_a_plain_one_is_wrapped() -> None:
    """Samplers declare their hooks (TreeSampler, no attribute probing): a user's TreeSampler
    gets the best cost and the tree before every draw; an object with sample() alone (the
    paper's StateSampler) is wrapped in PlainSampler, whose hooks change nothing."""
    import dataclasses

    from sensiplan.planners.core import PlainSampler, TreeSampler
    from sensiplan.steering import StateSampler

    _, problem, context, estimators = setup("gap")
    calls = {"inform": 0, "observe": 0}

    class Counting(TreeSampler):
        def __init__(self, seed: int) -> None:
            self.states = StateSampler(problem.workspace_min, problem.workspace_max,
                                       problem.bounds, seed=seed)

        def sample(self):
            return self.states.sample()

        def inform(self, best_cost_s: float) -> None:
            calls["inform"] += 1

        def observe(self, tree) -> None:
            calls["observe"] += 1
            assert len(tree) >= 1

    with pytest.raises(TypeError):
        TreeSampler()  # sample is abstract
    counted = dataclasses.replace(problem, yaw="free", sampling=None, sampler_factory=Counting)
    planner = build_planner("rrt", counted, context, estimators=estimators,
                            parameters=planner_parameters("rrt", seed=0, goal_bias=0.0))
    result = planner.solve(time_limit_s=60.0, max_iterations=20)
    assert isinstance(planner.sampler, Counting)
    assert calls["inform"] == calls["observe"] == result.iterations > 0
    plain = dataclasses.replace(problem, yaw="free", sampling=None, sampler_factory=None)
    planner = build_planner("rrt", plain, context, estimators=estimators,
                            parameters=planner_parameters("rrt", seed=0))
    assert isinstance(planner.sampler, PlainSampler)
    assert isinstance(planner.sampler.states, StateSampler)
    assert planner.sampler.guide_connections() == (0, 1)
    assert planner.sampler.statistics() is None
