"""Terrain reliefs: the Crest suite's shorter crests and sags, and the route profile statistics."""

import gymnasium as gym
import numpy as np
import pytest

import nmr_env  # noqa: F401  (registers the ids)
from nmr_env.config import EnvConfig
from nmr_env.terrain import RELIEFS, Terrain, profile_stats
from nmr_env.town import TownConfig, generate_town

BOUNDS = (0.0, 0.0, 300.0, 300.0)


def _wavelengths(t: Terrain) -> np.ndarray:
    return 2 * np.pi / np.linalg.norm(t.wave_vectors, axis=1)


@pytest.mark.parametrize("relief", sorted(RELIEFS))
def test_each_relief_keeps_the_grade_bound_and_its_wavelengths(relief):
    shape = RELIEFS[relief]
    t = Terrain.generate(np.random.default_rng(3), BOUNDS, 0.12, relief)
    assert 0.11 < t.max_grade_on(BOUNDS) <= 0.12
    lam = _wavelengths(t)
    assert len(lam) == shape.num_waves
    assert np.all((lam >= shape.wavelengths[0]) & (lam <= shape.wavelengths[1]))


def test_rolling_is_the_default_relief_of_every_town():
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    a = Terrain.generate(rng_a, BOUNDS, 0.1)
    b = Terrain.generate(rng_b, BOUNDS, 0.1, "rolling")
    np.testing.assert_array_equal(a.amplitudes, b.amplitudes)
    assert TownConfig().relief == EnvConfig().relief == "rolling"


def test_unknown_relief_is_refused_by_name():
    with pytest.raises(ValueError, match="relief"):
        Terrain.generate(np.random.default_rng(0), BOUNDS, 0.1, "alpine")
    with pytest.raises(ValueError, match="relief"):
        TownConfig(relief="alpine")
    with pytest.raises(ValueError, match="'relief'"):
        EnvConfig(relief="alpine")


def test_profile_of_a_plane_and_of_one_cosine_in_closed_form():
    x = np.arange(0.0, 326.0)  # 325 m: 300 m have a road 25 m ahead, three whole waves
    pts = np.stack([x, np.zeros_like(x)], axis=1)
    plane = Terrain(np.array([0.05, 0.0]), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    p = profile_stats(plane, pts)
    assert p["max_abs_grade"] == pytest.approx(0.05)
    assert p["max_grade_change"] == pytest.approx(0.0, abs=1e-12)
    assert p["mean_rel_inclination"] == pytest.approx(0.0, abs=1e-12)
    # h = a cos(kx), λ = 100 m, peak grade ak = 0.05: 50 m (half a wave) turns +5 % into -5 %,
    # and the road 25 m ahead (a quarter wave) differs by ak |sin − cos|, mean ak · 2√2 / π
    k = 2 * np.pi / 100.0
    wave = Terrain(np.zeros(2), np.array([[k, 0.0]]), np.array([0.05 / k]), np.zeros(1))
    p = profile_stats(wave, pts)
    assert p["max_abs_grade"] == pytest.approx(0.05, rel=1e-3)
    assert p["max_grade_change"] == pytest.approx(0.10, rel=1e-3)
    assert p["mean_rel_inclination"] == pytest.approx(0.05 * 2 * np.sqrt(2) / np.pi, rel=0.01)


def test_crest_towns_share_the_layout_and_incline_the_road_ahead_more():
    graded = generate_town(7, TownConfig())
    crest = generate_town(7, TownConfig(relief="crest"))
    np.testing.assert_array_equal(graded.raster.classes, crest.raster.classes)
    env = gym.make("NMR-Crest-v0", cameras=None)
    assert env.unwrapped.config.relief == "crest"
    rel = {}
    for name, e in (("graded", gym.make("NMR-Graded-v0", cameras=None)), ("crest", env)):
        values = []
        for seed in range(4):
            e.reset(seed=seed, options={"town_seed": 7})
            u = e.unwrapped
            values.append(profile_stats(u.town.terrain, u.route.points)["mean_rel_inclination"])
        rel[name] = np.mean(values)
        e.close()
    assert rel["crest"] > 1.5 * rel["graded"]
