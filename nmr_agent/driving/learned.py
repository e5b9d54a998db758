"""The closed-loop learned agents: a checkpoint of NMR or planar, the planner and the controller.

Each step: encode the cameras and the speed, query the waypoint priors and then the path checks
along the planned trajectory (:func:`nmr_agent.driving.planner.plan`), find the nearest hazard
on it (a red stop zone within stopping range, or an obstacle where the car will be when it gets
there) and its distance, and drive the waypoints (steering along the predicted path, for a model
with a path head) with the shared
:class:`~nmr_agent.driving.controller.WaypointController`, which follows the hazard with the
expert's car-following law (NMR adds the grade feed-forward from its predicted surface).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from nmr_agent.driving.controller import ROUTE_MAX_MISS, STANDSTILL, WaypointController
from nmr_agent.driving.planner import plan
from nmr_agent.driving.queries import FRONT, LIGHT_STEP, RED_MARGIN, stopping_reach
from nmr_agent.model.checkpoint import default_checkpoint, model_from_checkpoint
from nmr_env import bezier
from nmr_env.labels import BRAKE_CAUSES, GREEN_LIGHT, LIGHT_CLASSES, OBSTACLE, RED_LIGHT
from nmr_env.snapshot import WorldSnapshot

MIN_HAZARD_POINTS = 2  # check points of a class needed to flag it (per 1 m of path for obstacles)
OBSTACLE_WINDOW = 1.0  # [m] of path the obstacle points are counted over
GRADE_NEAR, GRADE_FAR = 4.0, 12.0  # [m] ahead where the predicted grade is measured
#: [m/s] floor on the speed the model is given. The expert stands still almost only at red
#: lights, so at speed 0 the clones predict red stop zones and standing waypoints whatever the
#: light shows (the copycat/inertia shortcut of behaviour cloning; Codevilla et al. 2019). Given
#: a rolling speed they still see a real red (the hazard check stops the car) but also a green.
SPEED_INPUT_FLOOR = 3.0
#: Hysteresis on the light head's p(yellow or red) (models with decision heads): a light stop
#: starts above ``LIGHT_ON`` and holds until it falls below ``LIGHT_OFF``.
LIGHT_ON, LIGHT_OFF = 0.5, 0.3
#: Dilemma zone (models with decision heads): a light stop that starts on yellow where stopping
#: before the line would need more than ``COMMIT_DECEL`` [m/s²] after ``COMMIT_REACTION`` [s]
#: is not attempted; the car goes on through the junction (yellow lasts 2.5 s and 1.5 s of all
#: red follow, so from the zone's edge at 9 m/s, 14 m, the car is across in 1.6 s), as the
#: towns' traffic does. Braking there stops the car on or past the line, across the junction's
#: cross traffic. The commitment ends when the light head no longer flags a stop, or when its
#: stop-line distance grows by ``COMMIT_RESET`` [m] (the next light).
COMMIT_DECEL, COMMIT_REACTION, COMMIT_RESET = 3.5, 0.3, 10.0
ACTOR_ON = 0.5  # p(the expert brakes for a pedestrian or a vehicle) that brakes the car
#: A car held at standstill by the brake head's actor cause alone (the path checks find nothing
#: on the plan) for ``ACTOR_PATIENCE`` [s] ignores that cause for ``ACTOR_OVERRIDE`` [s], long
#: enough for the controller's creep; the path checks still stop it for an obstacle on the
#: plan. A walker waiting on the kerb for the car to pass otherwise holds both for good (the
#: head reads it as a crossing walker; the expert, which never stops there, does not).
ACTOR_PATIENCE, ACTOR_OVERRIDE = 8.0, 6.0
#: The decision rule's settings an experiment may change per agent (``nmr bench --agent-set``),
#: with their defaults: the constants above.
SETTINGS: dict[str, float] = {
    "speed_floor": SPEED_INPUT_FLOOR,
    "light_on": LIGHT_ON,
    "light_off": LIGHT_OFF,
    "commit_decel": COMMIT_DECEL,
    "actor_on": ACTOR_ON,
    "actor_patience": ACTOR_PATIENCE,
    "actor_override": ACTOR_OVERRIDE,
    "route_max_miss": ROUTE_MAX_MISS,
    "path_steer": 1.0,  # a model with a path head steers along its path (0: by its waypoints)
}


def decision_settings(changes: dict[str, float] | None = None) -> dict[str, float]:
    """:data:`SETTINGS` with ``changes``; ``ValueError`` naming an unknown or bad setting."""
    out = dict(SETTINGS)
    for name, value in (changes or {}).items():
        if name not in SETTINGS:
            raise ValueError(f"unknown agent setting {name!r}; known: {', '.join(SETTINGS)}")
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"agent setting {name!r} must be a finite number >= 0, got {value}")
        out[name] = float(value)
    if out["light_off"] > out["light_on"]:
        raise ValueError("agent setting 'light_off' must not exceed 'light_on'")
    if out["commit_decel"] <= 0:
        raise ValueError("agent setting 'commit_decel' must be > 0")
    return out


class LearnedAgent:
    """An agent driving from camera images and speed with a trained model.

    Args:
        kind: ``nmr`` or ``planar``.
        ckpt: checkpoint (default: the shipped one).
        dt: control period [s].
        settings: changes to the decision rule's :data:`SETTINGS` (an experiment's).
    """

    privileged = False
    needs_images = True

    def __init__(
        self,
        kind: str,
        ckpt: Path | None = None,
        dt: float = 0.1,
        settings: dict[str, float] | None = None,
    ) -> None:
        self.settings = decision_settings(settings)
        self.model, self.meta = model_from_checkpoint(ckpt or default_checkpoint(kind), kind)
        self.model.for_inference()
        self.kind = kind
        self.controller = WaypointController(dt, self.settings["route_max_miss"])
        self.reset()

    def reset(self) -> None:
        """Start a new route."""
        self.controller.reset()
        self.last: dict = {}
        self.reset_decision()

    def reset_decision(self) -> None:
        """Clear the decision rule's state (:meth:`_decide`)."""
        self.light_stop = False
        self.light_commit: float | None = None  # stop-line distance of a committed light [m]
        self.actor_hold = 0.0  # [s] stood for the brake head's actor cause alone
        self.actor_override = 0.0  # [s] left of ignoring that cause

    @torch.inference_mode()
    def act(self, obs: dict, snapshot: WorldSnapshot | None = None) -> np.ndarray:
        """``(steer, throttle, brake)`` from ``obs`` (images, speed, route targets)."""
        if "images" not in obs:
            raise ValueError("the learned agents need camera images in the observation")
        speed = float(obs["speed"][0])
        images = self.model.cfg.views(torch.from_numpy(np.asarray(obs["images"]))[None])
        enc = self.model.encode(images, torch.tensor([[max(speed, self.settings["speed_floor"])]]))
        enc = self._adjust_encoding(enc, snapshot)
        target_point = self.route_target(obs)
        target = torch.from_numpy(target_point)[None]
        out = self._adjust_plan(plan(self.model, enc, target, speed), snapshot)
        waypoints = out["waypoints"][0].numpy()
        hazard, distance = self._hazard(
            out["check_arc"], out["check_light"], out["check_classes"][0].numpy(), speed
        )
        decision = self._adjust_decision(enc.get("decision"), snapshot)
        if decision is not None:
            hazard, distance = self._decide(decision, hazard, distance, speed)
        grade = self._grade(out["ctrl"]) if "ctrl" in out else 0.0
        path = out["path"][0].numpy() if "path" in out and self.settings["path_steer"] else None
        action = self.controller.control(
            waypoints, speed, hazard, grade, distance, target_point, path
        )
        self.last = {"waypoints": waypoints, "path": path, "hazard": hazard,
                     "hazard_distance": distance, "grade": grade, "enc": enc, "target": target,
                     "decision": self.controller.decision}  # fmt: skip
        return action

    def route_target(self, obs: dict) -> np.ndarray:
        """The route target the model reads and the controller steers for (ego frame [m]).

        The observation's ``target_point``, or its ``next_target_point`` where the model was
        trained to look past a near target
        (:meth:`~nmr_agent.model.config.ModelConfig.target_input`).
        """
        return self.model.cfg.target_input(obs["target_point"], obs.get("next_target_point"))

    def _adjust_encoding(self, enc: dict, snapshot: WorldSnapshot | None) -> dict:
        """The frame's encoding as the planner reads it (the model's own here)."""
        return enc

    def _adjust_plan(self, out: dict, snapshot: WorldSnapshot | None) -> dict:
        """The planner's output as the decision reads it (the model's own here)."""
        return out

    def _adjust_decision(self, decision: dict | None, snapshot: WorldSnapshot | None):
        """The decision heads' outputs as the agent reads them (the model's own here)."""
        return decision

    def _decide(
        self, decision: dict, hazard: str, distance: float | None, speed: float
    ) -> tuple[str, float | None]:
        """The hazard to follow, from the decision heads and the path checks' obstacle.

        The light head decides the light stop: p(yellow) + p(red) of the light governing the
        lane, with hysteresis (:data:`LIGHT_ON` / :data:`LIGHT_OFF`), at its predicted stop-line
        distance (the path checks' red zones are not used), unless it starts on yellow inside
        the dilemma zone (:data:`COMMIT_DECEL`). The path checks' obstacle is kept;
        where the brake head says the expert would brake for an actor (:data:`ACTOR_ON`) and the
        path checks found none, the car brakes in full, for at most :data:`ACTOR_PATIENCE`
        seconds at standstill (then :data:`ACTOR_OVERRIDE` seconds without that cause).
        The thresholds are the agent's :attr:`settings`.
        """
        cfg = self.settings
        pl = torch.softmax(decision["light_logits"][0].float(), -1).numpy()
        pb = torch.softmax(decision["brake_logits"][0].float(), -1).numpy()
        yellow, red = (float(pl[LIGHT_CLASSES.index(k)]) for k in ("yellow", "red"))
        stop_p = yellow + red
        actor_p = float(pb[BRAKE_CAUSES.index("pedestrian")] + pb[BRAKE_CAUSES.index("vehicle")])
        started = not self.light_stop
        self.light_stop = stop_p > cfg["light_off" if self.light_stop else "light_on"]
        line = max(float(decision["light_distance"][0]), 0.0)
        if not self.light_stop or (
            self.light_commit is not None and line > self.light_commit + COMMIT_RESET
        ):
            self.light_commit = None
        elif self.light_commit is not None:
            self.light_commit = line
        elif started and yellow > red:
            v = max(speed, 0.0)
            if line < v * COMMIT_REACTION + v * v / (2 * cfg["commit_decel"]):
                self.light_commit = line
        found: list[tuple[float, str]] = []
        if self.light_stop and self.light_commit is None:
            found.append((line, "red_light"))
        dt = self.controller.dt
        self.actor_override = max(self.actor_override - dt, 0.0)
        if hazard == "obstacle" and distance is not None:
            found.append((distance, "obstacle"))
            self.actor_hold = 0.0
        elif actor_p > cfg["actor_on"] and self.actor_override <= 0:
            self.actor_hold = self.actor_hold + dt if abs(speed) < STANDSTILL else 0.0
            if self.actor_hold <= cfg["actor_patience"]:
                return "obstacle", None
            self.actor_hold, self.actor_override = 0.0, cfg["actor_override"]
        else:
            self.actor_hold = 0.0
        if not found:
            return "", None
        d, kind = min(found)
        return kind, d

    @staticmethod
    def _hazard(
        arc: np.ndarray, light: np.ndarray, classes: np.ndarray, speed: float
    ) -> tuple[str, float | None]:
        """``(kind, distance)`` of the nearest hazard on the planned path, else ``("", None)``.

        ``kind`` is ``"red_light"`` or ``"obstacle"``; ``distance`` [m] runs from the front
        bumper along the path: to the end of the first red stop zone (its stop line) for a red
        light, to the first obstacle point for an obstacle. A red counts within stopping range
        (:func:`~nmr_agent.driving.queries.stopping_reach`) when its check points outnumber the
        green ones there (one light governs one stop zone; the model's red/green confusion is
        the dominant error); an obstacle counts where :data:`MIN_HAZARD_POINTS` of the plan's
        points at their arrival times fall within :data:`OBSTACLE_WINDOW` of path ahead of the
        bumper.
        """
        found: list[tuple[float, str]] = []
        near = light & (arc <= stopping_reach(speed, RED_MARGIN))
        red, green = near & (classes == RED_LIGHT), near & (classes == GREEN_LIGHT)
        if red.sum() >= MIN_HAZARD_POINTS and red.sum() > green.sum():
            samples = np.unique(arc[red])
            gaps = np.flatnonzero(np.diff(samples) > 1.5 * LIGHT_STEP)
            line = samples[gaps[0]] if len(gaps) else samples[-1]  # end of the first red run
            found.append((max(float(line) - FRONT, 0.0), "red_light"))
        hit = ~light & (classes == OBSTACLE) & (arc > FRONT)
        if hit.any():
            a = np.sort(arc[hit])
            dense = np.searchsorted(a, a + OBSTACLE_WINDOW, side="right") - np.arange(len(a))
            first = np.flatnonzero(dense >= MIN_HAZARD_POINTS)
            if len(first):
                found.append((max(float(a[first[0]]) - FRONT, 0.0), "obstacle"))
        if not found:
            return "", None
        distance, kind = min(found)
        return kind, distance

    @staticmethod
    def _grade(ctrl: torch.Tensor) -> float:
        """Pitch [rad] of the predicted road ahead relative to the body."""
        x = torch.tensor([[GRADE_NEAR, GRADE_FAR]], dtype=ctrl.dtype)
        u, v = bezier.xy_to_uv(x, torch.zeros_like(x))
        z = bezier.evaluate(ctrl, u, v)[0, :, 2]
        return math.atan2(float(z[1] - z[0]), GRADE_FAR - GRADE_NEAR)
