"""Recording one planned episode of a collection: drive it, buffer it, label it, write it.

:func:`drive_episode` drives an :class:`~expert.collect.EpisodePlan` with the expert (its
executed actions perturbed in spells, :mod:`expert.perturb`) or with a learned agent labelled
by the expert (:class:`~expert.onpolicy.MixedDriver`); every state and row goes through one
:class:`EpisodeBuffer`. :func:`label_recording` labels each row once the episode is over (the
labels of t = 1..4 need its future), and :func:`record_episode` writes the labelled episode
atomically (:mod:`expert.dataset`).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from expert import dataset as ds
from expert import workers
from expert.config import CollectConfig
from expert.perturb import PerturbedExpert, Perturber
from nmr_env.labels import BRAKE_CAUSES, H_Z, LABEL_DT, Labeller, light_label, route_path
from nmr_env.rollout import Transition, rollout
from nmr_env.scoring import STEP_LIMIT
from nmr_env.suites import grade_bound

if TYPE_CHECKING:
    from expert.collect import EpisodePlan

_ENVS: dict[tuple, gym.Env] = {}
#: A learned driver's factory: ``factory(dt=…)`` → an :class:`~nmr_env.agent.Agent`
#: (picklable, so worker processes build their own; ``nmr_agent`` passes one in).
_LEARNERS: dict[tuple, Any] = {}
_LABELLER: Labeller | None = None


def episode_env(cfg: CollectConfig, options: dict) -> gym.Env:
    """This process's environment for ``options`` (:meth:`CollectConfig.env_options`; made once)."""
    import nmr_env  # noqa: F401  (registers the ids)

    key = (tuple(sorted(options.items())), cfg.route_length, cfg.cameras, cfg.signal_camera)
    if key not in _ENVS:
        _ENVS[key] = gym.make(
            "NMR-Graded-v0",
            **options,
            route_length=cfg.route_length,
            cameras=cfg.cameras or None,
            signal_camera=cfg.signal_camera,
        )
    return _ENVS[key]


def _learner(cfg: CollectConfig, factory, dt: float):
    """This process's learned driver of ``cfg`` (built once by ``factory``, then reused)."""
    if factory is None:
        raise ValueError(f"driver {cfg.driver!r} needs a learner factory (nmr collect --driver)")
    key = (cfg.driver, cfg.checkpoint_sha256, dt)
    if key not in _LEARNERS:
        _LEARNERS[key] = factory(dt=dt)
    return _LEARNERS[key]


@dataclass
class EpisodeBuffer:
    """Everything one episode records: ``N + 1`` states and ``N`` rows (actions).

    States (one more than rows, the final observation included): ``images`` ``(S, H, W, 3)``
    each (absent for a state-only collection), ``speed`` [m/s], ``target_point`` and
    ``next_target_point`` (ego frame [m]) and the world ``snaps`` the labeller reads. Rows:
    the expert's ``actions``, the ``executed`` ones, whether a spell (or the learner) acted
    (``perturbed``), the expert's ``brake_cause`` index, ``rewards``, ``term`` / ``trunc``;
    with counterfactual labels each row's expert ``futures`` and their ``future_valid`` flags,
    and ``learner_drove``.
    """

    images: list = field(default_factory=list)
    speed: list = field(default_factory=list)
    target_point: list = field(default_factory=list)
    next_target_point: list = field(default_factory=list)
    snaps: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    executed: list = field(default_factory=list)
    perturbed: list = field(default_factory=list)
    brake_cause: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    term: list = field(default_factory=list)
    trunc: list = field(default_factory=list)
    futures: list = field(default_factory=list)
    future_valid: list = field(default_factory=list)
    learner_drove: list = field(default_factory=list)

    def add_state(self, obs: dict, snap) -> None:
        """One state: the observation ``obs`` and its snapshot."""
        self.snaps.append(snap)
        self.speed.append(obs["speed"])
        self.target_point.append(obs["target_point"])
        self.next_target_point.append(obs["next_target_point"])
        if "images" in obs:
            self.images.append(obs["images"])

    def add_row(self, step: Transition, expert_action: np.ndarray, acted: bool, cause: str) -> None:
        """One row: ``step`` (its state too) and what the expert did there.

        ``expert_action`` is the expert's own action, ``acted`` whether a spell or the learner
        executed another, ``cause`` the expert's brake cause (``""``: none).
        """
        self.add_state(step.obs, step.snapshot)
        self.actions.append(expert_action)
        self.executed.append(step.action)
        self.perturbed.append(acted)
        self.brake_cause.append(BRAKE_CAUSES.index(cause or "none"))
        self.rewards.append(step.reward)
        self.term.append(step.terminated)
        self.trunc.append(step.truncated)

    def add_future(self, future: list, valid: list[bool], learner_drove: bool) -> None:
        """The expert's counterfactual future of the last row, and who drove it."""
        self.futures.append(future)
        self.future_valid.append(valid)
        self.learner_drove.append(learner_drove)

    def batch(self, labels: dict[str, np.ndarray], names: tuple[str, ...]):
        """The episode as :func:`expert.dataset.episode_batch` writes it."""
        return ds.episode_batch(
            np.stack(self.images) if self.images else None,
            np.stack(self.speed),
            np.stack(self.target_point),
            np.stack(self.actions),
            np.array(self.rewards),
            np.array(self.term),
            np.array(self.trunc),
            labels,
            names,
            np.stack(self.next_target_point),
        )


def _driver(cfg: CollectConfig, plan: EpisodePlan, env: gym.Env, expert, factory):
    """The agent that drives ``plan``: the (perturbed) expert, or the learner it labels."""
    from expert.onpolicy import MixedDriver

    dt = env.unwrapped.config.policy_dt
    if cfg.on_policy:
        learner = _learner(cfg, factory, dt)
        return MixedDriver(
            learner, expert, env, cfg.beta, np.random.default_rng([plan.seed, 2]), dt
        )
    perturber = Perturber(np.random.default_rng([plan.seed, 1]), dt) if plan.perturbed else None
    return PerturbedExpert(expert, perturber, env if cfg.counterfactual else None)


def drive_episode(
    cfg: CollectConfig, plan: EpisodePlan, record: bool = True, learner_factory=None
) -> tuple[dict, EpisodeBuffer | None]:
    """Drive ``plan`` with the expert or the learner; with ``record``, buffer each row.

    Returns ``(summary, buffer)``; the buffer holds the observations, actions and the
    snapshots (for the labeller), and with a learned driver each row's counterfactual future;
    ``None`` without ``record``.
    """
    from expert.autopilot import Autopilot

    env = episode_env(cfg, plan.env_options(cfg))
    expert = Autopilot(env.unwrapped.config.vehicle, env.unwrapped.config.policy_dt)
    driver = _driver(cfg, plan, env, expert, learner_factory)
    buf = EpisodeBuffer()

    def keep_row(step: Transition) -> None:
        acted = driver.learner_drove if cfg.on_policy else driver.in_spell
        buf.add_row(step, driver.expert_action, acted, expert.brake_cause)
        if cfg.on_policy or cfg.counterfactual:
            buf.add_future(driver.future, driver.future_valid, cfg.on_policy and acted)

    run = rollout(env, driver, seed=plan.seed, options={"town_seed": plan.town_seed},
                  max_steps=cfg.max_steps, on_step=keep_row if record else None)  # fmt: skip
    if record:
        buf.add_state(run.obs, env.unwrapped.snapshot())
    summary = _summary(cfg, plan, run, env.unwrapped.route)
    summary["events"] = env.unwrapped.events.outcomes()  # what the episode demonstrates
    return summary, (buf if record else None)


def _summary(cfg: CollectConfig, plan: EpisodePlan, run, route) -> dict:
    """What one driven episode did (its metadata in the dataset)."""
    terrain = cfg.terrain(plan.flat, plan.hills)
    return {
        "episode_id": plan.episode_id,
        "steps": run.steps,
        "drive_s": run.wall_s,
        "town_seed": plan.town_seed,
        "seed": plan.seed,
        "flat": plan.flat,
        "hard": plan.hard,
        "perturbed": plan.perturbed,
        "driver": cfg.driver,
        "max_grade": grade_bound(terrain["max_grade"], plan.flat),
        "relief": terrain["relief"],
        "route": {
            "lanes": ["|".join(map(str, k)) for k in route.lanes],
            "length": route.length,
            "targets": route.targets.round(3).tolist(),
        },
        "grades": run.grades(),
        "score": run.info["score"],
        "end_reason": run.info["end_reason"] or STEP_LIMIT,
    }


def label_recording(buf: EpisodeBuffer, dt: float, labeller: Labeller) -> dict[str, np.ndarray]:
    """Labels of every row of a recording.

    Expert rows take their future (t = 1..4) from the recording itself (the last 2 s marked
    invalid); on-policy rows (``buf.futures``) from the expert's counterfactual future of
    each row, which is the expert's own driving (``clean_future``); the final observation,
    which has no action, has no future.
    """
    snaps = buf.snaps
    rows = len(snaps)
    stride = int(round(LABEL_DT / dt))
    perturbed = np.array(buf.perturbed + [False], bool)
    counterfactual = bool(buf.futures)
    out = {
        name: np.zeros((rows, *shape), dtype) for name, (dtype, shape) in ds.LABEL_FIELDS.items()
    }
    for i, snap in enumerate(snaps):
        if counterfactual:
            last = i == rows - 1
            future = [snap] * H_Z if last else buf.futures[i]
            valid = [False] * H_Z if last else buf.future_valid[i]
            clean = not last
        else:
            idx = [i + stride * k for k in range(1, H_Z + 1)]
            valid = [j < rows for j in idx]
            future = [snaps[min(j, rows - 1)] for j in idx]
            clean = not perturbed[i : i + stride * H_Z + 1].any()
        lab = labeller.label(snap, future)
        for name in ("surface_ctrl", "height", "semantics", "waypoints"):
            out[name][i] = lab[name]
        out["label_valid"][i] = [1, *valid]
        out["clean_future"][i] = clean
        out["time"][i] = snap.time
        out["pitch"][i] = snap.ego.pitch
        out["roll"][i] = snap.ego.roll
        out["light_state"][i], out["light_distance"][i] = light_label(snap)
        out["path"][i] = route_path(snap)
    out["executed_action"][:-1] = np.array(buf.executed, np.float32)
    out["perturbed"][:-1] = perturbed[:-1]
    out["brake_cause"][:-1] = np.array(buf.brake_cause, np.uint8)
    if counterfactual:
        out["learner_drove"][:-1] = np.array(buf.learner_drove, np.uint8)
    return out


def record_episode(
    cfg: CollectConfig, plan: EpisodePlan, data_dir: str, learner_factory=None
) -> dict:
    """Record, label and write one episode of the plan (runs in a worker); its summary."""
    global _LABELLER
    if _LABELLER is None:
        _LABELLER = Labeller()
    t0 = time.perf_counter()
    summary, buf = drive_episode(cfg, plan, learner_factory=learner_factory)
    env = episode_env(cfg, plan.env_options(cfg))
    labels = label_recording(buf, env.unwrapped.config.policy_dt, _LABELLER)
    if workers.orphaned():  # the collector is gone: write nothing
        os._exit(1)
    batch = buf.batch(labels, ds.camera_names(env))
    meta = {
        "seed": plan.seed,
        "options": {"town_seed": plan.town_seed},
        **{k: v for k, v in summary.items() if k not in ("episode_id", "steps", "drive_s")},
    }
    ds.write_episode(Path(data_dir), plan.episode_id, batch, meta)
    summary["wall_s"] = time.perf_counter() - t0
    summary["frames"] = batch.num_rows - 1
    return summary
