import math

import pytest

from expert.autopilot import EXPERT_IDM, STANDSTILL_GAP, idm_accel
from expert.hazards import Hazard
from nmr_env.idm import IDMParams, idm_acceleration
from nmr_env.traffic import TRAFFIC_IDM, traffic_acceleration


def test_free_road_and_the_equilibrium_gap_are_the_closed_form():
    p = IDMParams(accel=2.0, decel=3.0, headway=1.4, gap=2.5)
    assert idm_acceleration(p, 0.0, 10.0) == 2.0
    assert idm_acceleration(p, 10.0, 10.0) == 0.0
    assert idm_acceleration(p, 5.0, 10.0) == pytest.approx(2.0 * (1 - 0.5**4))
    # following a leader at its own speed, the car holds at s = s* / sqrt(1 - (v/v0)^4)
    v = 6.0
    s_eq = (2.5 + v * 1.4) / math.sqrt(1 - (v / 10.0) ** 4)
    assert idm_acceleration(p, v, 10.0, s_eq, v) == pytest.approx(0.0, abs=1e-12)
    assert (
        idm_acceleration(p, v, 10.0, 0.9 * s_eq, v)
        < 0
        < idm_acceleration(p, v, 10.0, 1.1 * s_eq, v)
    )


def test_the_bound_applies_behind_a_leader_and_bad_parameters_are_named():
    assert traffic_acceleration(10.0, 10.0, 0.5, 0.0) == -TRAFFIC_IDM.max_decel
    assert idm_acceleration(EXPERT_IDM, 10.0, 10.0, 0.5, 0.0) < -100  # the expert's: unbounded
    with pytest.raises(ValueError, match="decel"):
        IDMParams(accel=2.0, decel=0.0, headway=1.0, gap=2.0)


def test_the_expert_follows_each_hazard_with_its_standstill_gap():
    for kind, s0 in STANDSTILL_GAP.items():
        # standing still at exactly the standstill gap behind a standing leader: a = a_max (1 - 1)
        assert idm_accel(0.0, 9.0, Hazard(s0, 0.0, kind)) == pytest.approx(0.0, abs=1e-12)
    assert idm_accel(3.0, 9.0, None) == idm_acceleration(EXPERT_IDM, 3.0, 9.0)
