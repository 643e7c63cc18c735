"""Learned tubes (issue 5): dataset shards and resume, training, save/load, chained prediction,
card checks, and the gru estimator's hidden-state chaining."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close, random_window_edges

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.learning import dataset as ds
from sensiplan.learning.gru import (
    GruModel,
    ModelError,
    Normalizer,
    check_card,
    load_model,
    save_model,
)
from sensiplan.scenes import load_scene
from sensiplan.steering import SteeringBounds

# All tests of this module run in one pytest-xdist worker (`make test` uses --dist loadgroup), so
# its module fixtures are built and its jitted functions traced once, not once per worker.
pytestmark = pytest.mark.xdist_group("learning")

TINY = dict(duration_s=1.0, shard_size=2, max_step_s=0.025)
#: GruModel.predict compiled as one program per shape (GruModel.predict called eagerly now
#: compiles itself the same way; test_predict_outside_a_trace_... checks that)
predict = eqx.filter_jit(GruModel.predict)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """A 5-trajectory dataset (3 shards) generated in one go. Seed 5: lengths 21, 21 | 21, 27 |
    30, all padded to 32 samples; the last shard's one trajectory is rolled out in a batch of 2
    (``rollout_bucket``), so the three shards run one program. Also returns how many rollout
    programs the generation added to the jit cache."""
    from sensiplan.sensitivity.rollout import _batched_rollout_jit

    config = ds.DatasetConfig.for_profile(5, 5, "train", **TINY)
    directory = tmp_path_factory.mktemp("full")
    programs = _batched_rollout_jit._cache_size()
    manifest = ds.generate_dataset(directory, config, progress=False)
    return config, directory, manifest, _batched_rollout_jit._cache_size() - programs


def test_shard_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {"index": np.arange(3, dtype=np.int64), "inputs": rng.normal(size=(3, 32, 7)).astype(
        np.float32), "labels": rng.normal(size=(3, 32, 11)).astype(np.float32),
        "boundary_Pi": rng.normal(size=(3, 2, 13, 6))}
    path = tmp_path / ds.shard_name(4)
    ds.write_shard(path, arrays)
    back = ds.read_shard(path)
    assert sorted(back) == sorted(arrays)
    for key, value in arrays.items():
        assert back[key].dtype == value.dtype
        np.testing.assert_array_equal(back[key], value)
    assert not list(tmp_path.glob("*.tmp"))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ds.DatasetError, match="bad.npz"):
        ds.read_shard(tmp_path / "bad.npz")


def test_generated_dataset_contents(uninterrupted):
    config, directory, manifest, programs = uninterrupted
    assert programs <= 1, f"{programs} rollout programs for one dataset's shards (2, 2, 1)"
    assert manifest["complete"] and manifest["num_trajectories"] == 5
    assert manifest["config"]["seed"] == 5 and len(manifest["delta_p"]) == 6
    assert len(manifest["gains"]) == 12 and manifest["sample_time_s"] == 0.05
    data = ds.load_dataset(directory, require_complete=True)
    assert data.inputs.shape[0] == 5 and data.inputs.shape[2] == 7
    np.testing.assert_array_equal(data.index, np.arange(5))
    # one second at 0.05 s: 21 samples (plus the exact ends of cut segments)
    assert np.all(data.length >= 21)
    real = data.labels[data.mask]
    assert np.all(real[:, 0:3] >= 0) and np.all(real[:, 7:11] >= 0)
    # the root has Pi = 0: zero radii at sample 0, growing afterwards
    assert_close(data.labels[:, 0, 0:3], 0.0, atol=1e-12, what="r_q at the root")
    assert np.all(data.labels[np.arange(5), data.length - 1, 0:3] > 1e-6)
    # hover-like inputs: positive rotor commands around 4,600 (rad/s)^2
    assert 2000 < float(np.median(real[:, 3:7])) < 8000
    shard = ds.read_shard(directory / ds.shard_name(0))
    # carried-over conditions: the boundary state is the rollout state at that sample
    b = int(shard["boundary"][0, 0])
    assert b > 0 and np.all(np.isfinite(shard["boundary_Pi"][0, 0]))
    r = ds.ellipsoid_radii(shard["boundary_Pi"][0, 0], np.asarray(manifest["delta_p"]))
    assert_close(r[:3], shard["labels"][0, b, 0:3], rtol=1e-5, what="radii from boundary Pi")


def test_interrupted_generation_resumes_identically(uninterrupted, tmp_path):
    config, full_dir, _, _ = uninterrupted
    partial = ds.generate_dataset(tmp_path, config, max_shards=1, progress=False)
    assert not partial["complete"] and partial["num_trajectories"] == 2
    # a kill in the middle of writing the next shard leaves a stray temp file and no entry
    (tmp_path / (ds.shard_name(1) + ".x.tmp")).write_bytes(b"partial")
    resumed = ds.generate_dataset(tmp_path, config, progress=False)
    assert resumed["complete"] and resumed["num_trajectories"] == 5
    assert [s["shard"] for s in resumed["shards"]] == [0, 1, 2]
    for k in range(3):
        a = ds.read_shard(full_dir / ds.shard_name(k))
        b = ds.read_shard(tmp_path / ds.shard_name(k))
        assert sorted(a) == sorted(b)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"shard {k} {key}")
    other = ds.DatasetConfig.for_profile(5, 12, "train", **TINY)
    with pytest.raises(ds.DatasetError, match="config.seed"):
        ds.generate_dataset(tmp_path, other, progress=False)


def test_shards_that_finish_while_the_run_stops_are_recorded(uninterrupted, tmp_path,
                                                             monkeypatch):
    """Ctrl-C or SIGTERM while shards are being simulated in parallel: the running shards
    finish (the pool waits for them) and are recorded in the manifest, so a rerun does not
    simulate them again (a review saw 4 finished shards left out of the manifest). The
    executor here is a thread pool, the interrupt a KeyboardInterrupt from the first wait."""
    from concurrent.futures import ThreadPoolExecutor

    config, full_dir, _, _ = uninterrupted
    calls = []
    real_wait = ds.wait

    def interrupted_wait(futures, **kwargs):
        calls.append(len(futures))
        if len(calls) == 1:
            real_wait(futures)  # let both submitted shards finish, then "Ctrl-C"
            raise KeyboardInterrupt
        return real_wait(futures, **kwargs)

    monkeypatch.setattr(ds, "wait", interrupted_wait)
    with ThreadPoolExecutor(max_workers=1) as pool, pytest.raises(KeyboardInterrupt):
        ds.generate_dataset(tmp_path, config, workers=1, progress=False, executor=pool)
    manifest = ds.read_manifest(tmp_path)
    recorded = [s["shard"] for s in manifest["shards"]]
    assert calls[0] >= 2 and recorded == list(range(calls[0])), (calls, recorded)
    for k in recorded:
        np.testing.assert_array_equal(ds.read_shard(tmp_path / ds.shard_name(k))["labels"],
                                      ds.read_shard(full_dir / ds.shard_name(k))["labels"])


def test_pool_workers_leave_ctrl_c_and_sigterm_to_the_parent():
    """Ctrl-C reaches the whole process group: a pool worker that took it would abort its shard
    (a review's real pool returned KeyboardInterrupt for both running shards, so nothing was
    recorded). The workers ignore SIGINT and SIGTERM; the parent stops the run."""
    import signal

    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        ds._worker_init(None)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def test_a_pool_worker_ends_when_its_parent_is_killed(tmp_path):
    """`dataset --workers N` killed with SIGKILL left its workers (0.4 GB each) running for
    good: each worker now ends itself once its parent is gone (``_exit_with_parent``)."""
    script, pid_file = tmp_path / "orphan.py", tmp_path / "worker.pid"
    script.write_text(
        "import os, subprocess, sys, time\n"
        f"pid_file = {str(pid_file)!r}\n"
        "code = ('import os, pathlib; import sensiplan.learning.dataset as ds; '\n"
        "        'ds.PARENT_CHECK_S = 0.1; parent = os.getppid(); '\n"
        "        f'pathlib.Path({pid_file!r}).write_text(str(os.getpid())); '\n"
        "        'ds._exit_with_parent(parent)')\n"
        "subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.DEVNULL,\n"
        "                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)\n"
        "while not os.path.exists(pid_file):\n"
        "    time.sleep(0.05)\n"
        "os._exit(0)  # the parent dies without waiting, as after a kill -9\n"
    )
    subprocess.run([sys.executable, str(script)], timeout=300, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pid = int(pid_file.read_text())

    def running() -> bool:
        try:
            with open(f"/proc/{pid}/stat") as handle:
                return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.monotonic() + 60
    while running() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not running(), "the orphaned worker still runs"


def test_a_shard_rolled_out_in_its_bucket_equals_its_exact_shape(uninterrupted):
    """The last shard (trajectory 4 alone) is rolled out in the dataset's batch-of-2 bucket; the
    one-trajectory program (buckets=False) gives the same arrays: integers and the reference
    exactly, the rollout's outputs to rounding (the vmapped batch and the one-trajectory program
    order a few operations differently: 2e-15 m in position here)."""
    config, directory, _, _ = uninterrupted
    assert ds.rollout_bucket(config, 1, 32) == (2, 32)
    stored = ds.read_shard(directory / ds.shard_name(2))
    exact = ds.simulate_shard(config, 4, 5, buckets=False)
    assert sorted(exact) == sorted(stored)
    for key, value in exact.items():
        assert value.shape == stored[key].shape and value.dtype == stored[key].dtype, key
        if key in ("index", "length", "num_segments", "boundary", "t_s", "reference", "inputs",
                   "waypoints"):
            np.testing.assert_array_equal(stored[key], value, err_msg=key)
        else:  # float32 labels: one unit in the last place of float32; float64: 1e-11
            rtol = 1e-6 if value.dtype == np.float32 else 1e-11
            assert_close(stored[key], value, rtol=rtol, atol=rtol * float(np.abs(value).max()),
                         what=key)


def test_test_profile_differs():
    train = ds.DatasetConfig.for_profile(1, 0, "train")
    test = ds.DatasetConfig.for_profile(1, 0, "test")
    a, seg_a, _ = ds.random_desired_trajectory(train, 0)
    b, seg_b, _ = ds.random_desired_trajectory(test, 0)
    assert abs(a.duration_s - 15.0) < 0.06 and abs(b.duration_s - 15.0) < 0.06
    assert len(seg_b) < len(seg_a)  # long uncut manoeuvres
    again, _, _ = ds.random_desired_trajectory(train, 0)
    np.testing.assert_array_equal(again.reference_samples(), a.reference_samples())
    # snap-bounded segments are cut where the jerk is 0, so the joined reference keeps a
    # continuous jerk: between two samples it moves by at most s_max * dt
    bounds = SteeringBounds.default()
    for traj in (a, b):
        step = np.abs(np.diff(traj.jerk, axis=0))
        assert np.all(step <= bounds.s_max[:3] * 0.05 * (1 + 1e-9) + 1e-9), step.max()


# ------------------------------------------------------------------ synthetic sequences
def _synthetic(n: int, steps: int, seed: int) -> ds.LoadedDataset:
    """Labels are a causal function of the inputs (leaky integrals), so a GRU can learn them."""
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.normal(scale=0.3, size=(n, steps, 7)), axis=1).astype(np.float32)
    leak = np.zeros((n, 7))
    y = np.zeros((n, steps, 11), np.float32)
    for t in range(steps):
        leak = 0.9 * leak + 0.1 * np.abs(x[:, t])
        y[:, t, 0:3] = 1e-3 * leak[:, 0:3]
        y[:, t, 3:7] = 4600 + 100 * x[:, t, 4:7].sum(-1, keepdims=True) + 10 * x[:, t, 0:4]
        y[:, t, 7:11] = 50 * leak[:, 3:7]
    length = rng.integers(steps // 2, steps + 1, n)
    mask = np.arange(steps)[None] < length[:, None]
    manifest = {"delta_p": [0.078, 0.03, 0.03, 0.0015, 0.0015, 0.0007], "gains": [1.0] * 12,
                "sample_time_s": 0.05}
    return ds.LoadedDataset(x, y, mask, length, np.arange(n), np.zeros((n, steps)),
                            -np.ones((n, 1), np.int32), manifest, "synthetic")


def test_training_reduces_loss_and_model_round_trips(tmp_path):
    from sensiplan.learning.train import TrainSettings, train_model

    data = _synthetic(40, 24, seed=1)
    settings = TrainSettings(hidden_size=16, epochs=8, batch_size=8, learning_rate=1e-2,
                             patience=50, seed=3)
    model, card = train_model(data, tmp_path / "m", settings, progress=False)
    hist = card["training"]["history"]
    assert len(hist) == 8
    assert hist[-1]["train_loss"] < 0.5 * hist[0]["train_loss"]
    initial = card["training"]["initial_val_loss"]
    assert card["training"]["best_val_loss"] < 0.8 * initial
    assert (tmp_path / "m" / "training_curve.png").stat().st_size > 1000
    offset = card["safety_offset"]["values"]
    assert len(offset) == 11 and all(v >= 0 for v in offset)
    assert card["errors"]["validation"]["table_one"]["r_q"]["mae_of_norms"] >= 0
    loaded, card2 = load_model(tmp_path / "m")
    assert card2["architecture"]["hidden_size"] == 16
    x = jnp.asarray(data.inputs[:3])
    y1, h1 = predict(model, x)
    y2, h2 = predict(loaded, x)
    np.testing.assert_array_equal(np.asarray(y1), np.asarray(y2))
    np.testing.assert_array_equal(np.asarray(h1), np.asarray(h2))
    # the normalisation statistics travel with the weights
    assert_close(loaded.normalizer.output_mean, model.normalizer.output_mean)


def test_training_resumes_from_checkpoint(tmp_path):
    from sensiplan.learning.train import TrainSettings, train_model

    data = _synthetic(20, 12, seed=2)
    full = TrainSettings(hidden_size=8, epochs=4, batch_size=8, patience=50, seed=0)
    _, card_full = train_model(data, tmp_path / "a", full, progress=False)
    # stop after 2 epochs, then resume to 4: same history as one uninterrupted run
    import dataclasses

    train_model(data, tmp_path / "b", dataclasses.replace(full, epochs=2), progress=False)
    state = json.loads((tmp_path / "b" / "checkpoint" / "state.json").read_text())
    state["settings"]["epochs"] = 4
    (tmp_path / "b" / "checkpoint" / "state.json").write_text(json.dumps(state))
    _, card_res = train_model(data, tmp_path / "b", full, progress=False)
    losses = lambda c: [h["val_loss"] for h in c["training"]["history"]]
    assert_close(losses(card_res), losses(card_full), rtol=1e-6, what="resumed history")
    assert card_res["dataset"]["sha256"] == card_full["dataset"]["sha256"]
    # a checkpoint is not resumed on other data (a review swapped the dataset at the same
    # path and training went on from the old checkpoint; the card named only the new data)
    short = dataclasses.replace(full, epochs=2)
    train_model(data, tmp_path / "c", short, progress=False)
    with pytest.raises(ValueError, match="field 'dataset_sha256'.*another dataset"):
        train_model(_synthetic(20, 12, seed=3), tmp_path / "c", short, progress=False)


def test_predict_outside_a_trace_runs_one_compiled_program_with_the_jitted_results():
    """GruModel.predict called eagerly (as `tubes --tubes gru` does) compiles one program for a
    new shape, not one per operation, and gives predict_jit's results (what the planners and
    the evaluation use) bit for bit; against the operation-by-operation way the hidden state
    is equal and the outputs differ by float32 rounding (the fused de-normalisation: at most
    two float32 epsilons of the largest output)."""
    from sensiplan.learning.gru import predict_jit

    rng = np.random.default_rng(7)
    model = GruModel(5, key=jax.random.PRNGKey(2), normalizer=Normalizer.from_stats(
        rng.normal(size=7), rng.uniform(0.5, 2, 7), rng.normal(size=11), rng.uniform(0.5, 2, 11)))
    x = rng.normal(size=(2, 9, 7)).astype(np.float32)  # a shape no other test predicts
    compiles = []

    def listen(event: str, duration: float, **_) -> None:
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append(duration)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        y, h = model.predict(x)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert len(compiles) == 1, f"{len(compiles)} programs compiled for one eager prediction"
    y_jit, h_jit = predict_jit(model, jnp.asarray(x), model.initial_hidden(2),
                               jnp.ones((2, 9), bool))
    np.testing.assert_array_equal(np.asarray(y), np.asarray(y_jit))
    np.testing.assert_array_equal(np.asarray(h), np.asarray(h_jit))
    y_ops, h_ops = model._predict(jnp.asarray(x))  # the body, operation by operation
    np.testing.assert_array_equal(np.asarray(h), np.asarray(h_ops))
    scale = float(np.abs(np.asarray(y_ops)).max())
    assert_close(y, y_ops, rtol=0, atol=2 * float(np.finfo(np.float32).eps) * scale,
                 what="outputs against the operation-by-operation prediction")
    y1, h1 = model.predict(x[1])  # one sequence (its own program): the batch axis comes off
    assert y1.shape == (9, 11) and h1.shape == (5,)
    assert_close(y1, np.asarray(y)[1], rtol=0, atol=2 * float(np.finfo(np.float32).eps) * scale,
                 what="one sequence against its row of the batch")
    assert_close(h1, np.asarray(h)[1], rtol=0, atol=2 * float(np.finfo(np.float32).eps),
                 what="hidden state of one sequence")


def test_chained_prediction_equals_joined():
    model = GruModel(32, key=jax.random.PRNGKey(5), normalizer=Normalizer.from_stats(
        np.zeros(7), np.ones(7), np.full(11, 0.01), np.full(11, 0.5)))
    x = jnp.asarray(np.random.default_rng(4).normal(size=(2, 41, 7)), jnp.float32)
    joined, h_joined = predict(model, x)
    # root reads sample 0; edge 1 samples 1..20; edge 2 samples 21..40 from edge 1's h_F
    y0, h0 = predict(model, x[:, :1])
    y1, h1 = predict(model, x[:, 1:21], h0)
    y2, h2 = predict(model, x[:, 21:], h1)
    chained = jnp.concatenate([y0, y1, y2], axis=1)
    assert_close(chained, joined, rtol=1e-5, atol=1e-6, what="chained outputs")
    assert_close(h2, h_joined, rtol=1e-5, atol=1e-6, what="final hidden")
    # padded steps (mask False) leave the hidden state unchanged
    padded = jnp.concatenate([x[:, 1:21], jnp.repeat(x[:, 20:21], 7, axis=1)], axis=1)
    mask = jnp.arange(27)[None].repeat(2, 0) < 20
    _, h_pad = predict(model, padded, h0, mask)
    assert_close(h_pad, h1, rtol=1e-6, atol=1e-7, what="hidden after padding")


def test_card_mismatch_refused(tmp_path):
    model = GruModel(8, key=jax.random.PRNGKey(0))
    dp = [0.07791, 0.03, 0.03, 0.0015, 0.0015, 0.0007]
    card = {"delta_p": dp, "gains": [20.0] * 12, "sample_time_s": 0.05, "system": "quadrotor"}
    save_model(tmp_path, model, card)
    _, loaded = load_model(tmp_path)
    check_card(loaded, delta_p=dp, gains=[20.0] * 12, sample_time_s=0.05,
               system_name="quadrotor")
    with pytest.raises(ModelError, match="'system'"):
        check_card(loaded, system_name="quadrotor-flatness-ff")
    wrong = list(dp)
    wrong[0] = 0.1
    with pytest.raises(ModelError, match="'delta_p'"):
        check_card(loaded, delta_p=wrong, source=str(tmp_path / "card.json"))
    with pytest.raises(ModelError, match="'gains'"):
        check_card(loaded, gains=[21.0] * 12)
    with pytest.raises(ModelError, match="'sample_time_s'"):
        check_card(loaded, sample_time_s=0.1)
    # a card without a recorded steering predates the snap-bounded steering: ruckig
    check_card(loaded, steering="ruckig")
    with pytest.raises(ModelError, match="'dataset.manifest.config.steering' is 'ruckig'"):
        check_card(loaded, steering="kinospline")
    (tmp_path / "weights.eqx").write_bytes(b"junk")
    with pytest.raises(ModelError, match="weights.eqx"):
        load_model(tmp_path)


def test_yaw_frame_features_equal_an_explicit_rotation():
    from sensiplan.learning.gru import FEATURE_SETS, feature_dim, features_from_reference

    rng = np.random.default_rng(7)
    ref = rng.normal(size=(3, 5, 18))
    ref[..., 12] = rng.uniform(-4.0, 4.0, size=(3, 5))  # yaw [rad], beyond +-pi too
    got = features_from_reference(ref, "yaw_frame")
    assert got.shape == (3, 5, 14) and got.dtype == np.float32
    assert feature_dim("yaw_frame") == 14 == len(FEATURE_SETS["yaw_frame"][0])
    for i, k in np.ndindex(3, 5):
        yaw = ref[i, k, 12]
        rot = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0],
                        [0.0, 0.0, 1.0]])  # body-from-yaw-frame rotation R_z(yaw)
        v, a, j, snap = ref[i, k, 3:6], ref[i, k, 6:9], ref[i, k, 9:12], ref[i, k, 15:18]
        want = np.concatenate([rot.T @ v, rot.T @ a, rot.T @ j, rot.T @ snap,
                               [ref[i, k, 13], ref[i, k, 14]]])
        assert_close(got[i, k], want, rtol=1e-6, atol=1e-6, what=f"yaw-frame features {i},{k}")
        # heading along +x: a velocity along the heading is all "forward"
        fwd = features_from_reference(np.concatenate(
            [np.zeros(3), 2.0 * rot[:, 0], np.zeros(6), [yaw], np.zeros(5)]), "yaw_frame")
        assert_close(fwd[0:3], [2.0, 0.0, 0.0], atol=1e-6, what="forward velocity")
    va = features_from_reference(ref, "yaw_frame_va")
    np.testing.assert_array_equal(va, np.concatenate([got[..., 0:6], got[..., 12:13]], -1))
    world = features_from_reference(ref)  # default: the original world-frame set
    np.testing.assert_array_equal(world, ref[..., [3, 4, 5, 13, 6, 7, 8]].astype(np.float32))
    np.testing.assert_array_equal(features_from_reference(ref, "world_js"), ref[
        ..., [3, 4, 5, 13, 6, 7, 8, 9, 10, 11, 15, 16, 17, 14]].astype(np.float32))
    # the jnp version (used inside the jitted estimator) gives the same numbers
    for name in FEATURE_SETS:
        assert_close(np.asarray(features_from_reference(jnp.asarray(ref), name, xp=jnp)),
                     features_from_reference(ref, name), rtol=1e-6, atol=1e-6, what=name)
    with pytest.raises(ModelError, match="feature set"):
        features_from_reference(ref, "body")


def test_card_records_feature_set_and_old_cards_load_as_world(tmp_path):
    from sensiplan.learning.gru import card_feature_set

    card = {"delta_p": [0.1] * 6, "gains": [1.0] * 12, "sample_time_s": 0.05}
    yaw_model = GruModel(8, key=jax.random.PRNGKey(2), input_dim=14)
    save_model(tmp_path / "yaw", yaw_model, card, feature_set="yaw_frame")
    loaded, loaded_card = load_model(tmp_path / "yaw")
    assert loaded_card["features"]["set"] == "yaw_frame" and loaded.input_dim == 14
    assert [i["name"] for i in loaded_card["inputs"]][:3] == ["v_fwd", "v_left", "v_up"]
    assert loaded_card["architecture"]["input_dim"] == 14
    with pytest.raises(ModelError, match="14 inputs but the model reads 7"):
        save_model(tmp_path / "bad", GruModel(8, key=jax.random.PRNGKey(2)), card,
                   feature_set="yaw_frame")
    # an old-format card (no "features" field, 7 inputs) still loads, as world features
    world = GruModel(8, key=jax.random.PRNGKey(3))
    save_model(tmp_path / "old", world, card)
    old_card = json.loads((tmp_path / "old" / "card.json").read_text())
    assert old_card.pop("features")["set"] == "world"
    (tmp_path / "old" / "card.json").write_text(json.dumps(old_card))
    old, card_back = load_model(tmp_path / "old")
    assert "features" not in card_back and card_feature_set(card_back) == "world"
    x = jnp.asarray(np.random.default_rng(0).normal(size=(4, 7)), jnp.float32)
    np.testing.assert_array_equal(np.asarray(predict(old, x)[0]), np.asarray(predict(world, x)[0]))
    # a card whose feature set does not fit its input size is refused
    old_card["features"] = {"set": "yaw_frame"}
    (tmp_path / "old" / "card.json").write_text(json.dumps(old_card))
    with pytest.raises(ModelError, match="input_dim"):
        load_model(tmp_path / "old")


def test_format_one_dataset_gets_references_without_simulation(uninterrupted, tmp_path):
    import shutil

    from sensiplan.learning.gru import features_from_reference

    config, full_dir, _, _ = uninterrupted
    shutil.copytree(full_dir, tmp_path / "d")
    d = tmp_path / "d"
    full = {k: ds.read_shard(full_dir / ds.shard_name(k)) for k in range(3)}
    # make it a format-1 dataset: no reference in the shards
    for k, arrays in full.items():
        ds.write_shard(d / ds.shard_name(k), {n: v for n, v in arrays.items() if n != "reference"})
    manifest = json.loads((d / "manifest.json").read_text())
    manifest["format_version"] = 1
    (d / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ds.DatasetError, match="no desired reference"):
        ds.load_dataset(d, feature_set="yaw_frame")
    world_old = ds.load_dataset(d)  # the stored world-frame inputs
    # re-running generation adds the references (steering only) and simulates nothing
    import sensiplan.learning.dataset as dataset_module

    def no_simulation(*args, **kwargs):
        raise AssertionError("simulated")

    original = dataset_module.simulate_shard
    dataset_module.simulate_shard = no_simulation
    try:
        upgraded = ds.generate_dataset(d, config, progress=False)
    finally:
        dataset_module.simulate_shard = original
    assert upgraded["format_version"] == ds.FORMAT_VERSION and upgraded["complete"]
    for k, arrays in full.items():
        back = ds.read_shard(d / ds.shard_name(k))
        assert sorted(back) == sorted(arrays)
        np.testing.assert_array_equal(back["labels"], arrays["labels"])
        assert_close(back["reference"], arrays["reference"], rtol=0, atol=1e-12,
                     what=f"re-steered reference, shard {k}")
        np.testing.assert_array_equal(features_from_reference(back["reference"]), back["inputs"])
    yaw = ds.load_dataset(d, feature_set="yaw_frame")
    assert yaw.inputs.shape[-1] == 14 and yaw.feature_set == "yaw_frame"
    np.testing.assert_array_equal(ds.load_dataset(d).inputs, world_old.inputs)
    np.testing.assert_array_equal(yaw.labels, world_old.labels)


def test_coverage_offset_meets_its_share_on_the_fitting_samples():
    from sensiplan.learning.evaluate import coverage, coverage_offset, offset_for_rule

    rng = np.random.default_rng(3)
    labels = np.abs(rng.normal(1.0, 0.2, size=(30, 50, 11)))
    pred = labels + rng.normal(0.0, 0.05, size=labels.shape) * (1 + np.arange(11) / 5)
    mask = rng.uniform(size=(30, 50)) < 0.9
    for share in (0.2, 0.05, 0.01):
        offset, info = coverage_offset(pred, labels, mask, share)
        cov = coverage(pred, labels, mask, offset)
        assert cov["position_any_axis_smaller"] <= share
        assert cov["input_radius_any_smaller"] <= share
        # the smallest such level: a slightly lower one leaves too many samples under
        assert info["under_share"]["r_u"] > share - 2.0 / mask.sum()
        assert np.all(offset >= 0)
    _, record = offset_for_rule(pred, labels, mask, "percentile", percentile=75.0)
    assert record["rule"] == "percentile" and len(record["values"]) == 11
    with pytest.raises(ValueError, match="offset rule"):
        offset_for_rule(pred, labels, mask, "max")


# ------------------------------------------------------------------ the gru estimator
EMPTY_SCENE = textwrap.dedent("""
    name = "empty"
    [workspace]
    min = [-3.0, -3.0, 0.0]
    max = [3.0, 3.0, 3.0]
    [robot]
    half_extents = [0.25, 0.25, 0.095]
    center = [0.0, 0.0, -0.055]
    [start]
    position = [-2.0, -2.0, 1.5]
    yaw_deg = 0.0
    [goal]
    position = [2.0, 2.0, 1.5]
    yaw_deg = 0.0
""")


def test_gru_estimator_chains_hidden_state_and_refuses_wrong_card(tmp_path):
    from sensiplan.learning.estimator import GruEstimator
    from sensiplan.learning.gru import features_from_reference
    from sensiplan.planners.estimators import EstimatorContext
    from sensiplan.scenes import load_scene
    from sensiplan.steering import FlatState, KinosplineSteering
    from sensiplan.trajectory import DesiredTrajectory

    scene_path = tmp_path / "empty.toml"
    scene_path.write_text(EMPTY_SCENE)
    scene = load_scene(str(scene_path))
    # The time-optimal splines bang the jerk, so rotor commands swing by thousands of (rad/s)^2
    # near the ends of edges; open the input bounds so that validity does not hide the chaining.
    import dataclasses

    context = EstimatorContext.from_scene(scene, system=make_quadrotor_system())
    context = dataclasses.replace(context, input_min=np.full(4, -1e9), input_max=np.full(4, 1e9))
    model = GruModel(16, key=jax.random.PRNGKey(1), normalizer=Normalizer.from_stats(
        np.zeros(7), np.ones(7), np.full(11, 1e-3), np.full(11, 1e-3)))
    card = {"delta_p": context.delta_p.tolist(), "gains": context.gains.tolist(),
            "sample_time_s": 0.05, "safety_offset": {"values": [0.0] * 11},
            "system": context.system.name}
    save_model(tmp_path / "model", model, card)
    est = GruEstimator(context, model=tmp_path / "model")
    steering = KinosplineSteering(scene.bounds)
    a = FlatState.from_position([-2.0, -2.0, 1.5])
    b = FlatState.from_components([-1.5, -1.8, 1.6], velocity=[0.8, 0.3, 0.1])
    c = FlatState.from_position([-1.0, -1.5, 1.5])
    e1, e2 = steering.steer(a, b), steering.steer(b, c)
    root = est.root(a)
    [r1] = est.evaluate([root], [e1])
    assert r1.valid, r1.reason
    [r2] = est.evaluate([r1.child], [e2])
    assert r2.valid, r2.reason
    joined = DesiredTrajectory.concatenate([e1, e2])
    _, h = predict(model, jnp.asarray(features_from_reference(joined.reference_samples())))
    assert_close(r2.child.hidden, h, rtol=1e-5, atol=1e-6, what="hidden after two edges")
    bad = dict(card, delta_p=[0.1, 0.03, 0.03, 0.0015, 0.0015, 0.0007])
    save_model(tmp_path / "bad", model, bad)
    with pytest.raises(ModelError, match="delta_p"):
        GruEstimator(context, model=tmp_path / "bad")
    # a yaw-frame card: the estimator builds the 14 yaw-frame features (root and edges)
    yaw_model = GruModel(16, key=jax.random.PRNGKey(4), input_dim=14,
                         normalizer=Normalizer.from_stats(np.zeros(14), np.ones(14),
                                                          np.full(11, 1e-3), np.full(11, 1e-3)))
    save_model(tmp_path / "yaw", yaw_model, card, feature_set="yaw_frame")
    yaw_est = GruEstimator(context, model=tmp_path / "yaw")
    assert yaw_est.feature_set == "yaw_frame"
    turned = FlatState.from_position([-2.0, -2.0, 1.5], yaw=1.0)
    goal = FlatState.from_components([-1.4, -1.7, 1.6], velocity=[0.6, 0.4, 0.0], yaw=1.3)
    edge = steering.steer(turned, goal)
    [r] = yaw_est.evaluate([yaw_est.root(turned)], [edge])
    feats = features_from_reference(edge.reference_samples(), "yaw_frame")
    _, h_yaw = predict(yaw_model, jnp.asarray(feats))
    assert_close(r.child.hidden, h_yaw, rtol=1e-5, atol=1e-6, what="hidden, yaw-frame card")
    _, h_world = predict(yaw_model, jnp.asarray(np.concatenate(
        [features_from_reference(edge.reference_samples()), np.zeros((edge.num_samples, 7),
                                                                     np.float32)], -1)))
    assert np.abs(np.asarray(h_world) - np.asarray(r.child.hidden)).max() > 1e-3


def test_cli_errors_name_the_file(tmp_path, capsys):
    from sensiplan.cli import main

    assert main(["train", str(tmp_path), "--out", str(tmp_path / "m")]) == 2
    assert "manifest.json" in capsys.readouterr().err
    assert main(["evaluate-model", str(tmp_path / "nope"), str(tmp_path)]) == 2
    assert "card.json" in capsys.readouterr().err
    (tmp_path / "manifest.json").write_text("{not json")
    assert main(["dataset", "--n", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "manifest.json" in err and "JSON" in err
    assert main(["dataset", "--n", "2", "--out", str(tmp_path / "d"), "--duration", "0"]) == 2
    assert "--duration" in capsys.readouterr().err


@pytest.fixture(scope="module")
def window_estimators():
    """The window scene's context and its gru, exact and nominal estimators, shared by the tests
    below (each new estimator traces its jitted check again, seconds each)."""
    from sensiplan.planners.estimators import EstimatorContext, make_estimator

    context = EstimatorContext.from_scene(load_scene("window"), system=make_quadrotor_system())
    return {"context": context, **{name: make_estimator(name, context)
                                   for name in ("gru", "exact", "nominal")}}


def _edges_near_the_window(count: int, seed: int):
    """Steered edges (<= 2 s) between random states around the window wall (x in [-1, 1])."""
    edges = random_window_edges(count, seed, [-1.0, -0.6, 0.5], [1.0, 1.6, 1.5], 41)
    return load_scene("window"), edges


def test_rollout_free_gru_checks_the_motion_the_closed_loop_flies(window_estimators):
    # The gru estimator checks the desired poses and the closed loop's input on its reference
    # instead of simulating: on random edges the simulated nominal loop stays within 1e-6 m of
    # the reference poses (NOMINAL_DEVIATION_M = 1e-4 m covers it) and its inputs match.
    from sensiplan.learning.estimator import NOMINAL_DEVIATION_M
    from sensiplan.sensitivity import (
        closed_loop_rollout,
        dense_reference,
        initial_rollout_state,
        pad_reference,
        sample_references,
    )

    system = window_estimators["context"].system
    _, edges = _edges_near_the_window(12, seed=3)
    worst_position = worst_input = 0.0
    p_c, gains = jnp.asarray(system.nominal_params), jnp.asarray(system.default_gains)

    @jax.jit  # one program (called eagerly, each operation compiles on its own: 9 s)
    def deviations(ref, dts, q_dense, u):
        sim_p, _ = system.poses(q_dense)
        des_p, _ = system.reference_poses(dense_reference(ref, dts, 5))
        q_d, xi_d = jax.vmap(system.initial_state, (0, None))(ref, p_c)
        # the reference the closed loop flies at each sample (the interpolant's snap)
        flown, _ = sample_references(ref, dts)
        u_d = jax.vmap(system.controller_output, (0, 0, 0, None, None))(
            xi_d, q_d, flown, p_c, gains)
        return jnp.max(jnp.abs(sim_p - des_p)), jnp.max(jnp.abs(u_d - u))

    for _, edge in edges:
        # Padded to one length (zero intervals repeat the last sample): one compilation.
        ref, dts = pad_reference(edge.reference_samples(), edge.intervals_s(), 41)
        out = closed_loop_rollout(system, ref, dts, initial_rollout_state(system, ref[0]),
                                  with_sensitivity=False, dense=True)  # fmt: skip
        position, inputs = deviations(jnp.asarray(ref), jnp.asarray(dts), out.q_dense, out.u)
        worst_position = max(worst_position, float(position))
        worst_input = max(worst_input, float(inputs))
    assert worst_position < 1e-6 < NOMINAL_DEVIATION_M, worst_position
    assert worst_input < 1.0, worst_input  # (rad/s)^2, of about 4,600 at hover


def test_rollout_free_gru_agrees_with_exact_and_never_accepts_what_half_the_exact_tube_hits(
    window_estimators,
):
    import dataclasses

    from sensiplan.planners.estimators import make_estimator

    _, edges = _edges_near_the_window(40, seed=5)
    context = window_estimators["context"]
    gru, exact = window_estimators["gru"], window_estimators["exact"]
    half = make_estimator("exact", dataclasses.replace(context, delta_p=context.delta_p / 2))
    agree = rejected = 0
    for start, edge in edges:
        g = gru.evaluate([gru.root(start)], [edge])[0]
        e = exact.evaluate([exact.root(start)], [edge])[0]
        agree += g.valid == e.valid
        rejected += not e.valid
        if g.valid:
            assert half.evaluate([half.root(start)], [edge])[0].valid
    assert 5 <= rejected <= 35  # the set has both kinds
    assert agree >= 0.85 * len(edges), agree


def test_gru_rejects_every_edge_the_nominal_check_rejects(window_estimators):
    # The gru check grows the desired poses' box by r_q + offset + NOMINAL_DEVIATION_M > 0 at
    # every substep, samples included: on edges around the window wall (both kinds) it rejects
    # whatever the nominal check rejects (the prescreen changes the cost of gru edges, never
    # their outcome).
    _, edges = _edges_near_the_window(40, seed=7)
    gru, nominal = window_estimators["gru"], window_estimators["nominal"]
    nominal_rejects = gru_rejects = 0
    for start, edge in edges:
        accepted = gru.evaluate([gru.root(start)], [edge])[0].valid
        gru_rejects += not accepted
        if not nominal.evaluate([None], [edge])[0].valid:
            nominal_rejects += 1
            assert not accepted
    assert nominal_rejects >= 3 and gru_rejects > nominal_rejects, (nominal_rejects, gru_rejects)


@pytest.mark.parametrize("command", ["train", "evaluate-model"])
@pytest.mark.parametrize(
    ("option", "value", "bounds"),
    [("--offset-percentile", "0", "(0, 100)"), ("--offset-max-under", "1.5", "(0, 1)")],
)
def test_offset_options_out_of_range_are_refused_in_one_line(
    command, option, value, bounds, tmp_path, capsys
):
    from sensiplan.cli import main

    model = tmp_path / "model"
    argv = (["train", str(tmp_path / "data"), "--out", str(model)] if command == "train" else
            ["evaluate-model", str(model), str(tmp_path / "a"), str(tmp_path / "b")])
    assert main([*argv, option, value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    expected = f"sensiplan {command}: error: {option}: {float(value)!r} must be within {bounds}"
    assert err == [expected]
    assert not model.exists()


def test_the_card_refuses_steering_bounds_beyond_the_training_references() -> None:
    # a review: with v 8 m/s, a 6 m/s^2 the shipped model under-estimated 96.7 % of the
    # position radii (with its offset) on a planned trajectory, and plan said nothing
    from sensiplan.learning.estimator import DEFAULT_MODEL_DIR
    from sensiplan.learning.gru import ModelError, check_card

    card = json.loads((DEFAULT_MODEL_DIR / "card.json").read_text())
    default = SteeringBounds.default().to_dict()
    check_card(card, bounds=default)
    slower = {k: [0.5 * x for x in v] for k, v in default.items()}
    check_card(card, bounds=slower)  # within the training motions
    faster = {**default, "a_max": [6.0, 6.0, 6.0, 0.25]}
    with pytest.raises(ModelError, match=r"bounds.a_max' is \[1.5, 1.5, 1.5, 0.25\] but the "
                                         r"scene's steering bounds are \[6.0"):
        check_card(card, bounds=faster)


def test_evaluate_model_scores_only_the_training_data_and_records_what_it_scored(
    uninterrupted, tmp_path, capsys
):
    """A review scored a model on another dataset as its "validation" split (exit 0, no word)
    and found no digest of the data or weights in EVAL.json; --update-card then failed on a
    path in the card (a traceback). The card's dataset digest now decides, and the report
    records the digests."""
    import hashlib
    import shutil

    from sensiplan.cli import main
    from sensiplan.learning.train import dataset_digest

    _, directory, _, _ = uninterrupted
    model = tmp_path / "model"
    assert main(["train", str(directory), "--hidden", "4", "--epochs", "2", "--batch-size", "2",
                 "--no-progress", "--seed", "1", "--out", str(model)]) == 0  # fmt: skip
    capsys.readouterr()
    # the model's own files are inputs: no output may replace them
    weights = (model / "weights.eqx").read_bytes()
    for option, name in (("--out", "weights.eqx"), ("--plot", "card.json")):
        code = main(["evaluate-model", str(model), str(directory), option, str(model / name)])
        err = capsys.readouterr().err
        assert code == 2 and "is also this command's model-" in err, err
    assert (model / "weights.eqx").read_bytes() == weights
    other = tmp_path / "other"
    shutil.copytree(directory, other)
    shard = sorted(other.glob("shard_*.npz"))[0]
    arrays = ds.read_shard(shard)
    arrays["labels"] = arrays["labels"] * np.float32(1.5)
    ds.write_shard(shard, arrays)
    code = main(["evaluate-model", str(model), str(other), "--out", str(tmp_path / "e.json")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "holds other data" in err, err
    assert not (tmp_path / "e.json").exists()
    # the training data as DATA, the other as TEST; the card updated (it failed before)
    code = main(["evaluate-model", str(model), str(directory), str(other), "--update-card",
                 "--out", str(tmp_path / "e.json")])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    run = json.loads((tmp_path / "e.json").read_text())["run"]["parameters"]
    assert run["data_sha256"] == dataset_digest(ds.load_dataset(directory))
    assert run["test_sha256"] == dataset_digest(ds.load_dataset(other)) != run["data_sha256"]
    weights = (model / "weights.eqx").read_bytes()
    assert run["weights_sha256"] == hashlib.sha256(weights).hexdigest()
    card = json.loads((model / "card.json").read_text())
    assert card["errors"]["evaluated_by"]["parameters"]["data_sha256"] == run["data_sha256"]
    # A card without a digest (an earlier sensiplan's, like the shipped model's): data of
    # another size or generation config are refused; the install review scored the shipped
    # model on 20 trajectories and --update-card replaced its card's errors (exit 0).
    del card["dataset"]["sha256"]
    (model / "card.json").write_text(json.dumps(card))
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["config"]["seed"] = manifest["config"]["seed"] + 1
    (other / "manifest.json").write_text(json.dumps(manifest))
    before = (model / "card.json").read_bytes()
    code = main(["evaluate-model", str(model), str(other), "--update-card",
                 "--out", str(tmp_path / "e2.json")])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err
    assert "config.seed is" in err and "is not the dataset" in err, err
    assert (model / "card.json").read_bytes() == before
    code = main(["evaluate-model", str(model), str(directory), "--out", str(tmp_path / "e3.json")])
    assert code == 0 and "generation settings and size only" in capsys.readouterr().err
