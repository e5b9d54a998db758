"""The predicted surface put to work: its profile, and the sight limit over its crests."""

import math

import numpy as np
import pytest
import torch

from expert.crest import CREST_DECEL, PREVIEW, PREVIEW_STEP
from nmr_agent.driving import surface
from nmr_agent.driving.config import DEFAULT
from nmr_agent.driving.controller import WaypointController
from nmr_agent.driving.learned import LearnedAgent
from nmr_env.labels import Labeller
from nmr_env.sight import (
    EYE_HEIGHT,
    OBJECT_HEIGHT,
    crest_speed_limit,
    sight_distance,
    sight_speed,
)

LABELLER = Labeller()


def _net(height) -> np.ndarray:
    """The Bézier net of the height field ``height(x, y)`` [m] over the ego region."""
    return LABELLER.fitter.fit(height(LABELLER.cell_x, LABELLER.cell_y).ravel())


def _crest(c: float) -> np.ndarray:
    """A parabolic crest over the contact point, ``z = −c x²`` (a Bézier net holds it exactly)."""
    return _net(lambda x, y: -c * x**2 + 0.0 * y)


def test_the_profile_follows_the_surface_along_the_track():
    c = 0.005
    s, h, grade = surface.profile(_crest(c), None)
    assert s[0] == 0.0 and s[-1] == pytest.approx(40.0)  # to the patch's far edge
    np.testing.assert_allclose(h, -c * s**2, atol=1e-9)
    np.testing.assert_allclose(grade[:-1], -c * (s[1:] + s[:-1]), atol=1e-9)


def test_the_track_follows_the_path_then_goes_straight_on():
    path = np.stack([np.arange(1.0, 11.0), 0.1 * np.arange(1.0, 11.0), np.zeros(10)], 1)
    pts = surface.track(path)
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(pts[:, 1], 0.1 * pts[:, 0], atol=1e-9)  # one straight line
    assert pts[-1, 0] == pytest.approx(40.0, abs=1.0)


def test_the_sight_over_a_predicted_crest_is_the_closed_form():
    """For ``h = −c x²``, ``S = (√h_eye + √h_object) / √c`` (AASHTO's crest, S < L)."""
    c = 0.01
    s, h, _ = surface.profile(_crest(c), None)
    closed = (math.sqrt(EYE_HEIGHT) + math.sqrt(OBJECT_HEIGHT)) / math.sqrt(c)
    assert sight_distance(s, h, 0.0) == pytest.approx(closed, abs=1.0)  # 1 m samples


def test_the_limit_is_the_experts_rule_on_the_predicted_profile():
    c = 0.01
    ctrl = _crest(c)
    s, h, grade = surface.profile(ctrl, None)
    limit = surface.sight_speed_limit(ctrl, None, PREVIEW, PREVIEW_STEP, CREST_DECEL)
    assert limit == crest_speed_limit(s, h, grade, 0.0, PREVIEW, PREVIEW_STEP, CREST_DECEL)
    sight = sight_distance(s, h, 0.0)
    descent = float(grade[: np.searchsorted(s, sight)].min())  # within the sight
    assert limit <= sight_speed(sight, descent) + 1e-9  # the eye at the car itself
    assert 3.0 < limit < DEFAULT.max_speed  # it slows the car, it does not stop it


def test_a_flat_or_sagging_surface_limits_nothing():
    flat = _net(lambda x, y: 0.02 * x + 0.0 * y)  # a steady climb: no crest
    sag = _net(lambda x, y: 0.01 * x**2 + 0.0 * y)
    for ctrl in (flat, sag):
        assert surface.sight_speed_limit(ctrl, None, PREVIEW, PREVIEW_STEP, CREST_DECEL) == math.inf


def test_the_controller_caps_its_target_speed_with_the_limit():
    ctl = WaypointController(0.1, DEFAULT)
    wp = np.stack([np.arange(1, 5) * 4.5, np.zeros(4), np.zeros(4)], 1)  # 9 m/s asked
    _, free = ctl.control(wp, 8.0)
    ctl.reset()
    action, capped = ctl.control(wp, 8.0, speed_limit=4.0)
    assert free.target_speed == pytest.approx(9.0) and free.speed_limit == math.inf
    assert capped.target_speed == 4.0 and capped.speed_limit == 4.0
    assert action[1] == 0.0 and action[2] > 0.0  # 8 m/s against a 4 m/s cap: it brakes


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_only_a_model_with_a_surface_has_a_sight_limit(kind):
    agent = LearnedAgent(kind, settings={"crest_sight": "on"})
    out = {"ctrl": torch.from_numpy(_crest(0.01))[None]} if kind == "nmr" else {}
    limit = agent._sight_limit(out)
    assert (limit < DEFAULT.max_speed) if kind == "nmr" else limit == math.inf
    assert LearnedAgent(kind)._sight_limit(out) == math.inf  # off by default
