"""Benchmark metrics: comfort bounds in closed form, success and per-event success."""

import numpy as np
import pytest

from nmr_agent.evaluation.metrics import (
    MAX_LAT_ACCEL,
    MAX_LON_JERK,
    comfort,
    event_success,
    success,
    summary_metrics,
)

DT = 0.1


def test_constant_speed_straight_is_comfortable():
    out = comfort(np.full(100, 8.0), np.zeros(100), DT)
    assert out == {"jerk": 0.0, "lat_accel": 0.0, "uncomfortable": 0.0}


def test_lateral_acceleration_of_a_circle():
    t = np.arange(100) * DT
    v = 8.0
    for omega, over in ((0.9 * MAX_LAT_ACCEL / v, 0.0), (1.1 * MAX_LAT_ACCEL / v, 1.0)):
        out = comfort(np.full(100, v), omega * t, DT)  # a = v ω
        assert out["lat_accel"] == pytest.approx(over) and out["jerk"] == 0.0


def test_jerk_of_a_speed_wave():
    t = np.arange(300) * DT
    w = 2.0  # v = 5 + A sin(w t): jerk = -A w² sin(w t), |jerk| > bound where |sin| > bound/(A w²)
    amp = 2.0 * MAX_LON_JERK / w**2
    out = comfort(5.0 + amp * np.sin(w * t), np.zeros_like(t), DT)
    expected = np.mean(np.abs(np.sin(w * t)) > 0.5)  # |A w² sin| > bound ⇔ |sin| > 1/2
    assert out["jerk"] == pytest.approx(expected, abs=0.03)


def _entry(end="completed", collisions=0, events=()):
    infractions = {"collision_vehicle": collisions, "red_light": 0}
    return {"end_reason": end, "infractions": infractions, "events": list(events),
            "efficiency": 0.8, "comfort": {"uncomfortable": 0.1}}  # fmt: skip


def test_success_and_event_success():
    assert success(_entry()) and not success(_entry(collisions=1))
    assert not success(_entry(end="blocked"))
    routes = [
        _entry(
            events=[{"kind": "walker", "state": "passed"}, {"kind": "cut_in", "state": "failed"}]
        ),
        _entry(
            events=[{"kind": "walker", "state": "failed"}, {"kind": "cut_in", "state": "skipped"}]
        ),
    ]
    ev = event_success(routes)
    assert ev["walker"] == {"met": 2, "passed": 1, "success": 0.5, "skipped": 0, "not_reached": 0}
    assert ev["cut_in"]["met"] == 1 and ev["cut_in"]["skipped"] == 1
    assert ev["red_runner"]["success"] is None
    m = summary_metrics(routes)
    assert m["events_met"] == 3 and m["events_passed"] == 1
    assert m["efficiency"] == pytest.approx(0.8) and m["success_rate"] == 1.0
