"""Collision checking: 1 mm inside/outside per obstacle kind, growth, jax vs coal agreement."""

import tomllib
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from scipy.spatial.transform import Rotation

from sensiplan.evaluation.robustness import robust_edge_check, robust_samples_ok
from sensiplan.scenes import CollisionChecker, grown_half_extents, load_scene, scene_from_dict
from sensiplan.scenes.collision import cylinders_hit
from sensiplan.scenes.geometry import (
    mesh_is_closed,
    rotation_from_yaw_pitch_roll_deg,
    rotation_z,
    rotation_z_to_axis,
    solid_angles,
    winding_numbers,
)

MM = 1e-3
KINDS_TOML = """
name = "every kind"
[workspace]
min = [-3, -3, 0]
max = [3, 3, 3]
[start]
position = [-2.5, 0, 1]
[goal]
position = [2.5, 0, 1]
[[obstacles]]
kind = "box"
name = "axis-aligned box"
center = [-1.5, -1.5, 1.0]
half_extents = [0.3, 0.4, 0.5]
[[obstacles]]
kind = "box"
name = "rotated box"
center = [-1.5, 1.5, 1.2]
half_extents = [0.4, 0.3, 0.2]
yaw_pitch_roll_deg = [30, 20, 10]
[[obstacles]]
kind = "sphere"
center = [0, 0, 1.5]
radius = 0.3
[[obstacles]]
kind = "cylinder"
center = [1.5, 1.5, 1.2]
axis = [1, 1, 0.5]
radius = 0.2
length = 1.0
[[obstacles]]
kind = "mesh"
path = "cube.obj"
position = [1.5, -1.5, 1.0]
yaw_pitch_roll_deg = [15, 0, 0]
"""


@pytest.fixture(scope="module")
def kinds_scene(tmp_path_factory):
    import trimesh

    folder: Path = tmp_path_factory.mktemp("kinds")
    trimesh.creation.box(extents=(0.4, 0.4, 0.4)).export(folder / "cube.obj")
    (folder / "kinds.toml").write_text(KINDS_TOML)
    return load_scene(folder / "kinds.toml")


@pytest.fixture(scope="module")
def window_scene():
    return load_scene("window")


def _both(scene):
    return [CollisionChecker(scene, b) for b in ("jax", "coal")]


def _origin_for_box_center(center, rotation, scene):
    """Body origin that puts the robot box centre at ``center`` for this rotation."""
    return center - rotation @ scene.robot.center


def _classify_pair(scene, rotation, outside_center, inside_center):
    """(free, free) for the two robot-box centres with both backends, as a (2, 2) array."""
    positions = np.stack(
        [_origin_for_box_center(c, rotation, scene) for c in (outside_center, inside_center)]
    )
    rotations = np.stack([rotation, rotation])
    return np.array([c.collision_free(positions, rotations) for c in _both(scene)])


def test_one_millimetre_inside_and_outside_every_obstacle_kind(kinds_scene):
    scene = kinds_scene
    e = scene.robot.half_extents
    box, rotated, sphere, cylinder, mesh = scene.obstacles
    cases = []
    # Axis-aligned box: robot (yaw 0) approaches its -x face.
    face = box.center[0] - box.half_extents[0]
    c = np.array([face - e[0], box.center[1], box.center[2]])
    cases.append(("box", np.eye(3), c - [MM, 0, 0], c + [MM, 0, 0]))
    # Rotated box: the robot shares its attitude and approaches its local +y face.
    n = rotated.rotation[:, 1]
    c = rotated.center + (rotated.half_extents[1] + e[1]) * n
    cases.append(("rotated box", rotated.rotation, c + MM * n, c - MM * n))
    # A rolled robot's lowest corner against the rotated box's... and a tilted robot above the
    # axis-aligned box top: lowest corner z = c_z - sum_i |R_zi| e_i.
    tilt = rotation_from_yaw_pitch_roll_deg(np.array([20.0, 15.0, -25.0]))
    top = box.center[2] + box.half_extents[2]
    c = np.array([box.center[0], box.center[1], top + np.abs(tilt[2]) @ e])
    cases.append(("box top, tilted robot", tilt, c + [0, 0, MM], c - [0, 0, MM]))
    # Sphere: robot face (yaw 0) towards the sphere along +x, and a robot corner towards it.
    c = sphere.center - [sphere.radius + e[0], 0, 0]
    cases.append(("sphere face", np.eye(3), c - [MM, 0, 0], c + [MM, 0, 0]))
    corner_dir = e / np.linalg.norm(e)
    c = sphere.center - (sphere.radius + np.linalg.norm(e)) * corner_dir
    cases.append(("sphere corner", np.eye(3), c - MM * corner_dir, c + MM * corner_dir))
    # Cylinder side: the robot in the cylinder's frame (body z along the axis), +x face to the side.
    u = cylinder.rotation[:, 0]
    c = cylinder.center - (cylinder.radius + e[0]) * u
    cases.append(("cylinder side", cylinder.rotation, c - MM * u, c + MM * u))
    # Cylinder end cap.
    a = cylinder.axis
    c = cylinder.center + (cylinder.half_length + e[2]) * a
    cases.append(("cylinder cap", cylinder.rotation, c + MM * a, c - MM * a))
    # Mesh cube (0.4 m, yawed 15 deg): the robot shares the yaw and approaches its local -x face.
    yaw15 = rotation_from_yaw_pitch_roll_deg(np.array([15.0, 0.0, 0.0]))
    nx = yaw15[:, 0]
    c = mesh.vertices.mean(0) - (0.2 + e[0]) * nx
    cases.append(("mesh face", yaw15, c - MM * nx, c + MM * nx))
    for name, rotation, outside, inside in cases:
        result = _classify_pair(scene, rotation, outside, inside)
        assert result.tolist() == [[True, False]] * 2, f"{name}: (jax, coal) {result}"


def test_one_millimetre_inside_and_outside_the_workspace(window_scene):
    scene = window_scene
    e = scene.robot.half_extents
    c = np.array([-2.0, -1.0, scene.workspace_max[2] - e[2]])
    result = _classify_pair(scene, np.eye(3), c - [0, 0, MM], c + [0, 0, MM])
    assert result.tolist() == [[True, False]] * 2
    tilt = rotation_from_yaw_pitch_roll_deg(np.array([0.0, 0.0, 30.0]))
    c = np.array([-2.0, scene.workspace_min[1] + np.abs(tilt[1]) @ e, 1.5])
    result = _classify_pair(scene, tilt, c + [0, MM, 0], c - [0, MM, 0])
    assert result.tolist() == [[True, False]] * 2


def test_growth_encloses_the_minkowski_sum_and_is_exact_at_identity():
    rng = np.random.default_rng(3)
    e = np.array([0.25, 0.25, 0.095])
    rotations = Rotation.random(200, random_state=4).as_matrix()
    radii = rng.uniform(0.0, 0.2, (200, 3))
    grown = grown_half_extents(e, rotations, radii)
    # Points of the Minkowski sum: corners of the rotated body box plus corners of the radii box.
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    body = np.einsum("nij,kj->nki", rotations, signs * e)
    world = signs[None] * radii[:, None]
    sums = body[:, :, None] + world[:, None]  # (N, 8, 8, 3) extreme points of the sum
    local = np.einsum("nji,nabj->nabi", rotations, sums)
    assert np.all(np.abs(local) <= grown[:, None, None] + 1e-12)
    # Tight: at the identity it equals e + r (the sum itself).
    assert_close(grown_half_extents(e, np.eye(3)[None], radii[:1]), e + radii[:1])


def _random_poses(scene, n, seed, near=None):
    rng = np.random.default_rng(seed)
    lo, hi = scene.workspace_min, scene.workspace_max
    positions = rng.uniform(lo, hi, (n, 3))
    if near is not None:  # half of them near the obstacles, where contact is decided
        k = n // 2
        centers = near[rng.integers(0, len(near), k)]
        positions[:k] = centers + rng.normal(0.0, 0.45, (k, 3))
    rotations = Rotation.random(n, random_state=seed).as_matrix()
    radii = rng.uniform(0.0, 0.08, (n, 3)) * (rng.random((n, 1)) < 0.5)
    return positions, rotations, radii


def test_robust_check_never_less_strict_than_nominal(kinds_scene):
    checker = CollisionChecker(kinds_scene, "jax")
    centers = np.array(
        [
            getattr(o, "center", None) if hasattr(o, "center") else o.vertices.mean(0)
            for o in kinds_scene.obstacles
        ]
    )
    positions, rotations, _ = _random_poses(kinds_scene, 4096, 7, centers)
    radii = np.random.default_rng(8).uniform(0.0, 0.1, (4096, 3))
    nominal = checker.collision_free(positions, rotations)
    robust = checker.collision_free(positions, rotations, radii)
    assert not np.any(robust & ~nominal)
    assert (nominal & ~robust).sum() > 50, "the radii should make some free poses collide"


def _compare_backends(scene, n, seed, body_growth=None):
    centers = np.array(
        [o.center if hasattr(o, "center") else o.vertices.mean(0) for o in scene.obstacles]
    )
    positions, rotations, radii = _random_poses(scene, n, seed, centers)
    args = (positions, rotations, radii, body_growth)
    jax_free = CollisionChecker(scene, "jax").collision_free(*args)
    coal_checker = CollisionChecker(scene, "coal")
    coal_free = coal_checker.collision_free(*args)
    return positions, rotations, radii, jax_free, coal_free, coal_checker


def test_jax_and_coal_agree_on_10000_poses_in_the_window_scene(window_scene):
    *_, jax_free, coal_free, _ = _compare_backends(window_scene, 10_000, 11)
    assert 0.2 < jax_free.mean() < 0.8
    assert np.array_equal(jax_free, coal_free), f"{(jax_free != coal_free).sum()} disagreements"


def test_jax_and_coal_agree_on_10000_poses_with_every_obstacle_kind(kinds_scene):
    *_, jax_free, coal_free, _ = _compare_backends(kinds_scene, 10_000, 12)
    assert 0.2 < jax_free.mean() < 0.8
    # Cylinders are exact in every backend now (no prism band): no disagreement at all.
    assert np.array_equal(jax_free, coal_free), f"{(jax_free != coal_free).sum()} disagreements"


def test_backends_agree_with_a_body_growth_on_random_poses(window_scene):
    growth = np.random.default_rng(21).uniform(0.0, 0.06, (3000, 3))
    _, rotations, radii, jax_free, coal_free, _ = _compare_backends(window_scene, 3000, 22, growth)
    assert np.array_equal(jax_free, coal_free), f"{(jax_free != coal_free).sum()} disagreements"
    # The growth matters: the same poses without it are free more often.
    *_, plain_free, _, _ = _compare_backends(window_scene, 3000, 22)
    assert not np.any(jax_free & ~plain_free) and (plain_free & ~jax_free).sum() > 30


def test_backends_agree_with_a_body_growth_with_every_obstacle_kind(kinds_scene):
    growth = np.random.default_rng(23).uniform(0.0, 0.06, (3000, 3))
    *_, jax_free, coal_free, _ = _compare_backends(kinds_scene, 3000, 24, growth)
    assert 0.2 < jax_free.mean() < 0.8
    assert np.array_equal(jax_free, coal_free), f"{(jax_free != coal_free).sum()} disagreements"


def test_only_the_body_growth_makes_a_hit(kinds_scene):
    """A robot pitched 30 deg whose radii-grown box (0.01 m along world y and z) is 2 cm from the
    axis-aligned box's -x face: free; a body-frame growth of 0.03 m along body x is not;
    the jax functions with and without the keyword, and every backend, agree."""
    scene = kinds_scene
    box = scene.obstacles[0]
    rotation = rotation_from_yaw_pitch_roll_deg(np.array([0.0, 30.0, 0.0]))
    radii = np.array([[0.0, 0.01, 0.01]])
    growth = np.array([[0.03, 0.0, 0.0]])
    grown = grown_half_extents(scene.robot.half_extents, rotation[None], radii)[0]
    reach = np.abs(rotation[0]) @ grown  # world x half extent of the radii-grown robot box
    center = np.array([box.center[0] - box.half_extents[0] - reach - 0.02, *box.center[1:]])
    position = _origin_for_box_center(center, rotation, scene)[None]
    for checker in _both(scene):
        assert checker.collision_free(position, rotation[None], radii).tolist() == [True]
        assert checker.collision_free(position, rotation[None], radii, growth).tolist() == [False]
        assert checker.collision_free(position, rotation[None], radii, growth * 0.5).tolist() == [
            True
        ]  # 0.015 m * cos 30 deg = 0.013 m < 0.02 m
    checker = CollisionChecker(scene, "jax")
    args = [jnp.asarray(a) for a in (position, rotation[None], radii)]
    obstacle_free = jax.jit(checker.jax_obstacle_free)
    assert bool(obstacle_free(*args)[0])
    assert bool(obstacle_free(*args, None)[0])
    assert not bool(obstacle_free(*args, body_growth=jnp.asarray(growth))[0])
    assert not bool(jax.jit(checker.jax_collision_free)(*args, jnp.asarray(growth))[0])
    assert checker.colliding_obstacles(position[0], rotation, radii[0], growth[0]) == [0]
    assert checker.colliding_obstacles(position[0], rotation, radii[0]) == []


def test_body_growth_reaches_the_workspace_check(window_scene):
    scene = window_scene
    e, c = scene.robot.half_extents, scene.robot.center
    origin = np.array([-2.0, -1.0, scene.workspace_max[2] - e[2] - c[2] - 0.01])[None]
    rotation = np.eye(3)[None]
    for checker in _both(scene):
        assert checker.inside_workspace(origin, rotation).tolist() == [True]
        assert checker.inside_workspace(origin, rotation, None, [[0, 0, 0.011]]).tolist() == [False]
    fn = CollisionChecker(scene, "jax").jax_inside_workspace
    zero = jnp.zeros((1, 3))
    assert bool(fn(origin, rotation, zero)[0])
    assert not bool(fn(origin, rotation, zero, jnp.array([[0.0, 0.0, 0.011]]))[0])


def test_clearance_sign_matches_collision(window_scene):
    positions, rotations, _ = _random_poses(window_scene, 300, 5)
    checker = CollisionChecker(window_scene, "coal")
    free = checker.collision_free(positions, rotations)
    clearance = checker.clearance(positions, rotations)
    assert np.all(clearance[free] > 0) and np.all(clearance[~free] <= 1e-9)
    # An exact value: robot at rest 0.3 m in front of the wall (x), far from floor and edges.
    e, c = window_scene.robot.half_extents, window_scene.robot.center
    origin = np.array([-0.05 - e[0] - 0.3, -1.0, 1.5 - c[2]])
    assert_close(checker.clearance(origin[None], np.eye(3)[None]), [0.3], rtol=1e-6)


def test_jax_collision_function_inside_jit_and_robust_core(window_scene):
    checker = CollisionChecker(window_scene, "jax")
    t = 20
    # A straight edge through the middle of the window at hover attitude.
    x = np.linspace(-1.0, 1.0, t)
    positions = np.stack([x, np.full(t, 0.6), np.full(t, 1.0 + 0.055)], -1)
    rotations = np.broadcast_to(np.eye(3), (t, 3, 3))
    u = np.full((t, 4), 4627.0)
    u_min, u_max = np.zeros(4), np.full(4, 2.0e4)

    @jax.jit
    def edge_ok(positions, rotations, r_pos, u, r_u, mask):
        return robust_samples_ok(
            checker.jax_obstacle_free,
            checker.jax_inside_workspace,
            positions,
            rotations,
            r_pos,
            u,
            r_u,
            jnp.asarray(u_min),
            jnp.asarray(u_max),
            mask,
        )

    # jax_collision_free inside another jitted function: obstacles and workspace together.
    wrapped = jax.jit(lambda p, r, d: jnp.sum(checker.jax_collision_free(p, r, d)))
    off_room = positions + np.array([0.0, 0.0, 1.5])  # the box top goes above z = 2.5
    assert int(wrapped(positions, rotations, np.zeros((t, 3)))) == t
    assert int(wrapped(off_room, rotations, np.zeros((t, 3)))) == 0
    mask = np.ones(t, bool)
    small, large = np.full((t, 3), 0.05), np.full((t, 3), 0.3)
    zero_u = np.zeros((t, 4))
    assert bool(edge_ok(positions, rotations, small, u, zero_u, mask))
    assert not bool(edge_ok(positions, rotations, large, u, zero_u, mask))  # 0.3 m won't fit
    assert not bool(edge_ok(positions, rotations, small, u, np.full((t, 4), 5000.0), mask))
    # Masked-out samples do not count.
    bad = positions.copy()
    bad[-1] = [0.05, -1.0, 1.0]  # inside the wall
    assert not bool(edge_ok(bad, rotations, small, u, zero_u, mask))
    assert bool(edge_ok(bad, rotations, small, u, zero_u, np.arange(t) < t - 1))
    # The numpy wrapper says which sample and why, on both backends.
    for backend in ("jax", "coal"):
        c = CollisionChecker(window_scene, backend)
        result = robust_edge_check(c, bad, rotations, small, u, None, u_min, u_max)
        assert (result.valid, result.first_invalid, result.reason) == (False, t - 1, "collision")
        high = u.copy()
        high[3, 2] = 2.0e4 + 1.0
        result = robust_edge_check(c, positions, rotations, small, high, None, u_min, u_max)
        assert (result.valid, result.first_invalid, result.reason) == (False, 3, "input bounds")
        assert robust_edge_check(c, positions, rotations, small, u, None, u_min, u_max).valid


# ----------------------------------------------------------------------------- exact cylinders
def _coal_box_cylinder(e, box_rot, box_center, rho, h, cyl_rot, nearest=False):
    """coal's distance (GJK tolerance 1e-10) between a box and a cylinder at the origin."""
    import coal

    request = coal.DistanceRequest()
    request.gjk_tolerance = 1e-10
    result = coal.DistanceResult()
    d = coal.distance(
        coal.Box(*(2 * e)),
        coal.Transform3s(box_rot, box_center),
        coal.Cylinder(rho, 2 * h),
        coal.Transform3s(cyl_rot, np.zeros(3)),
        request,
        result,
    )
    if not nearest:
        return d
    n = result.getNearestPoint1() - result.getNearestPoint2()
    return d, n / np.linalg.norm(n)


def _cylinder_pairs(kind, n, rng):
    """Random box / cylinder pairs: box half extents (n, 3), rotations, centres; cylinder radii,
    half lengths, rotations (axis = third column) at the origin. ``kind`` picks the attitudes:
    general, a vertical cylinder and a yawed box (the common degenerate case: two zero axis
    components in the box frame), one zero component (a pitched and yawed box by a vertical
    cylinder, a yawed box by a horizontal one), or both from the 24 rotations of the cube."""
    e = rng.uniform(0.02, 0.5, (n, 3))
    centers = rng.normal(0.0, 0.6, (n, 3))
    rho, h = rng.uniform(0.05, 0.5, n), rng.uniform(0.05, 1.0, n)
    if kind == "general":
        box_rots = Rotation.random(n, random_state=rng.integers(1 << 31)).as_matrix()
        cyl_rots = np.stack([rotation_z_to_axis(v) for v in rng.normal(size=(n, 3))])
    elif kind == "vertical":
        box_rots = rotation_z(rng.uniform(-np.pi, np.pi, n))
        cyl_rots = np.broadcast_to(np.eye(3), (n, 3, 3))
        centers[: n // 3] = np.round(centers[: n // 3], 1)  # shared planes, ties
    elif kind == "one zero":  # pitched + yawed box, vertical cylinder; or a horizontal one
        yaw, pitch = rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.5, 0.5, n)
        box_rots = rotation_z(yaw) @ np.stack(
            [Rotation.from_euler("y", p).as_matrix() for p in pitch]
        )
        cyl_rots = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        half = n // 2
        box_rots[half:] = rotation_z(yaw[half:])
        cyl_rots[half:] = [rotation_z_to_axis([np.cos(t), np.sin(t), 0.0]) for t in pitch[half:]]
    else:
        cube = Rotation.create_group("O").as_matrix()
        box_rots, cyl_rots = cube[rng.integers(0, 24, n)], cube[rng.integers(0, 24, n)]
        centers[: n // 3] = np.round(centers[: n // 3], 1)
    return e, box_rots, centers, rho, h, cyl_rots


def _jax_cylinder_hits(e, box_rots, centers, rho, h, cyl_rots):
    one = lambda c, b, half, r, rr, hh: cylinders_hit(  # noqa: E731
        c[None], b[None], half[None], jnp.zeros((1, 3)), r[None], rr[None], hh[None]
    )[0, 0]
    return np.asarray(jax.jit(jax.vmap(one))(centers, box_rots, e, cyl_rots, rho, h))


@pytest.mark.parametrize("kind", ["general", "vertical", "one zero", "cube"])
def test_cylinders_are_exact_against_coal_on_random_and_near_contact_poses(kind):
    """Random pairs, then every separated one moved along coal's nearest-point normal to a gap of
    +-10^U(-7, -3) m (a translation along the closest direction changes the distance by exactly
    the step; a step past contact puts a box point inside the cylinder): no penetration is ever
    free, and no gap of 1e-7 m or more is a hit. With the four kinds, 16,000 + 11,356 poses."""
    rng = np.random.default_rng({"general": 31, "vertical": 32, "one zero": 34, "cube": 33}[kind])
    e, box_rots, centers, rho, h, cyl_rots = _cylinder_pairs(kind, 4000, rng)
    hit = _jax_cylinder_hits(e, box_rots, centers, rho, h, cyl_rots)
    pairs = zip(e, box_rots, centers, rho, h, cyl_rots, strict=True)
    d = np.array([_coal_box_cylinder(*pair) for pair in pairs])
    assert 0.15 < hit.mean() < 0.6
    assert not np.any(~hit & (d < -1e-7)), "a penetrating box is free"
    assert not np.any(hit & (d > 1e-7)), "a separated box collides"
    separated = np.flatnonzero(d > 1e-4)
    gaps = rng.choice([-1.0, 1.0], len(separated)) * 10 ** rng.uniform(-7, -3, len(separated))
    moved = centers.copy()
    for gap, k in zip(gaps, separated, strict=True):
        dist, normal = _coal_box_cylinder(
            e[k], box_rots[k], centers[k], rho[k], h[k], cyl_rots[k], nearest=True
        )
        moved[k] = centers[k] - (dist - gap) * normal
    near = _jax_cylinder_hits(e, box_rots, moved, rho, h, cyl_rots)[separated]
    assert len(separated) > 2000
    assert np.all(near[gaps < 0]), f"{np.sum(~near[gaps < 0])} penetrations reported free"
    assert not np.any(near[gaps > 0]), f"{np.sum(near[gaps > 0])} gaps reported as hits"


def test_cylinder_slack_is_the_only_conservativeness():
    """A box face at gap g from the cylinder side, and from its cap: a hit iff g <= slack
    (1e-9 m by default), and iff g <= 0 with no slack."""
    e = np.array([[0.2, 0.3, 0.1]])
    rot, zero = np.eye(3)[None], np.zeros((1, 3))
    radius, half_length = np.array([0.25]), np.array([0.5])
    hits = jax.jit(cylinders_hit, static_argnames="slack")
    for gap, expected in [(2e-9, False), (0.5e-9, True), (0.0, True), (-1e-6, True)]:
        side = np.array([[0.25 + 0.2 + gap, 0.0, 0.0]])  # the box's -x face faces the side
        cap = np.array([[0.1, 0.0, 0.5 + 0.1 + gap]])  # the box's -z face faces the top cap
        for center in (side, cap):
            got = hits(center, rot, e, zero, rot, radius, half_length)
            assert bool(got[0, 0]) == expected, (gap, center)
            got = hits(center, rot, e, zero, rot, radius, half_length, slack=0.0)
            assert bool(got[0, 0]) == (gap <= 0.0), (gap, center)


# ----------------------------------------------------------------------------- bounded memory
def test_chunked_check_equals_the_unchunked_call_with_one_compiled_shape(kinds_scene):
    from sensiplan.scenes.collision import chunked_check

    checker = CollisionChecker(kinds_scene, "jax")
    traces = []

    def counted(p, r, d, g=None):
        traces.append(p.shape)
        return checker.jax_collision_free(p, r, d, g)

    centers = np.array(
        [o.center if hasattr(o, "center") else o.vertices.mean(0) for o in kinds_scene.obstacles]
    )
    positions, rotations, radii = _random_poses(kinds_scene, 1000, 41, centers)
    growth = np.random.default_rng(42).uniform(0.0, 0.05, (1000, 3))
    whole = np.asarray(jax.jit(checker.jax_collision_free)(positions, rotations, radii))
    whole_grown = np.asarray(
        jax.jit(checker.jax_collision_free)(positions, rotations, radii, growth)
    )
    assert 0.2 < whole.mean() < 0.9 and np.any(whole != whole_grown)
    for n in (1000, 256, 255, 1, 0):  # a partial last chunk, exact multiples, one, none
        got = chunked_check(counted, positions[:n], rotations[:n], radii[:n], chunk=128)
        assert got.dtype == bool and np.array_equal(got, whole[:n]), n
        got = chunked_check(counted, positions[:n], rotations[:n], radii[:n], growth[:n], 128)
        assert np.array_equal(got, whole_grown[:n]), n
    assert traces == [(128, 3), (128, 3)], "one compiled shape per (fn, growth given)"
    # radii None = zeros; the obstacle-only function of the checker.
    nominal = chunked_check(checker.jax_obstacle_free, positions, rotations, chunk=300)
    expected = jax.jit(checker.jax_obstacle_free)(positions, rotations, np.zeros((1000, 3)))
    assert np.array_equal(nominal, np.asarray(expected)) and not nominal.all()
    with pytest.raises(ValueError, match="chunk"):
        chunked_check(counted, positions, rotations, chunk=0)


# ----------------------------------------------------------------------------- closed meshes
SOLIDS_TOML = """
name = "solids"
[workspace]
min = [-4, -4, 0]
max = [4, 4, 4]
[start]
position = [-3.5, -3.5, 1]
[goal]
position = [3.5, 3.5, 1]
[[obstacles]]
kind = "mesh"
name = "closed cube"
path = "cube.obj"
position = [-2.0, 0.0, 2.0]
yaw_pitch_roll_deg = [20, 10, 0]
[[obstacles]]
kind = "mesh"
name = "closed icosphere"
path = "sphere.obj"
position = [0.5, 0.0, 2.0]
[[obstacles]]
kind = "mesh"
name = "open cube"
path = "open_cube.obj"
position = [2.8, 0.0, 2.0]
"""


@pytest.fixture(scope="module")
def solids_scene(tmp_path_factory):
    import trimesh

    folder: Path = tmp_path_factory.mktemp("solids")
    cube = trimesh.creation.box(extents=(1.6, 1.6, 1.6))
    cube.export(folder / "cube.obj")
    trimesh.creation.icosphere(subdivisions=2, radius=1.0).export(folder / "sphere.obj")
    open_cube = trimesh.Trimesh(cube.vertices, cube.faces[1:], process=False)  # one face removed
    open_cube.export(folder / "open_cube.obj")
    (folder / "solids.toml").write_text(SOLIDS_TOML)
    return load_scene(folder / "solids.toml")


def test_mesh_closedness():
    import trimesh

    for mesh in (trimesh.creation.box(), trimesh.creation.icosphere(subdivisions=2)):
        v, f = mesh.vertices, mesh.faces
        assert mesh_is_closed(v, f)
        assert mesh_is_closed(v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3))  # unmerged
        assert not mesh_is_closed(v, f[1:]), "a face removed: open"
        flipped = f.copy()
        flipped[0] = flipped[0, ::-1]
        assert not mesh_is_closed(v, flipped), "one face against the others: not consistent"
        assert not mesh_is_closed(v, np.concatenate([f, f[:1]])), "an edge in three faces"
        assert mesh_is_closed(v, f[:, ::-1]), "inward orientation is still consistent"


def test_winding_number_against_independent_values():
    import trimesh

    rng = np.random.default_rng(51)
    # Solid angle of the octant triangle seen from the origin: 4 pi / 8 (the sphere's octant).
    octant = np.eye(3)[None]
    assert_close(solid_angles(np.zeros((1, 3)), octant), [[np.pi / 2]], rtol=1e-12)
    # A cube face seen from the cube's centre: 4 pi / 6 per face (two triangles each).
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    omega = solid_angles(np.zeros((1, 3)), cube.triangles)[0]
    normals = np.round(cube.face_normals).astype(int)
    for axis in range(3):
        for sign in (-1, 1):
            face = normals[:, axis] == sign
            assert_close(omega[face].sum(), 4 * np.pi / 6, rtol=1e-12)  # outward: positive
    # Inside / outside points decided independently (the cube's box, the icosphere's inscribed
    # and circumscribed spheres): winding +1 inside (outward orientation), 0 outside.
    points = rng.uniform(-1.0, 1.0, (2000, 3))
    w = winding_numbers(points, cube.triangles)
    inside, outside = np.all(np.abs(points) < 0.499, 1), np.any(np.abs(points) > 0.501, 1)
    assert inside.sum() > 150 and outside.sum() > 1500
    assert_close(w[inside], 1.0, atol=1e-9)
    assert_close(w[outside], 0.0, atol=1e-9)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.8)
    radius = np.linalg.norm(points, axis=1)
    w = winding_numbers(points, sphere.triangles)
    assert_close(w[radius < 0.78], 1.0, atol=1e-9)  # below the inradius (0.786 m)
    assert_close(w[radius > 0.8], 0.0, atol=1e-9)
    # Reversed orientation flips the sign; the JAX form agrees with numpy.
    assert_close(winding_numbers(points[:50], sphere.triangles[:, ::-1]), -w[:50], atol=1e-12)
    jax_omega = solid_angles(jnp.asarray(points[:50]), jnp.asarray(sphere.triangles), xp=jnp)
    assert_close(np.asarray(jax_omega).sum(-1) / (4 * np.pi), w[:50], atol=1e-12)


def test_box_inside_a_closed_mesh_collides_inside_an_open_one_does_not(solids_scene):
    scene = solids_scene
    closed_cube, sphere, open_cube = scene.obstacles
    from sensiplan.scenes import SceneArrays

    assert SceneArrays.from_scene(scene).mesh_closed == (True, True, False)
    rotation = rotation_from_yaw_pitch_roll_deg(np.array([35.0, 5.0, -8.0]))
    centers = {
        "closed cube": closed_cube.vertices.mean(0),
        "closed icosphere": sphere.vertices.mean(0) + [0.1, -0.1, 0.05],
        "open cube": open_cube.vertices.mean(0),
        "outside": np.array([1.9, -2.5, 2.0]),
    }
    positions = np.stack([_origin_for_box_center(c, rotation, scene) for c in centers.values()])
    rotations = np.broadcast_to(rotation, (len(centers), 3, 3))
    for checker in _both(scene):
        free = checker.collision_free(positions, rotations)
        assert free.tolist() == [False, False, True, True], checker.backend
        # No triangle is touched: the solid test alone decides (the robust growth keeps it).
        assert checker.collision_free(positions, rotations, np.full((4, 3), 0.05)).tolist() == [
            False,
            False,
            True,
            True,
        ]
    checker = CollisionChecker(scene, "coal")
    assert checker.colliding_obstacles(positions[0], rotation) == [0]
    assert checker.colliding_obstacles(positions[1], rotation) == [1]
    assert checker.colliding_obstacles(positions[2], rotation) == []
    clearance = checker.clearance(positions, rotations)
    assert clearance[0] < -0.2 and clearance[1] < -0.2 and clearance[2] > 0 and clearance[3] > 0
    # The pure JAX function inside jit agrees.
    fn = jax.jit(CollisionChecker(scene, "jax").jax_obstacle_free)
    got = fn(jnp.asarray(positions), jnp.asarray(rotations), jnp.zeros((4, 3)))
    assert np.asarray(got).tolist() == [False, False, True, True]


def test_scenes_of_the_same_sizes_share_compiled_checks(window_scene):
    # The scene is an argument of the jitted checks (WorldArrays), not a constant: another scene
    # with the same padded obstacle counts reuses the program (issue 13).
    from sensiplan.planners import EstimatorContext, make_estimator
    from sensiplan.scenes import WorldArrays, chunked_check, world_obstacle_free
    from sensiplan.scenes.collision import _jitted_check

    data = tomllib.loads((resources.files("sensiplan.scenes") / "builtin" / "window.toml")
                        .read_text())  # fmt: skip
    for obstacle in data["obstacles"]:
        obstacle["center"] = [c + 0.3 for c in obstacle["center"]]
    moved = scene_from_dict(data, "moved.toml")
    worlds = [WorldArrays.from_scene(s) for s in (window_scene, moved)]
    assert worlds[0].box_centers.shape == worlds[1].box_centers.shape == (8, 3)  # 5 boxes, padded
    rng = np.random.default_rng(0)
    positions = rng.uniform([-3, -1.75, 0], [3, 1.75, 2.5], (500, 3))
    rotations = np.broadcast_to(np.eye(3), (500, 3, 3))
    results = [chunked_check(world_obstacle_free, positions, rotations, world=w, chunk=256)
               for w in worlds]  # fmt: skip
    assert _jitted_check(world_obstacle_free, False, True)._cache_size() == 1
    # Padding changes nothing: the same answers as coal on each scene.
    for scene, free in zip((window_scene, moved), results, strict=True):
        expected = CollisionChecker(scene, "coal").collision_free(positions, rotations)
        inside = CollisionChecker(scene, "coal").inside_workspace(positions, rotations)
        assert np.array_equal(free[inside], expected[inside])
    assert not np.array_equal(results[0], results[1])
    # The estimators' programs do not embed the scene either: identical lowered text.
    from sensiplan.dynamics import make_quadrotor_system

    system = make_quadrotor_system()
    texts = []
    for scene in (window_scene, moved):
        nominal = make_estimator("nominal", EstimatorContext.from_scene(scene, system=system))
        ref = np.zeros((4, 24, 18))
        mask = np.ones((4, 24), bool)
        texts.append(nominal._batch.lower(ref, mask, nominal._world).as_text())
    assert texts[0] == texts[1]


def test_a_large_mesh_is_checked_in_smaller_chunks_and_agrees_with_coal(tmp_path) -> None:
    """A closed 1,280-triangle sphere (a review's 4,680-triangle ball took 15.6 GB in 4,096-pose
    chunks): chunked_check with a world caps a chunk at POSE_TRIANGLE_PAIRS (pose, triangle)
    pairs, and only the triangles near a chunk's poses are tested (a broad phase); its verdicts
    (obstacles and workspace) on poses around and inside the ball equal coal's, and with grown
    boxes those of one call on the whole world."""
    import trimesh

    from sensiplan.scenes.collision import (
        POSE_TRIANGLE_PAIRS,
        chunked_check,
        mesh_chunk,
        world_collision_free,
    )

    trimesh.creation.icosphere(subdivisions=3, radius=1.0).export(tmp_path / "ball.obj")
    (tmp_path / "ball.toml").write_text(
        'name = "ball"\n[workspace]\nmin = [-3, -3, 0]\nmax = [3, 3, 3]\n'
        "[start]\nposition = [-2.5, 0, 1.5]\n[goal]\nposition = [2.5, 0, 1.5]\n"
        '[[obstacles]]\nkind = "mesh"\npath = "ball.obj"\nposition = [0, 0, 1.5]\n'
    )
    scene = load_scene(tmp_path / "ball.toml")
    jax_checker, coal_checker = _both(scene)
    world = jax_checker.world
    pairs = int(world.triangles.shape[0]) + int(world.closed_triangles.shape[0])
    chunk = mesh_chunk(4096, world)
    assert chunk < 4096 and chunk * pairs <= POSE_TRIANGLE_PAIRS and chunk & (chunk - 1) == 0
    rng = np.random.default_rng(4)
    positions = np.array([0.0, 0.0, 1.5]) + rng.uniform(-1.6, 1.6, (600, 3))
    rotations = np.stack([rotation_z(a) for a in rng.uniform(-np.pi, np.pi, 600)])
    free = chunked_check(world_collision_free, positions, rotations, chunk=4096, world=world)
    assert np.array_equal(free, coal_checker.collision_free(positions, rotations))
    assert 50 < free.sum() < 550, "poses both free and in collision"
    # grown boxes (tube radii, body growth): the chunks' broad phase keeps every triangle a
    # grown box can touch, so the verdicts equal one call on the whole world
    radii = rng.uniform(0.0, 0.15, (600, 3))
    growth = rng.uniform(0.0, 0.05, (600, 3))
    order = np.argsort(positions[:, 0])  # chunks of 64 then span x-slabs of ~0.35 m
    positions, rotations = positions[order], rotations[order]
    from sensiplan.scenes.collision import _near_world

    near = _near_world(world, positions[:64], rotations[:64], radii[:64], growth[:64])
    assert near.triangles.shape[0] < world.triangles.shape[0], "the broad phase drops some"
    whole = np.asarray(world_collision_free(world, positions, rotations, radii, growth))
    chunked = chunked_check(world_collision_free, positions, rotations, radii, growth, chunk=64,
                            world=world)  # fmt: skip
    assert np.array_equal(chunked, whole) and whole.sum() < free.sum()


def _brute_clearance(checker, positions, rotations):
    """The clearance of ``CollisionChecker.clearance`` asking coal about every obstacle."""
    import coal

    scene = checker.scene
    half = scene.robot.half_extents
    robot, request = coal.Box(*(2.0 * half)), coal.DistanceRequest()
    out = []
    for p, rot in zip(positions, rotations, strict=True):
        center = p + rot @ scene.robot.center
        tf = coal.Transform3s(rot, center)
        best = np.inf
        for index, (geometry, obstacle_tf) in enumerate(checker._coal_objects()):
            d = coal.distance(robot, tf, geometry, obstacle_tf, request, coal.DistanceResult())
            if d > 0 and checker._inside_solid(index, center):
                d = -d
            best = min(best, d)
        extent = np.abs(rot) @ half
        out.append(min(best, np.min(center - extent - scene.workspace_min),
                       np.min(scene.workspace_max - center - extent)))
    return np.array(out)


@pytest.fixture(scope="module")
def many_scene(tmp_path_factory):
    """150 boxes (some long and slender: their circumscribed spheres are loose), spheres and
    tilted cylinders along a 12 m hall, and a closed icosphere mesh of 320 triangles."""
    import trimesh

    folder: Path = tmp_path_factory.mktemp("many")
    rng = np.random.default_rng(5)
    trimesh.creation.icosphere(subdivisions=2, radius=0.3).export(folder / "ball.obj")
    lines = ['name = "many"', "[workspace]", "min = [0.0, -1.5, 0.0]", "max = [12.0, 1.5, 3.0]",
             "[start]", "position = [0.3, 0.0, 0.3]", "[goal]", "position = [11.7, 0.0, 0.3]"]
    for k in range(150):
        c = [float(rng.uniform(1.0, 11.0)), float(rng.uniform(-1.2, 1.2)),
             float(rng.uniform(1.0, 2.6))]
        kind = ("box", "sphere", "cylinder")[k % 3]
        lines += ["[[obstacles]]", f'kind = "{kind}"', f"center = {c}"]
        if kind == "box":
            half = [1.2, 0.03, 0.03] if k % 9 == 0 else rng.uniform(0.05, 0.25, 3).tolist()
            lines += [f"half_extents = {half}",
                      f"yaw_pitch_roll_deg = {rng.uniform(-40, 40, 3).tolist()}"]
        else:
            lines += [f"radius = {float(rng.uniform(0.05, 0.2))}"]
        if kind == "cylinder":
            lines += [f"length = {float(rng.uniform(0.2, 0.8))}",
                      f"axis = {rng.normal(size=3).tolist()}"]
    lines += ["[[obstacles]]", 'kind = "mesh"', 'path = "ball.obj"', "position = [6.0, 0.0, 1.5]"]
    (folder / "many.toml").write_text("\n".join(lines) + "\n")
    return load_scene(folder / "many.toml")


def _near_contact_poses(scene, n, seed):
    """Poses in spatial (x) order, most within a few cm of some obstacle's surface: each robot
    box centre put at the coal contact distance from a random obstacle along a random ray."""
    import coal

    rng = np.random.default_rng(seed)
    checker = CollisionChecker(scene, "coal")
    objects = checker._coal_objects()
    rotations = Rotation.random(n, random_state=seed).as_matrix()
    robot = coal.Box(*(2.0 * scene.robot.half_extents))
    positions = np.empty((n, 3))
    for k in range(n):
        index = int(rng.integers(len(objects)))
        geometry, tf = objects[index]
        ray = rng.normal(size=3)
        ray /= np.linalg.norm(ray)
        inside, outside = 0.0, 3.0
        for _ in range(20):  # bisect the contact distance along the ray
            middle = 0.5 * (inside + outside)
            centre = tf.getTranslation() + middle * ray
            hit = coal.collide(robot, coal.Transform3s(rotations[k], centre), geometry, tf,
                               coal.CollisionRequest(), coal.CollisionResult())
            inside, outside = (middle, outside) if hit else (inside, middle)
        centre = tf.getTranslation() + (outside + rng.normal(0.0, 0.03)) * ray
        positions[k] = centre - rotations[k] @ scene.robot.center
    order = np.argsort(positions[:, 0])
    return positions[order], rotations[order]


@pytest.mark.parametrize("fixture", ["kinds_scene", "solids_scene", "many_scene"])
def test_clearance_asks_few_obstacles_and_equals_asking_all(fixture, request):
    """``clearance`` skips obstacles whose circumscribed sphere is farther than the best distance
    found: on random and near-contact poses (penetrations and boxes inside closed meshes
    included) it equals asking coal about every obstacle."""
    scene = request.getfixturevalue(fixture)
    checker = CollisionChecker(scene, "coal")
    centers = np.array([o.center if hasattr(o, "center") else o.vertices.mean(0)
                        for o in scene.obstacles])  # fmt: skip
    positions, rotations, _ = _random_poses(scene, 200, 7, centers)
    if fixture == "many_scene":
        positions, rotations = _near_contact_poses(scene, 200, 8)
    fast = checker.clearance(positions, rotations)
    assert np.array_equal(fast, _brute_clearance(checker, positions, rotations))
    assert (fast < 0).sum() > 20 and (fast > 0).sum() > 20


def test_the_broad_phase_gives_each_chunk_the_near_obstacles_of_every_kind(many_scene):
    """``chunked_check`` with a world passes each chunk only the boxes, spheres, cylinders and
    mesh triangles near its poses (``_near_world``): on 150 obstacles and near-contact poses in
    spatial order, every chunk's world is smaller and the verdict equals one call on the whole
    world, with tube radii and body growth."""
    from sensiplan.scenes.collision import _near_world, chunked_check, world_obstacle_free

    rng = np.random.default_rng(5)
    world = CollisionChecker(many_scene, "jax").world
    positions, rotations = _near_contact_poses(many_scene, 1024, 9)
    radii = rng.uniform(0.0, 0.02, (1024, 3))
    growth = rng.uniform(0.0, 0.01, (1024, 3))
    near = _near_world(world, positions[:128], rotations[:128], radii[:128], growth[:128])
    for name in ("box_valid", "sphere_valid", "cylinder_valid", "triangle_valid"):
        assert getattr(near, name).shape[0] < getattr(world, name).shape[0], name
    whole = np.asarray(world_obstacle_free(world, positions, rotations, radii, growth))
    chunked = chunked_check(world_obstacle_free, positions, rotations, radii, growth, chunk=128,
                            world=world)  # fmt: skip
    assert np.array_equal(chunked, whole)
    assert 50 < whole.sum() < 970, ("poses both free and in collision", whole.sum())
