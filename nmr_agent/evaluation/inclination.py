"""NMR − planar paired by route and binned by the route's relative inclination.

A route's relative inclination is its ``route_mean_rel_inclination``: the mean of the road's
inclination :data:`~nmr_env.terrain.INCLINATION_LOOKAHEAD` ahead against the road under the car
along the route (:func:`nmr_env.terrain.profile_stats`), what a plane through the car gets
wrong. ``nmr results`` pools the routes of every suite both agents drove, pairs them route by
route (:func:`~nmr_agent.evaluation.metrics.paired_differences`) within each bin, and writes the
table into ``results.md`` and the figure ``results_inclination.png``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nmr_agent.evaluation.metrics import paired_differences

#: [°] edges of the bins of a route's mean relative inclination; the last bin is open.
INCLINATION_BINS_DEG = (0.0, 1.0, 2.0, 4.0, 8.0)


def inclination_bins(runs: dict, a: str = "nmr", b: str = "planar") -> list[dict]:
    """``a`` − ``b`` DS paired by route, pooled over the suites and binned by inclination.

    A route's inclination is its ``route_mean_rel_inclination`` (the road 25 m ahead against the
    road under the car, :func:`nmr_env.terrain.profile_stats`), binned at
    :data:`INCLINATION_BINS_DEG`. One entry per bin with routes: ``lo`` / ``hi`` [°] (``hi``
    ``inf`` for the last), and :func:`paired_differences`' ``mean``, ``se``, ``better``,
    ``worse`` and ``n``. Suites where either agent did not drive, and runs recorded before the
    benchmark stored the inclination, are left out.
    """
    pairs: list[tuple[float, dict, dict]] = []
    for key in runs:
        agent, suite = key.split("/")
        if agent != a or f"{b}/{suite}" not in runs:
            continue
        ra, rb = runs[key]["routes"], runs[f"{b}/{suite}"]["routes"]
        if [x["index"] for x in ra] != [y["index"] for y in rb]:
            raise ValueError(f"{a} and {b} drove other routes of {suite}: they cannot be paired")
        for x, y in zip(ra, rb, strict=True):
            rel = x.get("grades", {}).get("route_mean_rel_inclination")
            if rel is not None:
                pairs.append((float(np.degrees(rel)), x, y))
    edges = (*INCLINATION_BINS_DEG, np.inf)
    bins = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = [(x, y) for deg, x, y in pairs if lo <= deg < hi]
        if inside:
            p = paired_differences([x for x, _ in inside], [y for _, y in inside], by_index=False)
            bins.append({"lo": lo, "hi": float(hi), **p})
    return bins


def inclination_table(runs: dict) -> str:
    """NMR − planar DS by the route's relative inclination (:func:`inclination_bins`)."""
    bins = inclination_bins(runs)
    if not bins:
        return ""
    rows = [
        "| route's mean relative inclination | NMR − planar DS (± s.e.) | "
        "NMR better / worse / routes |",
        "|---|---:|---:|",
    ]
    for x in bins:
        rows.append(
            f"| {_span(x)} | {x['mean']:+.1f} ± {x['se']:.1f} | "
            f"{x['better']} / {x['worse']} / {x['n']} |"
        )
    return "\n".join(rows) + "\n"


def _span(b: dict) -> str:
    """An inclination bin's edges as text: ``1–2°``, ``≥ 8°``."""
    return f"{b['lo']:g}–{b['hi']:g}°" if np.isfinite(b["hi"]) else f"≥ {b['lo']:g}°"


def plot_inclination(runs: dict, path: Path) -> None:
    """NMR − planar DS (± s.e.) against the route's relative inclination, per bin.

    Nothing is written where no suite has both agents' routes with their inclination.
    """
    bins = inclination_bins(runs)
    if not bins:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"{_span(x)}\n({x['n']})" for x in bins]
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    ax.errorbar(range(len(bins)), [x["mean"] for x in bins], yerr=[x["se"] for x in bins],
                fmt="o", capsize=4)  # fmt: skip
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xticks(range(len(bins)))
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_xlabel("route's mean relative inclination (routes)")
    ax.set_ylabel("NMR − planar DS (± s.e.)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
