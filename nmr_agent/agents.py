"""The one interface every driver implements, and the registry ``nmr bench`` / ``nmr drive`` use.

An agent maps an observation (and, if it is privileged, the world snapshot) to an action, and is
reset at the start of every route. The benchmark never looks inside an agent.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from nmr_env.dynamics import VehicleParams
from nmr_env.snapshot import WorldSnapshot

#: Agents ``make_agent`` knows; learned agents need a checkpoint.
AGENTS = ("expert", "nmr", "planar")


class Agent(Protocol):
    """A driver.

    Attributes:
        privileged: whether :meth:`act` needs the world snapshot (the expert); learned agents
            see only the observation.
        needs_images: whether the observation must carry the camera images.
    """

    privileged: bool
    needs_images: bool

    def reset(self) -> None:
        """Forget per-route state (integrators, memory)."""

    def act(self, obs: dict, snapshot: WorldSnapshot | None) -> np.ndarray:
        """``(steer, throttle, brake)`` for the observation ``obs``."""


def make_agent(
    name: str, ckpt: Path | None = None, dt: float = 0.1, params: VehicleParams | None = None
) -> Agent:
    """Build the agent called ``name`` (one of :data:`AGENTS`) for control period ``dt`` [s]."""
    if name == "expert":
        from expert.autopilot import Autopilot

        if ckpt is not None:
            raise ValueError("--ckpt applies to learned agents, not to 'expert'")
        return Autopilot(params, dt)
    if name in ("nmr", "planar"):
        from nmr_agent.agent import LearnedAgent

        return LearnedAgent(name, ckpt, dt)
    raise ValueError(f"unknown agent {name!r}; available: {', '.join(AGENTS)}")
