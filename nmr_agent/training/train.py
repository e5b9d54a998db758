"""``nmr train``: behaviour cloning of NMR or the planar baseline from an ``nmr collect`` dataset.

Deterministic given the seed and the thread count: the frame order of an epoch comes from a
generator seeded by ``(seed, epoch)``, the queries of a frame from ``(seed, epoch, index)``, and
the models have no dropout. So ``--resume`` continues exactly: it restores the model, AdamW, the
cosine schedule and the position in the epoch, and the run goes on as if it had not stopped.

Under ``torchrun`` (``WORLD_SIZE > 1``) it trains with DistributedDataParallel on gloo: each rank
takes its share of every epoch's permutation; rank 0 validates, logs and writes checkpoints.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
from pathlib import Path

import torch
import torch.distributed as dist

from nmr_agent.model.checkpoint import load_checkpoint, save_checkpoint
from nmr_agent.model.config import HEAD_FIELDS, ModelConfig
from nmr_agent.model.networks import build_model
from nmr_agent.training.config import LossWeights, TrainConfig
from nmr_agent.training.data import TrainingFrames, model_inputs
from nmr_agent.training.losses import compute_losses
from nmr_agent.training.precision import apply as apply_precision


def _plain(value):
    """Tuples and lists compare alike (a checkpoint may hold either)."""
    return list(value) if isinstance(value, (list, tuple)) else value


def _saved_option(saved: dict, key: str):
    """A checkpoint's training option ``key``, in today's form (one ``data`` string: a list)."""
    value = saved[key]
    return [value] if key == "data" and isinstance(value, str) else _plain(value)


def _lr_factor(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def _epoch_order(n: int, seed: int, epoch: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    return torch.randperm(n, generator=g)


class _Slice(torch.utils.data.Sampler):
    """The indices ``order[start::stride]`` (one rank's share of an epoch, from a step on)."""

    def __init__(self, order: torch.Tensor, start: int, stride: int) -> None:
        self.indices = order[start::stride].tolist()

    def __iter__(self):
        return iter(self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def _ddp() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


RUN_FIELDS = ("out", "run_name")  # options that name the run, not what it computes


class _Run:
    """One training run's state: data, model, optimizer, schedule, logs; saves checkpoints.

    Every rank builds the same model and optimizer; only rank 0 writes (:meth:`save`, the logs).
    """

    def __init__(self, cfg: TrainConfig, rank: int, world: int) -> None:
        self.cfg, self.rank, self.world = cfg, rank, world
        self.dir = Path(cfg.out) / cfg.name
        self.last = self.dir / "last.pt"
        self.mcfg = cfg.model_config()
        self.weights = cfg.loss_weights()
        sampling = cfg.query_sampling()
        self.frames = TrainingFrames(cfg.data, self.mcfg, sampling, cfg.seed)
        self.val = TrainingFrames(cfg.val, self.mcfg, sampling, cfg.seed + 1) if cfg.val else None
        self.fingerprint = self.frames.fingerprint()
        if cfg.batch_size % world:
            raise ValueError(f"batch_size {cfg.batch_size} must be divisible by {world} ranks")
        self.per_rank = cfg.batch_size // world
        self.steps_per_epoch = len(self.frames) // cfg.batch_size
        if self.steps_per_epoch < 1:
            raise ValueError(
                f"{', '.join(cfg.data)}: {len(self.frames)} frames, fewer than one batch"
            )
        total = self.steps_per_epoch * cfg.epochs
        self.total = min(total, cfg.max_steps) if cfg.max_steps else total
        torch.manual_seed(cfg.seed)
        self.model = build_model(cfg.model, self.mcfg)
        if cfg.init:
            self._initialise(Path(cfg.init))
        self.precision = apply_precision(self.model, cfg.precision)
        self.opt = torch.optim.AdamW(self.model.parameters(), cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.LambdaLR(
            self.opt, lambda s: _lr_factor(s, self.total, cfg.warmup_steps)
        )
        self.step = 0
        self.writer = self.log = None

    def _initialise(self, path: Path) -> None:
        """Start from the weights of checkpoint ``path`` (fine-tuning): same model and config.

        The configs may differ in :data:`~nmr_agent.model.config.HEAD_FIELDS`, where the model
        adds a head the checkpoint lacks: only that head's weights may be missing.
        """
        ckpt = load_checkpoint(path, self.cfg.model)
        theirs = ModelConfig.from_dict(ckpt.get("config") or {}).to_dict()
        ours = self.mcfg.to_dict()
        diff = sorted(k for k, v in ours.items() if k not in HEAD_FIELDS and theirs.get(k) != v)
        if diff:
            raise ValueError(f"{path}: --init checkpoint has another model config ({diff})")
        result = self.model.load_state_dict(ckpt["state_dict"], strict=False)
        adds_head = self.mcfg.path_head and not theirs.get("path_head")
        missing = [k for k in result.missing_keys if not (adds_head and k.startswith("path_head."))]
        if missing or result.unexpected_keys:
            raise ValueError(
                f"{path}: --init checkpoint's weights do not fit the model "
                f"(missing {missing}, unexpected {result.unexpected_keys})"
            )

    def restore(self) -> None:
        """Continue from ``last.pt``: the same options and dataset, or ``ValueError``."""
        ckpt = load_checkpoint(self.last, self.cfg.model)
        saved = ckpt["train"]
        diff = sorted(
            k
            for k, v in dataclasses.asdict(self.cfg).items()
            if k not in RUN_FIELDS and (k not in saved or _saved_option(saved, k) != _plain(v))
        )
        if diff:
            raise ValueError(f"{self.last}: saved with other options ({', '.join(diff)})")
        if ckpt["dataset_fingerprint"] != self.fingerprint:
            raise ValueError(
                f"{self.last}: trained on other datasets than {', '.join(self.cfg.data)}"
            )
        self.model.load_state_dict(ckpt["state_dict"])
        self.opt.load_state_dict(ckpt["optimizer"])
        self.sched.load_state_dict(ckpt["scheduler"])
        self.step = int(ckpt["step"])

    def open_logs(self, resume: bool) -> None:
        """Rank 0: the run directory, ``config.json``, TensorBoard and ``metrics.csv``."""
        if self.rank:
            return
        from torch.utils.tensorboard import SummaryWriter

        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "config.json").write_text(json.dumps(dataclasses.asdict(self.cfg), indent=1))
        self.writer = SummaryWriter(str(self.dir / "tb"), purge_step=self.step if resume else None)
        self.log = _MetricLog(self.dir / "metrics.csv", keep_until=self.step if resume else 0)

    def record(self, values: dict) -> None:
        """Rank 0: log ``values`` at the current step (CSV and TensorBoard)."""
        if self.rank:
            return
        self.log.write(self.step, values)
        for k, v in values.items():
            self.writer.add_scalar(k, v, self.step)

    def save(self, path: Path, metrics: dict | None = None) -> None:
        """Rank 0: a checkpoint; with ``metrics`` the final model, else a resumable one."""
        if self.rank:
            return
        payload = {
            "model": self.cfg.model,
            "config": self.mcfg.to_dict(),
            "train": dataclasses.asdict(self.cfg),
            "dataset_fingerprint": self.fingerprint,
            "state_dict": self.model.state_dict(),
            "step": self.step,
        }
        if metrics is None:  # resumable
            payload["optimizer"] = self.opt.state_dict()
            payload["scheduler"] = self.sched.state_dict()
        else:
            payload["metrics"] = metrics
        save_checkpoint(path, payload)

    def loader(self) -> torch.utils.data.DataLoader:
        """This rank's batches of the current epoch, from the current step on."""
        cfg = self.cfg
        epoch, in_epoch = divmod(self.step, self.steps_per_epoch)
        self.frames.set_epoch(epoch)
        order = _epoch_order(len(self.frames), cfg.seed, epoch)
        order = order[: self.steps_per_epoch * cfg.batch_size]
        return torch.utils.data.DataLoader(
            self.frames,
            batch_size=self.per_rank,
            sampler=_Slice(order, in_epoch * cfg.batch_size + self.rank, self.world),
            num_workers=cfg.workers,
            drop_last=True,
        )


def train(
    cfg: TrainConfig, resume: bool = False, progress: bool = True, stop_after: int = 0
) -> dict:
    """Run (or resume) training; returns the final metrics. Writes into ``out/run_name``.

    ``stop_after`` > 0 stops (with a resumable checkpoint) once that many steps are done, as an
    interruption would; a ``KeyboardInterrupt`` also leaves a resumable checkpoint.
    """
    from tqdm import tqdm

    rank, world = _ddp()
    torch.set_num_threads(cfg.threads)
    run = _Run(cfg, rank, world)
    if resume:
        run.restore()
    elif run.last.exists():  # every rank refuses, so none waits for the others in DDP
        raise ValueError(f"{run.dir} already holds a run; pass --resume or another --run-name")
    net = torch.nn.parallel.DistributedDataParallel(run.model) if world > 1 else run.model
    run.open_logs(resume)
    bar = tqdm(
        total=run.total, initial=run.step, desc=f"train {cfg.name}", disable=not progress or rank
    )
    t_start, seen = time.perf_counter(), 0
    metrics: dict = {}
    try:
        while run.step < run.total:
            net.train()
            for batch in run.loader():
                terms = _optimize(run, net, batch)
                seen += cfg.batch_size
                rate = seen / (time.perf_counter() - t_start)
                bar.update()
                bar.set_postfix(loss=f"{terms['total'].item():.3f}", samples_s=f"{rate:.1f}")
                if run.step % cfg.log_every == 0:
                    row = {f"train/{k}": v.item() for k, v in terms.items()}
                    run.record({**row, "lr": run.sched.get_last_lr()[0], "samples_per_s": rate})
                if cfg.checkpoint_every and run.step % cfg.checkpoint_every == 0:
                    run.save(run.last)
                if stop_after and run.step >= stop_after:
                    run.save(run.last)
                    bar.close()
                    return {"step": run.step, "stopped": True}
                if run.step >= run.total or run.step % run.steps_per_epoch == 0:
                    break
            if rank == 0 and run.val is not None:
                metrics = validate(run.model, run.val, run.weights, cfg.val_frames, cfg.batch_size)
                run.record(metrics)
            run.save(run.last)
    except KeyboardInterrupt:
        run.save(run.last)
        raise
    bar.close()
    if rank == 0:
        metrics = {**metrics, "step": run.step, "wall_s": time.perf_counter() - t_start}
        _finish(run, metrics)
    if world > 1:
        dist.barrier()
    return metrics


def _optimize(run, net, batch: dict) -> dict:
    """One optimizer step of ``run`` on ``batch`` (``net``: the model, DDP-wrapped or not)."""
    terms = compute_losses(run.model, net(*model_inputs(batch)), batch, run.weights)
    run.opt.zero_grad(set_to_none=True)
    terms["total"].backward()
    run.opt.step()
    run.sched.step()
    run.step += 1
    return terms


def _finish(run, metrics: dict) -> None:
    """Write the run's final ``model.pt`` and ``metrics.json`` (rank 0); close its logs."""
    metrics["precision"] = run.precision
    run.save(run.dir / "model.pt", metrics)
    (run.dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    run.writer.close()


@torch.no_grad()
def validate(
    model, val: TrainingFrames, weights: LossWeights, max_frames: int, batch_size: int
) -> dict:
    """Mean validation loss terms over the first ``max_frames`` frames (fixed queries)."""
    model.eval()
    n = len(val) if not max_frames else min(max_frames, len(val))
    stride = max(1, len(val) // n)
    subset = torch.utils.data.Subset(val, list(range(0, len(val), stride))[:n])
    loader = torch.utils.data.DataLoader(subset, batch_size=batch_size)
    sums: dict[str, float] = {}
    count = 0
    for batch in loader:
        terms = compute_losses(model, model(*model_inputs(batch)), batch, weights)
        b = batch["speed"].shape[0]
        for k, v in terms.items():
            sums[f"val/{k}"] = sums.get(f"val/{k}", 0.0) + v.item() * b
        count += b
    model.train()
    return {k: v / max(count, 1) for k, v in sums.items()}


class _MetricLog:
    """``metrics.csv``: one row per logged step (``step, key, value``), resumable."""

    def __init__(self, path: Path, keep_until: int) -> None:
        self.path = path
        rows = []
        if keep_until and path.exists():
            with open(path) as f:
                rows = [r for r in csv.reader(f)][1:]
            rows = [r for r in rows if int(r[0]) <= keep_until]
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["step", "key", "value"])
            w.writerows(rows)

    def write(self, step: int, values: dict) -> None:
        """Append ``values`` at ``step``."""
        with open(self.path, "a", newline="") as f:
            w = csv.writer(f)
            for k, v in values.items():
                w.writerow([step, k, f"{float(v):.6g}"])
