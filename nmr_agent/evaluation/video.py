"""The prediction panel of ``nmr drive`` videos: what the learned agent believes.

A map of the ego region on the same scale and orientation as the environment's top-down truth
(:func:`nmr_env.render.top_down`): the predicted semantic occupancy at t = 0 on a 1 m grid, shaded
by the height of the predicted manifold (NMR), the predicted waypoints, and a text block with the
speed, the controls, the target speed, the flagged hazard (with its distance) and the predicted
grade, and, for a model with decision heads, the light state and the brake decision. The map
costs more than an agent step (a thousand queries); a video refreshes it every
:data:`MAP_PERIOD` frames and the text every frame.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from nmr_env import bezier
from nmr_env.agent import Explanation
from nmr_env.render import HEIGHT_RANGE, MAP_SCALE, _to_map

if TYPE_CHECKING:
    import gymnasium as gym

    from nmr_env.rollout import Transition

CLASS_BGR = np.array(
    [(40, 40, 40), (120, 120, 120), (230, 120, 30), (40, 40, 240), (60, 220, 60)], np.uint8
)  # none, road, obstacle, red light, green light
STRIDE = 3  # cells of the 0.5 m grid per panel cell (1.5 m)
MAP_PERIOD = 3  # video frames per refresh of the occupancy map (3.3 Hz at the env's 10 fps)


def prediction_map(explanation: Explanation) -> np.ndarray:
    """BGR map ``(384, 384, 3)`` of an agent's last belief: occupancy at t = 0, waypoints."""
    belief = explanation.belief(STRIDE)
    img = CLASS_BGR[belief.classes].astype(np.float32)
    if belief.height is not None:
        z = belief.height
        img *= np.clip(0.6 + 0.4 * z[..., None] / (HEIGHT_RANGE / 2), 0.3, 1.2)
    img = np.clip(img, 0, 255).astype(np.uint8)[::-1, ::-1]
    size = MAP_SCALE * bezier.GRID_X
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_NEAREST)
    for w in explanation.waypoints if explanation.waypoints is not None else ():
        c = _to_map(w[None, :2])[0]
        cv2.circle(img, tuple(int(v) for v in c), 4 * 4, (0, 255, 255), -1, cv2.LINE_AA, shift=2)
    ego = _to_map(np.array([[0.0, 0.0]]))[0]
    cv2.circle(img, tuple(int(v) for v in ego), 4 * 4, (255, 255, 255), -1, cv2.LINE_AA, shift=2)
    return img


def prediction_panel(
    explanation: Explanation,
    action: np.ndarray,
    speed: float,
    map_image: np.ndarray | None = None,
) -> np.ndarray:
    """RGB panel ``(384, 384 + text, 3)`` of an agent's last belief and decision.

    ``map_image`` (BGR, from :func:`prediction_map`) is drawn instead of a fresh map.
    """
    e = explanation
    img = prediction_map(e) if map_image is None else map_image
    size = img.shape[1]
    dist = e.hazard_distance
    hazard = (e.hazard or "-") + (f" at {dist:.1f} m" if e.hazard and dist is not None else "")
    lines = [
        f"{e.agent.upper()} prediction (t = 0)",
        f"v {speed:4.1f} m/s  target {e.control.target_speed:4.1f} m/s",
        f"steer {action[0]:+.2f} thr {action[1]:.2f} brk {action[2]:.2f}",
        f"hazard {hazard}  grade {math.degrees(e.grade):+.1f} deg"
        + ("  creep" if e.creeping else ""),
    ]
    if e.light:
        lines.append(f"light {e.light} {e.light_distance:4.1f} m  "
                     f"brake p {e.brake_p:.2f} ({e.brake_cause})")  # fmt: skip
    text = np.zeros((18 * len(lines) + 8, size, 3), np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(text, line, (6, 18 * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)  # fmt: skip
    return np.ascontiguousarray(np.concatenate([img, text], 0)[..., ::-1])


def side_by_side(frame: np.ndarray, panel: np.ndarray) -> np.ndarray:
    """``frame`` and ``panel`` (RGB) next to each other, the shorter padded at the bottom."""
    h = max(frame.shape[0], panel.shape[0])

    def pad(a: np.ndarray) -> np.ndarray:
        return np.pad(a, ((0, h - a.shape[0]), (0, 0), (0, 0)))

    return np.concatenate([pad(frame), pad(panel)], 1)


class Recorder:
    """An MP4 of a drive: the env's render, beside the learned agent's prediction panel."""

    def __init__(self, env: gym.Env, agent, path: str) -> None:
        self.env, self.agent, self.path = env, agent, path
        self.writer = None
        self.frame: np.ndarray | None = None
        self.map: np.ndarray | None = None  # the panel's occupancy map, refreshed at MAP_PERIOD
        self.frames = 0

    def add(self, step: Transition) -> None:
        """Render the state after ``step`` and append it."""
        frame = self.env.render()
        explanation = self.agent.explain()
        if explanation.belief is not None:
            if self.map is None or self.frames % MAP_PERIOD == 0:
                self.map = prediction_map(explanation)
            speed = float(step.obs["speed"][0])
            panel = prediction_panel(explanation, step.action, speed, self.map)
            frame = side_by_side(frame, panel)
        self.frames += 1
        if self.writer is None:
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            h, w = frame.shape[:2]
            fps = self.env.metadata["render_fps"]
            self.writer = cv2.VideoWriter(self.path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        self.writer.write(np.ascontiguousarray(frame[..., ::-1]))
        self.frame = frame

    def close(self, still: str | None = None) -> None:
        """Finish the video; with ``still``, write its last frame there as a PNG."""
        if self.writer is not None:
            self.writer.release()
        if still and self.frame is not None:
            Path(still).parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(still, np.ascontiguousarray(self.frame[..., ::-1]))
