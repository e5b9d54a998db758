"""Failure attribution classifies events from the records before them."""

from nmr_agent.evaluation.attribution import CAUSES, StepRecord, attribute, cause_counts


def _rec(t, speed=5.0, lateral=0.0, belief="", light="", expert="", override=False, **kw):
    return StepRecord(t, speed, lateral, belief, override, override, kw.get("target", 5.0), light,
                      kw.get("dist", float("inf")), expert, kw.get("committed", False))  # fmt: skip


def _drive(n, t0=0.0, **kw):
    return [_rec(t0 + 0.1 * k, **kw) for k in range(n)]


def test_red_light_causes():
    red = {"kind": "red_light", "time": 4.9}
    assert attribute(_drive(50, light="red"), [red], "completed")[0]["cause"] == "red_not_seen"
    late = _drive(45, light="red") + [_rec(4.5 + 0.1 * k, belief="red_light") for k in range(5)]
    assert attribute(late, [red], "completed")[0]["cause"] == "red_seen_late"
    # stopped for it, then let it go 1 s before the line
    flagged = _drive(10, 3.0, light="red", belief="red_light", dist=4.0)
    released = _drive(30, light="red", dist=8.0) + flagged + _drive(10, 4.0, light="red", dist=1.0)
    event = attribute(released, [red], "completed")[0]
    assert (event["cause"], event["light"]) == ("red_released", "red")
    flagged = _drive(5, 4.5, light="yellow", belief="red_light", dist=1.0)  # until the line
    on_yellow = _drive(45, light="yellow", dist=3.0) + flagged
    event = attribute(on_yellow, [red], "completed")[0]
    assert (event["cause"], event["light"]) == ("red_seen_late", "yellow")
    went = _drive(45, light="yellow", dist=3.0) + _drive(5, 4.5, light="yellow", committed=True)
    assert attribute(went, [red], "completed")[0]["cause"] == "red_committed"
    crept = _drive(48, speed=0.0, belief="red_light") + [_rec(4.8, override=True), _rec(4.9)]
    assert attribute(crept, [red], "completed")[0]["cause"] == "red_overridden"


def test_collision_causes():
    ped = {"kind": "collision_pedestrian", "time": 4.9}
    cases = {
        "obstacle_missed": _drive(50, expert="pedestrian"),
        "braked_too_late": _drive(40) + [_rec(4.0 + 0.1 * k, belief="obstacle") for k in range(10)],
        "struck_while_standing": _drive(50, speed=0.0),
        "off_lane": _drive(50, lateral=1.8),
        "unforeseen": _drive(50),
    }
    for cause, records in cases.items():
        assert attribute(records, [ped], "completed")[0]["cause"] == cause, cause
    # a car stopped by the impact itself was driving into it, not standing
    stopped_by_it = _drive(49, expert="pedestrian") + [_rec(4.9, speed=0.0)]
    assert attribute(stopped_by_it, [ped], "completed")[0]["cause"] == "obstacle_missed"
    static = {"kind": "collision_static", "time": 4.9}
    assert attribute(_drive(50, lateral=-2.0), [static], "completed")[0]["cause"] == "off_lane"


def test_route_end_causes():
    moving = _drive(30)
    cases = {
        "false_stop_red": _drive(100, 3.0, speed=0.0, belief="red_light", light="green"),
        "false_stop_obstacle": _drive(100, 3.0, speed=0.0, belief="obstacle"),
        "waiting_on_hazard": _drive(100, 3.0, speed=0.0, belief="obstacle", expert="vehicle"),
        "plan_stands_still": _drive(100, 3.0, speed=0.0, target=0.0),
    }
    for cause, standing in cases.items():
        assert attribute(moving + standing, [], "blocked")[-1]["cause"] == cause, cause
    assert attribute(_drive(100, speed=1.0), [], "timeout")[-1]["cause"] == "too_slow"
    hit = [{"kind": "collision_static", "time": 3.0}]
    events = attribute(moving + _drive(100, 3.0, speed=0.0), hit, "blocked")
    assert [e["event"] for e in events] == ["collision_static", "blocked"]
    assert events[-1]["cause"] == "stuck_after_collision"
    assert attribute(moving, [], "route_deviation")[0]["cause"] == "off_route"
    assert attribute(moving, [], "completed") == []


def test_cause_counts_cover_every_cause():
    routes = [{"attribution": [{"cause": "off_lane"}, {"cause": "off_lane"}]}, {}]
    counts = cause_counts(routes)
    assert set(counts) == set(CAUSES) and counts["off_lane"] == 2 and sum(counts.values()) == 2
