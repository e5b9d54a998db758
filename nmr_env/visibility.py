"""How well the rig shows the ego its own light (``nmr perf signals``).

A driver (the caller's; the CLI passes the expert) drives routes; at every ``every``-th step
whose governing stop line (:func:`nmr_env.lights.governing_light`) lies 0 to ``max_distance``
metres ahead of the front bumper, the pixels each camera shows of that approach's *lit* lamps
are counted from pybullet's segmentation mask (occlusion by vehicles and buildings included).
The rig's criterion: in the best camera, the 10th percentile over frames is at least
:data:`MIN_LAMP_PIXELS` in every :data:`DISTANCE_BINS` bin.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from nmr_env.lights import governing_light
from nmr_env.rollout import Agent, Transition, rollout

DISTANCE_BINS = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)  # [m] ahead of the front bumper
MIN_LAMP_PIXELS = 4  # [px] the 10th percentile of the best camera must reach in every bin


def lamp_pixels_along_routes(
    agent: Agent,
    town_seeds: list[int],
    seed: int = 0,
    every: int = 2,
    max_steps: int = 600,
    max_distance: float = DISTANCE_BINS[-1],
    **env_options,
) -> list[dict]:
    """One row per sampled frame: ``distance`` [m], ``state``, ``pixels`` per camera, ``best``."""
    import nmr_env  # noqa: F401  (registers the ids)

    rows: list[dict] = []
    for k, town_seed in enumerate(town_seeds):
        env = gym.make("NMR-Graded-v0", town_seed=town_seed, **env_options)
        u = env.unwrapped
        taken = 0

        def sample(step: Transition, u=u, town_seed=town_seed) -> None:
            nonlocal taken
            taken += 1
            if taken % every:
                return
            # the state after the step: the pose and the lamps the render below shows
            ahead = governing_light(u.snapshot(), max_distance)
            if ahead is None or ahead.distance < 0:
                return
            px = u.lamp_pixels(ahead.light.approach_id)
            rows.append({"town_seed": town_seed, "distance": ahead.distance,
                         "state": ahead.light.state, "pixels": px.tolist(),
                         "best": int(px.max())})  # fmt: skip

        try:
            rollout(env, agent, seed=seed + k, max_steps=max_steps, on_step=sample)
        finally:
            env.close()
    return rows


def summarise_visibility(rows: list[dict], names: tuple[str, ...]) -> list[dict]:
    """Per distance bin: frames, the best camera's 10th percentile and median [px].

    Also each camera's median (``names``: the rig's camera names) [px].
    """
    out = []
    for lo, hi in zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:], strict=True):
        sel = [
            r
            for r in rows
            if lo <= r["distance"] < hi or (hi == DISTANCE_BINS[-1] == r["distance"])
        ]
        best = np.array([r["best"] for r in sel], float)
        pix = np.array([r["pixels"] for r in sel], float).reshape(len(sel), len(names))
        out.append({
            "bin_m": [lo, hi],
            "frames": len(sel),
            "best_p10": float(np.percentile(best, 10)) if len(sel) else float("nan"),
            "best_median": float(np.median(best)) if len(sel) else float("nan"),
            "median_per_camera": dict(zip(names, np.median(pix, 0).tolist(), strict=True))
            if len(sel) else {},
        })  # fmt: skip
    return out
