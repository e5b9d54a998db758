"""Throughput of the environment (``nmr perf env``): steps/s with and without cameras, reset time.

The steps are driven by an agent the caller passes (the CLI passes the expert autopilot, so the
measured world is a realistic one: a moving ego, traffic reacting to it); only the time inside
``env.step`` / ``env.reset`` counts. The environment package knows no driver of its own.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from nmr_env.records import machine
from nmr_env.rollout import Agent, rollout


def _drive(env: gym.Env, agent: Agent, steps: int, seed: int) -> tuple[float, int]:
    """Time inside ``env.step`` [s] and steps taken over episodes ``seed``, ``seed + 1`` and on."""
    spent, done = 0.0, 0
    while done < steps:
        run = rollout(env, agent, seed=seed, max_steps=steps - done)
        spent, done, seed = spent + run.step_s, done + run.steps, seed + 1
    return spent, done


def measure_env(
    make_agent: Callable[[float], Agent],
    env_id: str = "NMR-Graded-v0",
    steps: int = 300,
    steps_no_cameras: int = 2000,
    resets: int = 5,
) -> dict:
    """Measure ``steps_per_s`` (4 cameras), ``steps_per_s_no_cameras`` and ``reset_s``.

    ``make_agent(dt)`` builds the driver for control period ``dt`` [s]. ``reset_s`` is the mean
    time of a reset into a town not seen before (town generation, the ground mesh and texture
    included) with cameras; ``reset_s_same_town`` reuses the town.
    """
    import nmr_env  # noqa: F401  (registers the ids)

    env = gym.make(env_id)
    agent = make_agent(env.unwrapped.config.policy_dt)
    spent, n = _drive(env, agent, steps, seed=0)
    cold = []
    for k in range(resets):
        t0 = time.perf_counter()
        env.reset(seed=100 + k, options={"town_seed": 10_000 + k})
        cold.append(time.perf_counter() - t0)
    warm = []
    for k in range(resets):
        t0 = time.perf_counter()
        env.reset(seed=200 + k, options={"town_seed": 10_000})
        warm.append(time.perf_counter() - t0)
    env.close()
    env = gym.make(env_id, cameras=None)
    spent_nc, n_nc = _drive(env, agent, steps_no_cameras, seed=0)
    env.close()
    return {
        "env_id": env_id,
        "steps_per_s": n / spent,
        "steps_per_s_no_cameras": n_nc / spent_nc,
        "reset_s": float(np.mean(cold)),
        "reset_s_same_town": float(np.mean(warm)),
        "steps": n,
        "steps_no_cameras": n_nc,
        "machine": machine(),
    }
