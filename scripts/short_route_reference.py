"""Write the short-route reference of the shipped agents (``tests/agent/driving/data``).

Drives the shipped ``nmr`` and ``planar`` files and the expert for ``STEPS`` steps of one short
Graded route (town 907, episode seed 0, 60 m) with one torch thread and stores every action and
the hazard each agent followed. ``tests/agent/driving/test_unchanged.py`` drives the same route
and compares; it replays the stored actions (``drive(name, replay=...)``) so that the states the
agent sees are the reference's on any CPU, and compares each step's action the agent chose.
First written by the code before the driving stack became one component (commit 56315bc), so
the test said the refactor left the closed loop as it was; rewritten by this code when the
shipped files (``scripts/reproduce.sh``) or the default driving stack changed::

    python scripts/short_route_reference.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import nmr_env  # noqa: F401
from nmr_agent.driving.registry import make_agent
from nmr_env.rollout import rollout

OUT = Path(__file__).resolve().parents[1] / "tests/agent/driving/data/short_route.npz"
AGENTS = ("nmr", "planar", "expert")
STEPS = 60
ROUTE = {"town_seed": 907, "seed": 0, "route_length": 60.0}


def hazard_of(agent) -> str:
    """The hazard the agent followed last (either code's way of telling it)."""
    if hasattr(agent, "explain"):
        return agent.explain().hazard if agent.explain().agent != "expert" else ""
    return str(getattr(agent, "last", {}).get("hazard", ""))


class _Replay:
    """Drives ``actions`` in turn while ``agent`` chooses its own on the same observations."""

    def __init__(self, agent, actions: np.ndarray) -> None:
        self.agent, self.actions, self.chosen = agent, actions, []
        self.privileged, self.needs_images = agent.privileged, agent.needs_images

    def reset(self) -> None:
        self.agent.reset()

    def act(self, obs, snapshot):
        self.chosen.append(np.asarray(self.agent.act(obs, snapshot), np.float32))
        return self.actions[len(self.chosen) - 1]

    def explain(self):
        return self.agent.explain()


def drive(name: str, replay: np.ndarray | None = None) -> tuple[np.ndarray, list[str]]:
    """Actions ``(STEPS, 3)`` and followed hazards of agent ``name`` on the route.

    With ``replay`` ``(STEPS, 3)`` the car drives those actions (the states are the stored
    drive's) and the actions returned are the ones the agent chose at each step.
    """
    torch.set_num_threads(1)
    env = gym.make("NMR-Graded-v0", route_length=ROUTE["route_length"],
                   cameras=4 if name != "expert" else None)  # fmt: skip
    agent = make_agent(name)
    driver = agent if replay is None else _Replay(agent, replay)
    actions, hazards = [], []

    def on_step(step) -> None:
        actions.append(np.asarray(step.action, np.float32))
        hazards.append(hazard_of(agent))

    try:
        rollout(env, driver, seed=ROUTE["seed"], options={"town_seed": ROUTE["town_seed"]},
                max_steps=STEPS, on_step=on_step)  # fmt: skip
    finally:
        env.close()
    return (np.stack(actions) if replay is None else np.stack(driver.chosen)), hazards


def main() -> None:
    """Write :data:`OUT` (or the path given as the first argument)."""
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else OUT
    payload = {}
    for name in AGENTS:
        actions, hazards = drive(name)
        payload[f"{name}_actions"] = actions
        payload[f"{name}_hazards"] = np.array(hazards)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, **payload)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
