"""Shared test helpers."""

import numpy as np


def assert_close(actual, expected, rtol: float = 1e-7, atol: float = 0.0, what: str = "") -> None:
    """np.testing.assert_allclose with a label that names what was compared."""
    np.testing.assert_allclose(
        np.asarray(actual), np.asarray(expected), rtol=rtol, atol=atol, err_msg=what
    )


def random_window_edges(count: int, seed: int, low, high, max_samples: int, cut_every: int = 0):
    """(start state, steered edge) pairs between random states of the window scene's bounds,
    positions uniform in [low, high] (3,) [m], velocities uniform in +-0.8 m/s, edges of 3 to
    max_samples samples; with cut_every = k every k-th edge is cut at 1 s as an extension is."""
    from sensiplan.planners.core import truncate_edge
    from sensiplan.scenes import load_scene
    from sensiplan.steering import FlatState, KinosplineSteering

    steering = KinosplineSteering(load_scene("window").bounds)
    rng = np.random.default_rng(seed)
    edges = []
    while len(edges) < count:
        a, b = (
            FlatState.from_components(rng.uniform(low, high), velocity=rng.uniform(-0.8, 0.8, 3))
            for _ in range(2)
        )
        edge = steering.steer(a, b)
        if edge is not None and cut_every and len(edges) % cut_every == 0:
            edge = truncate_edge(edge, 1.0, steering.cut_points(edge))[0]
        if edge is not None and 3 <= edge.num_samples <= max_samples:
            edges.append((a, edge))
    return edges


def assert_guide_free_on_coal(scene, guide, name: str) -> None:
    """Independent check of a guide path: it runs from the scene's start to its goal, coal
    (exact cylinders) finds it free every 1 cm with the robot box at yaw 0, and its tangents are
    unit vectors and its clearance positive at every point."""
    from sensiplan.scenes import CollisionChecker
    from sensiplan.scenes.geometry import rotation_z

    assert guide is not None, f"{name}: no guide"
    assert np.allclose(guide.points[0], scene.start.position)
    assert np.allclose(guide.points[-1], scene.goal.position)

    steps = np.linalg.norm(np.diff(guide.points, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    s = np.linspace(0.0, arc[-1], int(arc[-1] / 0.01) + 2)
    dense = np.stack([np.interp(s, arc, guide.points[:, d]) for d in range(3)], 1)
    checker = CollisionChecker(scene, backend="coal")
    free = checker.collision_free(dense, np.repeat(rotation_z(0.0)[None], len(dense), 0))
    assert free.all(), f"{name}: guide collides at {dense[~free][:3]}"
    assert np.allclose(np.linalg.norm(guide.tangents, axis=1), 1.0)
    assert np.all(guide.clearance_m > 0)


def run_cli(argv: list, capsys) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of `sensiplan ARGV` run in this process (argparse's own
    SystemExit counts as the exit code)."""
    from sensiplan.cli import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_info:  # argparse ends the process itself
        code = exit_info.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def one_line(err: str) -> str:
    """The one line a refusal writes to stderr (asserted: one line, no traceback)."""
    lines = err.splitlines()
    assert len(lines) == 1, f"expected one line on stderr, got {lines!r}"
    assert "Traceback" not in err
    return lines[0]
