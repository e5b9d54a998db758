"""The closed-loop learned agents: a checkpoint of NMR or planar, the planner and the controller.

Each step: encode the cameras and the speed, query the waypoint priors and then the path checks
along the planned trajectory (:func:`nmr_agent.driving.planner.plan`), find the nearest hazard
on it (a red stop zone within stopping range, or an obstacle where the car will be when it gets
there) and its distance, and drive the waypoints (steering along the predicted path, for a model
with a path head) with the shared
:class:`~nmr_agent.driving.controller.WaypointController`, which follows the hazard with the
expert's car-following law (NMR adds the grade feed-forward from its predicted surface, and with
``crest_sight`` the sight limit over its predicted crests, :mod:`nmr_agent.driving.surface`).
With ``anchor_reach`` the plan is first turned onto the route's next target where the path
misses it (:mod:`nmr_agent.driving.anchor`); during a pass it is the pass's
(:mod:`nmr_agent.driving.overtake`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import torch

from nmr_agent.driving.anchor import route_anchor
from nmr_agent.driving.config import DEFAULT, DrivingConfig
from nmr_agent.driving.controller import WaypointController
from nmr_agent.driving.overtake import Overtake
from nmr_agent.driving.planner import plan
from nmr_agent.driving.queries import cell_points, lift_to_surface
from nmr_agent.driving.rules import (
    ActorCaution,
    BackOff,
    Creep,
    HeadReading,
    StopRules,
    path_hazard,
)
from nmr_agent.driving.surface import sight_speed_limit
from nmr_agent.model.checkpoint import default_checkpoint, model_from_checkpoint
from nmr_env import bezier
from nmr_env.agent import BeliefMap, Explanation
from nmr_env.labels import OBSTACLE
from nmr_env.snapshot import WorldSnapshot


def route_target(obs: dict, min_ahead: float = 0.0, next_reach: float = math.inf) -> np.ndarray:
    """The route target ``(x, y, z)`` [m, ego frame] a learned agent reads in ``obs``.

    The observation's ``target_point``, or its ``next_target_point`` where the first lies
    nearer than ``min_ahead`` [m] (0: never) and the next within ``next_reach`` [m] (both
    horizontal).
    """
    target = np.asarray(obs["target_point"], np.float32)
    if (
        min_ahead > 0
        and "next_target_point" in obs
        and math.hypot(target[0], target[1]) < min_ahead
    ):
        after = np.asarray(obs["next_target_point"], np.float32)
        if math.hypot(after[0], after[1]) <= next_reach:
            return after
    return target


class LearnedAgent:
    """An agent driving from camera images and speed with a trained model.

    Args:
        kind: ``nmr`` or ``planar``.
        ckpt: checkpoint (default: the shipped one).
        dt: control period [s].
        settings: the driving stack's config, or changes to its defaults (an experiment's;
            :class:`~nmr_agent.driving.config.DrivingConfig`).
    """

    privileged = False
    needs_images = True

    def __init__(
        self,
        kind: str,
        ckpt: Path | None = None,
        dt: float = 0.1,
        settings: DrivingConfig | dict | None = None,
    ) -> None:
        self.cfg = (
            settings if isinstance(settings, DrivingConfig) else DEFAULT.with_changes(settings)
        )
        self.model, self.meta = model_from_checkpoint(ckpt or default_checkpoint(kind), kind)
        self.model.for_inference()
        self.kind = kind
        self.controller = WaypointController(dt, self.cfg)
        self.rules = StopRules(self.cfg, dt)
        self.creep = Creep(self.cfg, dt)
        self.back_off = BackOff(self.cfg, dt)
        self.caution = ActorCaution(self.cfg, dt)
        self.overtake = Overtake(self.cfg, dt, self.model.cfg.horizon)
        self.reset()

    def reset(self) -> None:
        """Start a new route."""
        self.controller.reset()
        self.rules.reset()
        self.creep.reset()
        self.back_off.reset()
        self.caution.reset()
        self.overtake.reset()
        self._explanation = Explanation(agent=self.kind)

    def explain(self) -> Explanation:
        """Why the last :meth:`act` did what it did (the agent interface)."""
        return self._explanation

    @torch.inference_mode()
    def act(self, obs: dict, snapshot: WorldSnapshot | None = None) -> np.ndarray:
        """``(steer, throttle, brake)`` from ``obs`` (images, speed, route targets)."""
        if "images" not in obs:
            raise ValueError("the learned agents need camera images in the observation")
        cfg = self.cfg
        speed = float(obs["speed"][0])
        self.overtake.advance(speed)
        images = self.model.cfg.views(torch.from_numpy(np.asarray(obs["images"]))[None])
        enc = self.model.encode(images, torch.tensor([[max(speed, cfg.speed_floor)]]))
        enc = self._adjust_encoding(enc, snapshot)
        target_point = self.route_target(obs)
        target = torch.from_numpy(target_point)[None]
        reshape = None
        if self.overtake.passing:
            reshape = self.overtake.reshape
        elif cfg.anchor_reach > 0:
            reshape = route_anchor(target_point, cfg)
        out = plan(self.model, enc, target, speed, cfg, reshape)
        out = self._adjust_plan(out, snapshot)
        waypoints = out["waypoints"][0].numpy()
        hazard, distance = path_hazard(
            out["check_arc"], out["check_light"], out["check_classes"][0].numpy(), speed, cfg
        )
        decision = self._adjust_decision(enc.get("decision"), snapshot)
        heads = HeadReading.of(decision) if decision is not None else None
        self._consider_pass(enc, target, out, heads, speed, snapshot)
        if heads is not None:
            if self.overtake.passing:  # the passed car is no actor to brake for
                heads = heads.without_actors()
            hazard, distance = self.rules.decide(heads, hazard, distance, speed)
        if self.overtake.holding:  # waiting for a pass: stand where it is
            hazard, distance = "obstacle", None
        grade = self._grade(out["ctrl"]) if "ctrl" in out else 0.0
        path = out["path"][0].numpy() if "path" in out and cfg.path_steer else None
        hazard, creeping = self.creep.update(hazard, speed)
        limit = min(self._sight_limit(out), cfg.pass_speed if self.overtake.passing else math.inf)
        caution = self.caution.update(heads.actor_p) if heads is not None else math.inf
        action, terms = self.controller.control(
            waypoints, speed, hazard, grade, distance, target_point, path,
            creeping or self.overtake.passing, min(limit, caution),
            limit_brake=cfg.caution_brake if caution < limit else None,
        )  # fmt: skip
        action, terms = self.back_off.update(action, terms, speed, target_point)
        if (backing := self.overtake.reverse_action(speed)) is not None:
            action, terms = backing, dataclasses.replace(terms, mode="reverse")
        if terms.mode == "reverse":
            self.controller.overridden()
        self.overtake.record(action)
        self._explanation = self._explain(
            enc, target, waypoints, path, hazard, distance, creeping, heads, grade, terms
        )
        return action

    def _consider_pass(self, enc, target, out, heads, speed, snapshot) -> None:
        """The pass rule's step (:class:`~nmr_agent.driving.overtake.Overtake`) on this plan."""
        if self.cfg.pass_after <= 0 or self.overtake.passing:
            return
        line = heads.stop_line(self.cfg.light_off) if heads is not None else None
        self.overtake.update(
            speed,
            line,
            out["path"][0].numpy() if "path" in out else None,
            lambda pts, t: self._occupied(enc, target, pts, t, snapshot),
        )

    @torch.inference_mode()
    def _occupied(
        self, enc: dict, target: torch.Tensor, points: np.ndarray, t: np.ndarray, snapshot
    ) -> np.ndarray:
        """Whether the model predicts an obstacle at ``points`` ``(Q, 3)`` [m, ego frame].

        At label times ``t`` ``(Q,)``; on its predicted surface for NMR.
        """
        pts = torch.from_numpy(np.asarray(points, np.float32))[None]
        if self.kind == "nmr":
            pts = lift_to_surface(pts, enc["ctrl"])
        t = torch.from_numpy(np.asarray(t, np.int64))[None]
        out = self.model.query(enc, target, pts, t, heads=frozenset({"logits"}))
        return out["logits"][-1][0].argmax(-1).numpy() == OBSTACLE

    def _explain(
        self, enc, target, waypoints, path, hazard, distance, creeping, heads, grade, terms
    ) -> Explanation:
        """The step's :class:`~nmr_env.agent.Explanation` (its belief map on demand)."""
        if hazard == "obstacle":
            cause = "obstacle" if distance is not None else "actor"
        else:
            cause = hazard
        ctrl = enc.get("ctrl")
        return Explanation(
            agent=self.kind,
            hazard=hazard,
            hazard_distance=distance,
            stop_cause=cause,
            creeping=creeping,
            red_override=creeping and self.creep.through_red,
            committed=self.rules.light.commit is not None,
            light="" if heads is None else heads.light_state,
            light_distance=None if heads is None else heads.line,
            brake_cause="" if heads is None else heads.brake_cause,
            brake_p=math.nan if heads is None else 1.0 - float(heads.brake[0]),
            actor_p=math.nan if heads is None else heads.actor_p,
            waypoints=waypoints,
            path=path,
            target=target[0].numpy(),
            grade=grade,
            surface=None if ctrl is None else ctrl[0].numpy(),
            control=terms,
            belief=lambda stride: self._belief(enc, target, stride),
        )

    @torch.inference_mode()
    def _belief(self, enc: dict, target: torch.Tensor, stride: int) -> BeliefMap:
        """The predicted classes at t = 0 (and NMR's surface height) on every ``stride``-th cell."""
        shape = (-(-bezier.GRID_X // stride), -(-bezier.GRID_Y // stride))  # the strided grid
        pts = cell_points(stride)
        if self.kind == "nmr":
            pts = lift_to_surface(pts, enc["ctrl"])
        t = torch.zeros(pts.shape[:2], dtype=torch.long)
        out = self.model.query(enc, target, pts, t)
        classes = out["logits"][-1][0].argmax(-1).numpy().reshape(shape)
        height = pts[0, :, 2].numpy().reshape(shape) if self.kind == "nmr" else None
        return BeliefMap(classes, height)

    def route_target(self, obs: dict) -> np.ndarray:
        """The route target the model reads and the controller steers for (ego frame [m])."""
        return route_target(obs, self.cfg.target_min_ahead, self.cfg.target_next_reach)

    def _adjust_encoding(self, enc: dict, snapshot: WorldSnapshot | None) -> dict:
        """The frame's encoding as the planner reads it (the model's own here)."""
        return enc

    def _adjust_plan(self, out: dict, snapshot: WorldSnapshot | None) -> dict:
        """The planner's output as the decision reads it (the model's own here)."""
        return out

    def _adjust_decision(self, decision: dict | None, snapshot: WorldSnapshot | None):
        """The decision heads' outputs as the agent reads them (the model's own here)."""
        return decision

    def _sight_limit(self, out: dict) -> float:
        """The speed cap [m/s] from sight over the predicted crests (``crest_sight``; else inf).

        On the predicted surface along the predicted path (straight ahead without a path head);
        a model without a surface (planar) has none.
        """
        cfg = self.cfg
        if not cfg.crest_sight or "ctrl" not in out:
            return math.inf
        path = out["path"][0].numpy() if "path" in out else None
        return sight_speed_limit(
            out["ctrl"][0], path, cfg.sight_preview, cfg.sight_step, cfg.sight_decel
        )

    def _grade(self, ctrl: torch.Tensor) -> float:
        """Pitch [rad] of the predicted road ahead relative to the body."""
        near, far = self.cfg.grade_near, self.cfg.grade_far
        x = torch.tensor([[near, far]], dtype=ctrl.dtype)
        u, v = bezier.xy_to_uv(x, torch.zeros_like(x))
        z = bezier.evaluate(ctrl, u, v)[0, :, 2]
        return math.atan2(float(z[1] - z[0]), far - near)
