"""The drive loop: an agent drives an NMR environment for one episode (collect, bench, drive, perf).

An :class:`~nmr_env.agent.Agent` maps an observation (and, if it is privileged, the world
snapshot) to an action and is reset at the start of every episode; :func:`rollout` is the one
loop that runs it, with a per-step hook for what a caller records (dataset rows, video frames,
a progress bar).
Only the time inside ``env.step`` counts as :attr:`Rollout.step_s`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from nmr_env.agent import Agent

__all__ = ["Agent", "Rollout", "Transition", "grade_stats", "rollout"]

if TYPE_CHECKING:
    from nmr_env.snapshot import WorldSnapshot


@dataclass
class Transition:
    """One step of a rollout, as the per-step hook sees it.

    Attributes:
        obs: the observation the agent acted on.
        snapshot: the world snapshot at ``obs`` (``None`` unless the agent is privileged).
        action: the action the agent returned (what ``env.step`` executed).
        next_obs: the observation after the step.
        reward: the step's reward.
        terminated: the episode ended by completion or route deviation.
        truncated: the episode ended by blocking or timeout.
        info: the step's info dict.
    """

    obs: dict
    snapshot: WorldSnapshot | None
    action: np.ndarray
    next_obs: dict
    reward: float
    terminated: bool
    truncated: bool
    info: dict


@dataclass
class Rollout:
    """What one episode of :func:`rollout` did.

    Attributes:
        steps: policy steps taken.
        step_s: wall time spent inside ``env.step`` [s].
        wall_s: wall time of the whole rollout, reset included [s].
        obs: the last observation.
        info: the last info dict (``score``, ``end_reason``, …).
        pitches: the ego's body pitch [rad] at every state visited, the start included.
    """

    steps: int = 0
    step_s: float = 0.0
    wall_s: float = 0.0
    obs: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    pitches: list[float] = field(default_factory=list)

    def grades(self) -> dict[str, float]:
        """``mean_abs_pitch`` and ``max_abs_pitch`` [rad] of what the ego drove."""
        return grade_stats(self.pitches)


def grade_stats(pitches: list[float] | np.ndarray) -> dict[str, float]:
    """Mean and max absolute pitch [rad] of a sequence of body pitches."""
    a = np.abs(np.asarray(pitches, float))
    return {"mean_abs_pitch": float(a.mean()), "max_abs_pitch": float(a.max())}


def rollout(
    env: gym.Env,
    agent: Agent,
    *,
    seed: int | None = None,
    options: dict | None = None,
    max_steps: int = 0,
    on_step: Callable[[Transition], Any] | None = None,
) -> Rollout:
    """Reset ``env`` and ``agent`` and drive one episode.

    Args:
        env: an NMR environment (wrapped or not).
        agent: the driver.
        seed: the reset seed.
        options: the reset options (``{"town_seed": …}``).
        max_steps: stop after this many steps (0: until the episode ends).
        on_step: called after every step with its :class:`Transition`.
    """
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed, options=options)
    agent.reset()
    out = Rollout(obs=obs, info=info, pitches=[float(info["pitch"])])
    while True:
        snap = env.unwrapped.snapshot() if agent.privileged else None
        action = agent.act(obs, snap)
        t_step = time.perf_counter()
        next_obs, reward, terminated, truncated, info = env.step(action)
        out.step_s += time.perf_counter() - t_step
        out.steps += 1
        out.pitches.append(float(info["pitch"]))
        if on_step is not None:
            on_step(Transition(obs, snap, action, next_obs, reward, terminated, truncated, info))
        obs = next_obs
        if terminated or truncated or (max_steps and out.steps >= max_steps):
            break
    out.obs, out.info = obs, info
    out.wall_s = time.perf_counter() - t0
    return out
