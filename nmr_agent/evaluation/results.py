"""``nmr results``: expert, NMR and planar on the Graded, Flat, Steep, Crest, Hills and Hard suites.

Every agent drives the same routes of each suite (:class:`nmr_agent.evaluation.bench.Suite`, test
towns, disjoint from the training and validation towns); the Steep suite's ``max_grade`` (0.18) is
beyond anything in training (0.12), and the Crest suite's shorter crests and sags
(:data:`nmr_env.terrain.RELIEFS`) are too, and so are the Hills suite's steep blocks between
tabled junctions (:mod:`nmr_env.streets`); Hard adds one lane each way, longer routes, denser
traffic and a scenario event every ~150 m (:mod:`nmr_env.events`). Writes ``results.json``
(every route), ``results.md`` (the tables) and ``results.png`` (DS / RC / IS bars per agent and
suite).

``results.json`` is rewritten after every agent/suite run, and a rerun with the same parameters
and the same checkpoints (by SHA-256) reuses the runs already there, so an interrupted hour of
driving is not lost; it keeps every run made with those parameters, while the table and the plot
show the agents and suites asked for.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from nmr_agent.driving.config import DEFAULT, DrivingConfig
from nmr_agent.evaluation.bench import Suite, run_suite
from nmr_agent.evaluation.inclination import inclination_table, plot_inclination
from nmr_agent.evaluation.metrics import paired_differences, summary_metrics
from nmr_env.records import machine, same_rounding, write_json_atomic
from nmr_env.suites import SUITE_ROUTES

AGENTS = ("expert", "nmr", "planar")
SUITE_NAMES = ("graded", "flat", "steep", "crest", "hills", "hard")


def run_results(
    out: Path,
    routes: int = SUITE_ROUTES,
    seed: int = 0,
    route_length: float = 0.0,
    workers: int | None = None,
    agents: tuple[str, ...] = AGENTS,
    suites: tuple[str, ...] = SUITE_NAMES,
    ckpts: dict[str, str] | None = None,
    max_steps: int = 0,
    across_machines: bool = False,
    backend: str = "processes",
) -> dict:
    """Run every agent on every suite; write the JSON, the Markdown table and the plot.

    Runs are paired by route, which is exact only on one machine (closed-loop trajectories
    move with another CPU's float rounding): earlier runs in ``out`` from another machine are
    refused with a ``ValueError`` unless ``across_machines``.
    """
    out.mkdir(parents=True, exist_ok=True)
    ckpts = ckpts or {}
    params = {"routes": routes, "seed": seed, "route_length": route_length, "max_steps": max_steps}
    done = _previous_runs(out / "results.json", params)
    if not across_machines:
        check_one_machine(done, machine())
    runs = {}
    from nmr_agent.driving.registry import learned_kind

    for suite in suites:
        for agent in agents:
            ckpt = ckpts.get(learned_kind(agent) or agent)  # an oracle reads its kind's file
            key, ident = f"{agent}/{suite}", agent_identity(agent, ckpt)
            if key in done and done[key].get("agent_identity") == ident:
                runs[key] = done[key]
                continue
            s = Suite(suite, routes, seed, route_length or None)
            runs[key] = run_suite(s, agent, ckpt, workers, progress=True, max_steps=max_steps,
                                  backend=backend)  # fmt: skip
            runs[key]["agent_identity"] = ident
            # after every run, keeping the earlier runs made with these parameters
            write_json_atomic(out / "results.json", {**params, "runs": {**done, **runs}})
    payload = {**params, "runs": runs}
    (out / "results.md").write_text(report(runs))
    plot(runs, out / "results.png")
    plot_inclination(runs, out / "results_inclination.png")
    return payload


def check_one_machine(runs: dict, here: dict) -> None:
    """``ValueError`` naming the ``runs`` that were not driven on a machine rounding as ``here``.

    A run without a machine record (written before runs recorded one) counts as another
    machine's.
    """
    other = [k for k, r in runs.items() if not same_rounding(r.get("machine"), here)]
    if other:
        theirs = {json.dumps(runs[k].get("machine"), sort_keys=True) for k in other}
        raise ValueError(
            f"runs {', '.join(other)} were driven on another machine ({'; '.join(theirs)}), "
            f"this one is {json.dumps(here, sort_keys=True)}: paired differences hold only on "
            "one machine; use another --out, or --across-machines to pair them anyway"
        )


def agent_identity(agent: str, ckpt: str | None, driving: DrivingConfig = DEFAULT) -> str:
    """``agent`` with the SHA-256 of its checkpoint and of its driving stack's numbers.

    The checkpoint is the shipped one by default, ``driving`` the default numbers: a run is
    reused only where both are unchanged.
    """
    from nmr_agent.driving.registry import learned_kind

    kind = learned_kind(agent)
    if kind is None:
        return agent
    from nmr_agent.model.checkpoint import default_checkpoint

    path = Path(ckpt) if ckpt else default_checkpoint(kind)
    numbers = json.dumps(dataclasses.asdict(driving), sort_keys=True).encode()
    weights = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return f"{agent}:{weights}:{hashlib.sha256(numbers).hexdigest()[:8]}"


def _previous_runs(path: Path, params: dict) -> dict:
    """The runs of an earlier ``results.json`` made with ``params`` (else none)."""
    if not path.is_file():
        return {}
    try:
        old = json.loads(path.read_text())
    except json.JSONDecodeError:
        return {}
    if any(old.get(k) != v for k, v in params.items()):
        return {}
    return old.get("runs", {})


def report(runs: dict) -> str:
    """The Markdown of ``results.md``: scores, how routes ended, and the paired differences."""
    return "\n".join([
        markdown_table(runs), metrics_table(runs), event_table(runs), analysis_table(runs),
        attribution_table(runs), paired_table(runs), inclination_table(runs),
        all_pairs_table(runs),
    ])  # fmt: skip


def metrics_table(runs: dict) -> str:
    """One row per agent and suite: success, events passed, efficiency, comfort."""
    rows = [
        "| suite | agent | DS | success | events passed / met | efficiency | uncomfortable steps |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for key, r in runs.items():
        agent, suite = key.split("/")
        m = summary_metrics(r["routes"])
        eff, unc = m["efficiency"], m["uncomfortable_fraction"]
        rows.append(
            f"| {suite} | {agent} | {r['summary']['driving_score']:.1f} | "
            f"{100 * m['success_rate']:.0f} % | {m['events_passed']} / {m['events_met']} | "
            f"{'–' if eff is None else f'{eff:.2f}'} | "
            f"{'–' if unc is None else f'{100 * unc:.1f} %'} |"
        )
    return "\n".join(rows) + "\n"


def event_table(runs: dict) -> str:
    """Success per event kind (passed / met), per agent and suite, where events were met."""
    from nmr_env.event_kinds import EVENT_KINDS

    rows = ["| suite | agent | " + " | ".join(EVENT_KINDS) + " |",
            "|---|---|" + "---:|" * len(EVENT_KINDS)]  # fmt: skip
    any_met = False
    for key, r in runs.items():
        agent, suite = key.split("/")
        ev = summary_metrics(r["routes"])["event_success"]
        if not any(v["met"] for v in ev.values()):
            continue
        any_met = True
        cells = [f"{v['passed']}/{v['met']}" if v["met"] else "–" for v in ev.values()]
        rows.append(f"| {suite} | {agent} | " + " | ".join(cells) + " |")
    return "\n".join(rows) + "\n" if any_met else "No scenario event was met.\n"


def all_pairs_table(runs: dict) -> str:
    """Every two agents of a suite paired by route: DS of the first minus the second."""
    rows = ["| suite | A − B | DS (± s.e.) | A better / worse / routes |", "|---|---|---:|---:|"]
    suites = list(dict.fromkeys(k.split("/")[1] for k in runs))
    for suite in suites:
        agents = [k.split("/")[0] for k in runs if k.split("/")[1] == suite]
        for i, a in enumerate(agents):
            for b in agents[i + 1 :]:
                label = f"| {suite} | {a} − {b} |"
                rows.append(_paired_row(label, runs[f"{a}/{suite}"], runs[f"{b}/{suite}"]))
    return "\n".join(rows) + "\n"


def attribution_table(runs: dict) -> str:
    """Events (infractions and unfinished route ends) per attributed cause, per agent and suite.

    Only causes that occur in some run get a column; their meanings are listed below the table
    (:data:`nmr_agent.evaluation.attribution.CAUSES`).
    """
    from nmr_agent.evaluation.attribution import CAUSES, cause_counts

    counts = {k: cause_counts(r["routes"]) for k, r in runs.items()}
    used = [c for c in CAUSES if any(n[c] for n in counts.values())]
    if not used:
        return "No infraction or unfinished route to attribute.\n"
    rows = ["| suite | agent | " + " | ".join(used) + " |", "|---|---|" + "---:|" * len(used)]
    for key, n in counts.items():
        agent, suite = key.split("/")
        rows.append(f"| {suite} | {agent} | " + " | ".join(str(n[c]) for c in used) + " |")
    rows += ["", *(f"- `{c}`: {CAUSES[c]}" for c in used)]
    return "\n".join(rows) + "\n"


def markdown_table(runs: dict) -> str:
    """One row per agent and suite: DS, RC, IS, infractions per km, clean routes."""
    rows = [
        "| suite | agent | DS | RC | IS | ped/km | veh/km | static/km | red/km | clean routes |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for key, r in runs.items():
        agent, suite = key.split("/")
        s = r["summary"]
        k = s["infractions_per_km"]
        rows.append(
            f"| {suite} | {agent} | {s['driving_score']:.1f} | {s['route_completion']:.1f} | "
            f"{s['infraction_score']:.3f} | {k['collision_pedestrian']:.2f} | "
            f"{k['collision_vehicle']:.2f} | {k['collision_static']:.2f} | {k['red_light']:.2f} | "
            f"{100 * s['clean_route_fraction']:.0f} % |"
        )
    return "\n".join(rows) + "\n"


def analysis_table(runs: dict) -> str:
    """Why the scores differ: how routes ended, and DS on the gentler vs the steeper routes.

    A route's steepness is the max |pitch| the expert met on it (the agent's own where the
    expert did not drive the suite); routes are split at the suite's median. Mean speed is the
    distance driven along the routes over the simulated time [m/s].
    """
    rows = [
        "| suite | agent | completed | blocked | timeout | other | DS gentler half | "
        "DS steeper half | max pitch split [°] | mean speed [m/s] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for key, r in runs.items():
        agent, suite = key.split("/")
        upper, split = steeper_half(runs, key)
        ds = np.array([x["driving_score"] for x in r["routes"]])
        ends = [x["end_reason"] for x in r["routes"]]
        gentle = f"{ds[~upper].mean():.1f}" if (~upper).any() else "–"
        steeper = f"{ds[upper].mean():.1f}" if upper.any() else "–"
        n = {e: ends.count(e) for e in ("completed", "blocked", "timeout")}
        driven = sum(x["route_completion"] / 100 * x["length"] for x in r["routes"])
        speed = driven / max(sum(x["sim_time_s"] for x in r["routes"]), 1e-9)
        rows.append(
            f"| {suite} | {agent} | {n['completed']} | {n['blocked']} | {n['timeout']} | "
            f"{len(ends) - sum(n.values())} | {gentle} | {steeper} | {np.degrees(split):.1f} | "
            f"{speed:.2f} |"
        )
    return "\n".join(rows) + "\n"


def steeper_half(runs: dict, key: str) -> tuple[np.ndarray, float]:
    """The routes of run ``key`` (``agent/suite``) above the suite's median steepness.

    A route's steepness is the max |pitch| [rad] the expert met on it (the run's own where the
    expert did not drive the suite). Returns the boolean mask over the run's routes and the
    median [rad].
    """
    suite, r = key.split("/")[1], runs[key]
    ref = runs.get(f"expert/{suite}", r)["routes"]
    steep = np.array([x.get("grades", {}).get("max_abs_pitch", 0.0) for x in ref])
    split = float(np.median(steep)) if len(steep) else 0.0
    n = len(r["routes"])
    return (steep > split if len(steep) == n else np.zeros(n, bool)), split


def inclined_half(routes: list[dict]) -> np.ndarray | None:
    """The routes above their median ``route_mean_rel_inclination``.

    That is the road 25 m ahead against the road under the car
    (:func:`nmr_env.terrain.profile_stats`); ``None`` for runs recorded before the benchmark
    stored it.
    """
    rel = [x.get("grades", {}).get("route_mean_rel_inclination") for x in routes]
    if not rel or None in rel:
        return None
    rel = np.array(rel)
    return rel > np.median(rel)


def paired_table(runs: dict) -> str:
    """NMR − planar DS paired over each suite's routes (where both drove it).

    Over all of them, the steeper half (:func:`steeper_half`) and the half whose road ahead is
    more inclined to the road under the car (:func:`inclined_half`).

    With privileged-perception agents among the runs, a second table pairs each with the
    learned agent whose decision stack it drives (``nmr-oracle`` − ``nmr``): what perfect
    perception of its parts is worth.
    """
    rows = [
        "| suite | NMR − planar DS (± s.e.) | NMR better / worse / routes | steeper half | "
        "more inclined half |",
        "|---|---:|---:|---:|---:|",
    ]
    suites = list(dict.fromkeys(k.split("/")[1] for k in runs))
    for suite in suites:
        if f"nmr/{suite}" in runs and f"planar/{suite}" in runs:
            a, b = runs[f"nmr/{suite}"], runs[f"planar/{suite}"]
            halves = [steeper_half(runs, f"nmr/{suite}")[0], inclined_half(a["routes"])]
            cells = [_half_cell(a["routes"], b["routes"], m) for m in halves]
            rows.append(_paired_row(f"| {suite} |", a, b) + " " + " | ".join(cells) + " |")
    oracles = [k for k in runs if "-oracle" in k.split("/")[0]]
    base = {k: f"{k.split('/')[0].split('-')[0]}/{k.split('/')[1]}" for k in oracles}
    oracles = [k for k in oracles if base[k] in runs]
    if oracles:
        rows += [
            "",
            "| suite | oracle − its learned agent | DS (± s.e.) | oracle better / worse / routes |",
            "|---|---|---:|---:|",
        ]
        for k in oracles:
            agent, suite = k.split("/")
            label = f"| {suite} | {agent} − {base[k].split('/')[0]} |"
            rows.append(_paired_row(label, runs[k], runs[base[k]]))
    return "\n".join(rows) + "\n"


def _half_cell(a: list[dict], b: list[dict], mask: np.ndarray | None) -> str:
    """Paired ``a`` − ``b`` DS on the routes of ``mask`` (``–`` without one)."""
    if mask is None or not mask.any():
        return "–"
    keep = np.flatnonzero(mask)
    p = paired_differences([a[i] for i in keep], [b[i] for i in keep])
    return f"{p['mean']:+.1f} ± {p['se']:.1f} ({p['n']})"


def _paired_row(label: str, a: dict, b: dict) -> str:
    p = paired_differences(a["routes"], b["routes"])
    return f"{label} {p['mean']:+.1f} ± {p['se']:.1f} | {p['better']} / {p['worse']} / {p['n']} |"


def plot(runs: dict, path: Path) -> None:
    """Bar plot of DS, RC and IS (×100) per agent, one panel per suite."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suites = list(dict.fromkeys(k.split("/")[1] for k in runs))
    agents = list(dict.fromkeys(k.split("/")[0] for k in runs))
    fig, axes = plt.subplots(1, len(suites), figsize=(4 * len(suites), 3.2), sharey=True)
    axes = [axes] if len(suites) == 1 else axes
    metrics = (("driving_score", "DS"), ("route_completion", "RC"), ("infraction_score", "IS×100"))
    width = 0.8 / len(agents)
    for ax, suite in zip(axes, suites, strict=True):
        for a, agent in enumerate(agents):
            s = runs[f"{agent}/{suite}"]["summary"]
            vals = [s[m] * (100 if m == "infraction_score" else 1) for m, _ in metrics]
            ax.bar([i + a * width for i in range(3)], vals, width, label=agent)
        ax.set_xticks([i + width * (len(agents) - 1) / 2 for i in range(3)])
        ax.set_xticklabels([n for _, n in metrics])
        ax.set_title(suite)
        ax.set_ylim(0, 105)
    axes[0].legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
