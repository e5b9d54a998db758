"""``nmr dagger``: rounds of on-policy collection, aggregation, fine-tuning and a closed-loop check.

DAgger (Ross et al. 2011) as Learning by Cheating's on-policy stage runs it, with our privileged
expert as the teacher. Round ``k`` = 1..N:

1. **collect**: the round ``k − 1`` driver (round 0: the starting checkpoint) drives
   ``episodes`` routes of the training towns while the expert labels every state it reaches
   with its counterfactual future (``nmr collect --driver``; a spell executes the expert's action
   with probability ``beta``) into ``{data_root}/{model}-dagger-r{k}``;
2. **train**: fine-tune the round ``k − 1`` weights on the aggregate: the expert's dataset and
   every round's on-policy data so far (the replay keeps the first rounds' states), in the run
   ``{out}/train/{model}-dagger-r{k}``;
3. **calibrate** the new weights on that aggregate (:mod:`nmr_agent.training.calibration`);
4. **bench**: the round's driver on ``routes`` routes of ``suite`` (test towns); round 0's DS
   is measured too, so the curve DS-vs-round starts at the starting checkpoint.

Every stage resumes (a finished stage's output is kept and reused; collection and training
resume mid-way), so rerunning the same command continues where it stopped. The curve is
written after every round to ``{out}/{model}-curve.json``.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from nmr_agent.training.paths import TRAIN_DATA, VAL_DATA
from nmr_env.suites import ROUTE_LENGTH, SUITE_ROUTES


@dataclass(frozen=True)
class DaggerConfig:
    """Options of ``nmr dagger``.

    Attributes:
        model: ``nmr`` or ``planar``.
        rounds: on-policy rounds.
        init: the round-0 checkpoint (empty: the shipped file of ``model``).
        expert_data: the expert's dataset the rounds aggregate with.
        val: the validation dataset of the fine-tuning runs.
        data_root: directory of the rounds' datasets.
        episodes: on-policy episodes collected per round.
        beta: probability that a spell executes the expert's action.
        episode_steps: cap on an on-policy episode's steps.
        route_length: length of the collected and the benchmarked routes [m].
        hills_fraction: share of the graded episodes collected in Hills towns
            (:class:`expert.config.CollectConfig`).
        hard_fraction: share of those driven in the hard protocol's world (its events).
        seed: the round-k collection draws its plan from ``seed + 10·k``.
        train_steps: optimizer steps of each round's fine-tuning.
        lr: peak learning rate of the fine-tuning.
        calibrate_frames: frames of the aggregate the calibration fits on.
        suite: the closed-loop check's suite.
        routes: routes of that check.
        out: directory of the round checkpoints, bench results and the curve.
        workers: processes for collection and bench (0: all cores).
        threads: torch intra-op threads of each round's fine-tuning (1 where two chains share
            the machine, as ``scripts/reproduce.sh`` runs them).
        bench: run the closed-loop check of every round (and of round 0); without it the
            rounds make their files only (reproducing a shipped file) and the curve has no DS.
    """

    model: str = "nmr"
    rounds: int = 1
    init: str = ""
    expert_data: str = TRAIN_DATA
    val: str = VAL_DATA
    data_root: str = "data"
    episodes: int = 6
    beta: float = 0.2
    episode_steps: int = 700
    route_length: float = ROUTE_LENGTH
    hills_fraction: float = 0.5
    hard_fraction: float = 0.5
    seed: int = 1
    train_steps: int = 1000
    lr: float = 3e-4
    calibrate_frames: int = 200
    suite: str = "graded"
    routes: int = SUITE_ROUTES
    out: str = "runs/dagger"
    workers: int = 0
    threads: int = 2
    bench: bool = True

    def __post_init__(self) -> None:
        from nmr_agent.model.config import MODELS

        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        for name in ("rounds", "episodes", "train_steps", "routes", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        for name in ("hills_fraction", "hard_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")

    def dataset(self, k: int) -> Path:
        """Round ``k``'s on-policy dataset."""
        return Path(self.data_root) / f"{self.model}-dagger-r{k}"

    def checkpoint(self, k: int) -> Path:
        """Round ``k``'s driver (round 0: the starting checkpoint)."""
        if k == 0:
            from nmr_agent.model.checkpoint import default_checkpoint

            return Path(self.init) if self.init else default_checkpoint(self.model)
        return Path(self.out) / f"{self.model}-r{k}.pt"

    def aggregate(self, k: int) -> list[Path]:
        """The data of round ``k``'s fine-tuning: the expert's, then rounds 1..``k``."""
        return [Path(self.expert_data), *(self.dataset(j) for j in range(1, k + 1))]

    def bench_json(self, k: int) -> Path:
        """Round ``k``'s closed-loop result."""
        return Path(self.out) / f"{self.model}-r{k}-{self.suite}.json"


def _log(message: str) -> None:
    print(f"[dagger {time.strftime('%H:%M:%S')}] {message}", flush=True)


def _bench(cfg: DaggerConfig, k: int) -> dict:
    """Round ``k``'s driver on the check suite (reused if already measured)."""
    from nmr_agent.evaluation.bench import Suite, run_suite
    from nmr_env.records import write_json_atomic

    path = cfg.bench_json(k)
    if path.is_file():
        return json.loads(path.read_text())
    _log(f"round {k}: bench {cfg.model} on {cfg.routes} {cfg.suite} routes")
    result = run_suite(
        Suite(cfg.suite, cfg.routes, route_length=cfg.route_length),
        cfg.model,
        str(cfg.checkpoint(k)),
        cfg.workers or None,
    )
    write_json_atomic(path, result)
    return result


def _collect(cfg: DaggerConfig, k: int) -> None:
    """Round ``k``'s on-policy data, driven by round ``k − 1``'s checkpoint (resumes)."""
    from expert.collect import collect
    from expert.config import CollectConfig
    from nmr_agent.driving.registry import learner_factory

    factory, sha = learner_factory(cfg.model, cfg.checkpoint(k - 1))
    ccfg = CollectConfig(
        episodes=cfg.episodes,
        town_seeds="train",
        seed=cfg.seed + 10 * k,
        max_steps=cfg.episode_steps,
        route_length=cfg.route_length,
        hills_fraction=cfg.hills_fraction,
        hard_fraction=cfg.hard_fraction,
        driver=cfg.model,
        beta=cfg.beta,
        checkpoint_sha256=sha,
    )
    _log(f"round {k}: collect {cfg.episodes} episodes driven by {cfg.checkpoint(k - 1)}")
    summary = collect(cfg.dataset(k), ccfg, cfg.workers or None, learner_factory=factory)
    _log(f"round {k}: {summary['frames_recorded']} new frames, {summary['frames_per_s']:.1f}/s")


def _train(cfg: DaggerConfig, k: int) -> Path:
    """Fine-tune round ``k − 1``'s weights on the aggregate; the run's ``model.pt``.

    The run keeps that file's model config (its preset and every field it changed). It lives
    under ``out``, so two chains of rounds with different ``out``s never share a run directory
    and never reuse each other's weights; a finished run under the same ``out`` is reused as
    it is.
    """
    from nmr_agent.model.checkpoint import load_checkpoint
    from nmr_agent.model.config import ModelConfig, preset
    from nmr_agent.training.config import TrainConfig
    from nmr_agent.training.train import train

    data = tuple(map(str, cfg.aggregate(k)))
    stored = ModelConfig.from_dict(load_checkpoint(cfg.checkpoint(k - 1), cfg.model)["config"])
    tcfg = TrainConfig(
        model=cfg.model,
        preset=stored.name,
        overrides=stored.overrides_from(preset(stored.name)),
        data=data,
        val=cfg.val,
        out=str(Path(cfg.out) / "train"),
        run_name=f"{cfg.model}-dagger-r{k}",
        max_steps=cfg.train_steps,
        lr=cfg.lr,
        init=str(cfg.checkpoint(k - 1)),
        threads=cfg.threads,
    )
    run_dir = Path(tcfg.out) / tcfg.name
    if (run_dir / "model.pt").is_file():
        return run_dir / "model.pt"
    _log(f"round {k}: fine-tune {tcfg.max_steps} steps on {', '.join(data)}")
    train(tcfg, resume=(run_dir / "last.pt").is_file())
    return run_dir / "model.pt"


def dagger(cfg: DaggerConfig) -> dict:
    """Run (or resume) the rounds of ``cfg``; the curve DS-vs-round (also written as JSON)."""
    from nmr_agent.training.calibration import calibrate
    from nmr_env.records import write_json_atomic

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    curve_path = out / f"{cfg.model}-curve.json"

    def point(k: int) -> dict:
        here = {"round": k, "checkpoint": str(cfg.checkpoint(k))}
        if not cfg.bench:
            return here
        s = _bench(cfg, k)["summary"]
        keys = ("driving_score", "route_completion", "infraction_score", "infractions_per_km")
        return {**here, **{x: s[x] for x in keys}, "end_reasons": s.get("end_reasons", {})}

    curve = {"config": asdict(cfg), "rounds": [point(0)]}
    write_json_atomic(curve_path, curve)
    for k in range(1, cfg.rounds + 1):
        _collect(cfg, k)
        model_pt = _train(cfg, k)
        if not cfg.checkpoint(k).is_file():
            _log(f"round {k}: calibrate")
            calibrate(model_pt, cfg.aggregate(k), cfg.calibrate_frames, cfg.checkpoint(k))
        curve["rounds"].append(point(k))
        write_json_atomic(curve_path, curve)
        if cfg.bench:
            _log(f"round {k}: DS {curve['rounds'][-1]['driving_score']:.1f}")
    return curve
