"""Saving and restoring an episode of :class:`~nmr_env.env.NMRDrivingEnv` (DAgger's labels).

:func:`save` deep-copies every attribute that changes during an episode
(:data:`EPISODE_STATE`: the ego, traffic, walkers, route progress, score, collision memory and
the env's RNG); the town, route, signal plan, scene and static actors are fixed per episode and
stay shared. :func:`restore` puts a state back: stepping on from it is bit-identical to stepping
on from the moment it was saved.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from nmr_env.env import NMRDrivingEnv

#: The env attributes that change during an episode: what :func:`save` copies.
EPISODE_STATE = (
    "ego",
    "time",
    "traffic",
    "crowd",
    "events",
    "tracker",
    "score",
    "_collision_memory",
    "_blocked_time",
    "_ego_lane",
    "_light_state",
    "_light_ttc",
    "_np_random",
)


@dataclass(frozen=True)
class WorldState:
    """A saved episode state of an :class:`~nmr_env.env.NMRDrivingEnv`.

    Attributes:
        town_seed: the town it belongs to.
        episode: the route it belongs to (its identity; a state restores only into its episode).
        values: deep copies of the :data:`EPISODE_STATE` attributes, the RNG included.
    """

    town_seed: int
    episode: int
    values: dict


def save(env: NMRDrivingEnv, episode: int) -> WorldState:
    """The complete state of ``env``'s current episode (number ``episode``)."""
    values = copy.deepcopy({k: getattr(env, k) for k in EPISODE_STATE}, _shared_memo(env))
    return WorldState(int(env.town.seed), episode, values)


def restore(env: NMRDrivingEnv, state: WorldState, episode: int) -> None:
    """Put ``state`` back into ``env``, whose current episode is number ``episode``.

    ``ValueError`` if ``state`` is not a :class:`WorldState` or belongs to another episode.
    """
    if not isinstance(state, WorldState):
        raise ValueError(f"state must be a WorldState from save_state(), got {type(state)}")
    if env.town is None or state.episode != episode or state.town_seed != env.town.seed:
        raise ValueError(
            "state belongs to another episode than the current one "
            f"(saved in episode {state.episode} of town {state.town_seed})"
        )
    for k, v in copy.deepcopy(state.values, _shared_memo(env)).items():
        setattr(env, k, v)


def _shared_memo(env: NMRDrivingEnv) -> dict:
    """``deepcopy`` memo that keeps the episode's immutable parts shared, not copied."""
    statics = env._statics
    shared = (env.town, env.route, env.signals, env.config, env.scene, statics)
    memo = {id(o): o for o in shared}
    memo.update({id(a): a for a in statics})
    memo.update({id(v): v for v in (env.town.terrain, env.town.raster)})
    return memo
