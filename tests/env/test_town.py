import numpy as np
import pytest

from nmr_env.terrain import Terrain
from nmr_env.town import TownConfig, generate_town


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_lane_respects_max_grade(seed):
    town = generate_town(seed, TownConfig(max_grade=0.12))
    worst = 0.0
    for key in town.successors:
        lane = town.lane(key)
        z = town.terrain.height(lane.points[:, 0], lane.points[:, 1])
        worst = max(worst, float(np.max(np.abs(np.diff(z) / np.diff(lane.s)))))
    assert worst <= 0.12
    assert worst > 0.04  # and the roads are actually graded


def test_town_has_3_and_4_way_junctions_and_no_dead_ends():
    town = generate_town(4)
    degrees = set(town.degree.values())
    assert {3, 4} <= degrees
    assert all(town.successors[k] for k in town.successors)
    assert len(town.approaches) > 0 and len(town.sidewalks) == 2 * len(town.roads)


def test_flat_pair_shares_layout():
    graded = generate_town(6, TownConfig())
    flat = generate_town(6, TownConfig(flat=True))
    assert flat.terrain.is_flat and not graded.terrain.is_flat
    assert graded.successors.keys() == flat.successors.keys()
    for key in graded.successors:
        np.testing.assert_array_equal(graded.lane(key).points, flat.lane(key).points)
    np.testing.assert_array_equal(graded.raster.classes, flat.raster.classes)


def test_terrain_scaling_bounds_gradient():
    rng = np.random.default_rng(0)
    t = Terrain.generate(rng, (0, 0, 300, 300), 0.08)
    assert 0.07 < t.max_grade_on((0, 0, 300, 300)) <= 0.08
    with pytest.raises(ValueError, match="max_grade"):
        Terrain.generate(rng, (0, 0, 1, 1), -0.1)


def test_scalar_lane_pose_is_np_interp_bit_for_bit():
    town = generate_town(5)
    rng = np.random.default_rng(0)
    for key in list(town.successors)[:20]:
        lane = town.lane(key)
        ss = np.concatenate([rng.uniform(-5, lane.length + 5, 30), [0.0, lane.length, *lane.s[:3]]])
        for s in ss:
            p, yaw = lane.pose(np.array(s))
            assert lane.pose_at(float(s)) == (p[0], p[1], float(yaw))


def test_scalar_interpolation_is_np_interp_bit_for_bit():
    from nmr_env.polyline import interp_at, segment_index

    rng = np.random.default_rng(0)
    for _ in range(300):
        n = int(rng.integers(2, 12))  # with repeated abscissae (zero-length segments)
        xs = np.concatenate([[0.0], np.cumsum(rng.random(n - 1) * rng.choice([0, 1, 3], n - 1))])
        f = rng.normal(size=n) * 50
        for x in np.concatenate([rng.uniform(-1, xs[-1] + 1, 10), xs]):
            assert interp_at(float(x), xs.tolist(), f.tolist()) == (np.interp(x, xs, f),)
            i = int(np.clip(np.searchsorted(xs, x) - 1, 0, n - 2))
            assert segment_index(float(x), xs.tolist()) == i


def test_walker_pose_is_the_numpy_formula_bit_for_bit():
    from nmr_env.pedestrians import Pedestrian

    rng = np.random.default_rng(1)
    path = np.cumsum(rng.normal(size=(7, 2)) * 3, axis=0)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    walker = Pedestrian(0, False, path, 0.0, -1.0, 1.3)
    for s in np.concatenate([rng.uniform(0, cum[-1], 50), cum]):
        walker.s = float(s)
        expected = np.array([np.interp(s, cum, path[:, k]) for k in (0, 1)])
        assert np.array_equal(walker.position(), expected)
        i = int(np.clip(np.searchsorted(cum, s) - 1, 0, len(path) - 2))
        d = (path[i + 1] - path[i]) * walker.direction
        assert walker.heading() == float(np.arctan2(d[1], d[0]))
