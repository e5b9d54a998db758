"""Options of a training run (``nmr train``): one frozen dataclass whose defaults are what ships.

Imports neither torch nor the simulator, so the CLI can build its options from it cheaply.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from nmr_agent.model.config import MODELS, ModelConfig, preset
from nmr_agent.training.paths import TRAIN_DATA, TRAIN_RUNS, VAL_DATA
from nmr_agent.training.precision import PRECISIONS
from nmr_env.labels import BRAKE_CAUSES, LIGHT_CLASSES

#: Query sampling of a run: edge-aware (:mod:`nmr_agent.training.sampling`) or the uniform
#: ablation.
SAMPLERS = ("edge", "uniform")


@dataclass(frozen=True)
class LossWeights:
    """The weights of the training loss terms (:func:`nmr_agent.training.losses.compute_losses`).

    Attributes:
        eta_pc: the control-point L1 [1/m] (NMR).
        eta_off: the waypoint-offset L1 [1/m].
        eta_ce: the semantic cross-entropy.
        eta_arc: the arc-length supervision [1/m] (NMR).
        eta_light: the light-state cross-entropy (decision heads).
        eta_light_distance: the stop-line distance L1, where a light governs [1/m].
        eta_brake: the brake-cause cross-entropy.
        eta_path: the path-offset L1 [1/m] (path head).
        light_weights: class weights of the light-state cross-entropy, in the order of
            :data:`~nmr_env.labels.LIGHT_CLASSES` (none, green, yellow, red): yellow lasts 2.5 s
            of a cycle and is about 1 % of the frames, and unweighted it was never predicted;
            green is about 7 % of the Hills mix's frames (red 44 %), and weighted 1 it was
            read as red (docs/experiments.md rows 77–78).
        brake_weights: class weights of the brake-cause cross-entropy, in the order of
            :data:`~nmr_env.labels.BRAKE_CAUSES` (none, red light, pedestrian, vehicle).
    """

    eta_pc: float = 1.0
    eta_off: float = 0.5
    eta_ce: float = 1.0
    eta_arc: float = 1.0
    eta_light: float = 1.0
    eta_light_distance: float = 0.05
    eta_brake: float = 1.0
    eta_path: float = 1.0
    light_weights: tuple[float, ...] = (1.0, 4.0, 8.0, 1.0)
    brake_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name.startswith("eta_") and not getattr(self, f.name) >= 0:
                raise ValueError(f"{f.name} must be >= 0, got {getattr(self, f.name)}")
        for name, classes in (("light_weights", LIGHT_CLASSES), ("brake_weights", BRAKE_CAUSES)):
            weights = getattr(self, name)
            if len(weights) != len(classes) or min(weights) <= 0:
                raise ValueError(
                    f"{name} must be {len(classes)} positive weights "
                    f"({', '.join(classes)}), got {weights}"
                )


@dataclass(frozen=True)
class QuerySampling:
    """How a frame's training queries are drawn (:mod:`nmr_agent.training.sampling`).

    Attributes:
        sampler: ``edge`` (edge-aware) or ``uniform``.
        queries_per_class: K, query points per class and frame.
        coverage: share of each class's K points drawn uniformly over the region.
        edge_scale: decay length of the edge-aware sampling weights [cells].
    """

    sampler: str = "edge"
    queries_per_class: int = 64
    coverage: float = 0.25
    edge_scale: float = 3.0

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if self.queries_per_class < 1:
            raise ValueError(f"queries_per_class must be >= 1, got {self.queries_per_class}")
        if not 0.0 <= self.coverage <= 1.0:
            raise ValueError(f"coverage must be in [0, 1], got {self.coverage}")
        if not self.edge_scale > 0:
            raise ValueError(f"edge_scale must be > 0, got {self.edge_scale}")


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
            (2 epochs, 3000 steps) are the shipped files' budget.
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
        queries_per_class: K, query points per class and frame (:class:`QuerySampling`).
        coverage: share of each class's K points drawn uniformly over the region.
        edge_scale: decay length of the edge-aware sampling weights [cells].
        eta_pc: loss weight of the control-point L1 [1/m] (NMR; :class:`LossWeights`).
        eta_off: loss weight of the waypoint-offset L1 [1/m].
        eta_ce: loss weight of the semantic cross-entropy.
        eta_arc: loss weight of the arc-length supervision [1/m] (NMR).
        eta_light: loss weight of the light-state cross-entropy (decision heads).
        eta_light_distance: loss weight of the stop-line distance L1 [1/m].
        eta_brake: loss weight of the brake-cause cross-entropy.
        eta_path: loss weight of the path-offset L1 [1/m] (path head).
        light_weights: class weights of the light-state cross-entropy (none, green, yellow,
            red).
        brake_weights: class weights of the brake-cause cross-entropy (none, red light,
            pedestrian, vehicle).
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
    max_steps: int = 3000
    val_frames: int = 512
    log_every: int = 20
    checkpoint_every: int = 200
    overrides: tuple[str, ...] = ()
    precision: str = "auto"
    init: str = ""
    queries_per_class: int = QuerySampling.queries_per_class
    coverage: float = QuerySampling.coverage
    edge_scale: float = QuerySampling.edge_scale
    eta_pc: float = LossWeights.eta_pc
    eta_off: float = LossWeights.eta_off
    eta_ce: float = LossWeights.eta_ce
    eta_arc: float = LossWeights.eta_arc
    eta_light: float = LossWeights.eta_light
    eta_light_distance: float = LossWeights.eta_light_distance
    eta_brake: float = LossWeights.eta_brake
    eta_path: float = LossWeights.eta_path
    light_weights: tuple[float, ...] = LossWeights.light_weights
    brake_weights: tuple[float, ...] = LossWeights.brake_weights

    def __post_init__(self) -> None:
        data = (self.data,) if isinstance(self.data, str) else tuple(self.data)
        object.__setattr__(self, "data", data)
        if not self.data:
            raise ValueError("data must name at least one dataset")
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        for name in ("light_weights", "brake_weights"):
            object.__setattr__(self, name, tuple(float(w) for w in getattr(self, name)))
        self.model_config()
        self.query_sampling()
        self.loss_weights()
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

    def query_sampling(self) -> QuerySampling:
        """How the run draws its queries."""
        names = [f.name for f in dataclasses.fields(QuerySampling)]
        return QuerySampling(**{k: getattr(self, k) for k in names})

    def loss_weights(self) -> LossWeights:
        """The run's loss weights."""
        return LossWeights(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(LossWeights)}
        )

    @property
    def name(self) -> str:
        """The run name."""
        return self.run_name or f"{self.model}-{self.preset}-{self.sampler}-s{self.seed}"
