"""Closed-loop benchmark (``nmr bench``): drive a suite of routes, score them like the Leaderboard.

A :class:`Suite` is a list of routes, each fixed by a town seed from the ``test`` split and an
episode seed (which picks the route, the traffic, the lights, the pedestrians and the scenario
events), plus the route length, the terrain (``max_grade``, or flat) and the suite's world
(:class:`nmr_env.suites.SuiteWorld`). The Flat suite is the Graded suite's pair: the same towns
and seeds with ``h ≡ 0``. Suites are prefix-stable, like a Leaderboard route file: route ``i``
of a seed is the same for every suite size above ``i``. Routes run in worker processes or as
Ray tasks; each is scored by the environment's own Leaderboard scoring (:mod:`nmr_env.scoring`)
and by :mod:`nmr_agent.evaluation.metrics` (success, events, efficiency, comfort).
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

from nmr_agent.evaluation.backends import check_backend, run_routes
from nmr_agent.evaluation.metrics import mean_speed, route_metrics, summary_metrics
from nmr_env.records import machine
from nmr_env.rollout import Transition, rollout
from nmr_env.scoring import PENALTIES, RouteScore, suite_summary
from nmr_env.splits import split_seeds
from nmr_env.suites import (
    EVENT_SPACING,
    MAX_GRADE_LIMIT,
    SUITE_ROUTES,
    check_hills_grade,
    suite_terrain,
    suite_world,
)
from nmr_env.terrain import profile_stats


@dataclass(frozen=True)
class RouteSpec:
    """One benchmark route.

    Attributes:
        index: position in the suite.
        town_seed: the town.
        seed: the episode seed passed to ``reset`` (route, traffic, lights, pedestrians).
        route_length: [m].
        max_grade: terrain gradient bound [m/m].
        flat: flat terrain.
        relief: the terrain's shape (:data:`nmr_env.terrain.RELIEF_NAMES`).
        lanes_per_direction: lanes each way.
        traffic_density: background vehicles per km of lane [1/km].
        num_walkers: sidewalk walkers.
        num_jaywalkers: mid-block crossers.
        event_spacing: mean route distance between scenario events [m] (0: none).
    """

    index: int
    town_seed: int
    seed: int
    route_length: float
    max_grade: float
    flat: bool
    relief: str = "rolling"
    lanes_per_direction: int = 2
    traffic_density: float = 4.0
    num_walkers: int = 10
    num_jaywalkers: int = 3
    event_spacing: float = 0.0

    def env_options(self) -> dict:
        """The ``gym.make`` keywords of the route's world (terrain, roads, actors, events)."""
        out = asdict(self)
        for k in ("index", "town_seed", "seed"):
            out.pop(k)
        return out


@dataclass(frozen=True)
class Suite:
    """A route suite: ``routes`` routes drawn by ``seed`` from the test towns.

    ``route_length`` [m] and ``max_grade`` [m/m] override the suite's (``None``: its own);
    ``events`` switches the scenario events on for a suite that has none; ``first`` drops the
    routes before that index (each route stays what it is in the whole suite).
    """

    name: str
    routes: int = SUITE_ROUTES
    seed: int = 0
    route_length: float | None = None
    max_grade: float | None = None
    events: bool = False
    first: int = 0

    def world(self) -> dict:
        """The suite's env options beyond its terrain (:class:`nmr_env.suites.SuiteWorld`)."""
        world = asdict(suite_world(self.name))
        if self.route_length is not None:
            world["route_length"] = float(self.route_length)
        if self.events and not world["event_spacing"]:
            world["event_spacing"] = EVENT_SPACING
        return world

    def terrain(self) -> dict:
        """``{"max_grade", "flat", "relief"}`` of the suite (``max_grade`` overrides the preset)."""
        terrain = asdict(suite_terrain(self.name))
        if self.max_grade is not None:
            if not 0 < self.max_grade < MAX_GRADE_LIMIT:
                raise ValueError(
                    f"max_grade must be in (0, {MAX_GRADE_LIMIT:g}), got {self.max_grade}"
                )
            terrain["max_grade"] = self.max_grade
            check_hills_grade(self.max_grade, terrain["relief"])
        return terrain

    def specs(self) -> list[RouteSpec]:
        """The routes; the same ``seed`` gives the same towns and episode seeds in every suite.

        Prefix-stable: route ``k`` is drawn from ``(seed, k)`` alone. The test towns come in
        rounds, each a permutation drawn from ``(seed, round)``, so the first 100 routes visit
        100 different towns; the episode seed comes from ``(seed, round, k)``.
        """
        if self.routes < 1:
            raise ValueError(f"routes must be >= 1, got {self.routes}")
        if not 0 <= self.first < self.routes:
            raise ValueError(f"first must be in [0, {self.routes}), got {self.first}")
        terrain, world = self.terrain(), self.world()
        length = world.pop("route_length")
        towns = np.asarray(split_seeds("test"))
        out = []
        for k in range(self.routes):
            lap, pos = divmod(k, len(towns))
            town = towns[np.random.default_rng([self.seed, lap]).permutation(len(towns))[pos]]
            seed = np.random.default_rng([self.seed, lap, k]).integers(0, 2**31 - 1)
            out.append(RouteSpec(k, int(town), int(seed), length, **terrain, **world))
        return out[self.first :]


def route_agent_and_env(
    spec: RouteSpec,
    agent_name: str,
    ckpt: str | Path | None = None,
    settings: dict[str, float] | None = None,
    render: bool = False,
) -> tuple:
    """The agent called ``agent_name`` and the env of route ``spec``, as the benchmark drives.

    The env renders the cameras when the agent needs them or ``render`` (an ``rgb_array``
    video) asks for them.
    """
    import nmr_env  # noqa: F401  (registers the ids)
    from nmr_agent.driving.registry import camera_options, make_agent
    from nmr_env.config import EnvConfig

    agent = make_agent(
        agent_name, Path(ckpt) if ckpt else None, EnvConfig().policy_dt, settings=settings
    )
    env = gym.make(
        "NMR-Graded-v0",
        render_mode="rgb_array" if render else None,
        cameras=4 if (agent.needs_images or render) else None,
        **camera_options(agent),
        **spec.env_options(),
    )
    return agent, env


def drive_route(spec: RouteSpec, env, agent, max_steps: int = 0, on_step=None):
    """Drive route ``spec`` in ``env`` (from :func:`route_agent_and_env`) with ``agent``.

    The env is reset with the spec's episode seed and town seed; ``max_steps`` > 0 stops early;
    ``on_step`` sees every transition. Returns :func:`nmr_env.rollout.rollout`'s result.
    """
    return rollout(
        env,
        agent,
        seed=spec.seed,
        options={"town_seed": spec.town_seed},
        max_steps=max_steps,
        on_step=on_step,
    )


def run_route(
    spec: RouteSpec,
    agent_name: str,
    ckpt: str | None = None,
    video: str | None = None,
    max_steps: int = 0,
    progress: bool = False,
    still: str | None = None,
    settings: dict[str, float] | None = None,
    reference: bool = True,
) -> dict:
    """Drive one route closed-loop; returns its scored entry for the benchmark JSON.

    ``settings`` change a learned agent's driving stack (:func:`make_agent`); ``video``
    writes an MP4 of the ``rgb_array`` render, ``still`` (with ``video``) its last frame as a
    PNG; ``max_steps`` > 0 stops early. With ``reference`` the expert drives the route too
    (state only) for the efficiency (:mod:`nmr_agent.evaluation.metrics`).
    """
    from tqdm import tqdm

    from nmr_agent.evaluation.attribution import Tracer

    agent, env = route_agent_and_env(spec, agent_name, ckpt, settings, render=bool(video))
    from nmr_agent.evaluation.video import Recorder

    recorder = Recorder(env, agent, video) if video else None
    tracer = Tracer()
    bar = tqdm(desc="drive", unit="step", disable=not progress, mininterval=0.5)
    motion: list[tuple[float, float]] = []  # the ego's (speed [m/s], yaw [rad]) per step

    def on_step(step: Transition) -> None:
        if recorder is not None:
            recorder.add(step)
        ego = env.unwrapped.ego
        motion.append((float(ego.speed), float(ego.yaw)))
        tracer.add(env.unwrapped.snapshot(), agent.explain())
        bar.update()
        info = step.info
        bar.set_postfix(progress=f"{info['route_progress']:.0f}/{info['route_length']:.0f} m")

    try:
        run = drive_route(spec, env, agent, max_steps, on_step)
        bar.close()
        score: RouteScore = env.unwrapped.score
        town, route = env.unwrapped.town, env.unwrapped.route
        blocks = [town.lane(k).points for k in route.lanes if k in town.road_of_lane]
        profile = profile_stats(town.terrain, route.points, blocks)
        events = env.unwrapped.events.outcomes()
        dt = env.unwrapped.config.policy_dt
    finally:
        if recorder is not None:
            recorder.close(still)
        env.close()
    entry = _route_entry(spec, run, score, profile, tracer.records)
    entry["events"] = events
    speeds, yaws = np.array(motion).reshape(-1, 2).T
    ref = None
    if reference:
        ref = mean_speed(entry) if agent_name == "expert" else expert_mean_speed(spec, max_steps)
    return {**entry, **route_metrics(entry, speeds, yaws, dt, ref)}


def expert_mean_speed(spec: RouteSpec, max_steps: int = 0) -> float:
    """The expert's mean speed on route ``spec`` [m/s] (state only: the efficiency reference)."""
    agent, env = route_agent_and_env(spec, "expert")
    try:
        run = drive_route(spec, env, agent, max_steps)
        score = env.unwrapped.score
        driven = {"route_completion": score.route_completion, "length": score.route_length}
        return mean_speed({**driven, "sim_time_s": run.info["time"]})
    finally:
        env.close()


def _route_entry(spec: RouteSpec, run, score: RouteScore, profile: dict, records: list) -> dict:
    """The benchmark JSON's entry of one driven route (its score, attribution and grades)."""
    from nmr_agent.evaluation.attribution import attribute

    infractions = [i.as_dict() for i in score.infractions]
    return {
        **asdict(spec),
        "length": score.route_length,
        "route_completion": score.route_completion,
        "infraction_penalty": score.infraction_penalty,
        "driving_score": score.driving_score,
        "off_road_fraction": score.off_road_fraction,
        "infractions": score.counts(),
        "infraction_log": infractions,
        "end_reason": run.info["end_reason"],
        "attribution": attribute(records, infractions, run.info["end_reason"]),
        # the ego's body pitch along what it drove [rad]; the route's profile [m/m]
        "grades": {**run.grades(), **{f"route_{k}": v for k, v in profile.items()}},
        "steps": run.steps,
        "sim_time_s": run.info["time"],
        "wall_s": run.wall_s,
    }


def run_suite(
    suite: Suite,
    agent_name: str,
    ckpt: str | None = None,
    workers: int | None = None,
    video_dir: Path | None = None,
    video_routes: tuple[int, ...] = (0,),
    progress: bool = True,
    max_steps: int = 0,
    settings: dict[str, float] | None = None,
    backend: str = "processes",
) -> dict:
    """Run every route of ``suite``; the benchmark's JSON payload.

    ``backend="processes"`` runs ``workers`` local processes; ``"ray"`` runs each route as a
    Ray task (:func:`_ray_routes`), the same entries in the same order. ``settings`` change a
    learned agent's decision rule; the payload names them.
    """
    from tqdm import tqdm

    check_backend(backend)
    specs = suite.specs()
    workers = max(1, min(workers or os.cpu_count() or 1, len(specs)))

    def video_of(spec: RouteSpec) -> str | None:
        if video_dir is None or spec.index not in video_routes:
            return None
        return str(video_dir / f"{agent_name}_{suite.name}_{spec.index:03d}.mp4")

    t0 = time.perf_counter()
    bar = tqdm(total=len(specs), desc=f"bench {agent_name}/{suite.name}", disable=not progress)
    args = [(s, agent_name, ckpt, video_of(s), max_steps, settings) for s in specs]
    results = run_routes(_suite_route, args, workers, backend, bar.update)
    bar.close()
    return {
        "agent": agent_name,
        "ckpt": ckpt,
        "agent_settings": dict(settings or {}),
        "suite": {**asdict(suite), **suite.terrain()},
        "routes": results,
        "summary": summarise(results),
        "wall_s": time.perf_counter() - t0,
        "workers": workers,
        "backend": backend,
        "machine": machine(),  # bit-exact only on one machine (docs/design.md)
    }


def _suite_route(spec: RouteSpec, agent: str, ckpt, video, max_steps: int, settings) -> dict:
    """:func:`run_route` as a suite drives it (a picklable top-level function for the workers)."""
    return run_route(spec, agent, ckpt, video, max_steps, settings=settings)


def summarise(results: list[dict]) -> dict:
    """Suite aggregates: DS, RC, IS (means), infractions per km, share of clean routes."""
    out = suite_summary(results)
    km = sum(r["route_completion"] / 100 * r["length"] for r in results) / 1000.0
    out["km_driven"] = km
    out["infractions_per_km"] = {
        k: sum(r["infractions"][k] for r in results) / max(km, 1e-9) for k in PENALTIES
    }
    clean = [
        r["infractions"]["red_light"] == 0 and r["infractions"]["collision_pedestrian"] == 0
        for r in results
    ]
    out["clean_route_fraction"] = float(np.mean(clean))
    out["routes"] = len(results)
    out["end_reasons"] = {e: sum(r["end_reason"] == e for r in results) for e in _ends(results)}
    from nmr_agent.evaluation.attribution import cause_counts

    out["causes"] = cause_counts(results)
    out.update(summary_metrics(results))
    return out


def _ends(results: list[dict]) -> list[str]:
    return sorted({r["end_reason"] for r in results})


def format_table(result: dict) -> str:
    """A table a person can read: one row per route, then the summary."""
    short = {
        "collision_pedestrian": "ped",
        "collision_vehicle": "veh",
        "collision_static": "static",
        "red_light": "red",
    }
    lines = [
        f"{'#':>3} {'town':>5} {'seed':>10} {'RC %':>6} {'IP':>6} {'DS':>6}  "
        f"{'ped veh static red':18s} end"
    ]
    for r in result["routes"]:
        inf = " ".join(f"{r['infractions'][k]:>{len(v)}d}" for k, v in short.items())
        lines.append(
            f"{r['index']:>3} {r['town_seed']:>5} {r['seed']:>10} {r['route_completion']:6.1f} "
            f"{r['infraction_penalty']:6.3f} {r['driving_score']:6.1f}  {inf:18s} {r['end_reason']}"
        )
    s = result["summary"]
    per_km = ", ".join(f"{short[k]} {v:.2f}" for k, v in s["infractions_per_km"].items())
    lines.append(
        f"{result['agent']} on {result['suite']['name']} ({s['routes']} routes, "
        f"{s['km_driven']:.2f} km): DS {s['driving_score']:.1f}  RC {s['route_completion']:.1f}  "
        f"IS {s['infraction_score']:.3f}  clean routes {100 * s['clean_route_fraction']:.0f} %"
    )
    lines.append(f"infractions per km: {per_km}")
    causes = ", ".join(f"{k} {v}" for k, v in s.get("causes", {}).items() if v)
    lines.append(f"attributed causes: {causes or 'none'}")
    if "success_rate" in s:
        eff, unc = s.get("efficiency"), s.get("uncomfortable_fraction")
        lines.append(
            f"success {100 * s['success_rate']:.0f} %  efficiency "
            f"{'–' if eff is None else f'{eff:.2f}'}  uncomfortable steps "
            f"{'–' if unc is None else f'{100 * unc:.1f} %'}"
        )
        met = {k: v for k, v in s["event_success"].items() if v["met"] or v["skipped"]}
        if met:
            lines.append("events (passed/met, skipped): " + ", ".join(
                f"{k} {v['passed']}/{v['met']} ({v['skipped']})" for k, v in met.items()
            ))  # fmt: skip
    return "\n".join(lines)
