"""Model configuration: one dataclass, two presets (``paper`` and the default ``cpu``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from nmr_env.labels import CLASSES, H_Z

MODELS = ("nmr", "planar")
#: Values of fields added after checkpoints were first shipped, for configs that lack them.
LEGACY_DEFAULTS = {"surface_activation": "relu", "surface_head": "mean"}
SURFACE_HEADS = ("mean", "tokens")
#: Activations of NMR's surface MLPs (``attention_field.ACTIVATIONS`` maps them to modules).
SURFACE_ACTIVATIONS = ("relu", "gelu")
#: ResNet output strides the backbone can build (``ModelConfig.output_stride``).
OUTPUT_STRIDES = (8, 16)


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of the NMR model and the planar-BEV baseline.

    Attributes:
        name: preset name, for the run name and checkpoints.
        cameras: S, images per frame.
        frames: T, observed frames (1: the present only). With T > 1 the encoder also sees the
            surround images of the ``T − 1`` earlier frames :attr:`frame_gap` policy steps
            apart (motion parallax: the camera moves ~4 m in 0.5 s at town speeds), present
            first; at the start of an episode the earliest frame stands in for missing ones.
        frame_gap: policy steps (0.1 s each) between consecutive observed frames.
        past_frames_grad: whether training back-propagates through the ResNet on the earlier
            frames' images (off: they pass it without a graph, ~a third of its cost each).
        image_height: input image height [px].
        image_width: input image width [px].
        resnet_layers: residual blocks per ResNet stage.
        resnet_widths: channels per ResNet stage.
        output_stride: image pixels per feature-map cell of the ResNet, 16 or 8 (8: the last
            stage keeps the resolution, 12 × 16 features of a 96 × 128 image instead of 6 × 8,
            before they are pooled to the P tokens).
        tokens_per_image: P, tokens each image contributes (a square number). The cpu preset's
            36 (a 6 × 6 grid) is what the shipped files use; the first ones used 16.
        channels: C, token width.
        transformer_layers: encoder depth.
        transformer_heads: attention heads.
        hidden: width of the attention-field and head MLPs.
        iterations: N, attention-field iterations (shared weights).
        fourier_bands: frequency bands of the query encodings.
        net_e: E, control points across (u).
        net_f: F, control points along (v).
        classes: M, semantic classes.
        horizon: H_z, future label times.
        queries_per_class: K, sampled query points per class and frame in training.
        coverage: share of each class's K points drawn uniformly over the region.
        edge_scale: decay length of the edge-aware sampling weights [cells].
        eta_pc: weight of the control-point L1 loss [1/m].
        eta_off: weight of the waypoint-offset L1 loss [1/m].
        eta_ce: weight of the semantic cross-entropy.
        eta_arc: weight of the arc-length supervision [1/m].
        newton_iterations: iterations of the declarative layer's forward solve. The shipped NMR
            file uses 3 (on training queries the solve had converged to last-bit steps after
            2); the presets keep 8, what the earlier files ran.
        surface_activation: activation of NMR's control-point and arc-length MLPs, ``gelu`` or
            ``relu``. With ReLU the control-point head's second layer died (88–100 % of its units
            never active) and in 3 of 5 runs the surface stayed on the flat prior; configs saved
            before this field existed used ``relu``.
        surface_head: what NMR's control-point MLP reads: ``mean``, the mean of the encoder's
            tokens (where each token came from is lost), or ``tokens``, every token reduced to
            :attr:`surface_token_channels` channels and flattened in camera/token order, beside
            the mean, layer-normalised, into the MLP plus a linear path (an MLP alone died:
            its first GELU layer's inputs all went to about −10 within 2500 steps). The presets
            use ``tokens``, the shipped file's head: it met the height target and drove no worse
            than the mean-token file shipped before it (paired Graded DS +2.5 ± 5.1; README,
            *Training*), though two other tokens draws drove worse. Configs saved before this
            field existed used ``mean``.
        surface_token_channels: channels per token of the ``tokens`` surface head.
        projected_tokens: whether the attention field also reads, for every query point, the
            present frame's mixed tokens sampled at the point's pixel in each camera that shows
            it (:mod:`nmr_agent.projection`; NMR projects its points at their surface height,
            planar from the ego plane). Off in the presets and in configs saved before the field
            existed.
        projected_heights: heights [m] above each query point at which :attr:`projected_tokens`
            samples (a pillar, as BEVFormer's reference points; each height adds C + 1 inputs
            to the field). ``(0.0,)``, the point itself, in configs saved before the field
            existed.
        projected_stages: ResNet stages (0-based) whose present-frame feature maps
            :attr:`projected_tokens` samples too, beside the mixed tokens: finer than the
            ``√P × √P`` token grid (stage 2 of the cpu preset: 64 channels at stride 8, a 12 × 16
            map of a 96 × 128 image) but without the transformer's context. Each stage adds its
            width to the field's inputs per height. ``()``, none, in configs saved before the
            field existed.
    """

    name: str = "cpu"
    cameras: int = 4
    frames: int = 1
    frame_gap: int = 5
    past_frames_grad: bool = True
    image_height: int = 96
    image_width: int = 128
    resnet_layers: tuple[int, ...] = (1, 1, 1, 1)
    resnet_widths: tuple[int, ...] = (16, 32, 64, 96)
    output_stride: int = 16
    tokens_per_image: int = 36
    channels: int = 96
    transformer_layers: int = 2
    transformer_heads: int = 4
    hidden: int = 128
    iterations: int = 2
    fourier_bands: int = 6
    net_e: int = 5
    net_f: int = 7
    classes: int = len(CLASSES)
    horizon: int = H_Z
    queries_per_class: int = 64
    coverage: float = 0.25
    edge_scale: float = 3.0
    eta_pc: float = 1.0
    eta_off: float = 0.5
    eta_ce: float = 1.0
    eta_arc: float = 1.0
    newton_iterations: int = 8
    surface_activation: str = "gelu"
    surface_head: str = "tokens"
    surface_token_channels: int = 16
    projected_tokens: bool = False
    projected_heights: tuple[float, ...] = (0.0,)
    projected_stages: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.token_side**2 != self.tokens_per_image:
            raise ValueError(f"tokens_per_image must be a square, got {self.tokens_per_image}")
        if self.channels % self.transformer_heads:
            raise ValueError("channels must be divisible by transformer_heads")
        if len(self.resnet_layers) != len(self.resnet_widths):
            raise ValueError("resnet_layers and resnet_widths must have the same length")
        if self.surface_activation not in SURFACE_ACTIVATIONS:
            raise ValueError(
                f"surface_activation must be one of {SURFACE_ACTIVATIONS}, "
                f"got {self.surface_activation!r}"
            )
        if self.surface_head not in SURFACE_HEADS:
            raise ValueError(
                f"surface_head must be one of {SURFACE_HEADS}, got {self.surface_head!r}"
            )
        if self.surface_token_channels < 1:
            raise ValueError(
                f"surface_token_channels must be >= 1, got {self.surface_token_channels}"
            )
        if self.frames < 1 or self.frame_gap < 1:
            raise ValueError(
                f"frames and frame_gap must be >= 1, got {self.frames} and {self.frame_gap}"
            )
        if self.output_stride not in OUTPUT_STRIDES:
            raise ValueError(
                f"output_stride must be one of {OUTPUT_STRIDES}, got {self.output_stride}"
            )
        if not self.projected_heights:
            raise ValueError("projected_heights must hold at least one height")
        stages = range(len(self.resnet_layers))
        if any(k not in stages for k in self.projected_stages):
            raise ValueError(
                f"projected_stages must name ResNet stages 0..{len(stages) - 1}, "
                f"got {self.projected_stages}"
            )
        if self.projected_stages and not self.projected_tokens:
            raise ValueError("projected_stages needs projected_tokens=true")
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")

    @property
    def frame_lags(self) -> tuple[int, ...]:
        """Policy steps back of each observed frame, present first: ``(0, gap, 2·gap, …)``."""
        return tuple(k * self.frame_gap for k in range(self.frames))

    @property
    def token_side(self) -> int:
        """Side of each image's square token grid, ``√P`` (rounded; ``P`` is checked square)."""
        return int(round(self.tokens_per_image**0.5))

    @property
    def tokens(self) -> int:
        """S·T·P, the number of tokens the transformer mixes."""
        return self.cameras * self.frames * self.tokens_per_image

    def to_dict(self) -> dict:
        """Plain-dict form (for checkpoints)."""
        return dataclasses.asdict(self)

    def with_overrides(self, items: tuple[str, ...] | list[str]) -> ModelConfig:
        """A copy with ``field=value`` items applied (``tokens_per_image=36``, ``eta_pc=10``).

        Values are parsed as the field's type (tuples comma-separated: ``resnet_widths=16,32``);
        ``ValueError`` names an unknown field, a malformed item or a value of the wrong type.
        """
        names = {f.name for f in dataclasses.fields(self)}
        changes: dict = {}
        for item in items:
            name, sep, text = item.partition("=")
            name = name.strip()
            if not sep:
                raise ValueError(f"model override {item!r} is not FIELD=VALUE")
            if name not in names:
                raise ValueError(f"unknown ModelConfig field {name!r} in override {item!r}")
            default = getattr(self, name)
            try:
                if isinstance(default, tuple):  # elements parse as the default's (int, float)
                    kind = type(default[0]) if default else int
                    value = tuple(kind(v) for v in text.split(","))
                elif isinstance(default, bool):
                    value = {"true": True, "false": False}[text.strip().lower()]
                else:
                    value = type(default)(text)
            except (ValueError, KeyError):
                kind = type(default).__name__
                raise ValueError(f"model override {name}: {text!r} is not of type {kind}") from None
            changes[name] = value
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them.

        Fields missing from ``d`` take their :data:`LEGACY_DEFAULTS` value when they have one
        (what a checkpoint written before the field existed computed), else the default.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown ModelConfig field(s): {unknown}")
        d = {**LEGACY_DEFAULTS, **d}
        d = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**d)


PRESETS: dict[str, ModelConfig] = {
    "cpu": ModelConfig(),
    "paper": ModelConfig(
        name="paper",
        resnet_layers=(3, 4, 6, 3),  # ResNet-34
        resnet_widths=(64, 128, 256, 512),
        tokens_per_image=64,
        channels=512,
        transformer_layers=4,
        transformer_heads=8,
        hidden=256,
        queries_per_class=128,
    ),
}


def preset(name: str) -> ModelConfig:
    """The preset called ``name``; ``ValueError`` naming the valid ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}") from None
