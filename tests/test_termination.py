"""Composable termination conditions (issue 13): each condition, their combination with |, and
the reason of the first one that stops."""

import math

import pytest

from sensiplan.planners.termination import (
    AnyOf,
    CostConvergence,
    CostStall,
    IterationLimit,
    PlannerProgress,
    SolutionFound,
    TimeLimit,
)


def progress(iterations=0, elapsed_s=0.0, goal_found=False, costs=()):
    return PlannerProgress(iterations, elapsed_s, goal_found, tuple(costs))


def test_limits_and_solution():
    assert TimeLimit(2.0).reason(progress(elapsed_s=1.99)) is None
    assert TimeLimit(2.0).reason(progress(elapsed_s=2.0)) == "time limit of 2 s reached"
    assert IterationLimit(10).reason(progress(iterations=9)) is None
    assert IterationLimit(10).reason(progress(iterations=10)) == "iteration limit of 10 reached"
    assert SolutionFound().reason(progress()) is None
    assert SolutionFound().reason(progress(goal_found=True)) == "first solution found"
    assert TimeLimit.is_limit and IterationLimit.is_limit and not SolutionFound.is_limit
    for bad in (lambda: TimeLimit(0), lambda: IterationLimit(-1), lambda: CostConvergence(0),
                lambda: CostConvergence(5, 1.0), lambda: AnyOf(())):  # fmt: skip
        with pytest.raises(ValueError):
            bad()


def test_cost_convergence_compares_the_cost_a_window_ago():
    rule = CostConvergence(iterations=3, tolerance=0.01)
    inf = math.inf
    # No solution yet, or fewer iterations than the window: go on.
    assert rule.reason(progress(4, goal_found=False, costs=[inf] * 4)) is None
    assert rule.reason(progress(3, goal_found=True, costs=[10, 10, 10])) is None
    # A solution appeared within the window (inf a window ago): go on.
    assert rule.reason(progress(4, goal_found=True, costs=[inf, 10, 10, 10])) is None
    # Improved by 2 % over the last 3 iterations: go on; by 1 % or less: stop.
    assert rule.reason(progress(4, goal_found=True, costs=[10.2, 10.1, 10.05, 10.0])) is None
    why = rule.reason(progress(4, goal_found=True, costs=[10.1, 10.05, 10.02, 10.0]))
    assert why == "cost converged: less than 1 % improvement over 3 iterations"


def test_cost_stall_waits_factor_times_the_iteration_of_the_last_improvement():
    rule = CostStall(iterations=3, factor=2.0)
    inf = math.inf
    assert rule.reason(progress(4, goal_found=False, costs=[inf] * 4)) is None
    # Improved at iteration 3: the window is max(3, 2 x 3) = 6 iterations.
    assert rule.reason(progress(8, goal_found=True, costs=[inf, inf, 5] + [5] * 5)) is None
    why = rule.reason(progress(9, goal_found=True, costs=[inf, inf, 5] + [5] * 6))
    assert why == "cost stalled: no improvement over 6 iterations since iteration 3 " \
        "(window max(3, 2 x 3))"
    # A solution at the root counts as an improvement at iteration 1: the minimum applies.
    assert rule.reason(progress(3, goal_found=True, costs=[5, 5, 5])) is None
    assert rule.reason(progress(4, goal_found=True, costs=[5, 5, 5, 5])) is not None
    # Any improvement, however small, restarts the count.
    assert rule.reason(progress(9, goal_found=True, costs=[5] * 6 + [4.99, 4.99, 4.99])) is None
    for bad in (lambda: CostStall(0), lambda: CostStall(5, -1.0), lambda: CostStall(5, math.inf)):
        with pytest.raises(ValueError):
            bad()


def test_robust_star_planner_stops_on_a_stall_by_default():
    from test_planners import plan

    planner, result = plan("r-sarrt-star", "gap", seed=1, iterations=400,
                           convergence_iterations=10_000, stall_iterations=20)  # fmt: skip
    assert result.reason.startswith("cost stalled: no improvement over "), result.reason
    history = planner._best_by_iteration
    assert history[-1] == result.cost_s and result.iterations < 400
    improved = 1 + next(i for i, c in enumerate(history) if c == history[-1])
    assert result.iterations == improved + max(20, math.ceil(3.0 * improved))
    # RRT* keeps the paper's rule alone
    from sensiplan.planners import planner_parameters

    assert planner_parameters("rrt-star").stall_iterations is None
    assert planner_parameters("r-sarrt-star").stall_iterations == 100


def test_any_of_stops_at_the_first_condition_in_order():
    stop = TimeLimit(5.0) | IterationLimit(100) | SolutionFound()
    assert isinstance(stop, AnyOf) and len(stop.conditions) == 3  # flattened
    assert stop.reason(progress(iterations=50, elapsed_s=1.0)) is None
    condition, why = stop.first(progress(iterations=100, elapsed_s=6.0, goal_found=True))
    assert isinstance(condition, TimeLimit) and why == "time limit of 5 s reached"
    condition, why = stop.first(progress(iterations=100, elapsed_s=1.0, goal_found=True))
    assert isinstance(condition, IterationLimit)
    nested = AnyOf((SolutionFound(), AnyOf((TimeLimit(1.0),))))
    condition, why = nested.first(progress(elapsed_s=2.0))
    assert isinstance(condition, TimeLimit) and why.startswith("time limit")


def test_planners_stop_on_a_given_condition():
    # A planner takes any condition besides its own rule and its limits; the result says which
    # one ended the run. RRT* on the "gap" scene (a wall with a gap: a tree is needed).
    from test_planners import plan

    from sensiplan.planners import CostConvergence, IterationLimit, TimeLimit

    planner, result = plan("rrt-star", "gap", seed=1, iterations=60,
                           convergence_iterations=10_000)  # fmt: skip
    assert result.iterations == 60 and result.reason == "iteration limit of 60 reached"
    planner.clear()
    result = planner.solve(time_limit_s=60.0, stop=IterationLimit(40) | CostConvergence(5, 0.5))
    # Measured (the gap scene of fc27980): the first solution at iteration 20, the 50 % rule
    # holds after 26 iterations, before the 40-iteration limit.
    assert result.reason == "cost converged: less than 50 % improvement over 5 iterations"
    assert result.status == "exact_solution" and result.iterations < 40
    planner.clear()
    short = planner.solve(time_limit_s=60.0, stop=TimeLimit(0.3))
    assert short.reason == "time limit of 0.3 s reached" and short.planning_time_s < 5.0


def test_compile_clock_counts_jax_compilation_only():
    import jax
    import jax.numpy as jnp

    from sensiplan.jax_config import compile_seconds

    twice_plus = jax.jit(lambda x: 2.0 * x + jnp.sin(x))
    first, second = jnp.arange(7.0), jnp.ones(7)  # made before the clock is read
    before = compile_seconds()
    twice_plus(first).block_until_ready()  # traces and compiles: the clock moves
    compiled = compile_seconds()
    assert compiled > before
    twice_plus(second).block_until_ready()  # same shape, cached: it does not
    assert compile_seconds() == compiled
