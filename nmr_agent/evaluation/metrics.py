"""Benchmark metrics beyond the Leaderboard's DS/RC/IS (Bench2Drive's).

* **success**: the route completed without any infraction;
* **event success**: per scenario kind (:data:`nmr_env.events.EVENT_KINDS`), the share of the
  events the agent met (``passed`` or ``failed``; skipped and unreached ones do not count) that it
  passed;
* **efficiency**: the agent's mean speed on a route (distance driven over time driven) over the
  expert's on the same route, averaged over routes;
* **comfort**: the share of steps beyond nuPlan's comfort bounds, a longitudinal jerk of
  :data:`MAX_LON_JERK` or a lateral acceleration of :data:`MAX_LAT_ACCEL`, with the derivatives
  taken by a Savitzky-Golay filter over :data:`SMOOTHING_WINDOW` steps (as nuPlan smooths its
  ego states);
* **paired differences**: one agent's DS minus another's route by route, with its standard
  error (:func:`paired_differences`).
"""

from __future__ import annotations

import numpy as np

from nmr_env.event_kinds import EVENT_KINDS

MAX_LON_JERK = 4.13  # [m/s³] nuPlan's ego_jerk bound
MAX_LAT_ACCEL = 4.89  # [m/s²] nuPlan's ego_lat_acceleration bound
SMOOTHING_WINDOW = 9  # [steps] (0.9 s at 10 Hz) of the Savitzky-Golay derivative filter
EVENT_OUTCOMES = ("passed", "failed")  # an event the agent met


def comfort(speeds: np.ndarray, yaws: np.ndarray, dt: float) -> dict:
    """Shares of steps beyond the jerk bound, the lateral-acceleration bound and either.

    ``speeds`` ``(T,)`` [m/s] along the body, ``yaws`` ``(T,)`` [rad], one per step of ``dt``
    [s]. Routes shorter than the filter window count as comfortable.
    """
    speeds, yaws = np.asarray(speeds, float), np.unwrap(np.asarray(yaws, float))
    if len(speeds) < SMOOTHING_WINDOW:
        return {"jerk": 0.0, "lat_accel": 0.0, "uncomfortable": 0.0}
    from scipy.signal import savgol_filter

    jerk = savgol_filter(speeds, SMOOTHING_WINDOW, 3, deriv=2, delta=dt)
    yaw_rate = savgol_filter(yaws, SMOOTHING_WINDOW, 3, deriv=1, delta=dt)
    lat = speeds * yaw_rate
    over_j, over_l = np.abs(jerk) > MAX_LON_JERK, np.abs(lat) > MAX_LAT_ACCEL
    return {"jerk": float(over_j.mean()), "lat_accel": float(over_l.mean()),
            "uncomfortable": float((over_j | over_l).mean())}  # fmt: skip


def mean_speed(entry: dict) -> float:
    """Distance driven along the route over the simulated time of one route entry [m/s]."""
    driven = entry["route_completion"] / 100 * entry["length"]
    return float(driven / max(entry["sim_time_s"], 1e-9))


def success(entry: dict) -> bool:
    """Whether a route entry completed its route without any infraction."""
    return entry["end_reason"] == "completed" and not any(entry["infractions"].values())


def event_success(routes: list[dict]) -> dict:
    """Per event kind: ``{"met", "passed", "success"}`` over the routes' event records.

    ``success`` is ``passed / met`` (``None`` where no event of the kind was met); skipped and
    unreached events are counted apart in ``skipped`` / ``not_reached``.
    """
    out = {}
    for kind in EVENT_KINDS:
        states = [e["state"] for r in routes for e in r.get("events", []) if e["kind"] == kind]
        met = sum(s in EVENT_OUTCOMES for s in states)
        passed = states.count("passed")
        out[kind] = {"met": met, "passed": passed, "success": passed / met if met else None,
                     "skipped": states.count("skipped"),
                     "not_reached": states.count("not_reached")}  # fmt: skip
    return out


def summary_metrics(routes: list[dict]) -> dict:
    """The suite aggregates of these metrics over route entries."""
    eff = [r["efficiency"] for r in routes if r.get("efficiency") is not None]
    unc = [r["comfort"]["uncomfortable"] for r in routes if "comfort" in r]
    events = event_success(routes)
    met = sum(v["met"] for v in events.values())
    return {
        "success_rate": float(np.mean([success(r) for r in routes])) if routes else 0.0,
        "event_success": events,
        "events_met": met,
        "events_passed": sum(v["passed"] for v in events.values()),
        "efficiency": float(np.mean(eff)) if eff else None,
        "uncomfortable_fraction": float(np.mean(unc)) if unc else None,
    }


def route_metrics(
    entry: dict, speeds: np.ndarray, yaws: np.ndarray, dt: float, reference: float | None
) -> dict:
    """One route's success, mean speed, comfort and efficiency.

    The efficiency is against the expert's ``reference`` mean speed [m/s] (``None``: not
    measured).
    """
    speed = mean_speed(entry)
    out = {"success": success(entry), "mean_speed": speed, "comfort": comfort(speeds, yaws, dt)}
    if reference is not None:
        out["expert_mean_speed"] = reference
        out["efficiency"] = speed / reference if reference > 0 else None
    return out


def paired_differences(a: list[dict], b: list[dict], by_index: bool = True) -> dict:
    """Route-by-route DS of ``a`` minus ``b`` (the same routes, in order).

    ``by_index`` checks that the routes' indices agree (off for pairs pooled over suites,
    each checked where it was made). Returns ``mean``, its standard error ``se`` (sample
    standard deviation / √n; 0 for one route), ``better`` / ``worse`` (routes where ``a``
    scores higher / lower) and ``n``.
    """
    if by_index and [x["index"] for x in a] != [x["index"] for x in b]:
        raise ValueError("paired differences need the same routes in the same order")
    d = np.array([x["driving_score"] for x in a]) - np.array([y["driving_score"] for y in b])
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0
    return {"mean": float(d.mean()), "se": se, "better": int(np.sum(d > 0)),
            "worse": int(np.sum(d < 0)), "n": len(d)}  # fmt: skip
