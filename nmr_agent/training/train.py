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

from nmr_agent.model.checkpoint import (
    dataset_fingerprint,
    load_checkpoint,
    save_checkpoint,
)
from nmr_agent.model.networks import build_model
from nmr_agent.training.config import TrainConfig
from nmr_agent.training.data import TrainingFrames, model_inputs
from nmr_agent.training.losses import compute_losses
from nmr_agent.training.precision import apply as apply_precision


def _plain(value):
    """Tuples and lists compare alike (a checkpoint may hold either)."""
    return list(value) if isinstance(value, (list, tuple)) else value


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
    run_dir = Path(cfg.out) / cfg.name
    mcfg = cfg.model_config()
    frames = TrainingFrames(cfg.data, mcfg, cfg.sampler, cfg.seed)
    val = TrainingFrames(cfg.val, mcfg, cfg.sampler, cfg.seed + 1) if cfg.val else None
    fingerprint = dataset_fingerprint(frames.reader.metadata, frames.reader.episode_metadata)
    if cfg.batch_size % world:
        raise ValueError(f"batch_size {cfg.batch_size} must be divisible by {world} ranks")
    per_rank = cfg.batch_size // world
    steps_per_epoch = len(frames) // cfg.batch_size
    if steps_per_epoch < 1:
        raise ValueError(f"{cfg.data}: {len(frames)} frames, fewer than one batch")
    total = steps_per_epoch * cfg.epochs
    if cfg.max_steps:
        total = min(total, cfg.max_steps)

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.model, mcfg)
    compute = apply_precision(model, cfg.precision)
    opt = torch.optim.AdamW(model.parameters(), cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: _lr_factor(s, total, cfg.warmup_steps))
    step = 0
    last = run_dir / "last.pt"
    if resume:
        ckpt = load_checkpoint(last, cfg.model)
        saved = ckpt["train"]
        diff = sorted(
            k
            for k, v in dataclasses.asdict(cfg).items()
            if k not in RUN_FIELDS and (k not in saved or _plain(saved[k]) != _plain(v))
        )
        if diff:
            raise ValueError(f"{last}: saved with other options ({', '.join(diff)})")
        if ckpt["dataset_fingerprint"] != fingerprint:
            raise ValueError(f"{last}: trained on another dataset than {cfg.data}")
        model.load_state_dict(ckpt["state_dict"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        step = int(ckpt["step"])
    elif rank == 0 and last.exists():
        raise ValueError(f"{run_dir} already holds a run; pass --resume or another --run-name")
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model

    writer = log_rows = None
    if rank == 0:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1))
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(run_dir / "tb"), purge_step=step if resume else None)
        log_rows = _MetricLog(run_dir / "metrics.csv", keep_until=step if resume else 0)

    progress_state = {"step": step}

    def checkpoint(path: Path) -> None:
        if rank != 0:
            return
        save_checkpoint(
            path,
            {
                "model": cfg.model,
                "config": mcfg.to_dict(),
                "train": dataclasses.asdict(cfg),
                "dataset_fingerprint": fingerprint,
                "state_dict": model.state_dict(),
                "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(),
                "step": progress_state["step"],
            },
        )

    bar = tqdm(total=total, initial=step, desc=f"train {cfg.name}", disable=not progress or rank)
    t_start, seen = time.perf_counter(), 0
    metrics: dict = {}
    try:
        while step < total:
            epoch, in_epoch = divmod(step, steps_per_epoch)
            frames.set_epoch(epoch)
            order = _epoch_order(len(frames), cfg.seed, epoch)[: steps_per_epoch * cfg.batch_size]
            loader = torch.utils.data.DataLoader(
                frames,
                batch_size=per_rank,
                sampler=_Slice(order, in_epoch * cfg.batch_size + rank, world),
                num_workers=cfg.workers,
                drop_last=True,
            )
            net.train()
            for batch in loader:
                terms = compute_losses(model, net(*model_inputs(batch)), batch, mcfg)
                opt.zero_grad(set_to_none=True)
                terms["total"].backward()
                opt.step()
                sched.step()
                step += 1
                progress_state["step"] = step
                seen += cfg.batch_size
                rate = seen / (time.perf_counter() - t_start)
                bar.update()
                bar.set_postfix(loss=f"{terms['total'].item():.3f}", samples_s=f"{rate:.1f}")
                if rank == 0 and step % cfg.log_every == 0:
                    row = {f"train/{k}": v.item() for k, v in terms.items()}
                    row.update({"lr": sched.get_last_lr()[0], "samples_per_s": rate})
                    log_rows.write(step, row)
                    for k, v in row.items():
                        writer.add_scalar(k, v, step)
                if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                    checkpoint(last)
                if stop_after and step >= stop_after:
                    checkpoint(last)
                    bar.close()
                    return {"step": step, "stopped": True}
                if step >= total or step % steps_per_epoch == 0:
                    break
            if rank == 0 and val is not None:
                metrics = validate(model, val, mcfg, cfg.val_frames, cfg.batch_size)
                log_rows.write(step, metrics)
                for k, v in metrics.items():
                    writer.add_scalar(k, v, step)
            checkpoint(last)
    except KeyboardInterrupt:
        checkpoint(last)
        raise
    bar.close()
    if rank == 0:
        checkpoint(last)
        final = {k: v for k, v in metrics.items()}
        final.update({"step": step, "wall_s": time.perf_counter() - t_start, "precision": compute})
        payload = {
            "model": cfg.model,
            "config": mcfg.to_dict(),
            "train": dataclasses.asdict(cfg),
            "dataset_fingerprint": fingerprint,
            "state_dict": model.state_dict(),
            "step": step,
            "metrics": final,
        }
        save_checkpoint(run_dir / "model.pt", payload)
        (run_dir / "metrics.json").write_text(json.dumps(final, indent=1))
        writer.close()
        metrics = final
    if world > 1:
        dist.barrier()
    return metrics


@torch.no_grad()
def validate(model, val: TrainingFrames, cfg, max_frames: int, batch_size: int) -> dict:
    """Mean validation loss terms over the first ``max_frames`` frames (fixed queries)."""
    model.eval()
    n = len(val) if not max_frames else min(max_frames, len(val))
    stride = max(1, len(val) // n)
    subset = torch.utils.data.Subset(val, list(range(0, len(val), stride))[:n])
    loader = torch.utils.data.DataLoader(subset, batch_size=batch_size)
    sums: dict[str, float] = {}
    count = 0
    for batch in loader:
        terms = compute_losses(model, model(*model_inputs(batch)), batch, cfg)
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
