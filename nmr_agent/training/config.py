"""Options of a training run (``nmr train``): one frozen dataclass whose defaults are what ships.

Imports neither torch nor the simulator, so the CLI can build its options from it cheaply.
"""

from __future__ import annotations

from dataclasses import dataclass

from nmr_agent.model.config import MODELS, ModelConfig, preset
from nmr_agent.training.paths import TRAIN_DATA, TRAIN_RUNS, VAL_DATA
from nmr_agent.training.precision import PRECISIONS

#: Query sampling of a run: edge-aware (:mod:`nmr_agent.training.sampling`) or the uniform
#: ablation.
SAMPLERS = ("edge", "uniform")


@dataclass(frozen=True)
class TrainConfig:
    """Options of a training run.

    Attributes:
        model: ``nmr`` or ``planar``.
        preset: model preset (``cpu`` or ``paper``).
        data: training dataset directories (several: trained on as one aggregate, e.g. the
            expert's data and DAgger's on-policy rounds).
        val: validation dataset directory (other towns); ``None`` (``--val ''``): none.
        out: directory that holds the run directories.
        run_name: the run's directory name; empty: ``{model}-{preset}-{sampler}-s{seed}``.
        epochs: passes over the training frames.
        batch_size: frames per step (over all ranks).
        lr: peak learning rate of AdamW.
        weight_decay: AdamW weight decay.
        warmup_steps: linear warm-up before the cosine decay.
        sampler: query sampling, ``edge`` or ``uniform``.
        seed: seeds the initialisation, the frame order and the queries.
        workers: DataLoader worker processes.
        threads: torch intra-op threads per process.
        max_steps: stop after this many optimizer steps (0: run all epochs). The defaults
            (2 epochs, 7000 steps) are the shipped files' budget.
        init: start from this checkpoint's weights (fine-tuning; same model and config),
            empty: from scratch.
        val_frames: validation frames evaluated per epoch (0: all).
        log_every: steps between logged training losses.
        checkpoint_every: steps between resumable checkpoints (0: once per epoch).
        overrides: ``FIELD=VALUE`` changes to the preset's :class:`ModelConfig` (the checkpoint
            holds the resulting config).
        precision: the encoder's compute precision in training, ``bf16`` (autocast), ``fp32``,
            or ``auto`` (``bf16`` on CPUs with native bfloat16); see
            :mod:`nmr_agent.training.precision`.
    """

    model: str = "nmr"
    preset: str = "cpu"
    data: tuple[str, ...] = (TRAIN_DATA,)
    val: str | None = VAL_DATA
    out: str = TRAIN_RUNS
    run_name: str = ""
    epochs: int = 2
    batch_size: int = 16
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    sampler: str = "edge"
    seed: int = 0
    workers: int = 1
    threads: int = 2
    max_steps: int = 7000
    val_frames: int = 512
    log_every: int = 20
    checkpoint_every: int = 200
    overrides: tuple[str, ...] = ()
    precision: str = "auto"
    init: str = ""

    def __post_init__(self) -> None:
        data = (self.data,) if isinstance(self.data, str) else tuple(self.data)
        object.__setattr__(self, "data", data)
        if not self.data:
            raise ValueError("data must name at least one dataset")
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        self.model_config()
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        for name in ("epochs", "batch_size", "threads", "log_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("workers", "max_steps", "val_frames", "checkpoint_every", "warmup_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if self.lr <= 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")

    def model_config(self) -> ModelConfig:
        """The preset with the overrides applied."""
        return preset(self.preset).with_overrides(self.overrides)

    @property
    def name(self) -> str:
        """The run name."""
        return self.run_name or f"{self.model}-{self.preset}-{self.sampler}-s{self.seed}"
