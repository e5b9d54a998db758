"""``nmr compare``: two ``nmr bench --json`` runs of one suite, paired by route.

The A/B of a driver change (a checkpoint, an agent setting): both runs drove the same suite
(same name, seed and options), so route *k* is the same route in both and the difference of
their driving scores is paired. Suites are prefix-stable (route *k* is drawn from
``(seed, k)``), so runs of different lengths, or of a suite's later routes only
(``--first-route``), pair over the route indices both drove. The pairing is
exact only where both ran on a machine that rounds alike (:func:`nmr_env.records.same_rounding`).
"""

from __future__ import annotations

import json
from pathlib import Path

from nmr_agent.evaluation.bench import summarise
from nmr_agent.evaluation.metrics import paired_differences
from nmr_env.records import same_rounding


class CompareError(ValueError):
    """Two runs that cannot be paired (another suite, another machine, no route in common)."""


def load_run(path: Path) -> dict:
    """A ``nmr bench --json`` file, with a clear error for a file that is not one."""
    try:
        run = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CompareError(f"{path}: not a readable bench JSON ({err})") from None
    if not isinstance(run, dict) or not {"suite", "routes", "agent"} <= run.keys():
        raise CompareError(f"{path}: not an `nmr bench --json` file (no suite, agent or routes)")
    return run


def compare_runs(a: dict, b: dict) -> dict:
    """``a`` against ``b`` over the routes both drove: each one's summary, the paired DS.

    Returns ``routes`` (the common count), ``a`` / ``b`` (each run's agent, checkpoint and
    settings, and the bench's suite aggregates over those routes,
    :func:`~nmr_agent.evaluation.bench.summarise`), ``paired`` (DS of ``a`` minus
    ``b``: :func:`paired_differences`) and ``per_route`` (``(index, DS a, DS b)``).
    """

    def suite(run: dict) -> dict:  # route k is the same whatever the count or first route
        return {k: v for k, v in run["suite"].items() if k not in ("routes", "first")}

    if suite(a) != suite(b):
        raise CompareError(f"the runs drove different suites: {a['suite']} and {b['suite']}")
    if not same_rounding(a.get("machine"), b.get("machine")):
        raise CompareError(
            f"the runs come from different machines ({a.get('machine')} and {b.get('machine')}):"
            " closed-loop routes pair only on one machine"
        )
    in_b = {r["index"]: r for r in b["routes"]}
    ra = [r for r in a["routes"] if r["index"] in in_b]  # the routes both drove, by index
    rb = [in_b[r["index"]] for r in ra]
    n = len(ra)
    if n == 0:
        raise CompareError("the runs hold no route in common")
    paired = paired_differences(ra, rb)

    def side(run: dict, routes: list[dict]) -> dict:
        return {
            "agent": run["agent"],
            "ckpt": run.get("ckpt"),
            "agent_settings": run.get("agent_settings", {}),
            **summarise(routes),
        }

    return {
        "suite": a["suite"],
        "routes": n,
        "a": side(a, ra),
        "b": side(b, rb),
        "paired": paired,
        "per_route": [
            (x["index"], x["driving_score"], y["driving_score"])
            for x, y in zip(ra, rb, strict=True)
        ],
    }


def report(result: dict) -> str:
    """The comparison as text: both runs' figures, then the paired difference."""
    lines = [f"{result['suite']['name']}: {result['routes']} routes in common"]
    for key in ("a", "b"):
        s = result[key]
        who = s["agent"] + (f" ({s['ckpt']})" if s["ckpt"] else "")
        if s["agent_settings"]:
            who += " " + ",".join(f"{k}={v}" for k, v in s["agent_settings"].items())
        causes = ", ".join(f"{c} {k}" for c, k in s["causes"].items() if k) or "none"
        lines.append(
            f"{key}: {who}: DS {s['driving_score']:.1f}  RC {s['route_completion']:.1f}  "
            f"success {100 * s['success_rate']:.0f} %  causes: {causes}"
        )
    p = result["paired"]
    lines.append(
        f"a − b: {p['mean']:+.1f} ± {p['se']:.1f} DS (s.e.; a better on {p['better']}, "
        f"worse on {p['worse']} of {p['n']})"
    )
    return "\n".join(lines)
