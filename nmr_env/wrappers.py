"""Wrappers for reinforcement-learning libraries (Stable-Baselines3 and others).

The NMR envs observe a stack of camera images ``(N, H, W, 3)`` and act with
``(steer, throttle, brake)`` in ``[-1, 1] × [0, 1] × [0, 1]``, the form a driving stack reads.
RL libraries expect images one per key (channel-last ``(H, W, 3)`` uint8) and a symmetric,
normalised action box. :func:`sb3_wrap` gives both:

* :class:`CameraKeys`: the observation's ``images`` become one key per camera, named by the
  rig (``front``, ``left``, ``right``, ``rear``, ``narrow``), or one ``mosaic`` image
  (the cameras side by side, ``(H, N·W, 3)``); the other keys stay as they are;
* :class:`SignedPedal`: the action ``(steer, pedal)`` in ``[-1, 1]²``: ``pedal > 0`` is the
  throttle, ``pedal < 0`` the brake (a driver's one foot), so throttle and brake never fight.

``check_env`` of Stable-Baselines3 passes on the wrapped env without an advisory, and its
``MultiInputPolicy`` runs on it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: Layouts of the images that :class:`CameraKeys` offers.
LAYOUTS = ("keys", "mosaic")


class CameraKeys(gym.ObservationWrapper):
    """One observation key per camera (``layout="keys"``) or one ``mosaic`` image.

    Args:
        env: an NMR env with cameras.
        layout: ``keys`` or ``mosaic`` (:data:`LAYOUTS`).
    """

    def __init__(self, env: gym.Env, layout: str = "keys") -> None:
        super().__init__(env)
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        space = env.observation_space
        if not isinstance(space, spaces.Dict) or "images" not in space.spaces:
            raise ValueError("CameraKeys needs an env with cameras (an 'images' observation)")
        n, h, w, c = space["images"].shape
        rig = env.unwrapped.rig
        self.layout = layout
        self.names = tuple(rig.names) if rig is not None else tuple(f"cam{k}" for k in range(n))
        clash = set(self.names) & set(space.spaces)
        if layout == "keys" and clash:
            raise ValueError(f"camera names {sorted(clash)} clash with observation keys")
        rest = {k: v for k, v in space.spaces.items() if k != "images"}
        if layout == "keys":
            images = {k: spaces.Box(0, 255, (h, w, c), np.uint8) for k in self.names}
        else:
            images = {"mosaic": spaces.Box(0, 255, (h, n * w, c), np.uint8)}
        self.observation_space = spaces.Dict({**images, **rest})

    def observation(self, observation: dict) -> dict:
        """The observation with its ``images`` split by camera (or laid side by side)."""
        out = {k: v for k, v in observation.items() if k != "images"}
        images = observation["images"]
        if self.layout == "keys":
            for k, name in enumerate(self.names):
                out[name] = images[k]
        else:
            out["mosaic"] = np.concatenate(list(images), axis=1)
        return out


class SignedPedal(gym.ActionWrapper):
    """The action ``(steer, pedal)`` in ``[-1, 1]²``: ``pedal`` ≥ 0 throttle, < 0 brake."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def action(self, action: np.ndarray) -> np.ndarray:
        """``(steer, throttle, brake)`` of ``(steer, pedal)``."""
        steer, pedal = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        return np.array([steer, max(pedal, 0.0), max(-pedal, 0.0)], np.float32)


def sb3_wrap(env: gym.Env, layout: str = "keys") -> gym.Env:
    """``env`` with Stable-Baselines3-style spaces: :class:`CameraKeys` and :class:`SignedPedal`.

    A state-only env (no cameras) keeps its observation and gets the signed pedal alone.
    """
    if "images" in env.observation_space.spaces:
        env = CameraKeys(env, layout)
    return SignedPedal(env)
