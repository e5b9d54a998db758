"""The NMR driving environment: a route through a graded town, seen by surround cameras."""

from __future__ import annotations

import copy
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ClosedEnvironmentError

from nmr_env.camera import CameraRig
from nmr_env.config import EnvConfig
from nmr_env.dynamics import EgoState, step_ego
from nmr_env.lights import LIGHT_STATES, SignalPlan
from nmr_env.pedestrians import PEDESTRIAN_SIZE, Crowd, EgoBody, crest_crossings
from nmr_env.route import Route, RouteTracker, plan_route
from nmr_env.scoring import (
    BLOCKED_SPEED,
    BLOCKED_TIME,
    COMPLETION_TOLERANCE,
    PENALTIES,
    ROUTE_DEVIATION,
    Infraction,
    RouteScore,
    route_timeout,
)
from nmr_env.snapshot import ActorSnapshot, EgoSnapshot, LightSnapshot, WorldSnapshot, frozen
from nmr_env.terrain import surface_frames
from nmr_env.town import (
    GROUND_ROAD,
    LIGHT_POLE_SIZE,
    Town,
    TownConfig,
    generate_town,
    locate_lane,
)
from nmr_env.traffic import FREEZE_AFTER_CRASH, LaneOccupant, Traffic
from nmr_env.world import Scene

#: Reward weights: progress [1/m] and the cost of each infraction and of off-road metres.
REWARD_PROGRESS = 1.0
REWARD_INFRACTION = {
    "collision_pedestrian": -50.0,
    "collision_vehicle": -40.0,
    "collision_static": -35.0,
    "red_light": -30.0,
}
REWARD_OFF_ROAD = -1.0  # per metre driven off the road
REPEAT_TIME = 5.0  # [s] a collision with the same actor within this time is the same one
REPEAT_DISTANCE = 3.0  # [m] a collision this close to an earlier one is the same one
# [m] actors whose ground points are farther than this from the ego's cannot touch it: half the
# longest vehicle (5 m) and of the ego, with room for a step's travel of both.
CONTACT_REACH = 15.0
OBS_LIMIT = 1000.0  # [m] bound of target_point coordinates in the observation space
SPEED_LIMIT_OBS = 60.0  # [m/s] bound of the speed in the observation space


#: The attributes of :class:`NMRDrivingEnv` that change during an episode: what
#: :meth:`NMRDrivingEnv.save_state` copies (the town, route, signal plan and static actors are
#: fixed per episode and shared, not copied).
EPISODE_STATE = (
    "ego",
    "time",
    "traffic",
    "crowd",
    "tracker",
    "score",
    "_last_hit",
    "_collision_sites",
    "_blocked_time",
    "_ego_lane",
    "_light_state",
    "_light_ttc",
    "_np_random",
)


@dataclass(frozen=True)
class WorldState:
    """A saved episode state of an :class:`NMRDrivingEnv` (:meth:`NMRDrivingEnv.save_state`).

    Attributes:
        town_seed: the town it belongs to.
        episode: the route it belongs to (its identity; a state restores only into its episode).
        values: deep copies of the :data:`EPISODE_STATE` attributes, the RNG included.
    """

    town_seed: int
    episode: int
    values: dict


@lru_cache(maxsize=8)
def _town(seed: int, config: TownConfig) -> Town:
    return generate_town(seed, config)


class NMRDrivingEnv(gym.Env):
    """Drive a route through a town of graded roads among traffic, lights and pedestrians.

    ## Description
    A town of two-way, multi-lane roads with 3- and 4-way signalised junctions is laid over a
    smooth heightfield with crests, sags and sustained grades (``max_grade`` bounds every lane's
    grade; ``NMR-Flat-v0`` is the same layout with ``h ≡ 0``). The ego follows a route given as
    sparse target points, among IDM/MOBIL traffic, sidewalk walkers and jaywalkers. pybullet
    detects collisions and renders a body-mounted surround camera rig (TinyRenderer on a CPU).

    ## Action Space
    ``Box([-1, 0, 0], [1, 1, 1], float32)``: ``(steer, throttle, brake)``, CARLA's ranges.
    Positive steer turns left (counter-clockwise about z, the ego frame's +Y side). Values
    outside the bounds are clipped; NaN/inf or a wrong shape raise ``ValueError``.

    ## Observation Space
    ``Dict``: ``images`` uint8 ``(S, H, W, 3)`` (front, left, right, rear for S = 4; absent with
    ``cameras=None``); ``speed`` float32 ``(1,)`` [m/s] along the body X axis; ``target_point``
    float32 ``(3,)`` [m], the next sparse route target in the ego frame (X forward, Y left,
    Z up, origin at the ground contact point, pitching and rolling with the body), and
    ``next_target_point``, the target after it in the same frame (the last target again at the
    route's end): the part of the sparse global plan a CARLA agent reads to look past a
    target it is about to reach.

    ## Rewards
    ``progress`` (metres gained along the route) plus negative terms per infraction
    (``collision_pedestrian`` −50, ``collision_vehicle`` −40, ``collision_static`` −35,
    ``red_light`` −30) and ``off_road`` (−1 per metre driven off the road); the named terms are
    in ``info["rewards"]``. Benchmarks use the Leaderboard score in ``info["score"]`` instead.

    ## Starting State
    The ego stands still at the start of a random route of ``route_length`` metres in a town
    chosen by ``town_seed`` (or drawn from ``range(town_pool)`` by the reset seed).

    ## Episode Termination
    ``terminated`` on route completion or route deviation (> 30 m from the route);
    ``truncated`` when blocked (< 0.1 m/s for 90 s) or at the route timeout
    (0.8 s per metre + 5 s). ``info["end_reason"]`` says which.

    ## Arguments
    Every field of :class:`nmr_env.config.EnvConfig`, as ``gym.make`` keywords, e.g.
    ``gym.make("NMR-Graded-v0", cameras=None, traffic_density=2.0)``. ``reset`` accepts
    ``options={"town_seed": int}``.

    ## Version History
    * v0: initial release.

    >>> import gymnasium as gym, nmr_env
    >>> env = gym.make("NMR-Graded-v0", cameras=None)
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs)
    ['next_target_point', 'speed', 'target_point']
    >>> env.close()
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = EnvConfig.from_kwargs(**kwargs)
        self.render_mode = render_mode
        cfg = self.config
        self.rig = None
        if cfg.cameras is not None:
            self.rig = CameraRig.of(cfg)
        self.town_config = TownConfig(
            grid=cfg.grid,
            lanes_per_direction=cfg.lanes_per_direction,
            max_grade=cfg.max_grade,
            flat=cfg.flat,
            relief=cfg.relief,
        )
        self.action_space = spaces.Box(
            np.array([-1.0, 0.0, 0.0], np.float32),
            np.array([1.0, 1.0, 1.0], np.float32),
            dtype=np.float32,
        )
        obs = {
            "speed": spaces.Box(-SPEED_LIMIT_OBS, SPEED_LIMIT_OBS, (1,), np.float32),
            "target_point": spaces.Box(-OBS_LIMIT, OBS_LIMIT, (3,), np.float32),
            "next_target_point": spaces.Box(-OBS_LIMIT, OBS_LIMIT, (3,), np.float32),
        }
        if self.rig is not None:
            shape = (len(self.rig), cfg.camera_height, cfg.camera_width, 3)
            obs["images"] = spaces.Box(0, 255, shape, np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.scene = Scene(self.rig)
        self.town: Town | None = None
        self._images: np.ndarray | None = None
        self._render_obs = True  # False inside state_only(): observations carry no images
        self._scene_partial = False  # only the bodies near the ego are where they should be
        self._episode = 0  # counts resets; a saved state restores only into its own episode

    # -- episode --------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a new route; ``options={"town_seed": int}`` picks the town."""
        self._check_open()
        super().reset(seed=seed)
        options = dict(options or {})
        town_seed = options.pop("town_seed", self.config.town_seed)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; valid: ['town_seed']")
        if town_seed is None:
            town_seed = int(self.np_random.integers(self.config.town_pool))
        if int(town_seed) < 0:
            raise ValueError(f"town_seed must be >= 0, got {town_seed}")
        rng = self.np_random
        self.town = town = _town(int(town_seed), self.town_config)
        self.route: Route = plan_route(
            town, rng, self.config.route_length, self.config.target_spacing
        )
        start = self.route.points[0]
        self.ego = EgoState(float(start[0]), float(start[1]), self.route.heading_at(0), 0.0)
        self.signals = SignalPlan.for_town(town, rng)
        self.time = 0.0
        self._statics = self._static_actors(town)
        first = len(self._statics)
        self.traffic = Traffic(town, rng, self.config.traffic_density, (start, 30.0), first)
        first += len(self.traffic.vehicles)
        crossings = crest_crossings(town, list(self.route.lanes), rng, self.config.num_jaywalkers)
        self.crowd = Crowd(town, rng, self.config.num_walkers, crossings, first)
        self.scene.load_town(town, [a.actor_id for a in self._statics])
        moving = [(v.actor_id, v.size, v.colour) for v in self.traffic.vehicles]
        moving += [(q.actor_id, PEDESTRIAN_SIZE, (0.9, 0.45, 0.15, 1.0)) for q in self.crowd.people]
        self.scene.spawn(self.config.vehicle.size, moving)
        self.tracker = RouteTracker(self.route)
        self.score = RouteScore(self.route.length)
        self._last_hit: dict[tuple[str, int], float] = {}
        self._collision_sites: list[np.ndarray] = []
        self._blocked_time = 0.0
        self._timeout = route_timeout(self.route.length)
        self._ego_lane = locate_lane(town, start, self.ego.yaw)
        self._light_state, self._light_ttc = self.signals.states(self.time)
        self._sync_scene()
        self._images = None
        self._episode += 1
        return self._observation(), self._info([], {}, None)

    # -- save and restore ---------------------------------------------------------------------
    def save_state(self) -> WorldState:
        """The complete state of the episode now.

        Ego dynamics, traffic, pedestrians, lights, route progress, score and every RNG (the
        env's generator, which traffic and walkers share). :meth:`restore_state` puts it
        back; stepping on from a restored state gives the same observations, infos and snapshots as
        stepping on from the state when it was saved.
        """
        self._check_open()
        if self.town is None:
            raise RuntimeError("call reset() before save_state()")
        memo = self._shared_memo()
        values = copy.deepcopy({k: getattr(self, k) for k in EPISODE_STATE}, memo)
        return WorldState(int(self.town.seed), self._episode, values)

    def restore_state(self, state: WorldState) -> None:
        """Return the episode to ``state`` (from :meth:`save_state` of this episode).

        The state can be restored any number of times; ``ValueError`` if it belongs to another
        episode (an earlier route, or another environment's).
        """
        self._check_open()
        if not isinstance(state, WorldState):
            raise ValueError(f"state must be a WorldState from save_state(), got {type(state)}")
        if self.town is None or state.episode != self._episode or state.town_seed != self.town.seed:
            raise ValueError(
                "state belongs to another episode than the current one "
                f"(saved in episode {state.episode} of town {state.town_seed})"
            )
        values = copy.deepcopy(state.values, self._shared_memo())
        for k, v in values.items():
            setattr(self, k, v)
        self._sync_scene()
        self._images = None

    def _shared_memo(self) -> dict:
        """``deepcopy`` memo that keeps the episode's immutable parts shared, not copied."""
        shared = (self.town, self.route, self.signals, self.config, self.scene, self._statics)
        memo = {id(o): o for o in shared}
        memo.update({id(a): a for a in self._statics})
        memo.update({id(v): v for v in (self.town.terrain, self.town.raster)})
        return memo

    @contextmanager
    def state_only(self) -> Iterator[None]:
        """Within the block, :meth:`step` renders nothing: observations have no ``images``.

        For look-ahead rollouts from a saved state (counterfactual labels) that need the world,
        not the pixels.
        """
        old = self._render_obs
        self._render_obs = False
        try:
            yield
        finally:
            self._render_obs = old

    def _static_actors(self, town: Town) -> list[ActorSnapshot]:
        """Buildings and signal poles (near, far of each approach) as static actors, ids 0..n-1."""
        boxes = [(b.centre, b.yaw, tuple(b.size)) for b in town.buildings]
        boxes += [
            (xy, ap.heading, LIGHT_POLE_SIZE) for ap in town.approaches for xy in ap.signal_poles
        ]
        zeros = frozen(np.zeros(3))
        return [
            ActorSnapshot(
                k, "static", frozen([*xy, float(town.terrain.height(*xy))]), yaw, zeros, size
            )
            for k, (xy, yaw, size) in enumerate(boxes)
        ]

    def _check_open(self) -> None:
        """``ClosedEnvironmentError`` once :meth:`close` has released the simulator."""
        if self.scene is None:
            raise ClosedEnvironmentError(
                "the NMR environment is closed; make a new one with gym.make(...)"
            )

    def step(self, action):
        """Advance ``policy_dt`` seconds under ``(steer, throttle, brake)``."""
        self._check_open()
        if self.town is None:
            raise RuntimeError("call reset() before step()")
        steer, throttle, brake = self._check_action(action)
        cfg = self.config
        dt = cfg.policy_dt
        before = self.ego
        sub = dt / cfg.physics_substeps
        for _ in range(cfg.physics_substeps):
            self.ego = step_ego(
                self.ego, steer, throttle, brake, self.town.terrain, cfg.vehicle, sub
            )
        self.time += dt
        self._light_state, self._light_ttc = self.signals.states(self.time)
        ego_xy = np.array([self.ego.x, self.ego.y])
        self._ego_lane = locate_lane(
            self.town, ego_xy, self.ego.yaw, self._ego_lane[0] if self._ego_lane else None
        )
        occupant = lane = None
        if self._ego_lane is not None:
            lane, s_ego, _ = self._ego_lane
            occupant = LaneOccupant(s_ego, cfg.vehicle.size[0], self.ego.speed, -1)
        body = EgoBody(ego_xy, self.ego.yaw, *cfg.vehicle.size[:2])
        self.traffic.step(
            dt, self.time, self._light_state, self.crowd.positions(), occupant, lane, body
        )
        self.crowd.step(dt, self.time, body)
        self._sync_scene()

        infractions = self._collisions(before)
        infractions += self._red_lights(before)
        moved = float(np.hypot(self.ego.x - before.x, self.ego.y - before.y))
        ego_xy = np.array([self.ego.x, self.ego.y])
        off_road = self.town.raster.ground_at(ego_xy) != GROUND_ROAD
        if off_road:
            self.score.off_road_distance += moved
        self.score.infractions.extend(infractions)
        gain = self.tracker.update(ego_xy)
        self.score.progress = self.tracker.progress

        end_reason = None
        if self.tracker.progress >= self.route.length - COMPLETION_TOLERANCE:
            self.score.completed = True
            end_reason = "completed"
        elif self.tracker.distance > ROUTE_DEVIATION:
            end_reason = "route_deviation"
        self._blocked_time = self._blocked_time + dt if abs(self.ego.speed) < BLOCKED_SPEED else 0.0
        if end_reason is None and self._blocked_time >= BLOCKED_TIME:
            end_reason = "blocked"
        if end_reason is None and self.time >= self._timeout:
            end_reason = "timeout"
        terminated = end_reason in ("completed", "route_deviation")
        truncated = end_reason in ("blocked", "timeout")

        rewards = {
            "progress": REWARD_PROGRESS * gain,
            "off_road": REWARD_OFF_ROAD * moved * off_road,
        }
        for kind, weight in REWARD_INFRACTION.items():
            rewards[kind] = weight * sum(i.kind == kind for i in infractions)
        reward = float(sum(rewards.values()))
        self._images = None
        return (
            self._observation(),
            reward,
            terminated,
            truncated,
            self._info(infractions, rewards, end_reason),
        )

    def _check_action(self, action) -> tuple[float, float, float]:
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise ValueError(
                f"action must be 3 numbers (steer, throttle, brake), got {action!r}"
            ) from err
        if a.shape != (3,):
            raise ValueError(
                f"action must have shape (3,) = (steer, throttle, brake), got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()} (NaN or inf)")
        a = np.clip(a, self.action_space.low, self.action_space.high)
        return float(a[0]), float(a[1]), float(a[2])

    # -- world updates ----------------------------------------------------------------------
    def _sync_scene(self) -> None:
        ego_o, ego_r = surface_frames(self.town.terrain, [[self.ego.x, self.ego.y]], [self.ego.yaw])
        self._ego_origin, self._ego_rot = ego_o[0], ego_r[0]
        self.scene.place(
            self.scene.ego_body, self._ego_origin, self._ego_rot, self.config.vehicle.size
        )
        vxy, vyaw, _ = self.traffic.poses()
        pxy = self.crowd.positions()
        pyaw = np.array([q.heading() for q in self.crowd.people])
        xy = np.concatenate([vxy, pxy]) if len(pxy) else vxy
        yaw = np.concatenate([vyaw, pyaw]) if len(pxy) else vyaw
        if len(xy):
            origins, rots = surface_frames(self.town.terrain, xy, yaw)
            self._moving_origin, self._moving_rot = origins, rots
            # A step that renders nothing moves only the bodies that can touch the ego; the
            # others follow before anything renders (_complete_scene).
            self._scene_partial = not (self.rig is not None and self._render_obs)
            near = (
                (np.array([self.ego.x, self.ego.y]), CONTACT_REACH) if self._scene_partial else None
            )
            self.scene.place_actors(*self._moving_actors(), origins, rots, near)
        else:
            self._moving_origin, self._moving_rot = np.zeros((0, 3)), np.zeros((0, 3, 3))
        self.scene.set_lights(self._light_state)

    def _moving_actors(self) -> tuple[list[int], list[tuple[float, float, float]]]:
        """Ids and box sizes of vehicles then pedestrians, in the order of their poses."""
        ids = [v.actor_id for v in self.traffic.vehicles] + [q.actor_id for q in self.crowd.people]
        sizes = [v.size for v in self.traffic.vehicles] + [PEDESTRIAN_SIZE] * len(self.crowd.people)
        return ids, sizes

    def _collisions(self, before: EgoState) -> list[Infraction]:
        contacts = set(self.scene.ego_contacts())
        here = np.array([before.x, before.y])
        new = []
        for c in sorted(contacts):
            # As the Leaderboard's CollisionTest: no new collision within REPEAT_DISTANCE of an
            # earlier one, nor with the same actor within REPEAT_TIME seconds.
            near_old = any(
                np.linalg.norm(here - q) <= REPEAT_DISTANCE for q in self._collision_sites
            )
            same = c in self._last_hit and self.time - self._last_hit[c] < REPEAT_TIME
            self._last_hit[c] = self.time
            if not near_old and not same:
                new.append(c)
                self._collision_sites.append(here)
        if contacts:
            # Obstacles are solid: the ego stays where it was and loses its speed.
            self.ego = EgoState(before.x, before.y, before.yaw, 0.0)
            self._sync_scene()
        n_vehicles = len(self.traffic.vehicles)
        first_moving = len(self._statics)
        out = []
        for kind, actor_id in new:
            if kind == "static":
                label = "collision_static"
            elif actor_id < first_moving + n_vehicles:
                label = "collision_vehicle"
                self.traffic.freeze(actor_id, self.time + FREEZE_AFTER_CRASH)
            else:
                label = "collision_pedestrian"
            out.append(
                Infraction(label, int(actor_id), tuple(map(float, self._ego_origin)), self.time)
            )
        return out

    def _red_lights(self, before: EgoState) -> list[Infraction]:
        """A red-light infraction when the ego's front crosses a stop line on yellow or red."""
        out = []
        half = self.config.vehicle.size[0] / 2
        p0 = np.array([before.x + half * np.cos(before.yaw), before.y + half * np.sin(before.yaw)])
        p1 = np.array(
            [self.ego.x + half * np.cos(self.ego.yaw), self.ego.y + half * np.sin(self.ego.yaw)]
        )
        if np.allclose(p0, p1):
            return out
        for ap in self.town.approaches:
            if self._light_state[ap.approach_id] == 0:
                continue
            a, b = ap.stop_line
            if np.linalg.norm((a + b) / 2 - p1) > 20.0:
                continue
            if np.cos(self.ego.yaw - ap.heading) < 0.3:
                continue
            if _segments_cross(p0, p1, a, b):
                out.append(
                    Infraction(
                        "red_light", ap.approach_id, tuple(map(float, self._ego_origin)), self.time
                    )
                )
        return out

    # -- views ----------------------------------------------------------------------------
    def _observation(self) -> dict[str, np.ndarray]:
        k = self.tracker.next_target()
        obs = {
            "speed": np.array(
                [np.clip(self.ego.speed, -SPEED_LIMIT_OBS, SPEED_LIMIT_OBS)], np.float32
            ),
            "target_point": self._ego_point(self.route.targets[k]),
            "next_target_point": self._ego_point(
                self.route.targets[min(k + 1, len(self.route.targets) - 1)]
            ),
        }
        if self.rig is not None and self._render_obs:
            obs["images"] = self.camera_images()
        return obs

    def _ego_point(self, xy: np.ndarray) -> np.ndarray:
        """The terrain point under world ``xy`` [m] in the ego frame [m], float32, bounded."""
        z = float(self.town.terrain.height(xy[0], xy[1]))
        rel = self._ego_rot.T @ (np.array([xy[0], xy[1], z]) - self._ego_origin)
        return np.clip(rel, -OBS_LIMIT, OBS_LIMIT).astype(np.float32)

    def camera_images(self) -> np.ndarray:
        """The surround images ``(S, H, W, 3)`` of the current state (rendered once per step)."""
        self._check_open()
        if self._images is None:
            self._complete_scene()
            self._images = self.scene.render(self._ego_origin, self._ego_rot)
        return self._images

    def lamp_pixels(self, approach_id: int) -> np.ndarray:
        """Pixels ``(S,)`` each camera shows now of approach ``approach_id``'s lit lamps."""
        self._check_open()
        if self.rig is None:
            raise RuntimeError("lamp_pixels needs cameras (cameras=None)")
        self._complete_scene()
        return self.scene.lamp_pixels(self._ego_origin, self._ego_rot, approach_id)

    def _complete_scene(self) -> None:
        """Move every actor's body to its pose, after steps that moved only those near the ego."""
        if self._scene_partial:
            self.scene.place_actors(*self._moving_actors(), self._moving_origin, self._moving_rot)
            self._scene_partial = False

    def _info(self, infractions: list[Infraction], rewards: dict, end_reason: str | None) -> dict:
        return {
            "speed": float(self.ego.speed),
            "pitch": self._pitch_roll()[0],
            "time": float(self.time),
            "route_progress": float(self.tracker.progress),
            "route_length": float(self.route.length),
            "distance_to_route": float(self.tracker.distance),
            "infractions": [i.as_dict() for i in infractions],
            "score": self.score.summary(),
            "rewards": rewards,
            "end_reason": end_reason,
            "town_seed": int(self.town.seed),
        }

    def _pitch_roll(self) -> tuple[float, float]:
        """Body pitch (nose up) and roll [rad] on the surface."""
        r = self._ego_rot
        return float(np.arcsin(np.clip(r[2, 0], -1, 1))), float(np.arctan2(r[2, 1], r[2, 2]))

    def snapshot(self) -> WorldSnapshot:
        """The privileged, read-only state of the world now (for the expert and labeller)."""
        ego_r = self._ego_rot
        pitch, roll = self._pitch_roll()
        ego = EgoSnapshot(
            frozen(self._ego_origin),
            frozen(ego_r),
            float(self.ego.yaw),
            pitch,
            roll,
            float(self.ego.speed),
            self.config.vehicle.size,
            self._ego_lane[0] if self._ego_lane else None,
        )
        actors = list(self._statics)
        speeds = [v.speed for v in self.traffic.vehicles] + [q.speed for q in self.crowd.people]
        ids, sizes = self._moving_actors()
        n_veh = len(self.traffic.vehicles)
        # One read-only copy of all positions and velocities; each actor holds rows of it.
        origins = frozen(self._moving_origin)
        velocities = frozen(self._moving_rot[:, :, 0] * np.reshape(speeds, (-1, 1)))
        yaws = self._moving_yaw.tolist()
        for k, actor_id in enumerate(ids):
            actors.append(
                ActorSnapshot(
                    actor_id,
                    "vehicle" if k < n_veh else "pedestrian",
                    origins[k],
                    yaws[k],
                    velocities[k],
                    tuple(sizes[k]),
                )
            )
        lights = tuple(
            LightSnapshot(
                ap.approach_id,
                ap.junction,
                LIGHT_STATES[int(self._light_state[ap.approach_id])],
                float(self._light_ttc[ap.approach_id]),
                frozen(ap.stop_line),
                ap.lane_keys,
            )
            for ap in self.town.approaches
        )
        return WorldSnapshot(
            float(self.time),
            ego,
            tuple(actors),
            lights,
            self.route,
            float(self.tracker.progress),
            self.town,
        )

    def render(self):
        """The ``rgb_array`` mosaic: camera views beside a top-down map of the ego region."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; use render_mode='rgb_array'")
            return None
        self._check_open()
        from nmr_env.render import mosaic

        images = self.camera_images() if self.rig is not None else None
        return mosaic(self.snapshot(), images, self.score)

    def close(self) -> None:
        """Release the pybullet client."""
        if getattr(self, "scene", None) is not None:
            self.scene.close()
            self.scene = None
        super().close()


def _segments_cross(p0: np.ndarray, p1: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether segment ``p0 p1`` crosses segment ``a b`` (plan) [m]."""

    def orient(o, q, r):
        return (q[0] - o[0]) * (r[1] - o[1]) - (q[1] - o[1]) * (r[0] - o[0])

    d1, d2 = orient(a, b, p0), orient(a, b, p1)
    d3, d4 = orient(p0, p1, a), orient(p0, p1, b)
    return d1 * d2 < 0 and d3 * d4 < 0


__all__ = ["NMRDrivingEnv", "PENALTIES"]
