"""The registry of drivers ``nmr bench`` / ``nmr drive`` / ``nmr perf env`` build by name.

Every driver implements :class:`nmr_env.rollout.Agent` (the interface the drive loop runs);
the benchmark never looks inside an agent.
"""

from __future__ import annotations

from pathlib import Path

from nmr_env.dynamics import VehicleParams
from nmr_env.rollout import Agent

#: Agents ``make_agent`` knows; learned agents need a checkpoint.
AGENTS = ("expert", "nmr", "planar")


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
        from nmr_agent.driving.learned import LearnedAgent

        return LearnedAgent(name, ckpt, dt)
    raise ValueError(f"unknown agent {name!r}; available: {', '.join(AGENTS)}")
