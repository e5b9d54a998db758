"""Model configuration: the architecture, one dataclass whose defaults are the shipped files'.

``cpu`` (the default, :class:`ModelConfig` as declared) is what ``nmr_agent/checkpoints/`` holds;
``paper`` has the paper's widths (ResNet-34, P = 64, C = 512). Every field is described by what
it does and its unit; how options scored is in ``docs/experiments.md``. How a model is trained
(loss weights, query sampling) is :class:`~nmr_agent.training.config.TrainConfig`'s.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from nmr_env.labels import CLASSES, H_Z

MODELS = ("nmr", "planar")
#: Options that were tried, did not ship and were removed, with the one value the code computes
#: now. A stored config (a checkpoint) may name them only with that value.
RETIRED: dict[str, object] = {
    "frames": 1,  # observed frames: the present only
    "frame_gap": 5,  # (unused with one frame)
    "past_frames_grad": True,  # (unused with one frame)
    "output_stride": 16,  # the ResNet's
    "surface_activation": "gelu",  # of NMR's surface MLPs
    "surface_head": "tokens",  # NMR's control points read every token
    "projected_heights": (0.0,),  # projected samples at the query point itself
    "target_switch": 0.0,  # the model reads the env's next target as is
}
#: Options that moved to the training run (:class:`~nmr_agent.training.config.TrainConfig`:
#: loss weights and query sampling); a stored config may still name them, and they are dropped
#: (the checkpoint's training record holds what a run used).
MOVED = (
    "eta_pc", "eta_off", "eta_ce", "eta_arc", "eta_light", "eta_light_distance", "eta_brake",
    "eta_path", "light_weights", "queries_per_class", "coverage", "edge_scale",
)  # fmt: skip
#: Options renamed, old name → new name (a stored config may name the old one).
RENAMED = {"cameras": "images_per_frame"}

#: Options added after checkpoints were stored, with the value those older files computed.
ADDED: dict[str, object] = {
    "narrow_camera": False,  # surround cameras only
    "signal_camera": False,  # no signal camera
    "decision_heads": False,  # no light-state / brake heads
    "decision_speed": True,  # the heads read the mixed tokens, speed included
    "path_head": False,  # no path
}
#: Fields that add a head to the model: ``--init`` may fine-tune a file without the head into
#: one with it (the new head starts from its initialisation; everything else is loaded).
HEAD_FIELDS = ("path_head",)


@dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of the NMR model and the planar-BEV baseline.

    Attributes:
        name: preset name, for the run name and checkpoints.
        images_per_frame: S, images the model reads per frame (with :attr:`narrow_camera`, the
            last is the narrow one); not the env's ``cameras``, its surround rig alone.
        narrow_camera: whether the images include the env's narrow forward camera, last
            (:attr:`nmr_env.config.EnvConfig.narrow_camera`); the others are the surround rig.
        signal_camera: whether the images include the env's signal camera, after the narrow
            camera (:attr:`nmr_env.config.EnvConfig.signal_camera`; needs
            :attr:`narrow_camera`).
        image_height: input image height [px].
        image_width: input image width [px].
        resnet_layers: residual blocks per ResNet stage (output stride 16).
        resnet_widths: channels per ResNet stage.
        tokens_per_image: P, tokens each image contributes (a square number: a √P × √P grid).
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
        newton_iterations: iterations of the declarative layer's forward solve (NMR).
        surface_token_channels: channels each token is reduced to before NMR's control-point
            MLP reads all of them, flattened in camera/token order beside their mean.
        projected_tokens: whether the attention field also reads, for every query point, the
            present mixed tokens sampled at the point's pixel in each camera that shows it
            (:mod:`nmr_agent.model.projection`; NMR projects its points at their surface
            height, planar from the ego plane).
        decision_heads: whether the model predicts, per frame, the governing light's state and
            stop-line distance and the expert's brake cause (:mod:`nmr_agent.model.decision`).
        decision_speed: whether the decision heads read the mixed tokens, which carry the speed,
            or (``False``) the per-camera tokens before the speed and the mixer, so the light
            state and the brake decision come from the images alone. Through the speed the
            heads learn the expert's motion for its cause (the copycat shortcut): v3's light
            head, reading the speed, called a red green when the car was fast far out or moving
            near the line, as the expert only ever was on green.
        projected_stages: ResNet stages (0-based) whose feature maps :attr:`projected_tokens`
            samples too, beside the tokens (stage 2 of the cpu preset: 64 channels at stride 8,
            a 12 × 16 map of a 96 × 128 image); each adds its width to the field's inputs.
        path_head: whether the attention field also predicts the route's lane centre ahead:
            from each of :data:`~nmr_env.labels.PATH_POINTS` prior points ``(k·Δ, 0)`` at
            ``t = 0`` (``Δ`` = :data:`~nmr_env.labels.PATH_SPACING`), the offset to the path
            point ``k·Δ`` along the route (the ``path`` label; in ``(s_u, s_v)`` on the surface
            for NMR, in ``(x, y)`` for planar). Spaced in distance, the path does not collapse
            onto the car when it slows, as the waypoints do (TransFuser++'s path checkpoints);
            the agent steers along it.
    """

    name: str = "cpu"
    images_per_frame: int = 5
    narrow_camera: bool = True
    signal_camera: bool = False
    image_height: int = 96
    image_width: int = 128
    resnet_layers: tuple[int, ...] = (1, 1, 1, 1)
    resnet_widths: tuple[int, ...] = (16, 32, 64, 96)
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
    newton_iterations: int = 3  # converged to last-bit steps after 2 on training queries
    surface_token_channels: int = 16
    projected_tokens: bool = True
    projected_stages: tuple[int, ...] = (2,)
    decision_heads: bool = True
    decision_speed: bool = False
    path_head: bool = True

    def __post_init__(self) -> None:
        if self.signal_camera and not self.narrow_camera:
            raise ValueError("signal_camera needs narrow_camera (the rig's order puts it first)")
        if self.surround_cameras < 1:
            raise ValueError(
                f"images_per_frame must count at least one surround camera, got "
                f"{self.images_per_frame}"
            )
        if self.token_side**2 != self.tokens_per_image:
            raise ValueError(f"tokens_per_image must be a square, got {self.tokens_per_image}")
        if self.channels % self.transformer_heads:
            raise ValueError("channels must be divisible by transformer_heads")
        if len(self.resnet_layers) != len(self.resnet_widths):
            raise ValueError("resnet_layers and resnet_widths must have the same length")
        stages = range(len(self.resnet_layers))
        if any(k not in stages for k in self.projected_stages):
            raise ValueError(
                f"projected_stages must name ResNet stages 0..{len(stages) - 1}, "
                f"got {self.projected_stages}"
            )
        if self.projected_stages and not self.projected_tokens:
            raise ValueError("projected_stages needs projected_tokens=true")
        for name in ("iterations", "newton_iterations", "surface_token_channels"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")

    @property
    def token_side(self) -> int:
        """Side of each image's square token grid, ``√P`` (rounded; ``P`` is checked square)."""
        return int(round(self.tokens_per_image**0.5))

    @property
    def surround_cameras(self) -> int:
        """Images per frame from the surround rig (all but the narrow and signal cameras)."""
        return self.images_per_frame - int(self.narrow_camera) - int(self.signal_camera)

    def views(self, images):
        """The images this model reads from ``images`` ``(..., S_env, H, W, 3)``.

        ``images`` come from an env or dataset with four surround cameras, then possibly the
        narrow camera, then possibly the signal camera. A model that reads fewer of them
        than the images hold reads its first :attr:`images_per_frame` (its cameras are a
        prefix of the rig's); ``ValueError`` when the images cannot be what the model was
        trained on.
        """
        n = images.shape[-4]
        if n == self.images_per_frame:
            return images
        extras = {1} if self.narrow_camera and not self.signal_camera else set()
        if not self.narrow_camera:
            extras = {1, 2}  # the narrow camera, the signal camera, or both
        if n - self.images_per_frame in extras:
            return images[..., : self.images_per_frame, :, :, :]
        kinds = " + the narrow camera" * self.narrow_camera + " + the signal camera" * (
            self.signal_camera
        )
        raise ValueError(
            f"images: the model reads {self.images_per_frame} images per frame "
            f"(surround{kinds}), got {n}"
        )

    @property
    def tokens(self) -> int:
        """S·P, the number of tokens the transformer mixes."""
        return self.images_per_frame * self.tokens_per_image

    def to_dict(self) -> dict:
        """Plain-dict form (for checkpoints)."""
        return dataclasses.asdict(self)

    def with_overrides(self, items: tuple[str, ...] | list[str]) -> ModelConfig:
        """A copy with ``field=value`` items applied (``tokens_per_image=36``, ``hidden=64``).

        Values are parsed as the field's type (tuples comma-separated: ``resnet_widths=16,32``;
        ``projected_stages=`` is the empty tuple);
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
                hint = ""
                if name in MOVED:
                    hint = f" (a training option now: nmr train --{name.replace('_', '-')})"
                elif name in RENAMED:
                    hint = f" (renamed {RENAMED[name]})"
                raise ValueError(f"unknown ModelConfig field {name!r} in override {item!r}{hint}")
            default = getattr(self, name)
            try:
                if isinstance(default, tuple):  # elements parse as the default's (int, float)
                    kind = type(default[0]) if default else int
                    value = tuple(kind(v) for v in text.split(",") if v.strip())  # "": ()
                elif isinstance(default, bool):
                    value = {"true": True, "false": False}[text.strip().lower()]
                else:
                    value = type(default)(text)
            except (ValueError, KeyError):
                kind = type(default).__name__
                raise ValueError(f"model override {name}: {text!r} is not of type {kind}") from None
            changes[name] = value
        return dataclasses.replace(self, **changes)

    def overrides_from(self, base: ModelConfig) -> tuple[str, ...]:
        """The ``FIELD=VALUE`` items that turn ``base`` into this config (``with_overrides``)."""

        def text(value) -> str:
            if isinstance(value, bool):
                return str(value).lower()
            if isinstance(value, tuple):
                return ",".join(map(repr, value))
            return repr(value) if isinstance(value, float) else str(value)

        return tuple(
            f"{f.name}={text(getattr(self, f.name))}"
            for f in dataclasses.fields(self)
            if f.name != "name" and getattr(self, f.name) != getattr(base, f.name)
        )

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """Inverse of :meth:`to_dict`; ``ValueError`` names an unknown, missing or retired option.

        A :data:`RETIRED` option is accepted with the value the code computes (configs stored
        before it was removed name it) and refused with any other; an :data:`ADDED` option a
        config lacks takes the value the code computed before it was added; a :data:`MOVED`
        option is dropped and a :data:`RENAMED` one takes its new name.
        """
        d = {RENAMED.get(k, k): tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        d = {**ADDED, **{k: v for k, v in d.items() if k not in MOVED}}
        for name, value in RETIRED.items():
            if name in d and d.pop(name) != value:
                raise ValueError(
                    f"the config was trained with the removed option {name}; this version "
                    f"computes only {name}={value!r}"
                )
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown ModelConfig field(s): {unknown}")
        missing = sorted(names - set(d))
        if missing:  # a default would silently change what an older file computed
            raise ValueError(f"the config lacks ModelConfig field(s) {missing}")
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
    ),
}


def preset(name: str) -> ModelConfig:
    """The preset called ``name``; ``ValueError`` naming the valid ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}") from None
