"""The gru estimator cuts edges into 1 s chunks carried by the hidden state, like the rollout
estimators: a long edge gives the hidden state of one prediction over it, and no edge length
compiles a new program after the warm-up."""

from __future__ import annotations

import dataclasses
import tomllib

import jax
import numpy as np
from helpers import assert_close
from test_learning import EMPTY_SCENE  # the learning tests' empty 6 x 6 x 3 m room

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.learning.estimator import GruEstimator
from sensiplan.learning.gru import (
    GruModel,
    Normalizer,
    features_from_reference,
    predict_jit,
    save_model,
)
from sensiplan.planners.estimators import EstimatorContext
from sensiplan.scenes import scene_from_dict
from sensiplan.steering import FlatState, KinosplineSteering


def test_long_edges_are_chunked_like_one_prediction_and_compile_nothing_new(tmp_path):
    scene = scene_from_dict(tomllib.loads(EMPTY_SCENE), "<empty>")
    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system())
    # open input bounds: the test is about the hidden state, not the verdict
    context = dataclasses.replace(context, input_min=np.full(4, -1e9), input_max=np.full(4, 1e9))
    model = GruModel(16, key=jax.random.PRNGKey(2), input_dim=14, normalizer=Normalizer.from_stats(
        np.zeros(14), np.ones(14), np.full(11, 1e-3), np.full(11, 1e-3)))  # fmt: skip
    card = {"delta_p": context.delta_p.tolist(), "gains": context.gains.tolist(),
            "sample_time_s": 0.05, "safety_offset": {"values": [0.0] * 11},
            "system": context.system.name}  # fmt: skip
    save_model(tmp_path / "model", model, card, feature_set="yaw_frame")
    estimator = GruEstimator(context, model=tmp_path / "model")
    estimator.warmup((1,))
    programs = estimator._batch._cache_size()
    steering = KinosplineSteering(scene.bounds)
    start = FlatState.from_position([-2.0, -2.0, 1.5])
    for goal in ([-1.6, -1.9, 1.5], [0.5, 1.0, 2.0], [2.5, 2.5, 0.5]):
        edge = steering.steer(start, FlatState.from_position(goal))
        [result] = estimator.evaluate([estimator.root(start)], [edge])
        assert result.valid, result.reason
        ref = edge.reference_samples()
        x = features_from_reference(ref[None], "yaw_frame")
        h0, mask = np.zeros((1, 16), np.float32), np.ones((1, len(ref)), bool)
        _, hidden = predict_jit(model, x, h0, mask)
        assert_close(result.child.hidden, np.asarray(hidden[0]), rtol=1e-5, atol=1e-6,
                     what=f"hidden after one {edge.num_samples}-sample edge")  # fmt: skip
    assert edge.num_samples > 2 * 21, "the last edge spans several chunks"
    assert estimator._batch._cache_size() == programs, "no new program for another length"
