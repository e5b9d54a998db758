"""The learned agents' decision rules: what the car stops for, and when it stops waiting.

In the style of highway-env's ``vehicle/controller.py``: each rule is a small class with the
state it needs, its numbers from :class:`~nmr_agent.driving.config.DrivingConfig`.

* :func:`path_hazard`: the nearest hazard the path checks find on the plan (a red stop zone
  within stopping range, or an obstacle where the car will be when it gets there);
* :class:`LightStop`: the light head's stop, with hysteresis and the dilemma zone;
* :class:`ActorBrake`: the brake head's actor cause, with patience at standstill;
* :class:`ActorCaution`: the speed cap where that cause is likely but not yet a brake;
* :class:`Creep`: the controller's unsticking after a standstill behind nothing, or behind a
  predicted red held past any real red phase;
* :class:`StopRules`: the first three combined into the hazard the controller follows;
* :class:`BackOff`: the reverse gear after pushing against something at standstill.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch

from nmr_agent.driving.config import DrivingConfig
from nmr_agent.driving.queries import first_dense, stopping_reach
from nmr_env.agent import ControlTerms
from nmr_env.labels import BRAKE_CAUSES, GREEN_LIGHT, LIGHT_CLASSES, OBSTACLE, RED_LIGHT

#: Indices in :data:`BRAKE_CAUSES` of the actor causes (pedestrian, vehicle).
_ACTOR_CAUSES = (BRAKE_CAUSES.index("pedestrian"), BRAKE_CAUSES.index("vehicle"))


def path_hazard(
    arc: np.ndarray, light: np.ndarray, classes: np.ndarray, speed: float, cfg: DrivingConfig
) -> tuple[str, float | None]:
    """``(kind, distance)`` of the nearest hazard on the planned path, else ``("", None)``.

    ``kind`` is ``"red_light"`` or ``"obstacle"``; ``distance`` [m] runs from the front bumper
    along the path: to the end of the first red stop zone (its stop line) for a red light, to
    the first obstacle point for an obstacle. A red counts within stopping range
    (:func:`~nmr_agent.driving.queries.stopping_reach`) when its check points outnumber the
    green ones there: one light governs one stop zone, and the model's red/green confusion is
    its dominant error. An obstacle counts where ``min_hazard_points`` of the plan's points at
    their arrival times fall within ``obstacle_window`` of path ahead of the bumper: one
    stray point is noise.
    """
    found: list[tuple[float, str]] = []
    front, need = cfg.front, cfg.min_hazard_points
    near = light & (arc <= stopping_reach(speed, cfg.red_margin, cfg))
    red, green = near & (classes == RED_LIGHT), near & (classes == GREEN_LIGHT)
    if red.sum() >= need and red.sum() > green.sum():
        samples = np.unique(arc[red])
        gaps = np.flatnonzero(np.diff(samples) > 1.5 * cfg.light_step)
        line = samples[gaps[0]] if len(gaps) else samples[-1]  # end of the first red run
        found.append((max(float(line) - front, 0.0), "red_light"))
    hit = ~light & (classes == OBSTACLE) & (arc > front)
    first = first_dense(arc[hit], cfg.obstacle_window, need)
    if first is not None:
        found.append((max(first - front, 0.0), "obstacle"))
    if not found:
        return "", None
    distance, kind = min(found)
    return kind, distance


@dataclass(frozen=True)
class HeadReading:
    """The decision heads' outputs of one frame, as probabilities.

    Attributes:
        light: p of each light state of the lane's governing light (:data:`LIGHT_CLASSES`).
        line: predicted front bumper to stop line distance [m] (≥ 0).
        brake: p of each cause the expert would brake for (:data:`BRAKE_CAUSES`).
    """

    light: np.ndarray
    line: float
    brake: np.ndarray

    @classmethod
    def of(cls, decision: dict) -> HeadReading:
        """From the model's ``decision`` outputs (logits, batch of one)."""
        return cls(
            torch.softmax(decision["light_logits"][0].float(), -1).numpy(),
            max(float(decision["light_distance"][0]), 0.0),
            torch.softmax(decision["brake_logits"][0].float(), -1).numpy(),
        )

    def p(self, state: str) -> float:
        """The probability that the light is in ``state``."""
        return float(self.light[LIGHT_CLASSES.index(state)])

    @property
    def actor_p(self) -> float:
        """p(the expert brakes for a pedestrian or a vehicle)."""
        b = self.brake
        return float(b[_ACTOR_CAUSES[0]] + b[_ACTOR_CAUSES[1]])

    def without_actors(self) -> HeadReading:
        """The same reading with the brake head's actor causes' p moved to ``none``."""
        b = self.brake.copy()
        b[BRAKE_CAUSES.index("none")] += b[list(_ACTOR_CAUSES)].sum()
        b[list(_ACTOR_CAUSES)] = 0.0
        return dataclasses.replace(self, brake=b)

    def stop_line(self, threshold: float) -> float | None:
        """The predicted stop line [m] if p(yellow or red) reaches ``threshold``, else ``None``."""
        return self.line if self.p("yellow") + self.p("red") >= threshold else None

    @property
    def light_state(self) -> str:
        """The most likely light state."""
        return LIGHT_CLASSES[int(np.argmax(self.light))]

    @property
    def brake_cause(self) -> str:
        """The most likely brake cause."""
        return BRAKE_CAUSES[int(np.argmax(self.brake))]


class LightStop:
    """The light stop: the light head's p(yellow or red), with hysteresis and a dilemma zone.

    A stop starts above ``light_on`` and holds until p falls below ``light_off``: a flicker of
    the head must neither release a stop nor start one. A stop that starts on yellow where
    stopping before the line would need more than ``commit_decel`` after ``commit_reaction``
    is not attempted: the car goes on through the junction (yellow lasts 2.5 s and 1.5 s of
    all red follow, so from the zone's edge at 9 m/s, 14 m, it is across in 1.6 s), as the
    towns' traffic does; braking there stops the car on or past the line, across the cross
    traffic. The commitment ends when the head no longer flags a stop, or when the stop-line
    distance grows by ``commit_reset`` (the next light).
    """

    def __init__(self, cfg: DrivingConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        """No stop, no commitment."""
        self.active = False
        self.commit: float | None = None  # stop-line distance of a committed yellow [m]

    def update(self, heads: HeadReading, speed: float) -> float | None:
        """The stop line [m] to stop at this step, or ``None`` (no stop, or committed)."""
        cfg = self.cfg
        yellow, red = heads.p("yellow"), heads.p("red")
        started = not self.active
        self.active = yellow + red > (cfg.light_off if self.active else cfg.light_on)
        line = heads.line
        if not self.active or (self.commit is not None and line > self.commit + cfg.commit_reset):
            self.commit = None
        elif self.commit is not None:
            self.commit = line
        elif started and yellow > red:
            v = max(speed, 0.0)
            if line < v * cfg.commit_reaction + v * v / (2 * cfg.commit_decel):
                self.commit = line
        return line if self.active and self.commit is None else None


class ActorBrake:
    """The brake head's actor cause: brake in full, but not for ever at standstill.

    Where the head says the expert would brake for a pedestrian or a vehicle (p above
    ``actor_on``, then until p falls ``actor_hysteresis`` below it) and the path checks found
    no obstacle, the car brakes in full. Held at standstill by that cause alone for
    ``actor_patience`` it ignores the cause for ``actor_override``, long enough for the
    controller's creep: a walker waiting on the kerb for the car to pass otherwise holds both
    for good (the head reads it as a crossing walker; the expert, which never stops there, does
    not). The path checks still stop the car for an obstacle on the plan meanwhile.
    """

    def __init__(self, cfg: DrivingConfig, dt: float) -> None:
        self.cfg, self.dt = cfg, dt
        self.reset()

    def reset(self) -> None:
        """No hold, no override."""
        self.hold = 0.0  # [s] stood for the actor cause alone
        self.override = 0.0  # [s] left of ignoring that cause
        self.active = False  # p is above the hysteresis threshold

    def update(self, actor_p: float, obstacle_on_plan: bool, speed: float) -> bool:
        """Whether the car brakes in full for the actor cause this step."""
        cfg = self.cfg
        self.override = max(self.override - self.dt, 0.0)
        self.active = actor_p > cfg.actor_on - (cfg.actor_hysteresis if self.active else 0.0)
        if obstacle_on_plan:
            self.hold = 0.0
            return False
        if self.active and self.override <= 0:
            self.hold = self.hold + self.dt if abs(speed) < cfg.standstill_speed else 0.0
            if self.hold <= cfg.actor_patience:
                return True
            self.hold, self.override = 0.0, cfg.actor_override
            return False
        self.hold = 0.0
        return False


class ActorCaution:
    """Slow down where the brake head's actor cause is likely but below its brake.

    From p ``caution_on`` (0: never), and for ``caution_hold`` after p last reached it, the
    target speed is capped at ``caution_speed``, braked down to with ``caution_brake``: a
    walker nearing the path raises the head's p, but often to ``actor_on`` (the
    :class:`ActorBrake`) only a metre or two before it; from the cap the car stops within them.
    """

    def __init__(self, cfg: DrivingConfig, dt: float) -> None:
        self.cfg, self.dt = cfg, dt
        self.reset()

    def reset(self) -> None:
        """No cap."""
        self.left = 0.0  # [s] left of the cap

    def update(self, actor_p: float) -> float:
        """The target-speed cap [m/s] this step (inf: none)."""
        cfg = self.cfg
        self.left = max(self.left - self.dt, 0.0)
        if cfg.caution_on > 0 and actor_p >= cfg.caution_on:
            self.left = cfg.caution_hold
        return cfg.caution_speed if self.left > 0 else math.inf


class StopRules:
    """The hazard to follow, from the decision heads and the path checks' obstacle.

    The light head decides the light stop (:class:`LightStop`) at its predicted stop-line
    distance (the path checks' red zones are not used); the path checks' obstacle is kept;
    the brake head's actor cause brakes in full where they found none (:class:`ActorBrake`).
    """

    def __init__(self, cfg: DrivingConfig, dt: float) -> None:
        self.light = LightStop(cfg)
        self.actor = ActorBrake(cfg, dt)

    def reset(self) -> None:
        """Forget both rules' state."""
        self.light.reset()
        self.actor.reset()

    def decide(
        self, heads: HeadReading, hazard: str, distance: float | None, speed: float
    ) -> tuple[str, float | None]:
        """``(kind, distance)`` to follow (``distance`` ``None``: brake in full)."""
        found: list[tuple[float, str]] = []
        line = self.light.update(heads, speed)
        if line is not None:
            found.append((line, "red_light"))
        obstacle = hazard == "obstacle" and distance is not None
        if obstacle:
            found.append((distance, "obstacle"))
        if self.actor.update(heads.actor_p, obstacle, speed):
            return "obstacle", None
        if not found:
            return "", None
        d, kind = min(found)
        return kind, d


class Creep:
    """Unsticking: a timid model cannot stall for ever.

    After ``creep_after`` at standstill with nothing flagged ahead, the car drives at
    ``creep_speed`` for ``creep_duration`` (it rolls up until the model flags the stop zone,
    as a driver rolls up to the line). After ``red_patience`` held by a predicted red, longer
    than any red phase of the towns' light cycles, the red is taken for a false detection and
    a creep of ``red_override`` overrides it (never a predicted obstacle). TransFuser++'s agent
    unsticks itself the same way.
    """

    def __init__(self, cfg: DrivingConfig, dt: float) -> None:
        self.cfg, self.dt = cfg, dt
        self.reset()

    def reset(self) -> None:
        """No timers running."""
        self.stuck = 0.0  # [s] stood with nothing flagged
        self.red_wait = 0.0  # [s] stood at a predicted red
        self.left = 0.0  # [s] of creep left
        self.through_red = False

    def update(self, hazard: str, speed: float) -> tuple[str, bool]:
        """``(hazard, creeping)``: the hazard left after an override, and whether to creep."""
        cfg, dt = self.cfg, self.dt
        stopped = abs(speed) < cfg.standstill_speed
        self.stuck = self.stuck + dt if stopped and not hazard else 0.0
        # time stopped at a predicted red; a flicker of the prediction does not restart it
        self.red_wait = (self.red_wait + dt * (hazard == "red_light")) if stopped else 0.0
        if self.left <= 0 and (self.stuck > cfg.creep_after or self.red_wait > cfg.red_patience):
            self.through_red = self.red_wait > cfg.red_patience
            self.left = cfg.red_override if self.through_red else cfg.creep_duration
            self.stuck = self.red_wait = 0.0
        if self.left > 0 and self.through_red and hazard == "red_light":
            hazard = ""
        creeping = self.left > 0 and not hazard
        if self.left > 0:
            self.left -= dt
        return hazard, creeping


class BackOff:
    """Backing off an obstacle the car is pushing against.

    The env's bodies are solid: a car that has driven into a wall, a parked car or the car it
    hit stands there under any forward throttle, and without a way back it is blocked for good
    (the CARLA Leaderboard's agent-blocked end). After ``reverse_after`` [s] below
    ``standstill_speed`` under a throttle of at least ``reverse_push``, the car reverses for
    ``reverse_duration`` [s] towards ``-reverse_speed`` [m/s] (throttle
    ``-(reverse_speed + v)`` per m/s, at most 1): straight back for ``reverse_straight`` [s]
    (turning in a contact would press a corner deeper into the body, which the env does not
    allow), then steering to swing the nose towards the route target, in full beyond
    ``reverse_turn`` [rad] of bearing. Then the controller drives again, and backs off again if
    it is still pushing: a car that drove into a wall off its route turns towards the route a
    little more with each back-off, as in a three-point turn (the learned path follows the
    car's own heading there, and the controller leaves a route target that far off the plan
    alone). ``reverse_after`` = 0: never.
    """

    def __init__(self, cfg: DrivingConfig, dt: float) -> None:
        self.cfg, self.dt = cfg, dt
        self.reset()

    def reset(self) -> None:
        """No timers running."""
        self.pushing = 0  # steps stood under a pushing throttle
        self.left = 0  # steps of reversing left

    def update(
        self, action: np.ndarray, terms: ControlTerms, speed: float, target: np.ndarray
    ) -> tuple[np.ndarray, ControlTerms]:
        """The controller's ``(action, terms)``, or the reverse gear's while backing off.

        ``target``: the route target ``(x, y, ...)`` [m, ego frame].
        """
        cfg = self.cfg
        if cfg.reverse_after <= 0:
            return action, terms
        if self.left > 0:
            done = self._steps(cfg.reverse_duration) - self.left
            self.left -= 1
            steer = 0.0
            if done >= self._steps(cfg.reverse_straight):  # out of the contact: turn
                bearing = math.atan2(float(target[1]), float(target[0]))
                steer = -float(np.clip(bearing / cfg.reverse_turn, -1.0, 1.0))  # backwards
            throttle = -float(np.clip(cfg.reverse_speed + speed, 0.0, 1.0))
            back = np.array([steer, throttle, 0.0], np.float32)
            return back, dataclasses.replace(terms, mode="reverse")
        stopped = abs(speed) < cfg.standstill_speed
        self.pushing = self.pushing + 1 if stopped and action[1] >= cfg.reverse_push else 0
        if self.pushing >= self._steps(cfg.reverse_after):
            self.pushing, self.left = 0, self._steps(cfg.reverse_duration)
        return action, terms

    def _steps(self, seconds: float) -> int:
        """Control steps in ``seconds`` (at least one)."""
        return max(1, round(seconds / self.dt))
