"""Every tuned number of the learned driving stack: one frozen, validated dataclass.

:class:`DrivingConfig` holds the settings of the path checks (:mod:`.queries`), the decision
rules (:mod:`.rules`) and the controller (:mod:`.controller`). Values that follow from another
home are derived, not typed again: the car's front from the ego's size
(:class:`nmr_env.dynamics.VehicleParams`), the speed cap from the towns' cruise speed
(:data:`nmr_env.town.CRUISE_SPEED`), the brake hold from the expert's speed loop
(:data:`expert.controllers.HOLD_SPEED`). An experiment changes any field by name
(``nmr bench --agent-set NAME=VALUE``, :meth:`DrivingConfig.with_changes`).

The waypoint and path priors (:func:`.queries.waypoint_queries`) are not here: they are the
model's query contract, fixed by training, not a setting of the driver.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

from expert.autopilot import STANDSTILL_GAP
from expert.controllers import HOLD_SPEED
from expert.crest import CREST_DECEL, PREVIEW, PREVIEW_STEP
from expert.overtake import CLEAR_AFTER, CLEAR_BEFORE, PASS_SPEED, RAMP
from nmr_env.config import EnvConfig
from nmr_env.dynamics import VehicleParams
from nmr_env.road_network import LANE_WIDTH
from nmr_env.route import TARGET_DROP
from nmr_env.town import CRUISE_SPEED

#: The ego's physical parameters (the env's default vehicle).
VEHICLE = VehicleParams()
#: Fields that may be 0 (all others must be > 0).
_MAY_BE_ZERO = frozenset({"steer_ki", "steer_kd", "speed_ki", "speed_kd", "grade_gain",
                          "route_gain", "brake_deadband", "commit_reaction", "speed_floor",
                          "light_off", "actor_on", "actor_hysteresis", "actor_override",
                          "red_hold_gap", "target_min_ahead", "reverse_after",
                          "caution_on", "caution_hold", "pass_after", "anchor_reach",
                          "pass_min_gap"})  # fmt: skip
#: Fields that are probabilities.
_PROBABILITIES = frozenset(
    {
        "light_on",
        "light_off",
        "actor_on",
        "actor_hysteresis",
        "caution_on",
        "caution_brake",
        "reverse_push",
    }
)


@dataclass(frozen=True)
class DrivingConfig:
    """The learned agents' driving stack (NMR and planar alike).

    Path checks (:func:`nmr_agent.driving.queries.path_checks`), ego frame [m]:

    Attributes:
        light_step: arc length between stop-zone samples [m] (stop zones are large, static).
        light_across: offsets across the body of each stop-zone sample [m] (1.9 m wide).
        obstacle_step: arc length between obstacle samples [m] (a walker is 0.5 × 0.6 m).
        obstacle_across: offsets across the body of each obstacle sample [m]: 0.25 m past its
            sides, a walker's half width, for a walker crossing towards the path.
        stop_decel: deceleration the checked reach allows for [m/s²].
        red_margin: reach beyond the bumper's stopping distance a red zone is heeded in [m].
        obstacle_margin: reach beyond it obstacles are checked in [m] (the IDM's 3 m gap + 2 m).
        check_min_reach: the obstacle rows reach at least this far from the contact point [m].
        min_hazard_points: check points of a class needed to flag it (per
            ``obstacle_window`` of path for obstacles).
        obstacle_window: path length the obstacle points are counted over [m].

    Model inputs and readings:

    Attributes:
        speed_floor: floor on the speed the model is given [m/s]. The expert stands still
            almost only at red lights, so at speed 0 the clones predict red stop zones and
            standing waypoints whatever the light shows (the copycat shortcut of behaviour
            cloning; Codevilla et al. 2019); given a rolling speed they still see a real red.
        target_min_ahead: a route target nearer than this [m] (ego frame, horizontal) is
            replaced by the one after it (the observation's ``next_target_point``) for the model
            and the controller (0: the env's own switch, 2 m before it along the route). The
            route's targets are 30 m apart along it, wherever the junctions lie: one at a turn's
            entry hides the turn from the model until the car is on it.
        target_next_reach: ... but only for a next target at most this far [m] (horizontal):
            the farthest target the model was trained on, the targets' spacing plus the env's
            drop (:data:`nmr_env.route.TARGET_DROP`). A next target within it lies past a bend
            of the route (30 m of route between the two), where the near one hides the turn.
        grade_near: distance ahead where the predicted grade is measured from [m].
        grade_far: distance ahead where it is measured to [m].
        path_steer: a model with a path head steers along its path (else by its waypoints).
        crest_sight: a model with a surface (NMR) caps its speed so that it can stop within
            the sight over the predicted crests ahead (:mod:`nmr_agent.driving.surface`; the
            expert's rule, :mod:`expert.crest`, on the predicted profile).
        sight_preview: eye points of that rule up to this far ahead [m].
        sight_step: between those eye points [m].
        sight_decel: braking [m/s²] that reaches each eye point's speed.

    Decision rules (:mod:`nmr_agent.driving.rules`):

    Attributes:
        light_on: p(yellow or red) of the light head that starts a light stop.
        light_off: p(yellow or red) below which a light stop ends (hysteresis).
        commit_decel: a stop that starts on yellow and would need more than this [m/s²]
            (after ``commit_reaction``) is not attempted: the car goes on (the dilemma zone).
        commit_reaction: reaction time of the dilemma-zone test [s].
        commit_reset: growth of the stop-line distance [m] that ends a commitment (the next
            light).
        actor_on: p(the expert brakes for a pedestrian or a vehicle) that brakes the car
            (0.25, with ``actor_hysteresis`` 0.1 and the caution, since experiments row 103; the
            head reaches 0.5 only a metre or two before a walker, row 102).
        actor_hysteresis: how far below ``actor_on`` p must fall to end that brake (0: none).
        actor_patience: standstill held by the actor cause alone before it is ignored [s].
        actor_override: how long it is then ignored [s] (long enough for a creep).
        caution_on: p(the expert brakes for a pedestrian or a vehicle) from which, below
            ``actor_on``, the target speed is capped at ``caution_speed`` (0: never): the head
            rises as a walker nears the path, often to ``actor_on`` only a metre or two before
            it, and from the cap the car stops within those metres
            (:class:`~nmr_agent.driving.rules.ActorCaution`).
        caution_speed: that cap [m/s].
        caution_brake: the brake command above the cap (the controller's overspeed test).
        caution_hold: the cap holds this long after p last reached ``caution_on`` [s] (the head
            dips for a step or three as a walker nears).

    The pass of a stalled car through the lane to the left (:mod:`nmr_agent.driving.overtake`;
    the expert's numbers, :mod:`expert.overtake`, where it has them):

    Attributes:
        pass_after: standstill behind an obstacle before a pass is tried [s] (0: never;
            ``red_patience`` where the light head predicts a stop within the pass).
        pass_reach: an obstacle on the lane at t = 0 this near the front bumper is waited
            behind, held there, and passed [m].
        pass_max_length: the longest obstacle passed [m] (longer: a queue).
        pass_min_gap: a nearer car first backs up past this bumper gap [m] (room for the ramp;
            the expert waits 9 m behind, :data:`expert.overtake.WAIT_GAP`; 0: never: the model
            does not see a car queued behind, experiments row 107).
        pass_reverse_max: the longest that backing up lasts [s].
        pass_lane: the pass's offset to the left [m] (one lane).
        pass_clear_before: the offset is full this far behind the obstacle [m].
        pass_clear_after: and held this far past it [m].
        pass_ramp: length of the ramp back [m].
        pass_speed: the pass's speed [m/s].

    Controller (:mod:`nmr_agent.driving.controller`):

    Attributes:
        max_speed: cap on the target speed [m/s] (the towns' cruise speed).
        stop_speed: target speeds below this mean stop [m/s].
        overspeed: brake when the speed exceeds the target by this factor ...
        overspeed_margin: ... plus this [m/s].
        overspeed_brake: the brake command of an overspeed.
        max_throttle: the largest throttle command.
        steer_kp, steer_ki, steer_kd: the lateral PID's gains on the heading error [rad].
        speed_kp, speed_ki, speed_kd: the speed PID's gains on the speed error [m/s], in units
            of ``accel_scale``.
        accel_scale: acceleration of throttle = 1, roughly, at low speed [m/s²].
        grade_gain: share of the predicted grade fed forward as ``g·sin(θ)``.
        slope_observer: the speed loop adds the resistance it observes from its own speed and
            throttle (a disturbance observer: on a grade, ``g·sin(θ)`` of the slope under the
            car, which no camera frame gives), so it holds and climbs a 30 % street and does
            not roll back behind a hazard (:class:`~nmr_agent.driving.controller.SlopeObserver`).
        observer_tau: the observer's time constant [s].
        integral_window: error the PID integrators remember [s].
        speed_segments: last waypoint segments whose spacing sets the target speed.
        brake_deadband: decelerations below this coast instead of braking [m/s²].
        standstill_speed: below this the car counts as standing for the timers [m/s].
        hold_speed: below this a hazard that still asks to slow holds the full brake [m/s]
            (the expert's speed loop's hold).
        obstacle_gap: the standstill gap behind an obstacle on the plan [m] (the IDM's s0; the
            expert's behind a vehicle, :data:`expert.autopilot.STANDSTILL_GAP`): room to pull
            out around it.
        red_hold_gap: a car below ``hold_speed`` behind a predicted red whose line is predicted
            within the IDM's standstill gap plus this [m] holds the full brake instead of
            creeping on to the gap (0: it creeps, as the expert does on the true distance). The
            light head's line distance is least certain at the line, and creeping moves it.
        route_gain: share of the route target's bearing miss added to the aim.
        route_min_x, route_max_x: where ahead the next route target corrects the aim [m].
        route_max_miss: a larger plan-to-target miss is a turn the plan knows better [m].
        anchor_reach: the plan is turned onto the next route target within this distance [m]
            (0: never; :mod:`nmr_agent.driving.anchor`; on since experiments row 108), ...
        anchor_near: ... and beyond this one [m];
        anchor_miss: a smaller miss of the target is left alone, from twice it the turn is
            full [m];
        anchor_max_turn: the largest turn [rad].
        creep_after: standstill with nothing ahead before creeping [s].
        creep_duration: how long a creep lasts [s].
        creep_speed: the creep's target speed [m/s].
        red_patience: standstill at a predicted red before it is taken for false [s]
            (longer than any red phase: reds last ≤ 40.5 s).
        red_override: how long that override creeps [s] (enough to clear a stop zone).
        reverse_after: standstill under a throttle of at least ``reverse_push`` before
            backing off [s] (0: never; the env's reverse gear,
            :class:`~nmr_agent.driving.rules.BackOff`; on by default since experiments row 101).
        reverse_push: the throttle that moves the car wherever nothing holds it: full throttle
            climbs a 30 % grade at 1.1 m/s², 0.9 still at 0.7 m/s² (the env's default vehicle).
        reverse_duration: how long a back-off reverses [s].
        reverse_straight: how long it reverses straight, out of the contact, first [s].
        reverse_turn: the route target's bearing [rad] beyond which the rest of it reverses at
            full lock (less: proportionally less).
        reverse_speed: the back-off's target speed backwards [m/s].
    """

    light_step: float = 1.0
    light_across: tuple[float, ...] = (-0.9, 0.0, 0.9)
    obstacle_step: float = 0.5
    obstacle_across: tuple[float, ...] = (-1.2, -0.6, 0.0, 0.6, 1.2)
    stop_decel: float = 2.5
    red_margin: float = 3.0
    obstacle_margin: float = 5.0
    check_min_reach: float = 12.0
    min_hazard_points: int = 2
    obstacle_window: float = 1.0
    speed_floor: float = 3.0
    target_min_ahead: float = 0.0
    target_next_reach: float = EnvConfig.target_spacing + TARGET_DROP
    grade_near: float = 4.0
    grade_far: float = 12.0
    path_steer: bool = True
    crest_sight: bool = False
    sight_preview: float = PREVIEW
    sight_step: float = PREVIEW_STEP
    sight_decel: float = CREST_DECEL
    light_on: float = 0.5
    light_off: float = 0.3
    commit_decel: float = 3.5
    commit_reaction: float = 0.3
    commit_reset: float = 10.0
    actor_on: float = 0.25
    actor_hysteresis: float = 0.1
    actor_patience: float = 8.0
    actor_override: float = 6.0
    caution_on: float = 0.15
    caution_speed: float = 5.0
    caution_brake: float = 1.0
    caution_hold: float = 1.0
    pass_after: float = 0.0
    pass_reach: float = 20.0
    pass_max_length: float = 8.0
    pass_min_gap: float = 0.0
    pass_reverse_max: float = 6.0
    pass_lane: float = LANE_WIDTH
    pass_clear_before: float = CLEAR_BEFORE
    pass_clear_after: float = CLEAR_AFTER
    pass_ramp: float = RAMP
    pass_speed: float = PASS_SPEED
    max_speed: float = CRUISE_SPEED
    stop_speed: float = 0.4
    overspeed: float = 1.25
    overspeed_margin: float = 0.5
    overspeed_brake: float = 0.5
    max_throttle: float = 1.0
    steer_kp: float = 1.0
    steer_ki: float = 0.2
    steer_kd: float = 0.1
    speed_kp: float = 0.5
    speed_ki: float = 0.1
    speed_kd: float = 0.0
    accel_scale: float = 4.0
    grade_gain: float = 1.0
    slope_observer: bool = True
    observer_tau: float = 0.5
    integral_window: float = 2.0
    speed_segments: int = 2
    brake_deadband: float = 0.3
    standstill_speed: float = 0.1
    hold_speed: float = HOLD_SPEED
    obstacle_gap: float = STANDSTILL_GAP["vehicle"]
    red_hold_gap: float = 2.0
    route_gain: float = 1.0
    route_min_x: float = 10.0
    route_max_x: float = 40.0
    route_max_miss: float = 2.5
    anchor_reach: float = 15.0
    anchor_near: float = 4.0
    anchor_miss: float = 0.75
    anchor_max_turn: float = 0.5
    creep_after: float = 4.0
    creep_duration: float = 2.0
    creep_speed: float = 2.0
    red_patience: float = 45.0
    red_override: float = 5.0
    reverse_after: float = 2.0
    reverse_push: float = 0.9
    reverse_duration: float = 3.0
    reverse_straight: float = 1.0
    reverse_turn: float = 0.5
    reverse_speed: float = 1.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == "bool":
                if not isinstance(v, bool):
                    raise ValueError(f"driving setting {f.name!r} must be a bool, got {v!r}")
            elif isinstance(v, tuple):
                if not v or not all(math.isfinite(x) for x in v):
                    raise ValueError(f"driving setting {f.name!r} must be finite offsets, got {v}")
            elif f.type == "int":
                if not isinstance(v, int) or v < 1:
                    raise ValueError(f"driving setting {f.name!r} must be an integer >= 1, got {v}")
            else:
                low_ok = v >= 0 if f.name in _MAY_BE_ZERO else v > 0
                if not math.isfinite(v) or not low_ok:
                    bound = ">= 0" if f.name in _MAY_BE_ZERO else "> 0"
                    raise ValueError(
                        f"driving setting {f.name!r} must be finite and {bound}, got {v}"
                    )
                if f.name in _PROBABILITIES and v > 1:
                    raise ValueError(f"driving setting {f.name!r} is a probability, got {v}")
        if self.light_off > self.light_on:
            raise ValueError("driving setting 'light_off' must not exceed 'light_on'")
        if self.actor_hysteresis > self.actor_on:
            raise ValueError("driving setting 'actor_hysteresis' must not exceed 'actor_on'")
        if self.caution_on > self.actor_on:
            raise ValueError("driving setting 'caution_on' must not exceed 'actor_on'")
        if self.grade_far <= self.grade_near:
            raise ValueError("driving setting 'grade_far' must exceed 'grade_near'")
        if self.reverse_straight >= self.reverse_duration:
            raise ValueError("driving setting 'reverse_straight' must be below 'reverse_duration'")
        if self.route_max_x <= self.route_min_x:
            raise ValueError("driving setting 'route_max_x' must exceed 'route_min_x'")

    @property
    def front(self) -> float:
        """Contact point to front bumper [m]: the ego's half length."""
        return VEHICLE.size[0] / 2

    @property
    def max_brake_decel(self) -> float:
        """Deceleration at brake = 1 [m/s²] (the ego's)."""
        return VEHICLE.max_brake_decel

    def with_changes(self, changes: dict[str, object] | None = None) -> DrivingConfig:
        """A copy with ``changes`` (name → value, or its text as ``--agent-set`` gives it).

        ``ValueError`` names an unknown field or a bad value.
        """
        known = {f.name: f for f in fields(self)}
        parsed: dict[str, object] = {}
        for name, value in (changes or {}).items():
            if name not in known:
                raise ValueError(f"unknown driving setting {name!r}; known: {', '.join(known)}")
            parsed[name] = _parse(name, known[name].type, value)
        return dataclasses.replace(self, **parsed)

    def changes(self) -> dict[str, object]:
        """The fields that differ from the defaults (what an experiment changed), JSON-ready."""
        return {
            f.name: (list(v) if isinstance(v, tuple) else v)
            for f in fields(self)
            if (v := getattr(self, f.name)) != getattr(DEFAULT, f.name)
        }


#: The shipped driving stack: every field at its default.
DEFAULT = DrivingConfig()


def _parse(name: str, kind: str, value: object) -> object:
    """``value`` as the field's type (``ValueError`` naming ``name``)."""
    text = str(value).strip().lower()
    try:
        if kind == "bool":
            if isinstance(value, bool):
                return value
            if text in ("1", "1.0", "true", "yes", "on"):
                return True
            if text in ("0", "0.0", "false", "no", "off"):
                return False
            raise ValueError
        if kind.startswith("tuple"):
            items = value if isinstance(value, list | tuple) else str(value).split(",")
            return tuple(float(x) for x in items)
        if kind == "int":
            number = float(value)
            if number != int(number):
                raise ValueError
            return int(number)
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"driving setting {name!r} expects {kind}, got {value!r}") from None
