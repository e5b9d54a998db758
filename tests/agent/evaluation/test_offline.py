"""``nmr eval``'s localisation and inclination figures: closed forms and a tiny run."""

import math

import numpy as np
import pytest

from nmr_agent.evaluation import offline
from nmr_env import bezier
from nmr_env.labels import OBSTACLE, ROAD

X, Y = bezier.cell_centres()


@pytest.mark.parametrize("c", [0.0, 0.002, 0.01])
def test_the_frames_inclination_is_the_closed_form_of_a_parabolic_crest(c):
    """``z = −c x²``: the road 25 m ahead is inclined ``atan(50 c)`` to the road under the car."""
    theta = offline.frame_inclination(-c * X**2 + 0.0 * Y)
    assert theta == pytest.approx(math.atan(50 * c), abs=1e-9)


def test_a_steady_grade_is_not_inclined_to_itself():
    assert offline.frame_inclination(0.3 * X + 0.1 * Y) == pytest.approx(0.0, abs=1e-9)


def test_inclinations_fall_in_their_bins():
    names = offline.inclination_bin_names()
    assert names == ["incl0_2", "incl2_5", "incl5_10", "incl10_up"]
    bins = [offline.inclination_bin(math.radians(d)) for d in (0.0, 1.9, 2.0, 7.0, 30.0)]
    assert bins == [0, 0, 1, 2, 3]


def test_the_nearest_obstacle_ahead_needs_two_corridor_cells():
    corridor = offline._corridor()
    grid = np.full(X.shape, ROAD)
    assert offline.nearest_obstacle(grid, corridor) is None
    grid[(np.abs(X - 12.25) < 0.1) & (np.abs(Y) < 0.3)] = OBSTACLE  # two cells, 12.25 m ahead
    assert offline.nearest_obstacle(grid, corridor) == pytest.approx(12.25)
    grid[(np.abs(X - 5.25) < 0.1) & (np.abs(Y - 6.25) < 0.1)] = OBSTACLE  # beside the corridor
    grid[(np.abs(X - 20.25) < 0.1) & (np.abs(Y) < 0.3)] = OBSTACLE  # farther
    assert offline.nearest_obstacle(grid, corridor) == pytest.approx(12.25)


def test_the_distance_bands_cover_the_region_ahead():
    regions = offline._regions(offline.CameraRig.of(offline.EnvConfig()))
    bands = regions[1 + offline.REGIONS.index("x0_10") :]
    assert len(bands) == len(offline.DISTANCE_BANDS)
    ahead = X.ravel() >= 0
    np.testing.assert_array_equal(bands.sum(0), ahead.astype(int))  # each cell ahead once
