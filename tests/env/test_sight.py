"""Sight distance over crests (the AASHTO closed form) and stopping distance on grades."""

import numpy as np
import pytest

from nmr_env.dynamics import GRAVITY
from nmr_env.sight import (
    REACTION_TIME,
    SIGHT_DECEL,
    SIGHT_RANGE,
    aashto_sight_distance,
    find_crests,
    sight_distance,
    sight_speed,
    stopping_distance,
)


def _crest(g1: float, g2: float, length: float, step: float = 0.05):
    """A parabolic vertical curve from grade g1 to g2 over ``length`` [m], starting at s = 0."""
    s = np.arange(-200.0, 200.0, step)
    grade = np.where(s < 0, g1, np.where(s > length, g2, g1 + (g2 - g1) * s / length))
    return s, np.concatenate([[0.0], np.cumsum(grade[:-1] * step)])


@pytest.mark.parametrize("g1,g2,length", [(0.15, -0.15, 10.0), (0.0, -0.30, 16.0),
                                           (0.06, -0.04, 40.0), (0.10, -0.10, 120.0)])  # fmt: skip
def test_sight_over_a_crest_is_the_aashto_closed_form(g1, g2, length):
    s, h = _crest(g1, g2, length)
    least = min(sight_distance(s, h, a) for a in np.arange(-100.0, length, 0.25))
    expected = aashto_sight_distance(100 * (g1 - g2), length)
    assert least == pytest.approx(expected, rel=0.02, abs=0.1)


def test_the_level_and_a_sag_leave_the_sight_open():
    s = np.arange(0.0, 300.0)
    assert sight_distance(s, np.zeros_like(s), 10.0) == SIGHT_RANGE
    s, h = _crest(-0.1, 0.1, 20.0)  # a sag
    assert sight_distance(s, h, -60.0) == SIGHT_RANGE


def test_stopping_distance_on_a_grade_in_closed_form():
    v = 9.0
    assert stopping_distance(v, 0.0) == pytest.approx(v * REACTION_TIME + v**2 / (2 * SIGHT_DECEL))
    a = SIGHT_DECEL - GRAVITY * np.sin(np.arctan(0.30))  # a 30 % descent takes 2.8 m/s²
    assert a == pytest.approx(SIGHT_DECEL - 2.82, abs=0.01)
    assert stopping_distance(v, -0.30) == pytest.approx(v * REACTION_TIME + v**2 / (2 * a))
    assert stopping_distance(v, 0.30) < stopping_distance(v, 0.0) < stopping_distance(v, -0.30)
    for d, g in ((18.0, -0.3), (40.0, 0.0), (5.0, 0.1)):
        assert stopping_distance(sight_speed(d, g), g) == pytest.approx(d)


def test_crests_are_found_with_their_break_and_sight():
    s, h = _crest(0.0, -0.30, 12.0, step=1.0)
    (c,) = find_crests(s, h)
    assert c.grade_break == pytest.approx(0.30, abs=0.03)
    assert c.length == pytest.approx(12.0, abs=3.0)
    assert c.descent == pytest.approx(-0.30)
    assert c.sight == pytest.approx(aashto_sight_distance(30.0, 12.0), rel=0.08)
    s, h = _crest(-0.1, 0.1, 20.0, step=1.0)
    assert find_crests(s, h) == []
