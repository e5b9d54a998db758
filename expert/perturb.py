"""Perturbation spells of an expert collection (the CARLA data-collection trick).

In a perturbed episode, spells of :data:`SPELL_DURATION` seconds start at random (mean gap
:data:`SPELL_GAP`) in which a steering offset or a throttle/brake override is *executed*, while
the recorded action stays the expert's own: the correction back to the route, which a clone
trained on expert states alone never sees.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

SPELL_GAP = 5.0  # mean time between perturbation spells [s]
SPELL_DURATION = (0.5, 1.2)  # range of spell lengths [s]
STEER_OFFSET = (0.06, 0.2)  # range of |steer| offsets [normalised]
SPEED_SHARE = 0.3  # share of spells that perturb speed instead of steering


class Perturber:
    """Random spells of steering or speed perturbation on the executed action.

    Args:
        rng: source of randomness.
        dt: control period [s].
    """

    def __init__(self, rng: np.random.Generator, dt: float) -> None:
        self.rng = rng
        self.dt = dt
        self.remaining = 0.0  # [s] left in the current spell
        self.kind = "steer"
        self.offset = 0.0

    def apply(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """The executed action for the expert's ``action``, and whether a spell acts on it."""
        if self.remaining <= 0.0 and self.rng.random() < self.dt / SPELL_GAP:
            self.remaining = float(self.rng.uniform(*SPELL_DURATION))
            self.kind = "speed" if self.rng.random() < SPEED_SHARE else "steer"
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            self.offset = sign * float(self.rng.uniform(*STEER_OFFSET))
        if self.remaining <= 0.0:
            return action, False
        self.remaining -= self.dt
        out = np.array(action, np.float32)
        if self.kind == "steer":
            out[0] = np.clip(out[0] + self.offset, -1.0, 1.0)
        elif self.offset > 0:  # speed: coast on the throttle (never past a hazard: brake kept)
            out[1] = min(1.0, out[1] + 0.5)
        else:
            out[1], out[2] = 0.0, max(out[2], 0.4)
        return out, True


class PerturbedExpert:
    """The expert, its executed action perturbed in spells (:class:`Perturber`) when asked.

    An :class:`~nmr_env.agent.Agent`; :attr:`expert_action` and :attr:`in_spell` tell what
    the expert itself chose at the last step and whether a spell changed it.
    """

    privileged = True
    needs_images = False

    def __init__(self, expert, perturber: Perturber | None, env: gym.Env | None = None) -> None:
        self.expert = expert
        self.perturber = perturber
        self.env = env  # given: label each state with the expert's counterfactual future
        self.expert_action = np.zeros(3, np.float32)
        self.in_spell = False
        self.future: list = []
        self.future_valid: list[bool] = []

    def reset(self) -> None:
        """Start a new episode."""
        self.expert.reset()

    def act(self, obs: dict, snapshot) -> np.ndarray:
        """The executed action for ``snapshot``."""
        if self.env is not None:
            from expert.onpolicy import expert_future

            dt = self.env.unwrapped.config.policy_dt
            self.future, self.future_valid = expert_future(self.env, self.expert, dt)
        self.expert_action = self.expert.act(obs, snapshot)
        if self.perturber is None:
            return self.expert_action
        executed, self.in_spell = self.perturber.apply(self.expert_action)
        return executed
