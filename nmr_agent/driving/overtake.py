"""The learned agents' pass of a stalled car through the lane to the left, on their own perception.

The expert passes a ``blocked_lane`` event's car (:mod:`expert.overtake`) knowing which car is
stalled; a learned agent only sees an obstacle it stands behind. Standing with an obstacle on
its lane at t = 0 within ``pass_reach`` of the bumper (the model's occupancy), it is held where
it stands (creeping up leaves no room to pull out), and after ``pass_after`` [s] (after
``red_patience``, longer than any red phase, where the light head predicts a stop up to the end
of the pass: a queue at a light moves on by then, and the head often predicts one behind any
standing car, the clone's copycat red) it measures the obstacle along its lane at t = 0 (at
most ``pass_max_length``: longer is a queue) and checks the lane to the left (``pass_lane``
across) free at every label time up to the end of the pass: the model's forecast of the
oncoming cars within its 40 m. Standing nearer than ``pass_min_gap`` (0: never) it first
reverses to a metre past it (``pass_reverse_max`` at most) where the model sees the lane behind
free; else it passes from where it stands.

The pass has the expert's shape (:class:`expert.overtake.Pass`) in arcs [m] of the lane as the
model's path showed it when the pass started (the lane centre ahead, extended straight), kept in
that frame by dead reckoning (:class:`Odometry`: the car's own speed and steering through its
kinematic bicycle; the model's path is not used on: the clone's path follows the car's heading,
and an offset added to it each step would turn the car ever further): a ramp out ending
``pass_clear_before`` behind the obstacle, held ``pass_clear_after`` past it, a ramp back of
``pass_ramp``. While it lasts, the plan is that lane moved across by the pass, at
``pass_speed``; the path checks follow it, so an oncoming car or a walker on it still stops the
car, and the brake head's actor causes (the passed car among them) are not heeded.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from expert.overtake import Pass
from nmr_agent.driving.config import VEHICLE, DrivingConfig
from nmr_agent.driving.queries import along, first_dense
from nmr_env.bezier import X_MAX
from nmr_env.labels import LABEL_DT, PATH_SPACING

#: ``occupied(points (Q, 3) [m, ego frame], t (Q,) label times) -> (Q,) bool``: obstacle there.
Occupancy = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: Offsets across the lane of the pass's samples [m] (the body's half width and a margin).
_ACROSS = (-1.0, 0.0, 1.0)
#: Offsets across the car's own lane of the samples of what stands in it, or behind it [m].
_BODY = (-0.6, 0.0, 0.6)
#: A free stretch this long [m] ends the obstacle being measured.
_GAP = 1.5


def lane_polyline(path: np.ndarray | None, reach: float) -> np.ndarray:
    """The lane centre ahead ``(N, 3)`` [m, ego frame] from the contact point, ``reach`` long.

    The model's ``path`` (``path[k]`` lies ``(k + 1) · PATH_SPACING`` along the lane; ``None``:
    straight ahead), extended straight along its last segment.
    """
    if path is None:
        path = np.stack([PATH_SPACING * np.arange(1.0, 3.0), np.zeros(2), np.zeros(2)], -1)
    poly = np.vstack([np.zeros(3), np.asarray(path, float)[:, :3]])
    d = poly[-1] - poly[-2]
    d = d / max(float(np.linalg.norm(d[:2])), 1e-9)
    s_end = float(np.sum(np.linalg.norm(np.diff(poly[:, :2], axis=0), axis=1)))
    if reach > s_end:
        poly = np.vstack([poly, poly[-1] + d * (reach - s_end)])
    return poly


class Odometry:
    """The car's pose ``(x, y, yaw)`` [m, rad] in the frame it had at :meth:`reset`.

    Dead reckoning with the car's kinematic bicycle (:func:`nmr_env.dynamics.step_ego`, the
    ego's :class:`~nmr_env.dynamics.VehicleParams`): each step moves it at the measured speed
    under the previous step's steering command.
    """

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        """The pose at the origin; no steering yet."""
        self.x = self.y = self.yaw = 0.0
        self.steer = 0.0

    def advance(self, speed: float) -> None:
        """After a step at ``speed`` [m/s] under :attr:`steer`."""
        p = VEHICLE
        delta = self.steer * p.max_steer
        beta = math.atan(p.cg_to_rear * math.tan(delta) / p.wheelbase)
        self.x += speed * math.cos(self.yaw + beta) * self.dt
        self.y += speed * math.sin(self.yaw + beta) * self.dt
        self.yaw += speed * math.cos(beta) * math.tan(delta) / p.wheelbase * self.dt

    def to_ego(self, points: np.ndarray) -> np.ndarray:
        """``points`` ``(N, 3)`` of the odometry frame in the car's frame now."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = points[:, 0] - self.x, points[:, 1] - self.y
        return np.stack([c * dx + s * dy, -s * dx + c * dy, points[:, 2]], -1)


class Overtake:
    """The pass of a stalled car: waiting for it, backing up to its gap, and driving it.

    Args:
        cfg: the driving stack (``pass_*`` fields; ``pass_after`` 0: never).
        dt: control period [s].
        horizon: the model's label times after t = 0 (the forecast checked for oncoming cars).
    """

    def __init__(self, cfg: DrivingConfig, dt: float, horizon: int) -> None:
        self.cfg, self.dt, self.horizon = cfg, dt, horizon
        self.pose = Odometry(dt)
        self.reset()

    def reset(self) -> None:
        """No pass, no wait."""
        self.pose.reset()
        self.odo = 0.0  # [m] signed distance driven
        self.wait = 0.0  # [s] stood behind a passable obstacle
        self.plan: Pass | None = None  # in arcs of :attr:`lane` [m]
        self.lane = np.zeros((2, 3))  # the lane at the pass's start, odometry frame [m]
        self.reverse_to: float | None = None  # odometer to back up to
        self.reverse_left = 0.0  # [s]
        self.backed_up = False  # backed up for a pass not yet started: the wait is kept

    @property
    def passing(self) -> bool:
        """Whether a pass is being driven."""
        return self.plan is not None

    @property
    def reversing(self) -> bool:
        """Whether the car backs up to the pass's gap."""
        return self.reverse_to is not None

    def record(self, action: np.ndarray) -> None:
        """The step's applied ``(steer, throttle, brake)`` (the odometry's steering)."""
        self.pose.steer = float(action[0])

    def advance(self, speed: float) -> None:
        """The odometry after a step at ``speed`` [m/s]; a pass ends once driven."""
        self.odo += speed * self.dt
        self.pose.advance(speed)
        if self.plan is not None and self._lane_arc() > self.plan.back1:
            self.plan, self.wait = None, 0.0

    def _lane_arc(self) -> float:
        """The car's arc [m] along :attr:`lane` (its nearest point's)."""
        seg = np.diff(self.lane[:, :2], axis=0)
        length = np.linalg.norm(seg, axis=1)
        rel = np.array([self.pose.x, self.pose.y]) - self.lane[:-1, :2]
        t = np.clip(np.sum(rel * seg, 1) / np.maximum(length**2, 1e-9), 0.0, 1.0)
        gap = np.linalg.norm(rel - t[:, None] * seg, axis=1)
        k = int(np.argmin(gap))
        return float(np.sum(length[:k]) + t[k] * length[k])

    def reshape(
        self, waypoints: np.ndarray, path: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The plan ``(waypoints (H, 3), path (P, 3) or None)`` [m, ego frame] during a pass.

        Unchanged without one; else the pass's lane moved across by it, from the car's arc
        on: waypoints ``pass_speed`` apart in time, path points at the path's spacing.
        """
        if self.plan is None:
            return waypoints, path
        here, plan = self._lane_arc(), self.plan
        s_wp = here + self.cfg.pass_speed * LABEL_DT * np.arange(1, len(waypoints) + 1)
        wp = self.pose.to_ego(along(self.lane, s_wp, plan.offset(s_wp)))
        if path is None:
            return wp, None
        s_p = here + PATH_SPACING * np.arange(1, len(path) + 1)
        return wp, self.pose.to_ego(along(self.lane, s_p, plan.offset(s_p)))

    def reverse_action(self, speed: float) -> np.ndarray | None:
        """``(steer, throttle, brake)`` backing straight up to the gap, or ``None``."""
        if self.reverse_to is None:
            return None
        self.reverse_left -= self.dt
        if self.odo <= self.reverse_to or self.reverse_left <= 0:
            self.reverse_to, self.backed_up = None, True  # re-measured once it stands
            return None
        throttle = -float(np.clip(self.cfg.reverse_speed + speed, 0.0, 1.0))
        return np.array([0.0, throttle, 0.0], np.float32)

    @property
    def holding(self) -> bool:
        """Whether the car is held where it stands, waiting for a pass (no creeping closer)."""
        return self.wait > 0 and self.plan is None and self.reverse_to is None

    def update(
        self,
        speed: float,
        light_line: float | None,
        path: np.ndarray | None,
        occupied: Occupancy,
    ) -> None:
        """Wait for, back up for or start a pass (nothing while one is driven).

        ``light_line``: the light head's stop line [m] where it predicts a stop (``None``: no
        stop); ``path``: the model's path (ego frame [m], ``None`` without a path head).
        """
        cfg = self.cfg
        if cfg.pass_after <= 0 or self.plan is not None or self.reverse_to is not None:
            return
        standing = abs(speed) < cfg.standstill_speed
        distance = self._ahead(path, occupied) if standing else None
        self.backed_up = self.backed_up and speed < cfg.creep_speed / 2  # not driven on
        if distance is None:
            self.wait = self.wait if self.backed_up else 0.0
            return
        span = cfg.pass_max_length + cfg.pass_clear_after + cfg.pass_ramp
        queue = light_line is not None and light_line <= distance + span  # at a light?
        self.wait += self.dt
        if self.wait < (cfg.red_patience if queue else cfg.pass_after):
            return
        lane = lane_polyline(path, cfg.front + distance + span + 1.0)
        length = self._length(lane, distance, occupied)
        if length is None:
            return
        back = cfg.pass_min_gap + 1.0 - distance  # to a metre past the gap
        if 0 < distance < cfg.pass_min_gap and self._free_behind(back, occupied):
            self.reverse_to = self.odo - back
            self.reverse_left = cfg.pass_reverse_max
            return
        rear = cfg.front + distance
        back0 = rear + length + cfg.pass_clear_after
        plan = Pass(-1, 0.0, rear - cfg.pass_clear_before, back0, back0 + cfg.pass_ramp,
                    cfg.pass_lane)  # fmt: skip
        if self._clear(lane, plan, occupied):
            self.plan, self.lane, self.backed_up = plan, lane, False
            self.pose.reset()

    def _ahead(self, path: np.ndarray | None, occupied: Occupancy) -> float | None:
        """The obstacle on the lane at t = 0 from the front bumper [m], within ``pass_reach``."""
        cfg = self.cfg
        lane = lane_polyline(path, cfg.front + cfg.pass_reach + 1.0)
        s = np.arange(cfg.front, cfg.front + cfg.pass_reach + 1e-6, cfg.obstacle_step)
        pts = np.concatenate([along(lane, s, a) for a in _BODY])
        hit = occupied(pts, np.zeros(len(pts), np.int64))
        first = first_dense(np.tile(s, len(_BODY))[hit], cfg.obstacle_window, cfg.min_hazard_points)
        return None if first is None else first - cfg.front

    def _length(self, lane: np.ndarray, distance: float, occupied: Occupancy) -> float | None:
        """Length [m] of the obstacle ahead along the lane at t = 0.

        ``None``: longer than ``pass_max_length`` (a queue), or not seen there.
        """
        cfg = self.cfg
        s0, step = cfg.front + distance, cfg.obstacle_step
        s = np.arange(s0, s0 + cfg.pass_max_length + _GAP + 1e-6, step)
        pts = np.concatenate([along(lane, s, a) for a in _BODY])
        hit = occupied(pts, np.zeros(len(pts), np.int64)).reshape(len(_BODY), len(s)).any(0)
        seen = np.flatnonzero(hit)
        if not len(seen):
            return None
        need, run, last = round(_GAP / step), 0, seen[0]
        for k in range(seen[0], len(s)):
            run = 0 if hit[k] else run + 1
            last = k if hit[k] else last
            if run >= need:
                return float(s[last] - s0) + step
        return None  # no free stretch within pass_max_length: a queue

    def _free_behind(self, back: float, occupied: Occupancy) -> bool:
        """Whether the lane behind the car is free for ``back`` [m] of reversing (and 1 m)."""
        cfg = self.cfg
        x = -np.arange(cfg.front, cfg.front + back + 1.0 + 1e-6, cfg.obstacle_step)
        y = np.tile(_BODY, len(x))
        pts = np.stack([np.repeat(x, len(_BODY)), y, np.zeros_like(y)], -1)
        return not occupied(pts, np.zeros(len(pts), np.int64)).any()

    def _clear(self, lane: np.ndarray, plan: Pass, occupied: Occupancy) -> bool:
        """Whether the lane to the left is free over the pass at every label time."""
        cfg = self.cfg
        s = np.arange(0.0, plan.back1 + 1e-6, cfg.obstacle_step)
        rows = [along(lane, s, plan.width + a) for a in _ACROSS]
        pts = np.concatenate(rows)
        arcs = np.tile(s, len(_ACROSS))
        inside = pts[:, 0] < X_MAX - 0.5
        pts, arcs = pts[inside], arcs[inside]
        times = np.arange(self.horizon + 1)
        hit = occupied(np.tile(pts, (len(times), 1)), np.repeat(times, len(pts)))
        hit = hit.reshape(len(times), len(pts))
        return all(
            first_dense(arcs[h], cfg.obstacle_window, cfg.min_hazard_points) is None for h in hit
        )
