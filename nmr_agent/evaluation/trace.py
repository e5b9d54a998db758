"""One benchmark route, step by step (``nmr trace``): what the agent planned, against its route.

The diagnostic behind the blocked-route analyses of ``docs/experiments.md`` (notes n, p, q):
every ``every``-th step of a route of ``nmr bench``'s suite, the ego's signed offset and heading
error against its route, its speed and action, and, for a learned agent, the hazard it
followed, its aim angle, the route target it steered for and its planned waypoints. The route
drives exactly as in the benchmark (same towns, seeds, agent and settings).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from nmr_env.agent import Explanation
from nmr_env.scoring import STEP_LIMIT


@dataclass(frozen=True)
class TraceRow:
    """The state after one step, with what the agent decided in it.

    Attributes:
        time: simulation time [s].
        progress: distance completed along the route [m].
        lateral: signed offset of the ego from its route, left positive [m].
        heading_error: the ego's heading minus its route's at the nearest segment, left
            positive [deg].
        speed: [m/s].
        action: ``(steer, throttle, brake)`` of the step.
        hazard: what the agent followed (``red_light``, ``obstacle`` or empty).
        hazard_distance: front bumper to it along the path as the agent reads it [m] (NaN:
            none, or a stop in full without a distance).
        light: the true state of the light governing the ego's lane within ``LIGHT_HORIZON``
            of :mod:`~nmr_agent.evaluation.attribution` (empty: none).
        light_distance: the true front bumper to that light's stop line [m] (NaN: none).
        aim: the controller's aim angle, left positive [deg] (NaN for the expert).
        target: the route target the agent steered for, ego frame ``(x, y)`` [m].
        brake_p: p(the expert would brake) as the agent reads it (its brake head; NaN where
            unknown).
        actor_p: p(the expert would brake for a pedestrian or a vehicle) as the agent reads
            it (NaN where unknown).
        actor: the nearest actor the privileged expert would stop for here
            (:func:`expert.hazards.actor_hazards`: ``vehicle``, ``pedestrian`` or empty).
        actor_distance: the ego's front bumper to that actor along the route [m] (NaN: none).
        actor_visible: whether a line of sight from the ego's cameras to it is clear
            (:func:`nmr_env.line_of_sight.visible`; ``False`` where there is none).
        path_bearing: bearing of the predicted path's last point from the car, left positive
            [deg] (NaN without a path: the expert, a model without a path head).
        route_bearing: bearing of the route's lane centre as far ahead
            (:func:`nmr_env.labels.route_path`, the path head's label) [deg].
        waypoints: the planned ``(x, y)`` [m] in the ego frame (empty for the expert).
    """

    time: float
    progress: float
    lateral: float
    heading_error: float
    speed: float
    action: tuple[float, float, float]
    hazard: str
    hazard_distance: float
    light: str
    light_distance: float
    aim: float
    target: tuple[float, float]
    brake_p: float = math.nan
    actor_p: float = math.nan
    actor: str = ""
    actor_distance: float = math.nan
    actor_visible: bool = False
    path_bearing: float = math.nan
    route_bearing: float = math.nan
    waypoints: list[tuple[float, float]] = field(default_factory=list)

    def line(self) -> str:
        """One fixed-width line for a terminal."""
        st, th, br = self.action
        wp = " ".join(f"({x:4.1f},{y:+4.1f})" for x, y in self.waypoints)
        return (
            f"{self.time:6.1f} {self.progress:6.1f} {self.lateral:+6.2f} "
            f"{self.heading_error:+6.1f} {self.speed:4.1f} {st:+5.2f} {th:4.2f} {br:4.2f} "
            f"{self.aim:+6.1f} {self.hazard:9s} {self.hazard_distance:5.1f} "
            f"{self.light:6s} {self.light_distance:5.1f} "
            f"({self.target[0]:5.1f},{self.target[1]:+5.1f}) "
            f"{self.brake_p:4.2f} {self.actor_p:4.2f} "
            f"{self.actor[:4]:4s} {self.actor_distance:5.1f} "
            f"{'seen' if self.actor_visible else '-':4s} "
            f"{self.path_bearing:+6.1f} {self.route_bearing:+6.1f} {wp}"
        )


HEADER = (
    "   t s  prog m  lat m  head°  v m/s steer  thr   brk   aim° hazard     at m"
    " light  line m  target (x, y) m  brkp actp actr  at m sight  path° route° waypoints (x, y) m"
)


def trace_row(snap, step, e: Explanation) -> TraceRow:
    """The row of the state ``snap`` after ``step``, with the agent's explanation ``e``."""
    from expert.hazards import RouteWindow, actor_hazards
    from nmr_agent.evaluation.attribution import LIGHT_HORIZON, route_heading_error, route_offset
    from nmr_env.labels import route_path
    from nmr_env.lights import governing_light
    from nmr_env.line_of_sight import visible

    target = step.obs["target_point"] if e.target is None else e.target
    waypoints = [] if e.waypoints is None else [(float(x), float(y)) for x, y, *_ in e.waypoints]
    light = governing_light(snap, LIGHT_HORIZON)
    actors = sorted(actor_hazards(snap, RouteWindow(snap)), key=lambda h: h.distance)
    by_id = {a.actor_id: a for a in snap.actors}
    seen = bool(actors) and visible(snap, by_id[actors[0].actor_id])
    route_end = route_path(snap)[-1]
    path_end = (math.nan, math.nan) if e.path is None or not len(e.path) else e.path[-1]
    return TraceRow(
        time=float(snap.time),
        progress=float(snap.route_progress),
        lateral=route_offset(snap),
        heading_error=math.degrees(route_heading_error(snap)),
        speed=float(snap.ego.speed),
        action=tuple(float(a) for a in step.action),
        hazard=e.hazard,
        hazard_distance=math.nan if e.hazard_distance is None else float(e.hazard_distance),
        light=light.light.state if light else "",
        light_distance=float(light.distance) if light else math.nan,
        aim=math.degrees(e.control.aim_angle),
        target=(float(target[0]), float(target[1])),
        brake_p=float(e.brake_p),
        actor_p=float(e.actor_p),
        actor=actors[0].kind if actors else "",
        actor_distance=actors[0].distance if actors else math.nan,
        actor_visible=seen,
        path_bearing=math.degrees(math.atan2(path_end[1], path_end[0])),
        route_bearing=math.degrees(math.atan2(route_end[1], route_end[0])),
        waypoints=waypoints,
    )


def trace_route(
    spec,
    agent_name: str,
    ckpt: Path | None = None,
    settings: dict[str, float] | None = None,
    every: int = 3,
    start: float = 0.0,
    stop: float = math.inf,
    max_steps: int = 0,
) -> tuple[list[TraceRow], dict]:
    """Drive the route ``spec`` (:class:`~nmr_agent.evaluation.bench.RouteSpec`) and trace it.

    Rows are taken every ``every`` steps with simulation time in ``[start, stop]`` [s];
    ``max_steps`` > 0 stops early (``end_reason`` :data:`~nmr_env.scoring.STEP_LIMIT`).
    Returns the rows and the route's score (``route_completion``, ``infraction_penalty``,
    ``driving_score``, ``infractions``, ``end_reason``, ``time``).
    """
    from nmr_agent.evaluation.bench import drive_route, route_agent_and_env

    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    agent, env = route_agent_and_env(spec, agent_name, ckpt, settings)
    rows: list[TraceRow] = []
    steps = [0]

    def on_step(step) -> None:
        steps[0] += 1
        snap = env.unwrapped.snapshot()
        if steps[0] % every or not start <= snap.time <= stop:
            return
        rows.append(trace_row(snap, step, agent.explain()))

    try:
        run = drive_route(spec, env, agent, max_steps, on_step)
        score = env.unwrapped.score
    finally:
        env.close()
    return rows, {
        "route_completion": score.route_completion,
        "infraction_penalty": score.infraction_penalty,
        "driving_score": score.driving_score,
        "infractions": score.counts(),
        "end_reason": run.info["end_reason"] or STEP_LIMIT,
        "time": run.info["time"],
    }
