"""``nmr perf model``: latency of one closed-loop agent step, on one CPU thread.

One step = encoding the cameras and the speed, then the planner's two queries
(:func:`nmr_agent.driving.planner.plan`: the waypoint priors, then the path checks along the
planned trajectory; for NMR lifted onto the predicted surface and inverted by the declarative
layer).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from nmr_agent.driving.planner import plan
from nmr_agent.model.config import PRESETS, preset
from nmr_agent.model.networks import build_model
from nmr_env.records import machine


def step_latency(
    kind: str, preset_name: str, runs: int, warmup: int = 3, overrides: tuple[str, ...] = ()
) -> dict:
    """Median and spread of one agent step [ms] for a freshly initialised model.

    ``overrides`` are ``FIELD=VALUE`` changes to the preset (``ModelConfig.with_overrides``).
    """
    cfg = preset(preset_name).with_overrides(overrides)
    torch.manual_seed(0)
    model = build_model(kind, cfg)
    params = model.parameter_count()
    model.for_inference()  # as the agent runs it
    images = torch.randint(0, 256, (1, cfg.images_per_frame, cfg.image_height, cfg.image_width, 3))
    images = images.to(torch.uint8)
    speed = torch.tensor([[6.0]])
    target = torch.tensor([[25.0, 1.0, 0.5]])
    times = []
    with torch.inference_mode():
        for k in range(warmup + runs):
            t0 = time.perf_counter()
            enc = model.encode(images, speed)
            out = plan(model, enc, target, 6.0)
            if k >= warmup:
                times.append(time.perf_counter() - t0)
    ms = 1e3 * np.array(times)
    return {
        "latency_ms": float(np.median(ms)),
        "latency_p90_ms": float(np.percentile(ms, 90)),
        "params": params,
        "queries": int(9 * cfg.horizon + out["check_points"].shape[1]),
        "runs": runs,
    }


def measure_model(
    runs: int = 50,
    runs_paper: int = 10,
    overrides: tuple[str, ...] = (),
    presets: tuple[str, ...] = tuple(PRESETS),
) -> dict:
    """Latency and parameters of both models in each of ``presets``.

    ``overrides`` change every preset measured; ``runs_paper`` steps are timed for ``paper``
    (about 0.3 s each), ``runs`` for the others.
    """
    torch.set_num_threads(1)
    models = {
        kind: {
            p: step_latency(kind, p, runs_paper if p == "paper" else runs, overrides=overrides)
            for p in presets
        }
        for kind in ("nmr", "planar")
    }
    headline = {
        f"{prefix}latency_ms{'' if p == 'cpu' else '_' + p}": models[kind][p]["latency_ms"]
        for kind, prefix in (("nmr", ""), ("planar", "planar_"))
        for p in presets
    }
    return {
        "overrides": list(overrides),
        **headline,
        "models": models,
        "threads": torch.get_num_threads(),
        "machine": {**machine(), "torch": torch.__version__},
    }


def _training_rates(
    kind: str, cfg, precision: str, batches: list, later, steps: int, warmup: int
) -> tuple[float, float]:
    """Samples/s of ``kind`` on the in-memory ``batches``, and with one loader on ``later``."""
    from nmr_agent.training.data import model_inputs
    from nmr_agent.training.losses import compute_losses
    from nmr_agent.training.precision import apply as apply_precision

    torch.manual_seed(0)
    model = build_model(kind, cfg)
    apply_precision(model, precision)
    opt = torch.optim.AdamW(model.parameters(), 1e-3)
    batch_size = len(batches[0]["speed"])

    def step(batch):
        terms = compute_losses(model, model(*model_inputs(batch)), batch)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()

    for b in batches[:warmup]:
        step(b)
    t0 = time.perf_counter()
    for b in batches[warmup:]:
        step(b)
    memory = steps * batch_size / (time.perf_counter() - t0)
    it = iter(torch.utils.data.DataLoader(later, batch_size=batch_size, num_workers=1))
    for _ in range(warmup):
        step(next(it))
    t0 = time.perf_counter()
    for _ in range(steps):
        step(next(it))
    return memory, steps * batch_size / (time.perf_counter() - t0)


def measure_train(
    data: str,
    batch_size: int = 16,
    steps: int = 20,
    threads: int = 2,
    warmup: int = 3,
    overrides: tuple[str, ...] = (),
    precision: str = "auto",
) -> dict:
    """Training samples/s of both models (``cpu`` preset, with ``overrides``) on ``data``.

    The encoder computes in ``precision`` as ``nmr train --precision`` would
    (:mod:`nmr_agent.training.precision`); the figures record the resolved one.

    ``{kind}_samples_per_s`` times optimizer steps on batches already in memory (the loader is
    not the bottleneck); ``loader_samples_per_s`` is one loader process alone (decode + query
    sampling + targets); ``{kind}_samples_per_s_end_to_end`` trains with one loader worker
    beside the training threads, as ``nmr train`` does on this machine.
    """
    from nmr_agent.training.data import TrainingFrames
    from nmr_agent.training.precision import resolve as resolve_precision

    torch.set_num_threads(threads)
    cfg = preset("cpu").with_overrides(overrides)
    frames = TrainingFrames(data, cfg)
    order = torch.randperm(len(frames), generator=torch.Generator().manual_seed(0))
    n = batch_size * (steps + warmup)
    t0 = time.perf_counter()
    samples = [frames[int(i)] for i in order[:n]]
    loader_rate = n / (time.perf_counter() - t0)
    batches = [
        torch.utils.data.default_collate(samples[k : k + batch_size])
        for k in range(0, n, batch_size)
    ]
    out: dict = {
        "loader_samples_per_s": loader_rate,
        "batch_size": batch_size,
        "threads": threads,
        "overrides": list(overrides),
        "precision": resolve_precision(precision),
    }
    later = torch.utils.data.Subset(frames, order[n : n + n].tolist())
    for kind in ("nmr", "planar"):
        memory, end_to_end = _training_rates(kind, cfg, precision, batches, later, steps, warmup)
        out[f"{kind}_samples_per_s"] = memory
        out[f"{kind}_samples_per_s_end_to_end"] = end_to_end
    out["machine"] = {**machine(), "torch": torch.__version__}
    return out
