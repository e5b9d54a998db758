"""The closed-loop learned agents: a checkpoint of NMR or planar, the planner and the controller.

Each step: encode the surround cameras and the speed, query the waypoint priors and the path
checks (:func:`nmr_agent.driving.planner.plan`), flag a hazard when a red-light stop zone or an
obstacle is predicted on the path ahead within stopping range, and drive the waypoints with
the shared :class:`~nmr_agent.driving.controller.WaypointController` (NMR adds the grade
feed-forward from its predicted surface).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from nmr_agent.driving.controller import WaypointController
from nmr_agent.driving.planner import plan
from nmr_agent.model.checkpoint import default_checkpoint, model_from_checkpoint
from nmr_env import bezier
from nmr_env.labels import GREEN_LIGHT, OBSTACLE, RED_LIGHT
from nmr_env.snapshot import WorldSnapshot

STOP_DECEL = 3.0  # [m/s²] deceleration assumed for the red-light window
#: [m] beyond the stopping distance (from the contact point) that a red stop zone is heeded: the
#: front bumper (2 m ahead) plus 1 m, so the ego stops at the zone's edge as the expert does, and
#: a zone under the car (stopped in it) still holds it.
RED_MARGIN = 3.0
OBSTACLE_TIME = 1.5  # [s] of travel within which a predicted obstacle stops the ego
OBSTACLE_MARGIN = 5.0  # [m]
OBSTACLE_MIN_X = 3.0  # [m] obstacles count from here on (ahead of the ego's own front)
MIN_HAZARD_CELLS = 2  # check points of a class needed to flag it
GRADE_NEAR, GRADE_FAR = 4.0, 12.0  # [m] ahead where the predicted grade is measured
#: [m/s] floor on the speed the model is given. The expert stands still almost only at red
#: lights, so at speed 0 the clones predict red stop zones and standing waypoints whatever the
#: light shows (the copycat/inertia shortcut of behaviour cloning; Codevilla et al. 2019). Given
#: a rolling speed they still see a real red (the hazard check stops the car) but also a green.
SPEED_INPUT_FLOOR = 3.0


class LearnedAgent:
    """An agent driving from camera images and speed with a trained model.

    Args:
        kind: ``nmr`` or ``planar``.
        ckpt: checkpoint (default: the shipped one).
        dt: control period [s].
    """

    privileged = False
    needs_images = True

    def __init__(self, kind: str, ckpt: Path | None = None, dt: float = 0.1) -> None:
        self.model, self.meta = model_from_checkpoint(ckpt or default_checkpoint(kind), kind)
        self.kind = kind
        self.controller = WaypointController(dt)
        self.last: dict = {}

    def reset(self) -> None:
        """Start a new route."""
        self.controller.reset()
        self.last = {}

    @torch.inference_mode()
    def act(self, obs: dict, snapshot: WorldSnapshot | None = None) -> np.ndarray:
        """``(steer, throttle, brake)`` from ``obs`` (images, speed, target point)."""
        if "images" not in obs:
            raise ValueError("the learned agents need camera images in the observation")
        speed = float(obs["speed"][0])
        images = self.model.cfg.views(torch.from_numpy(np.asarray(obs["images"]))[None])
        enc = self.model.encode(images, torch.tensor([[max(speed, SPEED_INPUT_FLOOR)]]))
        enc = self._adjust_encoding(enc, snapshot)
        target = torch.from_numpy(np.asarray(obs["target_point"], np.float32))[None]
        out = self._adjust_plan(plan(self.model, enc, target, speed), snapshot)
        waypoints = out["waypoints"][0].numpy()
        hazard = self._hazard(
            out["check_points"][0].numpy(), out["check_classes"][0].numpy(), speed
        )
        grade = self._grade(out["ctrl"]) if "ctrl" in out else 0.0
        action = self.controller.control(waypoints, speed, hazard, grade)
        self.last = {"waypoints": waypoints, "hazard": hazard, "grade": grade, "enc": enc,
                     "target": target, "decision": self.controller.decision}  # fmt: skip
        return action

    def _adjust_encoding(self, enc: dict, snapshot: WorldSnapshot | None) -> dict:
        """The frame's encoding as the planner reads it (the model's own here)."""
        return enc

    def _adjust_plan(self, out: dict, snapshot: WorldSnapshot | None) -> dict:
        """The planner's output as the decision reads it (the model's own here)."""
        return out

    @staticmethod
    def _hazard(points: np.ndarray, classes: np.ndarray, speed: float) -> str:
        """``"red_light"``, ``"obstacle"`` or ``""`` from the path checks' predicted classes.

        A red stop zone counts within stopping range when its check points outnumber the green
        ones there (one light governs one stop zone; the model's red/green confusion is the
        dominant error); an obstacle counts within :data:`OBSTACLE_TIME` of travel.
        """
        x = points[:, 0]
        near = x <= speed * speed / (2 * STOP_DECEL) + RED_MARGIN
        red, green = np.sum((classes == RED_LIGHT) & near), np.sum((classes == GREEN_LIGHT) & near)
        if red >= MIN_HAZARD_CELLS and red > green:
            return "red_light"
        obstacle_reach = speed * OBSTACLE_TIME + OBSTACLE_MARGIN
        ahead = (x >= OBSTACLE_MIN_X) & (x <= obstacle_reach)
        if np.sum((classes == OBSTACLE) & ahead) >= MIN_HAZARD_CELLS:
            return "obstacle"
        return ""

    @staticmethod
    def _grade(ctrl: torch.Tensor) -> float:
        """Pitch [rad] of the predicted road ahead relative to the body."""
        x = torch.tensor([[GRADE_NEAR, GRADE_FAR]], dtype=ctrl.dtype)
        u, v = bezier.xy_to_uv(x, torch.zeros_like(x))
        z = bezier.evaluate(ctrl, u, v)[0, :, 2]
        return math.atan2(float(z[1] - z[0]), GRADE_FAR - GRADE_NEAR)
