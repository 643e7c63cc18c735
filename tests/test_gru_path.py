"""The gru estimator's one-call path (`GruEstimator.evaluate`: every edge's first three 1 s
chunks packed into one array, one jitted call, one array back) decides exactly as the
chunk-by-chunk reference (`evaluate_chunk_by_chunk`: one call per chunk, BatchedEstimator's
path): same verdicts, first failing samples, reasons and children on a fixed seeded set of
edges around the window, the same R-SARRT tree node for node, and no program compiled after
the warm-up for any edge length."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_window_edges

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.scenes import load_scene

pytestmark = pytest.mark.xdist_group("gru_path")


@pytest.fixture(scope="module")
def window_gru():
    """The window scene's gru estimator (shipped model), warmed up for a batch of one."""
    from sensiplan.planners.estimators import EstimatorContext, make_estimator

    context = EstimatorContext.from_scene(load_scene("window"), system=make_quadrotor_system())
    estimator = make_estimator("gru", context)
    estimator.warmup((1,))
    return estimator


def _edges(count: int, seed: int):
    """(start state, steered edge) pairs between random states on both sides of the window
    wall, 3 to 121 samples (1 to 6 chunks of 21; every third one cut at 1 s as an extension is),
    of both verdicts."""
    return random_window_edges(count, seed, [-2.0, -1.0, 0.5], [1.5, 1.6, 1.6], 121, cut_every=3)


def _same(a, b) -> bool:
    """Equal verdicts; for valid edges bit-equal children (hidden state and output)."""
    if (a.valid, a.reason, a.first_invalid_sample) != (b.valid, b.reason, b.first_invalid_sample):
        return False
    if not a.valid:
        return True
    return all(np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y)
               for x, y in zip(a.child, b.child, strict=True))


def test_one_call_path_decides_as_chunk_by_chunk_on_a_seeded_set(window_gru):
    gru = window_gru
    pairs = _edges(60, seed=11)
    chunks = [max(1, -(-(e.num_samples - 1) // 20)) for _, e in pairs]
    assert {1, 2, 3} <= set(chunks) and max(chunks) > 3, "one-, multi- and multi-round edges"
    # parents: the start state's root, and for every other edge the child of a valid edge
    # (a hidden state that has read a trajectory)
    parents = [gru.root(start) for start, _ in pairs]
    carried = [r.child for r in gru.evaluate_chunk_by_chunk(parents, [e for _, e in pairs])
               if r.valid]
    assert carried, "some edge of the set is valid"
    parents = [p if i % 2 else carried[i % len(carried)] for i, p in enumerate(parents)]
    reasons = set()
    for parent, (_, edge) in zip(parents, pairs, strict=True):
        [new] = gru.evaluate([parent], [edge])
        [ref] = gru.evaluate_chunk_by_chunk([parent], [edge])
        assert _same(new, ref), (edge.num_samples, new, ref)
        reasons.add(ref.reason)
    assert {"", "collision"} <= reasons, reasons


def test_batched_one_call_path_decides_as_chunk_by_chunk(window_gru):
    # A batch groups its edges by chunk count, the reference by chunk index, so the padded
    # batches differ and the children may differ in float32 rounding (as the reference's own
    # children do between batch sizes); verdicts and failing samples are equal.
    gru = window_gru
    pairs = _edges(9, seed=12)
    parents = [gru.root(start) for start, _ in pairs]
    edges = [e for _, e in pairs]
    new = gru.evaluate(parents, edges)
    ref = gru.evaluate_chunk_by_chunk(parents, edges)
    for a, b in zip(new, ref, strict=True):
        assert (a.valid, a.reason, a.first_invalid_sample) == (
            b.valid, b.reason, b.first_invalid_sample)  # fmt: skip
        if a.valid:
            np.testing.assert_allclose(a.child.hidden, b.child.hidden, rtol=0, atol=1e-6)
            np.testing.assert_allclose(a.child.output, b.child.output, rtol=1e-6, atol=1e-9)


class _ChunkByChunk:
    """The gru estimator with its reference evaluation, for a planner."""

    name, path_dependent = "gru", True

    def __init__(self, estimator) -> None:
        self.root = estimator.root
        self.evaluate = estimator.evaluate_chunk_by_chunk


def test_r_sarrt_grows_the_same_tree_node_for_node(window_gru):
    from sensiplan.planners import PlanningProblem, build_planner, planner_parameters

    scene = load_scene("window")
    problem = PlanningProblem.from_scene(scene, sampling="uniform")
    params = planner_parameters("r-sarrt", seed=3, connect_goal=False, goal_bias=0.0)
    trees = []
    for estimator in (window_gru, _ChunkByChunk(window_gru)):
        cache = {"gru": estimator}
        planner = build_planner("r-sarrt", problem, window_gru.context, tubes="gru",
                                parameters=params, estimators=cache)
        planner.solve(time_limit_s=600.0, max_iterations=250)
        trees.append(planner)
    new, ref = trees
    assert new.stats["edge_evaluations"] == ref.stats["edge_evaluations"] >= 10
    assert new.stats["prescreen_rejections"] == ref.stats["prescreen_rejections"] >= 10
    assert len(new.tree) == len(ref.tree) >= 5
    for a, b in zip(new.tree.nodes, ref.tree.nodes, strict=True):
        assert a.parent == b.parent and np.array_equal(a.flat, b.flat)
        assert all(np.array_equal(x, y) for x, y in zip(a.state, b.state, strict=True))


def test_no_program_compiles_after_the_warm_up(window_gru):
    gru = window_gru
    programs = gru._batch._cache_size()
    lengths = set()
    for start, edge in _edges(20, seed=13):
        gru.evaluate([gru.root(start)], [edge])
        lengths.add(edge.num_samples)
    assert len(lengths) >= 10 and max(lengths) > 61, sorted(lengths)
    assert gru._batch._cache_size() == programs
