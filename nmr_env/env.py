"""The NMR driving environment: a route through a graded town, seen by surround cameras."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from functools import lru_cache
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ClosedEnvironmentError

from nmr_env import episode_state
from nmr_env.camera import CameraRig
from nmr_env.config import EnvConfig
from nmr_env.dynamics import ACTION_HIGH, ACTION_LOW, EgoState, step_ego
from nmr_env.episode_state import WorldState
from nmr_env.events import Events, build_events, permissive_plan
from nmr_env.infractions import CollisionMemory, collision_label, red_light_crossings
from nmr_env.lights import SignalPlan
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
    step_rewards,
)
from nmr_env.snapshot import (
    static_actors,
)
from nmr_env.terrain import surface_frames
from nmr_env.town import (
    GROUND_ROAD,
    Town,
    TownConfig,
    generate_town,
    locate_lane,
)
from nmr_env.traffic import FREEZE_AFTER_CRASH, LaneOccupant, Traffic
from nmr_env.views import OBS_LIMIT, SPEED_LIMIT_OBS, EnvViews
from nmr_env.world import Scene

# [m] actors whose ground points are farther than this from the ego's cannot touch it: half the
# longest vehicle (5 m) and of the ego, with room for a step's travel of both.
CONTACT_REACH = 15.0
CONTACT_SLACK = 1e-4  # [m] a contact this little deeper after a step counts as no deeper


@lru_cache(maxsize=8)
def _town(seed: int, config: TownConfig) -> Town:
    return generate_town(seed, config)


class NMRDrivingEnv(EnvViews, gym.Env):
    """Drive a route through a town of graded roads among traffic, lights and pedestrians.

    ## Description
    A town of two-way, multi-lane roads with 3- and 4-way signalised junctions is laid over a
    smooth heightfield with crests, sags and sustained grades (``max_grade`` bounds every lane's
    grade; ``NMR-Flat-v0`` is the same layout with ``h ≡ 0``). The ego follows a route given as
    sparse target points, among IDM/MOBIL traffic, sidewalk walkers and jaywalkers. pybullet
    detects collisions and renders a body-mounted surround camera rig (TinyRenderer on a CPU).

    ## Action Space
    ``Box([-1, -1, 0], [1, 1, 1], float32)``: ``(steer, throttle, brake)``, CARLA's ranges
    with the reverse gear folded into the throttle's sign: ``throttle < 0`` drives backwards
    at ``|throttle|`` (CARLA's ``reverse`` flag; a car rolling forwards is slowed by it to a
    stop first). Positive steer turns left (counter-clockwise about z, the ego frame's +Y
    side). Values outside the bounds are clipped; NaN/inf or a wrong shape raise
    ``ValueError``.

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
            np.array(ACTION_LOW, np.float32), np.array(ACTION_HIGH, np.float32), dtype=np.float32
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
        self._statics = static_actors(town)
        first = len(self._statics)
        self.traffic = Traffic(town, rng, self.config.traffic_density, (start, 30.0), first)
        first += len(self.traffic.vehicles)
        crossings = crest_crossings(town, list(self.route.lanes), rng, self.config.num_jaywalkers)
        self.crowd = Crowd(town, rng, self.config.num_walkers, crossings, first)
        first += len(self.crowd.people)
        self.events = Events()
        if self.config.event_spacing > 0:  # drawn last: an episode without events is unchanged
            cfg = self.config
            self.events = build_events(
                town, self.route, rng, cfg.event_spacing, cfg.event_kinds, first
            )
            self.signals = permissive_plan(self.signals, town, self.events.events)
        self._vehicle_ids = {v.actor_id for v in self.traffic.vehicles} | self.events.vehicle_ids
        self.scene.load_town(town, [a.actor_id for a in self._statics])
        moving = [(v.actor_id, v.size, v.colour) for v in self.traffic.vehicles]
        moving += [(q.actor_id, PEDESTRIAN_SIZE, (0.9, 0.45, 0.15, 1.0)) for q in self.crowd.people]
        self.scene.spawn(self.config.vehicle.size, moving + self.events.bodies())
        self.tracker = RouteTracker(self.route)
        self.score = RouteScore(self.route.length)
        self._collision_memory = CollisionMemory()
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
        stepping on from the state when it was saved (:mod:`nmr_env.episode_state`).
        """
        self._check_open()
        if self.town is None:
            raise RuntimeError("call reset() before save_state()")
        return episode_state.save(self, self._episode)

    def restore_state(self, state: WorldState) -> None:
        """Return the episode to ``state`` (from :meth:`save_state` of this episode).

        The state can be restored any number of times; ``ValueError`` if it belongs to another
        episode (an earlier route, or another environment's).
        """
        self._check_open()
        episode_state.restore(self, state, self._episode)
        self._sync_scene()
        self._images = None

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
        before = self.ego
        self._advance(steer, throttle, brake)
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
        end_reason = self._end_reason()
        self.events.update(self._front(), infractions, end_reason)
        terminated = end_reason in ("completed", "route_deviation")
        truncated = end_reason in ("blocked", "timeout")
        rewards = step_rewards(gain, moved, off_road, infractions)
        reward = float(sum(rewards.values()))
        self._images = None
        info = self._info(infractions, rewards, end_reason)
        return self._observation(), reward, terminated, truncated, info

    def _advance(self, steer: float, throttle: float, brake: float) -> None:
        """The ego's dynamics, the lights, traffic and walkers over one ``policy_dt``."""
        cfg = self.config
        dt = cfg.policy_dt
        sub = dt / cfg.physics_substeps
        for _ in range(cfg.physics_substeps):
            self.ego = step_ego(
                self.ego, steer, throttle, brake, self.town.terrain, cfg.vehicle, sub
            )
        self.time += dt
        self._light_state, self._light_ttc = self.signals.states(self.time)
        self.events.stage(self, self._front())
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

    def _front(self) -> float:
        """The route arc of the ego's front bumper [m] (its progress plus half its length)."""
        return float(self.tracker.progress + self.config.vehicle.size[0] / 2)

    def _end_reason(self) -> str | None:
        """How the episode ends after this step (:data:`~nmr_env.scoring.END_REASONS`), if so."""
        end_reason = None
        if self.tracker.progress >= self.route.length - COMPLETION_TOLERANCE:
            self.score.completed = True
            end_reason = "completed"
        elif self.tracker.distance > ROUTE_DEVIATION:
            end_reason = "route_deviation"
        dt = self.config.policy_dt
        self._blocked_time = self._blocked_time + dt if abs(self.ego.speed) < BLOCKED_SPEED else 0.0
        if end_reason is None and self._blocked_time >= BLOCKED_TIME:
            end_reason = "blocked"
        if end_reason is None and self.time >= self._timeout:
            end_reason = "timeout"
        return end_reason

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
    def _place_ego(self) -> None:
        """The ego's body where :attr:`ego` is, on the terrain."""
        ego_o, ego_r = surface_frames(self.town.terrain, [[self.ego.x, self.ego.y]], [self.ego.yaw])
        self._ego_origin, self._ego_rot = ego_o[0], ego_r[0]
        self.scene.place(
            self.scene.ego_body, self._ego_origin, self._ego_rot, self.config.vehicle.size
        )

    def _sync_scene(self) -> None:
        self._place_ego()
        vxy, vyaw, _ = self.traffic.poses()
        pxy = self.crowd.positions()
        pyaw = np.array([q.heading() for q in self.crowd.people])
        xy = np.concatenate([vxy, pxy]) if len(pxy) else vxy
        yaw = np.concatenate([vyaw, pyaw]) if len(pxy) else vyaw
        self._moving_yaw = yaw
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
        """New collisions of the step (:class:`~nmr_env.infractions.CollisionMemory`).

        Obstacles are solid: a step that brings the ego into a body, or deeper into one it
        already touches, is undone (the ego stays where it was and loses its speed); a step
        out of a touching body, or along it, stands (so a car against a wall can back off). A
        vehicle it hits stands still for :data:`~nmr_env.traffic.FREEZE_AFTER_CRASH`.
        """
        depths = self.scene.ego_contact_depths()
        contacts = set(depths)
        new = self._collision_memory.new(contacts, np.array([before.x, before.y]), self.time)
        if contacts and not self._backing_out(before, depths):
            self.ego = EgoState(before.x, before.y, before.yaw, 0.0)
            self._sync_scene()
        out = []
        for kind, actor_id in new:
            label = collision_label(kind, actor_id, self._vehicle_ids)
            if label == "collision_vehicle":
                self.traffic.freeze(actor_id, self.time + FREEZE_AFTER_CRASH)
            out.append(
                Infraction(label, int(actor_id), tuple(map(float, self._ego_origin)), self.time)
            )
        return out

    def _backing_out(self, before: EgoState, depths: dict[tuple[str, int], float]) -> bool:
        """Whether the step from ``before`` goes no deeper into any body it touches.

        ``depths``: the contact distances [m] after the step; each must be a body touched at
        ``before`` too, at a distance no smaller there (within :data:`CONTACT_SLACK`).
        """
        moved = self.ego
        self.ego = before
        self._place_ego()
        was = self.scene.ego_contact_depths()
        self.ego = moved
        self._place_ego()
        return all(k in was and d >= was[k] - CONTACT_SLACK for k, d in depths.items())

    def _red_lights(self, before: EgoState) -> list[Infraction]:
        """A red-light infraction when the ego's front crosses a stop line on yellow or red."""
        half = self.config.vehicle.size[0] / 2
        where = tuple(map(float, self._ego_origin))
        return red_light_crossings(
            self.town, self._light_state, before, self.ego, half, where, self.time
        )

    def close(self) -> None:
        """Release the pybullet client."""
        if getattr(self, "scene", None) is not None:
            self.scene.close()
            self.scene = None
        super().close()


__all__ = ["NMRDrivingEnv", "PENALTIES"]
