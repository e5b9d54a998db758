"""``nmr collect``: record expert episodes, label them, write them as a Minari dataset.

A collection is a deterministic *plan*: episode ``k`` gets a town seed from the chosen split, an
episode seed, flat or graded terrain and whether it is perturbed, all drawn from ``--seed``.
Worker processes record episodes of the plan; each episode is labelled after it is recorded
(the labels of t = 1..4 need its future) and written atomically (:mod:`expert.dataset`).
Rerunning the same command skips finished episodes, so an interrupted collection resumes.

**Perturbations** (the CARLA data-collection trick for a robust clone): in a perturbed episode,
spells of :data:`SPELL_DURATION` seconds start at random (mean gap :data:`SPELL_GAP`) in which a
steering offset or a throttle/brake override is *executed*, while the recorded action stays the
expert's own, which is the correction back to the route.
"""

from __future__ import annotations

import ctypes
import fcntl
import os
import signal
import time
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from expert import dataset as ds
from expert.config import CollectConfig
from nmr_env.labels import BRAKE_CAUSES, H_Z, LABEL_DT, Labeller, light_label, route_path
from nmr_env.rollout import Transition, rollout
from nmr_env.suites import grade_bound

SPELL_GAP = 5.0  # mean time between perturbation spells [s]
SPELL_DURATION = (0.5, 1.2)  # range of spell lengths [s]
STEER_OFFSET = (0.06, 0.2)  # range of |steer| offsets [normalised]
SPEED_SHARE = 0.3  # share of spells that perturb speed instead of steering
#: Lock file in the data directory: each live worker holds it shared, a starting run exclusive.
WORKERS_LOCK = ".workers.lock"
#: Lock file in the data directory that one running collection holds exclusively.
RUN_LOCK = ".collect.lock"
STRAY_TIMEOUT = 10.0  # [s] a starting run waits for an earlier run's workers to end
PR_SET_PDEATHSIG = 1  # prctl option: the signal a process gets when its parent dies
_PARENT: int | None = None  # the collector's pid, in a worker process
_WORKER_LOCKS: list = []  # a worker's open lock files (held until it exits)


#: Fields of :class:`CollectConfig` added after the first datasets were collected.
NEW_PLAN_FIELDS = ("driver", "beta", "checkpoint_sha256", "counterfactual", "relief")


@dataclass(frozen=True)
class EpisodePlan:
    """One planned episode."""

    episode_id: int
    town_seed: int
    seed: int
    flat: bool
    perturbed: bool


def make_plan(cfg: CollectConfig) -> list[EpisodePlan]:
    """The deterministic list of episodes of ``cfg``."""
    rng = np.random.default_rng(cfg.seed)
    towns = cfg.town_seed_list()
    picks = rng.choice(towns, cfg.episodes, replace=cfg.episodes > len(towns))
    seeds = rng.integers(0, 2**31 - 1, cfg.episodes)
    flat = rng.random(cfg.episodes) < cfg.flat_fraction
    perturbed = rng.random(cfg.episodes) < cfg.perturb_fraction
    if cfg.on_policy:  # the learner's own errors are the perturbation
        perturbed[:] = False
    return [
        EpisodePlan(k, int(picks[k]), int(seeds[k]), bool(flat[k]), bool(perturbed[k]))
        for k in range(cfg.episodes)
    ]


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


_ENVS: dict[tuple, gym.Env] = {}


def _env(cfg: CollectConfig, flat: bool) -> gym.Env:
    """This process's environment for the terrain ``flat`` (made once, reused)."""
    import nmr_env  # noqa: F401  (registers the ids)

    key = (flat, cfg.max_grade, cfg.relief, cfg.route_length, cfg.cameras)
    if key not in _ENVS:
        _ENVS[key] = gym.make(
            "NMR-Graded-v0",
            flat=flat,
            max_grade=cfg.max_grade,
            relief=cfg.relief,
            route_length=cfg.route_length,
            cameras=cfg.cameras or None,
        )
    return _ENVS[key]


class PerturbedExpert:
    """The expert, its executed action perturbed in spells (:class:`Perturber`) when asked.

    An :class:`~nmr_env.rollout.Agent`; :attr:`expert_action` and :attr:`in_spell` tell what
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


ROW_FIELDS = ("actions", "executed", "perturbed", "brake_cause", "rewards", "term", "trunc")

#: A learned driver's factory: ``factory(dt=…)`` → an :class:`~nmr_env.rollout.Agent`
#: (picklable, so worker processes build their own; ``nmr_agent`` passes one in).
_LEARNERS: dict[tuple, Any] = {}


def _learner(cfg: CollectConfig, factory, dt: float):
    """This process's learned driver of ``cfg`` (built once by ``factory``, then reused)."""
    if factory is None:
        raise ValueError(f"driver {cfg.driver!r} needs a learner factory (nmr collect --driver)")
    key = (cfg.driver, cfg.checkpoint_sha256, dt)
    if key not in _LEARNERS:
        _LEARNERS[key] = factory(dt=dt)
    return _LEARNERS[key]


def drive_episode(
    cfg: CollectConfig, plan: EpisodePlan, record: bool = True, learner_factory=None
) -> tuple[dict, dict | None]:
    """Drive ``plan`` with the expert or the learner; with ``record``, keep each row's data.

    Returns ``(summary, recording)``; the recording holds the observations, actions and the
    snapshots (for the labeller), and with a learned driver each row's counterfactual future;
    ``None`` without ``record``.
    """
    from expert.autopilot import Autopilot
    from expert.onpolicy import MixedDriver

    env = _env(cfg, plan.flat)
    dt = env.unwrapped.config.policy_dt
    expert = Autopilot(env.unwrapped.config.vehicle, dt)
    if cfg.on_policy:
        learner = _learner(cfg, learner_factory, dt)
        rng = np.random.default_rng([plan.seed, 2])
        driver = MixedDriver(learner, expert, env, cfg.beta, rng, dt)
    else:
        perturber = Perturber(np.random.default_rng([plan.seed, 1]), dt) if plan.perturbed else None
        driver = PerturbedExpert(expert, perturber, env if cfg.counterfactual else None)
    rec: dict[str, list] = {
        k: [] for k in ("images", "speed", "target_point", "next_target_point", "snaps")
    }
    rec.update({k: [] for k in (*ROW_FIELDS, "futures", "future_valid", "learner_drove")})

    def keep_state(obs: dict, snap) -> None:
        rec["snaps"].append(snap)
        rec["speed"].append(obs["speed"])
        rec["target_point"].append(obs["target_point"])
        rec["next_target_point"].append(obs["next_target_point"])
        if "images" in obs:
            rec["images"].append(obs["images"])

    def keep_row(step: Transition) -> None:
        keep_state(step.obs, step.snapshot)
        cause = BRAKE_CAUSES.index(expert.brake_cause or "none")
        spell = driver.learner_drove if cfg.on_policy else driver.in_spell
        row = (driver.expert_action, step.action, spell, cause, step.reward)
        if cfg.on_policy or cfg.counterfactual:
            rec["futures"].append(driver.future)
            rec["future_valid"].append(driver.future_valid)
            rec["learner_drove"].append(cfg.on_policy and driver.learner_drove)
        for key, value in zip(ROW_FIELDS, (*row, step.terminated, step.truncated), strict=True):
            rec[key].append(value)

    run = rollout(
        env,
        driver,
        seed=plan.seed,
        options={"town_seed": plan.town_seed},
        max_steps=cfg.max_steps,
        on_step=keep_row if record else None,
    )
    if record:
        keep_state(run.obs, env.unwrapped.snapshot())
    route = env.unwrapped.route
    summary = {
        "episode_id": plan.episode_id,
        "steps": run.steps,
        "drive_s": run.wall_s,
        "town_seed": plan.town_seed,
        "seed": plan.seed,
        "flat": plan.flat,
        "perturbed": plan.perturbed,
        "driver": cfg.driver,
        "max_grade": grade_bound(cfg.max_grade, plan.flat),
        "relief": cfg.relief,
        "route": {
            "lanes": ["|".join(map(str, k)) for k in route.lanes],
            "length": route.length,
            "targets": route.targets.round(3).tolist(),
        },
        "grades": run.grades(),
        "score": run.info["score"],
        "end_reason": run.info["end_reason"] or "step_limit",
    }
    return summary, (rec if record else None)


def label_recording(rec: dict, dt: float, labeller: Labeller) -> dict[str, np.ndarray]:
    """Labels of every row of a recording.

    Expert rows take their future (t = 1..4) from the recording itself (the last 2 s marked
    invalid); on-policy rows (``rec["futures"]``) from the expert's counterfactual future of
    each row, which is the expert's own driving (``clean_future``); the final observation,
    which has no action, has no future.
    """
    snaps = rec["snaps"]
    rows = len(snaps)
    stride = int(round(LABEL_DT / dt))
    perturbed = np.array(rec["perturbed"] + [False], bool)
    counterfactual = bool(rec.get("futures"))
    out = {
        name: np.zeros((rows, *shape), dtype) for name, (dtype, shape) in ds.LABEL_FIELDS.items()
    }
    for i, snap in enumerate(snaps):
        if counterfactual:
            last = i == rows - 1
            future = [snap] * H_Z if last else rec["futures"][i]
            valid = [False] * H_Z if last else rec["future_valid"][i]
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
    out["executed_action"][:-1] = np.array(rec["executed"], np.float32)
    out["perturbed"][:-1] = perturbed[:-1]
    out["brake_cause"][:-1] = np.array(rec["brake_cause"], np.uint8)
    if counterfactual:
        out["learner_drove"][:-1] = np.array(rec["learner_drove"], np.uint8)
    return out


_LABELLER: Labeller | None = None


def record_episode(
    cfg: CollectConfig, plan: EpisodePlan, data_dir: str, learner_factory=None
) -> dict:
    """Record, label and write one episode of the plan (runs in a worker); its summary."""
    global _LABELLER
    if _LABELLER is None:
        _LABELLER = Labeller()
    t0 = time.perf_counter()
    summary, rec = drive_episode(cfg, plan, learner_factory=learner_factory)
    dt = _env(cfg, plan.flat).unwrapped.config.policy_dt
    labels = label_recording(rec, dt, _LABELLER)
    if _PARENT is not None and os.getppid() != _PARENT:  # orphaned: the collector is gone
        os._exit(1)
    batch = ds.episode_batch(
        np.stack(rec["images"]) if rec["images"] else None,
        np.stack(rec["speed"]),
        np.stack(rec["target_point"]),
        np.stack(rec["actions"]),
        np.array(rec["rewards"]),
        np.array(rec["term"]),
        np.array(rec["trunc"]),
        labels,
        ds.camera_names(_env(cfg, plan.flat)),
        np.stack(rec["next_target_point"]),
    )
    meta = {
        "seed": plan.seed,
        "options": {"town_seed": plan.town_seed},
        **{k: v for k, v in summary.items() if k not in ("episode_id", "steps", "drive_s")},
    }
    ds.write_episode(Path(data_dir), plan.episode_id, batch, meta)
    summary["wall_s"] = time.perf_counter() - t0
    summary["frames"] = batch.num_rows - 1
    return summary


def _ray_episodes(
    cfg: CollectConfig, todo: list[EpisodePlan], data_dir: str, workers: int, factory=None
):
    """Yield the summaries of ``todo`` recorded as Ray tasks, as they finish."""
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'nmr[ray]'") from None
    started = not ray.is_initialized()
    if started:
        address = os.environ.get("RAY_ADDRESS")
        kwargs = {} if address else {"num_cpus": workers}
        ray.init(include_dashboard=False, log_to_driver=False, **kwargs)
    task = ray.remote(num_cpus=1)(_ray_record)
    pending = [task.remote(cfg, p, data_dir, factory) for p in todo]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()


def _ray_record(cfg: CollectConfig, plan: EpisodePlan, data_dir: str, factory=None) -> dict:
    _worker_init()
    return record_episode(cfg, plan, data_dir, factory)


def _worker_init(data_dir: str | None = None, parent: int | None = None) -> None:
    """Set up a worker process: one thread (the workers are the parallelism), bound to its parent.

    With ``parent`` (the collector's pid), the worker asks the kernel to kill it when the parent
    dies (Linux ``PR_SET_PDEATHSIG``; elsewhere :func:`record_episode` checks the parent before
    writing), and holds a shared lock on the dataset's :data:`WORKERS_LOCK`, so that a rerun
    can tell (:func:`_wait_for_strays`) whether any worker of an earlier run still lives.
    """
    import cv2

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    cv2.setNumThreads(1)
    global _PARENT
    if parent is None:
        return
    _PARENT = parent
    _die_with_parent()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if data_dir is not None:
        _WORKER_LOCKS.append(_lock(Path(data_dir) / WORKERS_LOCK, fcntl.LOCK_SH))


def _die_with_parent() -> None:
    """Deliver SIGKILL to this process when its parent dies (Linux; a no-op elsewhere)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


def _lock(path: Path, mode: int, blocking: bool = True):
    """An open file holding ``flock`` ``mode`` on ``path``; ``None`` if non-blocking and taken."""
    path.parent.mkdir(parents=True, exist_ok=True)
    handle = open(path, "a+")  # noqa: SIM115  (held for the process's or the run's life)
    try:
        fcntl.flock(handle, mode | (0 if blocking else fcntl.LOCK_NB))
    except BlockingIOError:
        handle.close()
        return None
    return handle


def _wait_for_strays(data_dir: Path, timeout: float = STRAY_TIMEOUT) -> None:
    """Wait until no worker of an earlier run into ``data_dir`` lives.

    ``ValueError`` after ``timeout`` [s].
    """
    deadline = time.monotonic() + timeout
    while True:
        handle = _lock(data_dir / WORKERS_LOCK, fcntl.LOCK_EX, blocking=False)
        if handle is not None:
            handle.close()
            return
        if time.monotonic() > deadline:
            raise ValueError(
                f"{data_dir}: worker processes of an earlier collection still run "
                f"(they hold {WORKERS_LOCK}); end them, then rerun"
            )
        time.sleep(0.1)


def dataset_id_of(out: Path) -> str:
    """Minari dataset id of a collection directory: its name, with ``-v0`` if it has no version."""
    import re

    name = out.name
    return name if re.fullmatch(r".+-v\d+", name) else f"{name}-v0"


def prepare(out: Path, cfg: CollectConfig) -> tuple[Path, list[EpisodePlan], dict[int, dict], Any]:
    """Create or reopen the dataset at ``out``; the data dir, the plan, finished episodes, a lock.

    Reopening checks that the stored plan is the one of ``cfg`` (a resumed collection must be
    the same collection), takes the dataset's :data:`RUN_LOCK` (the returned open file; closing
    it releases the lock), waits for stray workers of an earlier run to end and removes what
    killed writers left behind.
    """
    data_dir = out / "data"
    plan = make_plan(cfg)
    wanted = asdict(cfg)
    if (data_dir / ds.METADATA).is_file():
        stored = ds.read_metadata(data_dir).get("nmr", {}).get("plan")
        if isinstance(stored, dict):  # plans stored before a field existed hold its default
            stored = {**{k: v for k, v in asdict(CollectConfig()).items() if k in NEW_PLAN_FIELDS},
                      **stored}  # fmt: skip
        if stored != wanted:
            diff = sorted(k for k in wanted if stored is None or stored.get(k) != wanted[k])
            raise ValueError(
                f"{out} holds a collection with other options ({', '.join(diff) or 'format'}); "
                "rerun with the same options to resume, or choose another --out"
            )
    else:
        if out.exists() and any(out.iterdir()) and not data_dir.exists():
            raise ValueError(f"{out} exists and is not an NMR dataset; choose another --out")
        probe = _env(cfg, False)
        ds.create_metadata(data_dir, dataset_id_of(out), probe, wanted)
    run_lock = _lock(data_dir / RUN_LOCK, fcntl.LOCK_EX, blocking=False)
    if run_lock is None:
        raise ValueError(f"{out}: another nmr collect is writing this dataset")
    try:
        _wait_for_strays(data_dir)
    except ValueError:
        run_lock.close()
        raise
    ds.remove_temporaries(data_dir)
    done = ds.finished_episodes(data_dir)
    ds.refresh_metadata(data_dir)
    return data_dir, plan, done, run_lock


BACKENDS = ("processes", "ray")


def _recorded(
    cfg: CollectConfig,
    todo: list[EpisodePlan],
    data_dir: Path,
    workers: int,
    backend: str,
    pool: bool | None,
    factory=None,
) -> Iterator[dict]:
    """Record the episodes ``todo``; yield each one's summary as it finishes.

    On Ray (``backend="ray"``), in this process (one worker, no ``pool``), or in ``workers``
    spawned processes bound to this one (:func:`_worker_init`).
    """
    if backend == "ray":
        yield from _ray_episodes(cfg, todo, str(data_dir), workers, factory)
        return
    if workers == 1 and not pool:
        for p in todo:
            yield record_episode(cfg, p, str(data_dir), factory)
        return
    init = (str(data_dir), os.getpid())
    ctx = get_context("spawn")
    with ProcessPoolExecutor(
        workers, mp_context=ctx, initializer=_worker_init, initargs=init
    ) as executor:
        pending = {executor.submit(record_episode, cfg, p, str(data_dir), factory) for p in todo}
        try:
            while pending:
                complete, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in complete:
                    yield f.result()
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def collect(
    out: Path,
    cfg: CollectConfig,
    workers: int | None = None,
    progress: bool = True,
    backend: str = "processes",
    pool: bool | None = None,
    learner_factory=None,
) -> dict:
    """Run (or resume) the collection ``cfg`` into ``out``; returns a summary of this run.

    With a learned driver (``cfg.driver``), ``learner_factory(dt=…)`` builds it in each worker
    (a picklable callable, e.g. a ``functools.partial`` of ``nmr_agent``'s ``make_agent``).

    ``backend="processes"`` runs ``workers`` local processes; ``"ray"`` runs the same episode
    tasks on a Ray cluster (``ray.init()``: the cluster of ``RAY_ADDRESS``, else a local one with
    ``workers`` CPUs); ``out`` must then be on a filesystem every node sees. ``pool`` forces
    (or avoids) worker processes; by default one worker records in this process.
    """
    from tqdm import tqdm

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")

    data_dir, plan, done, run_lock = prepare(out, cfg)
    todo = [p for p in plan if p.episode_id not in done]
    workers = max(1, min(workers or os.cpu_count() or 1, max(len(todo), 1)))
    bar = tqdm(
        total=len(plan),
        initial=len(plan) - len(todo),
        desc="collect",
        unit="ep",
        disable=not progress,
    )
    frames, summaries, t0 = 0, [], time.perf_counter()

    def finished(summary: dict) -> None:
        nonlocal frames
        frames += summary["frames"]
        summaries.append(summary)
        ds.refresh_metadata(data_dir)
        bar.update()
        bar.set_postfix(frames=frames, fps=f"{frames / (time.perf_counter() - t0):.1f}")

    try:
        for summary in _recorded(cfg, todo, data_dir, workers, backend, pool, learner_factory):
            finished(summary)
    finally:
        bar.close()
        ds.refresh_metadata(data_dir)
        run_lock.close()
    wall = time.perf_counter() - t0
    return {
        "out": str(out),
        "episodes_planned": len(plan),
        "episodes_recorded": len(summaries),
        "episodes_skipped": len(plan) - len(todo),
        "frames_recorded": frames,
        "frames_per_s": frames / wall if wall > 0 else 0.0,
        "wall_s": wall,
        "workers": workers,
        "driver": cfg.driver,
        "driving_score": float(
            np.mean([s["score"]["driving_score"] for s in summaries]) if summaries else np.nan
        ),
    }
