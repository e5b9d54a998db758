"""What an :class:`~nmr_env.env.NMRDrivingEnv` shows: observation, info, snapshot, render.

:class:`EnvViews` is the env's read side: the observation (cameras, speed, route targets in the
ego frame), the step's info, the privileged :class:`~nmr_env.snapshot.WorldSnapshot` and the
``rgb_array`` render. It reads the state the env's episode side (:mod:`nmr_env.env`) keeps.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from nmr_env.scoring import Infraction
from nmr_env.snapshot import (
    EgoSnapshot,
    EventSnapshot,
    WorldSnapshot,
    frozen,
    light_snapshots,
    moving_actors,
)

OBS_LIMIT = 1000.0  # [m] bound of target_point coordinates in the observation space
SPEED_LIMIT_OBS = 60.0  # [m/s] bound of the speed in the observation space


class EnvViews:
    """The read side of :class:`~nmr_env.env.NMRDrivingEnv` (a base class; no state of its own)."""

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
        speeds = [v.speed for v in self.traffic.vehicles] + [q.speed for q in self.crowd.people]
        ids, sizes = self._moving_actors()
        actors = self._statics + moving_actors(
            ids, sizes, len(self.traffic.vehicles), self._moving_origin, self._moving_rot,
            speeds, self._moving_yaw,
        )  # fmt: skip
        lights = light_snapshots(self.town, self._light_state, self._light_ttc)
        return WorldSnapshot(
            float(self.time),
            ego,
            tuple(actors),
            lights,
            self.route,
            float(self.tracker.progress),
            self.town,
            tuple(
                EventSnapshot(e.kind, e.actor_id, e.s, e.state)
                for e in self.events.events
                if e.state not in ("pending", "skipped", "not_reached")
            ),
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
