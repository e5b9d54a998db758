"""Privileged-perception agents: the learned agent's decision stack fed with the truth.

An oracle agent is a :class:`~nmr_agent.driving.learned.LearnedAgent` (the same checkpoint,
queries, planner and controller) whose model outputs are replaced by the truth from the world
snapshot where the truth is defined without the future:

* ``lights``: the red / green class of every path-check point (the true stop zones and light
  states now);
* ``obstacles``: the obstacle class of every path-check point at its label time (the true
  actor boxes now, moved on at their velocity for the later times);
  and the brake head's actor causes (pedestrian, vehicle): the expert's own brake decision
  on the same state (a shadow :class:`~expert.autopilot.Autopilot` that sees the snapshot);
* ``surface`` (NMR only): the road surface the points are lifted onto, the waypoints are
  placed on and the grade is read from (the labels' least-squares Bézier patch).

Everything else (the waypoints' offsets, the road / none classes) stays the model's. Its driving
score is the ceiling of the decision stack for those outputs; one part at a time says what
each output's perception costs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from nmr_agent.driving.learned import LearnedAgent
from nmr_env.labels import (
    BRAKE_CAUSES,
    GREEN_LIGHT,
    LABEL_DT,
    LIGHT_CLASSES,
    OBSTACLE,
    RED_LIGHT,
    Labeller,
    light_label,
    present_classes,
)
from nmr_env.snapshot import WorldSnapshot

#: What an oracle can be given the truth of.
ORACLE_PARTS = ("lights", "obstacles", "surface")
#: Classes each part decides at the check points.
_PART_CLASSES = {"lights": (RED_LIGHT, GREEN_LIGHT), "obstacles": (OBSTACLE,)}


class OracleAgent(LearnedAgent):
    """A learned agent with the truth in place of the model's ``parts``.

    Args:
        kind: ``nmr`` or ``planar``.
        ckpt: checkpoint (default: the shipped one).
        dt: control period [s].
        parts: which outputs are replaced by the truth (a subset of :data:`ORACLE_PARTS`).
        settings: changes to the driving stack
            (:class:`~nmr_agent.driving.config.DrivingConfig`).
    """

    privileged = True

    def __init__(
        self,
        kind: str,
        ckpt: Path | None = None,
        dt: float = 0.1,
        parts: tuple[str, ...] = ORACLE_PARTS,
        settings: dict[str, object] | None = None,
    ) -> None:
        unknown = sorted(set(parts) - set(ORACLE_PARTS))
        if unknown or not parts:
            raise ValueError(f"oracle parts must be among {ORACLE_PARTS}, got {parts}")
        self._teacher = None
        if "obstacles" in parts:
            from expert.autopilot import Autopilot

            self._teacher = Autopilot(dt=dt)
        super().__init__(kind, ckpt, dt, settings)
        self.parts = tuple(parts)
        self._labeller = Labeller() if "surface" in parts and kind == "nmr" else None

    def reset(self) -> None:
        """Start a new route."""
        super().reset()
        if self._teacher is not None:
            self._teacher.reset()

    def _adjust_encoding(self, enc: dict, snapshot: WorldSnapshot | None) -> dict:
        """NMR's predicted surface replaced by the true one (``surface``)."""
        if self._labeller is None:
            return enc
        _, z = self._labeller.surface_points(self._need(snapshot))
        ctrl = self._labeller.fitter.fit(z.ravel())
        return {**enc, "ctrl": torch.as_tensor(ctrl, dtype=enc["ctrl"].dtype)[None]}

    def _adjust_plan(self, out: dict, snapshot: WorldSnapshot | None) -> dict:
        """The check points' classes of the replaced parts set to the truth.

        Each point is classified at its label time: the lights now, the actors where they will
        be holding their velocity (:func:`nmr_env.labels.present_classes`).
        """
        replaced = [c for p in self.parts for c in _PART_CLASSES.get(p, ())]
        if not replaced:
            return out
        points = out["check_points"][0].numpy()
        t = np.asarray(out.get("check_t", np.zeros(len(points), np.int64)))
        truth = _true_classes(self._need(snapshot), points, t)
        model = out["check_classes"][0].numpy()
        decided = np.isin(truth, replaced) | np.isin(model, replaced)
        classes = np.where(decided, truth, model)
        return {**out, "check_classes": torch.from_numpy(classes)[None]}

    def _occupied(
        self, enc: dict, target: torch.Tensor, points: np.ndarray, t: np.ndarray, snapshot
    ) -> np.ndarray:
        """With ``obstacles``, the true obstacles at ``points`` at label times ``t``."""
        if "obstacles" not in self.parts:
            return super()._occupied(enc, target, points, t, snapshot)
        return _true_classes(self._need(snapshot), points, np.asarray(t)) == OBSTACLE

    def _adjust_decision(self, decision: dict | None, snapshot: WorldSnapshot | None):
        """The decision heads' outputs of the replaced parts set to the truth.

        With ``lights``, the light head becomes the true state and stop-line distance, and the
        brake head's red-light cause is certain where the light is yellow or red (impossible
        elsewhere). With ``obstacles``, the brake head becomes the expert's own decision:
        certain for the cause the shadow expert brakes or holds for on this state (``none``
        where it drives on), impossible for the others.
        """
        if decision is None or not {"lights", "obstacles"} & set(self.parts):
            return decision
        snap = self._need(snapshot)
        out = dict(decision)
        brake = decision["brake_logits"].clone()
        if "lights" in self.parts:
            state, dist = light_label(snap)
            stop = LIGHT_CLASSES[state] in ("yellow", "red")
            light = torch.full((1, len(LIGHT_CLASSES)), -1e4)
            light[0, state] = 1e4
            out.update(light_logits=light, light_distance=torch.tensor([dist]))
        if self._teacher is not None:  # the expert's decision, its red-light cause included
            self._teacher.control(snap)
            brake = torch.full_like(brake, -1e4)
            brake[0, BRAKE_CAUSES.index(self._teacher.brake_cause or "none")] = 1e4
        elif "lights" in self.parts:
            brake[0, BRAKE_CAUSES.index("red_light")] = 1e4 if stop else -1e4
        out["brake_logits"] = brake
        return out

    @staticmethod
    def _need(snapshot: WorldSnapshot | None) -> WorldSnapshot:
        if snapshot is None:
            raise ValueError("an oracle agent is privileged: act() needs the world snapshot")
        return snapshot


def _true_classes(snap: WorldSnapshot, points: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The true class ``(Q,)`` at ego-frame ``points`` ``(Q, 2+)`` [m], each at its label time.

    The lights now, the actors where they will be holding their velocity
    (:func:`nmr_env.labels.present_classes`).
    """
    truth = np.empty(len(points), np.int64)
    for k in np.unique(t):
        at = t == k
        truth[at] = present_classes(snap, points[at], ahead=float(k) * LABEL_DT)
    return truth
