"""Collision-checking benchmarks.

* ``edge``: robust checks of a 20-sample edge in the window scene, jax (jitted) vs coal
  (target, issue 3: one 20-sample robust edge check under 0.1 ms), and raw box-box queries in
  coal. (python-fcl, measured here at about coal's speed, was dropped: coal alone has the signed
  distance the verdict needs.)
* ``cylinders`` (issue 12): the nominal check of N poses in the slalom test scene (5 cylinders),
  against the same scene with each cylinder replaced by a box of the same size, measured in the
  same run (ratios to boxes), for the exact cylinder test and the previous 64-gon prism; then
  the conservativeness of both against coal's signed distance on near-contact poses, split into
  the slab case (box wholly between the cap planes) and near the caps.

Run: .venv/bin/python benchmarks/collision.py [edge|cylinders|all]
"""

from __future__ import annotations

import sys
import time
import tomllib
from pathlib import Path
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

import sensiplan
from sensiplan.evaluation.robustness import robust_edge_check, robust_samples_ok
from sensiplan.scenes import (
    CollisionChecker,
    collision,
    load_scene,
    make_obstacle_free_fn,
    scene_from_dict,
)
from sensiplan.scenes.geometry import rotation_z_to_axis

SLALOM = Path(__file__).resolve().parents[1] / "tests" / "scenes" / "slalom.toml"

TARGET_S = 1e-4
ROUNDS = 25  # interleaved timing rounds of the cylinder / box comparison (best of)
SAMPLES = 20


def _best_of(fn, repeats: int, inner: int) -> float:
    """Best mean time per call [s] over ``repeats`` rounds of ``inner`` calls."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - start) / inner)
    return best


def edge_benchmark() -> None:
    """The 20-sample robust edge check (jax, coal, fcl) and raw box-box queries."""
    scene = load_scene("window")
    rng = np.random.default_rng(0)
    x = np.linspace(-1.5, 1.5, SAMPLES)
    positions = np.stack([x, np.full(SAMPLES, 0.6), np.full(SAMPLES, 1.055)], -1)
    positions += rng.normal(0, 0.01, positions.shape)
    rotations = Rotation.from_euler("xyz", rng.normal(0, 0.05, (SAMPLES, 3))).as_matrix()
    r_pos = np.full((SAMPLES, 3), 0.03)
    u = np.full((SAMPLES, 4), 4627.0)
    r_u = np.full((SAMPLES, 4), 50.0)
    u_min, u_max = np.zeros(4), np.full(4, 2.0e4)
    rows = []

    noop = jax.jit(lambda p: p[0, 0] > 0)
    noop(jnp.asarray(positions)).block_until_ready()
    dispatch = _best_of(lambda: noop(jnp.asarray(positions)).block_until_ready(), 5, 2000)
    rows.append(("jax jit, trivial function (dispatch floor)", dispatch))

    jc = CollisionChecker(scene, "jax")

    def edge_ok(p, r, rp, uu, ru):
        return robust_samples_ok(
            jc.jax_obstacle_free,
            jc.jax_inside_workspace,
            p,
            r,
            rp,
            uu,
            ru,
            jnp.asarray(u_min),
            jnp.asarray(u_max),
            None,
        )

    single = jax.jit(edge_ok)
    args = [jnp.asarray(a) for a in (positions, rotations, r_pos, u, r_u)]
    assert bool(single(*args))
    t = _best_of(lambda: single(*args).block_until_ready(), 5, 2000)
    rows.append(("jax jit, 1 edge per call (incl. dispatch)", t))

    batch = 512
    batched = jax.jit(jax.vmap(edge_ok))
    bargs = [jnp.broadcast_to(a, (batch,) + a.shape) for a in args]
    batched(*bargs).block_until_ready()
    t = _best_of(lambda: batched(*bargs).block_until_ready(), 5, 20) / batch
    rows.append((f"jax jit, {batch} edges per call (vmap)", t))

    cc = CollisionChecker(scene, "coal")
    assert robust_edge_check(cc, positions, rotations, r_pos, u, r_u, u_min, u_max).valid
    t = _best_of(
        lambda: robust_edge_check(cc, positions, rotations, r_pos, u, r_u, u_min, u_max), 3, 50
    )
    rows.append(("coal, 1 edge (python loop over samples)", t))

    print(f"robust check of a {SAMPLES}-sample edge, window scene ({len(scene.obstacles)} boxes)")
    print(f"{'path':<46} {'time/edge [ms]':>15} {'edges/s':>12} {'ratio to 0.1 ms':>16}")
    for name, seconds in rows:
        print(f"{name:<46} {seconds * 1e3:>15.4f} {1 / seconds:>12.0f} {seconds / TARGET_S:>16.2f}")

    # Raw box-box queries in coal (same boxes, 2,000 random poses).
    import coal

    n = 2000
    pa = rng.uniform(-1, 1, (n, 3))
    ra = Rotation.random(n, random_state=1).as_matrix()
    box_a_coal, box_b_coal = coal.Box(0.5, 0.5, 0.19), coal.Box(0.2, 1.8, 2.5)
    tf_b = coal.Transform3s(np.eye(3), np.zeros(3))
    req = coal.CollisionRequest()
    tfs = [coal.Transform3s(r, p) for r, p in zip(ra, pa, strict=True)]
    result = coal.CollisionResult()

    def coal_queries():
        hits = 0
        for tf in tfs:
            result.clear()  # one reused result, as the checker does
            hits += coal.collide(box_a_coal, tf, box_b_coal, tf_b, req, result)
        return hits

    hits_coal = coal_queries()
    t_coal = min(_best_of(coal_queries, 1, 1) / n for _ in range(5))
    print(f"\nbox-box collide, {n} poses ({hits_coal} hits)")
    print(f"{'library':<12} {'time/query [us]':>16}")
    print(f"{'coal':<12} {t_coal * 1e6:>16.2f}")


def _slalom_scenes():
    """The slalom scene, and the same with each cylinder a box of half extents (r, r, L / 2)."""
    data = tomllib.loads(SLALOM.read_text())
    boxes = tomllib.loads(SLALOM.read_text())
    for obstacle in boxes["obstacles"]:
        if obstacle["kind"] == "cylinder":
            r, length = obstacle.pop("radius"), obstacle.pop("length")
            obstacle.update(kind="box", half_extents=[r, r, length / 2])
    base = SLALOM.parent
    return scene_from_dict(data, str(SLALOM), base), scene_from_dict(boxes, "boxes", base)


def cylinder_speed(sizes=(20, 420, 4096)) -> None:
    """Nominal obstacle check of N poses: cylinders (exact, prism) vs boxes, same run, best of
    ``ROUNDS`` interleaved rounds (3 for the prism above 100 poses)."""
    cylinders, boxes = _slalom_scenes()
    rng = np.random.default_rng(1)
    fns = {
        "boxes": jax.jit(make_obstacle_free_fn(boxes)),
        "cylinders, exact": jax.jit(make_obstacle_free_fn(cylinders)),
        "cylinders, 64-gon prism (before)": jax.jit(make_obstacle_free_fn(cylinders)),
    }
    print("\nnominal obstacle check, slalom scene: floor + 5 cylinders vs floor + 5 boxes")
    print(
        f"{'poses':>6} {'check':<34} {'time/check [ms]':>16} {'us/pose':>9} {'ratio to boxes':>15}"
    )
    for n in sizes:
        positions = rng.uniform(cylinders.workspace_min, cylinders.workspace_max, (n, 3))
        rotations = Rotation.from_euler("xyz", rng.normal(0, 0.1, (n, 3))).as_matrix()
        args = (jnp.asarray(positions), jnp.asarray(rotations), jnp.zeros((n, 3)))
        for name, fn in fns.items():
            if "prism" in name:  # trace the same function with the previous cylinder test
                with mock.patch.object(collision, "cylinders_hit", collision.cylinders_hit_prism):
                    fn(*args).block_until_ready()
            else:
                fn(*args).block_until_ready()
        times = {name: np.inf for name in fns}
        inner = max(1, 2000 // n)
        for round_ in range(ROUNDS):  # interleaved: every check sees the same machine load
            for name, fn in fns.items():
                slow = "prism" in name and n > 100
                if slow and round_ >= 3:  # seconds per call: 3 rounds of one call are enough
                    continue
                times[name] = min(
                    times[name],
                    _best_of(
                        lambda fn=fn, args=args: fn(*args).block_until_ready(),
                        1,
                        1 if slow else inner,
                    ),
                )
        for name, seconds in times.items():
            print(
                f"{n:>6} {name:<34} {seconds * 1e3:>16.4f} {seconds / n * 1e6:>9.3f}"
                f" {seconds / times['boxes']:>15.2f}"
            )


def cylinder_memory(n: int = 30 * 420, chunk: int = 4096) -> None:
    """XLA's temporary-buffer size of one jitted nominal check of ``n`` poses (30 runs x 420
    samples, the Monte Carlo verdict's call) in the slalom scene, and of one ``chunk``-pose call
    (what ``chunked_check`` compiles)."""
    cylinders, boxes = _slalom_scenes()
    print("\nwork memory of one jitted nominal check (XLA temp buffers), slalom scene")
    print(f"{'check':<34} {f'{n} poses [MB]':>16} {f'{chunk} poses [MB]':>16}")
    rows = [
        ("boxes", boxes, collision.cylinders_hit),
        ("cylinders, exact", cylinders, collision.cylinders_hit),
        ("cylinders, 64-gon prism (before)", cylinders, collision.cylinders_hit_prism),
    ]
    for name, scene, method in rows:
        sizes = []
        for m in (n, chunk):
            args = (jnp.zeros((m, 3)), jnp.broadcast_to(jnp.eye(3), (m, 3, 3)), jnp.zeros((m, 3)))
            with mock.patch.object(collision, "cylinders_hit", method):
                lowered = jax.jit(make_obstacle_free_fn(scene)).lower(*args)
            sizes.append(lowered.compile().memory_analysis().temp_size_in_bytes / 1e6)
        print(f"{name:<34} {sizes[0]:>16.1f} {sizes[1]:>16.1f}")


def _coal_distance(e, box_rot, box_center, rho, h, cyl_rot):
    """coal signed distance (GJK tolerance 1e-10) and unit normal cylinder -> box."""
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
    normal = result.getNearestPoint1() - result.getNearestPoint2()
    return d, normal / max(np.linalg.norm(normal), 1e-300)


def cylinder_conservativeness(n: int = 20_000, seed: int = 2) -> None:
    """Near-contact poses: random box / cylinder pairs moved along coal's nearest-point normal to a
    gap g = +-10^U(-9, -2) m (a translation along the closest direction changes the distance by the
    step exactly; a step past contact puts a box point inside the cylinder). Reports, per method
    and case, the pairs, the missed collisions (g < 0 reported free) and the largest gap reported
    as a collision."""
    rng = np.random.default_rng(seed)
    e = np.broadcast_to([0.25, 0.25, 0.095], (n, 3)) * rng.uniform(0.2, 2.0, (n, 1))
    box_rots = Rotation.random(n, random_state=seed).as_matrix()
    rho, h = rng.uniform(0.05, 0.5, n), rng.uniform(0.1, 1.5, n)
    cyl_rots = np.stack([rotation_z_to_axis(v) for v in rng.normal(size=(n, 3))])
    centers = rng.normal(0.0, 0.5, (n, 3)) * [1.0, 1.0, 1.0]
    gaps = rng.choice([-1.0, 1.0], n) * 10 ** rng.uniform(-9, -2, n)
    keep = np.zeros(n, bool)
    for k in range(n):
        d, normal = _coal_distance(e[k], box_rots[k], centers[k], rho[k], h[k], cyl_rots[k])
        if d > 1e-3:  # clearly separated: move to the chosen gap
            centers[k] = centers[k] - (d - gaps[k]) * normal
            keep[k] = True
    axis = cyl_rots[:, :, 2]
    reach = np.einsum("nj,nj->n", np.abs(np.einsum("ni,nij->nj", axis, box_rots)), e)
    slab = np.abs(np.einsum("ni,ni->n", axis, centers)) + reach <= h

    def hits(fn):
        one = lambda c, b, half, r, rr, hh: fn(  # noqa: E731
            c[None], b[None], half[None], jnp.zeros((1, 3)), r[None], rr[None], hh[None]
        )[0, 0]
        return np.asarray(jax.jit(jax.vmap(one))(centers, box_rots, e, cyl_rots, rho, h))

    print(
        f"\ncylinder conservativeness vs coal, {keep.sum()} near-contact pairs, gaps +-1e-9..1e-2 m"
    )
    print(
        f"{'method':<18} {'case':<10} {'pairs':>6} {'missed':>7} {'false hits':>10}"
        f" {'largest false-hit gap [m]':>26} {'/ radius':>9}"
    )
    for name, fn in [
        ("exact", collision.cylinders_hit),
        ("64-gon prism", collision.cylinders_hit_prism),
    ]:
        hit = hits(fn)
        for case, mask in [("slab", keep & slab), ("near caps", keep & ~slab)]:
            missed = np.sum(mask & (gaps < 0) & ~hit)
            false = mask & (gaps > 0) & hit
            largest = gaps[false].max() if false.any() else 0.0
            ratio = (gaps[false] / rho[false]).max() if false.any() else 0.0
            print(
                f"{name:<18} {case:<10} {mask.sum():>6} {missed:>7} {false.sum():>10}"
                f" {largest:>26.3e} {ratio:>9.2e}"
            )
    print(
        f"prism bound radius * (1 / cos(pi / 64) - 1) = radius * {1 / np.cos(np.pi / 64) - 1:.3e}"
    )


def main() -> None:
    sensiplan.configure_jax()
    which = sys.argv[1] if len(sys.argv) > 1 else "all"
    if which in ("edge", "all"):
        edge_benchmark()
    if which in ("cylinders", "all"):
        cylinder_speed()
        cylinder_memory()
        cylinder_conservativeness()


if __name__ == "__main__":
    main()
