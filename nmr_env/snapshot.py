"""The privileged, read-only view of the world that the expert and the labeller use.

``env.unwrapped.snapshot()`` returns a :class:`WorldSnapshot`: frozen dataclasses whose numpy
arrays are read-only. Positions are in the world frame [m]; ``rotation`` matrices map a body's
frame (X forward, Y left, Z up) to the world frame. The observation never carries any of this.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmr_env.route import Route
from nmr_env.terrain import Heightfield
from nmr_env.town import LaneKey, Town

ACTOR_KINDS = ("vehicle", "pedestrian", "static")


def frozen(a: np.ndarray) -> np.ndarray:
    """A read-only float copy of ``a``."""
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class EgoSnapshot:
    """The ego vehicle.

    Attributes:
        position: ``(3,)`` ground contact point below the centre of gravity [m] (ego-frame origin).
        rotation: ``(3, 3)`` ego frame → world frame.
        yaw: heading in the plan [rad].
        pitch: nose-up angle [rad].
        roll: right-side-up angle about body X [rad].
        speed: along body X [m/s].
        size: ``(length, width, height)`` [m].
        lane: lane key the ego is on, if any.
    """

    position: np.ndarray
    rotation: np.ndarray
    yaw: float
    pitch: float
    roll: float
    speed: float
    size: tuple[float, float, float]
    lane: LaneKey | None

    @property
    def velocity(self) -> np.ndarray:
        """World-frame velocity ``(3,)`` [m/s]."""
        return self.rotation[:, 0] * self.speed


@dataclass(frozen=True)
class ActorSnapshot:
    """Another actor.

    Attributes:
        actor_id: unique within the episode.
        kind: one of :data:`ACTOR_KINDS`.
        position: ``(3,)`` ground point below its centre [m].
        yaw: heading in the plan [rad].
        velocity: ``(3,)`` world-frame velocity [m/s].
        size: ``(length, width, height)`` of its box [m].
    """

    actor_id: int
    kind: str
    position: np.ndarray
    yaw: float
    velocity: np.ndarray
    size: tuple[float, float, float]


@dataclass(frozen=True)
class LightSnapshot:
    """One traffic light (a signalised approach).

    Attributes:
        approach_id: index of the approach in the town.
        junction: junction id.
        state: ``"green" | "yellow" | "red"``.
        time_to_change: seconds until the state changes [s].
        stop_line: ``(2, 2)`` plan end points of the stop line [m].
        lane_keys: the lanes that stop at this line.
    """

    approach_id: int
    junction: str
    state: str
    time_to_change: float
    stop_line: np.ndarray
    lane_keys: tuple[LaneKey, ...]


@dataclass(frozen=True)
class EventSnapshot:
    """A scenario event that is staged (:mod:`nmr_env.events`).

    Attributes:
        kind: one of :data:`nmr_env.events.EVENT_KINDS`.
        actor_id: its actor.
        s: its point on the route [m].
        state: ``active`` until passed or failed.
    """

    kind: str
    actor_id: int
    s: float
    state: str


@dataclass(frozen=True)
class WorldSnapshot:
    """Everything privileged at one instant.

    Attributes:
        time: simulation time [s].
        ego: the ego.
        actors: vehicles, pedestrians and static obstacles.
        lights: every traffic light.
        route: the ego's route.
        route_progress: distance completed along the route [m].
        town: the town (layout, lanes, ground raster, terrain).
        events: the staged scenario events (none unless the env has events).
    """

    time: float
    ego: EgoSnapshot
    actors: tuple[ActorSnapshot, ...]
    lights: tuple[LightSnapshot, ...]
    route: Route
    route_progress: float
    town: Town
    events: tuple[EventSnapshot, ...] = ()

    @property
    def terrain(self) -> Heightfield:
        """The heightfield ``h(x, y)``."""
        return self.town.terrain


def static_actors(town: Town) -> list[ActorSnapshot]:
    """Buildings and signal poles (near, far of each approach) as static actors, ids 0..n-1."""
    from nmr_env.town import LIGHT_POLE_SIZE

    boxes = [(b.centre, b.yaw, tuple(b.size)) for b in town.buildings]
    boxes += [(xy, ap.heading, LIGHT_POLE_SIZE) for ap in town.approaches for xy in ap.signal_poles]
    zeros = frozen(np.zeros(3))
    return [
        ActorSnapshot(k, "static", frozen([*xy, float(town.terrain.height(*xy))]), yaw, zeros, size)
        for k, (xy, yaw, size) in enumerate(boxes)
    ]


def moving_actors(
    ids: list[int],
    sizes: list[tuple[float, float, float]],
    n_vehicles: int,
    origins: np.ndarray,
    rotations: np.ndarray,
    speeds: list[float],
    yaws: np.ndarray,
) -> list[ActorSnapshot]:
    """Vehicles (the first ``n_vehicles``) then pedestrians at their surface poses.

    ``origins`` ``(N, 3)`` [m] and ``rotations`` ``(N, 3, 3)`` are their surface frames, each
    moving along its body X at its speed [m/s]. One read-only copy of all positions and
    velocities is made; each actor holds rows of it.
    """
    origins = frozen(origins)
    velocities = frozen(rotations[:, :, 0] * np.reshape(speeds, (-1, 1)))
    yaws = np.asarray(yaws).tolist()
    return [
        ActorSnapshot(
            actor_id,
            "vehicle" if k < n_vehicles else "pedestrian",
            origins[k],
            yaws[k],
            velocities[k],
            tuple(sizes[k]),
        )  # fmt: skip
        for k, actor_id in enumerate(ids)
    ]


def light_snapshots(town: Town, state: np.ndarray, ttc: np.ndarray) -> tuple[LightSnapshot, ...]:
    """Every approach's light: its state index (:data:`~nmr_env.lights.LIGHT_STATES`), ttc [s]."""
    from nmr_env.lights import LIGHT_STATES

    return tuple(
        LightSnapshot(
            ap.approach_id,
            ap.junction,
            LIGHT_STATES[int(state[ap.approach_id])],
            float(ttc[ap.approach_id]),
            frozen(ap.stop_line),
            ap.lane_keys,
        )  # fmt: skip
        for ap in town.approaches
    )
