"""Throughput of the environment (``nmr perf env``): steps/s with and without cameras, reset time.

Steps are driven by the expert autopilot so the measured world is a realistic one
(moving ego, traffic reacting to it); only the time inside ``env.step`` / ``env.reset`` counts.
"""

from __future__ import annotations

import os
import platform
import time

import gymnasium as gym
import numpy as np


def _drive(env: gym.Env, steps: int, seed: int) -> tuple[float, int]:
    from expert.autopilot import Autopilot

    driver = Autopilot(dt=env.unwrapped.config.policy_dt)
    env.reset(seed=seed)
    spent, done = 0.0, 0
    while done < steps:
        action = driver.control(env.unwrapped.snapshot())
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        spent += time.perf_counter() - t0
        done += 1
        if terminated or truncated:
            seed += 1
            env.reset(seed=seed)
            driver.reset()
    return spent, done


def measure_env(
    env_id: str = "NMR-Graded-v0", steps: int = 300, steps_no_cameras: int = 2000, resets: int = 5
) -> dict:
    """Measure ``steps_per_s`` (4 cameras), ``steps_per_s_no_cameras`` and ``reset_s``.

    ``reset_s`` is the mean time of a reset into a town not seen before (town generation, the
    ground mesh and texture included) with cameras; ``reset_s_same_town`` reuses the town.
    """
    import nmr_env  # noqa: F401  (registers the ids)

    env = gym.make(env_id)
    spent, n = _drive(env, steps, seed=0)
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
    spent_nc, n_nc = _drive(env, steps_no_cameras, seed=0)
    env.close()
    return {
        "env_id": env_id,
        "steps_per_s": n / spent,
        "steps_per_s_no_cameras": n_nc / spent_nc,
        "reset_s": float(np.mean(cold)),
        "reset_s_same_town": float(np.mean(warm)),
        "steps": n,
        "steps_no_cameras": n_nc,
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
        },
    }
