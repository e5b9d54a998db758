"""The Hills relief: tabled junctions, constant-grade blocks, vertical curves, profile figures."""

import pickle

import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401  (registers the ids)
from nmr_env.config import EnvConfig
from nmr_env.route import plan_route
from nmr_env.streets import CURVE_LENGTHS, BlockProfile
from nmr_env.suites import HILLS_GRADE_LIMIT, HILLS_MAX_GRADE, SUITES
from nmr_env.terrain import profile_stats
from nmr_env.town import TownConfig, generate_town

HILLS = TownConfig(relief="hills", max_grade=HILLS_MAX_GRADE)


@pytest.fixture(scope="module")
def town():
    return generate_town(11, HILLS)


def _grades(terrain, pts: np.ndarray) -> np.ndarray:
    h = terrain.height(pts[:, 0], pts[:, 1])
    return np.diff(h) / np.linalg.norm(np.diff(pts, axis=0), axis=1)


def test_block_profile_in_closed_form():
    p = BlockProfile(("a", "b"), (2.0, 20.0), length=100.0, table=13.0, curves=(10.0, 16.0))
    # the rise is the grade over the block's run, the curves counting half their length
    assert p.grade == pytest.approx(18.0 / (100 - 26 - 13))
    u = np.linspace(0.0, 100.0, 20001)
    h, g = p.height(u), p.slope(u)
    assert h[0] == 2.0 and h[-1] == pytest.approx(20.0)
    assert np.all(h[u <= 13.0] == 2.0) and np.all(h[u >= 87.0] == pytest.approx(20.0))
    np.testing.assert_allclose(np.gradient(h, u)[1:-1], g[1:-1], atol=1e-3)  # slope is dh/du
    assert g.max() == pytest.approx(p.grade)
    assert g[(u > 23.0) & (u < 71.0)] == pytest.approx(p.grade)  # constant between the curves


def test_tables_are_level_and_blocks_keep_their_grade(town):
    t = town.terrain
    blocks = np.abs(t.block_grades)
    assert blocks.max() == pytest.approx(0.99 * HILLS_MAX_GRADE)
    for p in t.profiles:
        assert all(CURVE_LENGTHS[0] <= c <= CURVE_LENGTHS[1] for c in p.curves)
    for key in town.successors:
        g = np.abs(_grades(t, town.lane(key).points))
        if key in town.road_of_lane:
            # a lane on the inside of a (slight) bend is steeper than its centreline
            assert g.max() <= 1.1 * HILLS_MAX_GRADE, key
        else:  # a junction connector: on the table
            assert g.max() <= 0.03, key
    for j, c in town.junctions.items():
        xs = c[0] + np.linspace(-10, 10, 9)
        hj = t.height(xs[:, None], c[1] + np.linspace(-10, 10, 9)[None, :])
        np.testing.assert_allclose(hj, t.junction_height[j], atol=0.02)


def test_a_road_surface_is_its_profile_across_the_road(town):
    t = town.terrain
    road = town.roads[int(np.argmax(np.abs(t.block_grades)))]
    for k in (*road.forward, *road.backward):
        pts = town.lane(k).points
        _, hx, hy = t.height_and_gradient(pts[:, 0], pts[:, 1])
        d = np.gradient(pts, axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cross = -d[:, 1] * hx + d[:, 0] * hy  # the slope across the lane
        assert np.abs(cross).max() < 0.03, k


def test_hills_share_the_junctions_and_are_picklable(town):
    graded = generate_town(11, TownConfig())
    for j, c in graded.junctions.items():
        np.testing.assert_array_equal(c, town.junctions[j])
    copy = pickle.loads(pickle.dumps(town.terrain))
    xy = np.array([[10.0, 20.0], [150.0, 90.0]])
    np.testing.assert_array_equal(copy.height(*xy.T), town.terrain.height(*xy.T))


def test_hills_options_and_the_grade_limit():
    env = gym.make("NMR-Hills-v0", cameras=None)
    cfg = env.unwrapped.config
    assert (cfg.relief, cfg.max_grade) == ("hills", SUITES["hills"].max_grade) == ("hills", 0.30)
    env.close()
    EnvConfig(relief="hills", max_grade=HILLS_GRADE_LIMIT)  # accepted
    with pytest.raises(ValueError, match="'max_grade'"):
        EnvConfig(relief="hills", max_grade=0.36)
    with pytest.raises(ValueError, match="'max_grade'"):
        TownConfig(relief="hills", max_grade=0.36)
    from nmr_agent.evaluation.bench import Suite

    with pytest.raises(ValueError, match="'max_grade'"):  # before any worker starts
        Suite("hills", max_grade=0.4).terrain()


def test_hills_routes_incline_the_road_ahead_as_steep_streets_do():
    rel, p90, blocks = [], [], []
    for seed in (3, 4):
        t = generate_town(seed, HILLS)
        rng = np.random.default_rng(seed)
        for _ in range(3):
            r = plan_route(t, rng, 300.0, 30.0)
            lanes = [t.lane(k).points for k in r.lanes if k in t.road_of_lane]
            st = profile_stats(t.terrain, r.points, lanes)
            rel.append(st["mean_rel_inclination"])
            p90.append(st["p90_rel_inclination"])
            blocks.append(st["median_block_grade"])
    assert np.degrees(np.mean(rel)) > 3.0
    assert np.degrees(np.median(p90)) > 8.0
    assert np.median(blocks) > 0.08
