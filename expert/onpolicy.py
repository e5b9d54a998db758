"""On-policy collection (DAgger): a learned driver drives, the expert labels every state it reaches.

Behaviour cloning trains on the states the expert visits; the clone drifts into states it never
saw (Ross et al. 2011). Here the learner drives and the privileged expert is asked, at every
state, what it would do:

* **counterfactual future** (:func:`expert_future`): from the saved world state the expert
  drives the next ``H_Z · LABEL_DT`` seconds state-only (no rendering), its snapshots at the
  label times become the row's future (so its positions are the waypoint labels and the
  world's response to it the future occupancy), and the world is restored bit-identically
  (:meth:`nmr_env.env.NMRDrivingEnv.save_state`);
* **the expert's action and brake decision** at that state: the expert runs beside the learner
  on the states the learner reaches.

:class:`MixedDriver` executes, spell by spell, either the learner's action or, with probability
``beta`` per spell, the expert's (``beta = 1`` is expert collection; ``beta = 0`` pure on-policy).
This module knows the learner only as an :class:`~nmr_env.rollout.Agent`.
"""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np

from nmr_env.labels import H_Z, LABEL_DT
from nmr_env.snapshot import WorldSnapshot

#: Range of the length of a spell in which one driver (learner or expert) is executed [s].
MIX_SPELL = (1.0, 3.0)


def expert_future(
    env: gym.Env, expert, dt: float, horizon: int = H_Z
) -> tuple[list[WorldSnapshot], list[bool]]:
    """What the world would be if ``expert`` drove from now on, at the ``horizon`` label times.

    A deep copy of ``expert`` (its integrators as they are now) drives ``horizon · LABEL_DT``
    seconds from the current state, state-only; the env is then restored to the state it had.
    Returns the snapshots at t = 1..``horizon`` and whether each exists (an episode that ends
    earlier repeats its last snapshot, marked invalid). ``dt`` is the env's control period [s].
    """
    u = env.unwrapped
    saved = u.save_state()
    driver = copy.deepcopy(expert)
    stride = int(round(LABEL_DT / dt))
    futures: list[WorldSnapshot] = []
    valid: list[bool] = []
    try:
        with u.state_only():
            snap = u.snapshot()
            ended = False
            for _ in range(horizon):
                steps = 0
                while steps < stride and not ended:
                    _, _, term, trunc, _ = u.step(driver.act(None, snap))
                    snap = u.snapshot()
                    steps += 1
                    ended = term or trunc
                futures.append(snap)
                valid.append(steps == stride)  # this label time was reached
    finally:
        u.restore_state(saved)
    return futures, valid


class MixedDriver:
    """The learner drives; the expert labels each state; spells of the expert with ``beta``.

    An :class:`~nmr_env.rollout.Agent` (privileged: the expert needs the snapshot). After each
    :meth:`act`: :attr:`expert_action` (the label), :attr:`learner_drove` (whose action was
    executed), :attr:`future` / :attr:`future_valid` (the counterfactual snapshots of
    :func:`expert_future`) and :attr:`brake_cause` (the expert's, ``""`` if it does not brake).

    Args:
        learner: the learned agent (sees only the observation).
        expert: the privileged expert (an :class:`~expert.autopilot.Autopilot`).
        env: the environment both drive (its ``unwrapped`` saves and restores the world).
        beta: probability that a spell executes the expert's action.
        rng: draws the spells.
        dt: control period [s].
    """

    privileged = True
    needs_images = True

    def __init__(
        self, learner, expert, env: gym.Env, beta: float, rng: np.random.Generator, dt: float
    ) -> None:
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1], got {beta}")
        self.learner, self.expert, self.env = learner, expert, env
        self.beta, self.rng, self.dt = beta, rng, dt
        self.reset()

    def reset(self) -> None:
        """Start a new episode (both drivers reset; the first spell is drawn at the first act)."""
        self.learner.reset()
        self.expert.reset()
        self.spell_left = 0.0  # [s]
        self.expert_spell = False
        self.expert_action = np.zeros(3, np.float32)
        self.learner_drove = False
        self.future: list[WorldSnapshot] = []
        self.future_valid: list[bool] = []
        self.brake_cause = ""

    def act(self, obs: dict, snapshot: WorldSnapshot | None) -> np.ndarray:
        """The executed action at ``obs``; labels the state first (:func:`expert_future`)."""
        if snapshot is None:
            raise ValueError("MixedDriver is privileged: act() needs the world snapshot")
        self.future, self.future_valid = expert_future(self.env, self.expert, self.dt)
        self.expert_action = np.asarray(self.expert.act(obs, snapshot), np.float32)
        self.brake_cause = self.expert.brake_cause
        learner_action = np.asarray(self.learner.act(obs, None), np.float32)
        if self.spell_left <= 0.0:
            self.spell_left = float(self.rng.uniform(*MIX_SPELL))
            self.expert_spell = bool(self.rng.random() < self.beta)
        self.spell_left -= self.dt
        self.learner_drove = not self.expert_spell
        return learner_action if self.learner_drove else self.expert_action
