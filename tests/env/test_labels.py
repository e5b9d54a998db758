import contextlib
import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401
from nmr_env import bezier
from nmr_env.labels import OBSTACLE, Labeller, surface_under
from nmr_env.snapshot import ActorSnapshot, frozen


@pytest.fixture(scope="module")
def labeller():
    return Labeller()


def _future(env, steps_per_label=5):
    out = []
    for _ in range(4):
        for _ in range(steps_per_label):
            env.step(np.array([0.0, 0.0, 1.0]))
        out.append(env.unwrapped.snapshot())
    return out


def test_car_at_known_pose_fills_exactly_its_footprint(labeller):
    env = gym.make(
        "NMR-Flat-v0", cameras=None, town_seed=2, traffic_density=0, num_walkers=0, num_jaywalkers=0
    )
    try:
        env.reset(seed=0)
        snap = env.unwrapped.snapshot()
        ego = snap.ego
        # A 4 m x 2 m car centred at ego (X, Y) = (10, 2), aligned with the ego.
        centre = ego.position + ego.rotation @ np.array([10.0, 2.0, 0.0])
        car = ActorSnapshot(
            999, "vehicle", frozen(centre), ego.yaw, frozen(np.zeros(3)), (4.0, 2.0, 1.5)
        )
        statics = tuple(
            a for a in snap.actors if np.linalg.norm(a.position[:2] - ego.position[:2]) > 80
        )
        snap = dataclasses.replace(snap, actors=(*statics, car))
        labels = labeller.label(snap, [snap] * 4)
        gx, gy = bezier.cell_centres()
        expected = (np.abs(gx - 10.0) <= 2.0) & (np.abs(gy - 2.0) <= 1.0)
        assert expected.sum() == 8 * 4
        np.testing.assert_array_equal(labels["semantics"][0] == OBSTACLE, expected)
    finally:
        env.close()


def test_labels_shapes_and_flat_surface(labeller):
    env = gym.make("NMR-Flat-v0", cameras=None, town_seed=2)
    try:
        env.reset(seed=1)
        for _ in range(30):
            env.step(np.array([0.0, 0.6, 0.0]))
        snap = env.unwrapped.snapshot()
        labels = labeller.label(snap, _future(env))
        assert labels["surface_ctrl"].shape == (5, 7, 3)
        assert labels["height"].shape == (96, 96)
        assert labels["semantics"].shape == (5, 96, 96) and labels["semantics"].dtype == np.uint8
        assert labels["waypoints"].shape == (4, 3)
        np.testing.assert_allclose(labels["height"], 0.0, atol=1e-6)
        np.testing.assert_allclose(labels["surface_ctrl"][..., 2], 0.0, atol=1e-5)
        assert labels["semantics"].max() <= 4
        assert (labels["semantics"][0] == 1).mean() > 0.1  # the ego stands on a road
        # Braking from speed: the waypoints run forward and bunch up.
        wp = labels["waypoints"]
        assert np.all(np.diff(wp[:, 0]) >= -1e-6) and wp[0, 0] > 0
    finally:
        env.close()


def test_graded_labels_fit_the_terrain(labeller):
    env = gym.make("NMR-Graded-v0", cameras=None, town_seed=5)
    try:
        env.reset(seed=2)
        snap = env.unwrapped.snapshot()
        gx, gy = bezier.cell_centres()
        xy, z = surface_under(snap, gx, gy)
        # The surface points lie on the terrain.
        world = snap.ego.position + np.einsum(
            "ij,...j->...i", snap.ego.rotation, np.stack([gx, gy, z], -1)
        )
        np.testing.assert_allclose(
            world[..., 2], snap.terrain.height(xy[..., 0], xy[..., 1]), atol=1e-6
        )
        labels = labeller.label(snap, [snap] * 4)
        u, v = bezier.xy_to_uv(gx.ravel(), gy.ravel())
        fit = bezier.evaluate(labels["surface_ctrl"].astype(float), u, v)
        np.testing.assert_allclose(fit[:, 0], gx.ravel(), atol=1e-4)
        # Bézier fit residual over the 48 m x 48 m region stays small.
        assert np.sqrt(np.mean((fit[:, 2] - z.ravel()) ** 2)) < 0.05
        assert np.ptp(z) > 0.3  # graded: the region is not flat
    finally:
        env.close()


def test_present_classes_at_points_are_the_labels_cells(labeller):
    """The privileged agent's truth at any point is the label's class of that cell (t = 0)."""
    from nmr_env.labels import present_classes

    with _driven("NMR-Graded-v0", town_seed=3, traffic_density=12.0, seed=4, steps=40) as env:
        snap = env.unwrapped.snapshot()
        labels = labeller.label(snap, _future(env))
    gx, gy = bezier.cell_centres()
    truth = present_classes(snap, np.c_[gx.ravel(), gy.ravel()])
    np.testing.assert_array_equal(truth.reshape(gx.shape), labels["semantics"][0])
    assert len(set(truth.tolist())) >= 3  # road, none and something else are in view


@contextlib.contextmanager
def _driven(env_id: str, seed: int, steps: int, **options):
    """A state-only env reset with ``seed`` and driven ``steps`` steps at half throttle."""
    env = gym.make(env_id, cameras=None, **options)
    try:
        env.reset(seed=seed)
        for _ in range(steps):
            env.step(np.array([0.0, 0.5, 0.0]))
        yield env
    finally:
        env.close()


def test_route_path_lies_on_the_route_one_metre_apart_from_the_progress(state_env):
    from nmr_env.labels import PATH_POINTS, route_path

    state_env.reset(seed=4)
    for _ in range(30):  # drive off the start, slightly across the lane
        state_env.step(np.array([0.1, 0.5, 0.0]))
    snap = state_env.unwrapped.snapshot()
    path = route_path(snap).astype(np.float64)
    assert path.shape == (PATH_POINTS, 3)
    world = path @ snap.ego.rotation.T + snap.ego.position  # back to the world frame
    r = snap.route
    s = snap.route_progress + np.arange(1, PATH_POINTS + 1)
    expected = np.stack([np.interp(s, r.s, r.points[:, 0]), np.interp(s, r.s, r.points[:, 1])], 1)
    np.testing.assert_allclose(world[:, :2], expected, atol=1e-4)
    np.testing.assert_allclose(
        world[:, 2], snap.terrain.height(world[:, 0], world[:, 1]), atol=1e-4
    )
    chords = np.linalg.norm(np.diff(world[:, :2], axis=0), axis=1)
    assert np.all(chords <= 1.0 + 1e-6) and np.all(chords > 0.9)  # 1 m of arc apart
