"""compute_tubes pads trajectories to a few bucket lengths (zero-length intervals are exact
identities): the tubes equal the unpadded rollout's, and lengths in one bucket share one
compiled rollout."""

from helpers import assert_close

from sensiplan.dynamics import make_quadrotor_system
from sensiplan.sensitivity import compute_tubes
from sensiplan.sensitivity.rollout import (
    _rollout_jit,
    closed_loop_rollout,
    initial_rollout_state,
)
from sensiplan.sensitivity.tubes import tube_radii, tubes_bucket
from sensiplan.steering import FlatState, KinosplineSteering


def test_bucket_lengths() -> None:
    assert [tubes_bucket(n) for n in (1, 32, 33, 64, 65, 300, 512, 513, 1100)] == [
        32, 32, 64, 64, 128, 512, 512, 1024, 1536]  # fmt: skip


def test_padded_tubes_equal_the_unpadded_rollout_and_share_one_program() -> None:
    system = make_quadrotor_system()
    steering = KinosplineSteering()
    short = steering.steer(FlatState.from_position([0.0, 0.0, 1.0]),
                           FlatState.from_position([0.6, 0.2, 1.1]))  # fmt: skip
    long = steering.steer(FlatState.from_position([0.0, 0.0, 1.0]),
                          FlatState.from_position([1.2, -0.4, 1.3]))  # fmt: skip
    assert short.num_samples != long.num_samples
    assert tubes_bucket(short.num_samples) == tubes_bucket(long.num_samples)
    tubes = compute_tubes(system, long)
    ref = long.reference_samples()
    init = initial_rollout_state(system, ref[0])
    direct = closed_loop_rollout(system, ref, long.intervals_s(), init)  # no padding
    delta_p = system.delta_p
    assert tubes.q.shape == (long.num_samples, system.state_dim)
    assert_close(tubes.q, direct.q, rtol=1e-12, atol=1e-13, what="nominal states")
    assert_close(tubes.Pi, direct.Pi, rtol=1e-10, atol=1e-13, what="Pi")
    assert_close(tubes.r_q, tube_radii(direct.Pi, delta_p, "ellipsoid"), rtol=1e-10,
                 atol=1e-13, what="state radii")  # fmt: skip
    assert_close(tubes.r_u, tube_radii(direct.Theta, delta_p, "ellipsoid"), rtol=1e-10,
                 atol=1e-9, what="input radii")  # fmt: skip
    assert_close(tubes.final.q, direct.final.q, rtol=1e-12, atol=1e-13, what="final state")
    assert_close(tubes.final.Pi, direct.final.Pi, rtol=1e-10, atol=1e-13, what="final Pi")
    programs = _rollout_jit._cache_size()
    other = compute_tubes(system, short)
    assert _rollout_jit._cache_size() == programs, "a length in the same bucket recompiled"
    assert other.r_q.shape == (short.num_samples, system.state_dim)
