"""The encoder ``E: R^{S×H×W×3} × R → R^{(S·P)×C}``: ResNet tokens + speed + position, mixed.

Every image goes through one shared ResNet; its feature map is pooled to ``P`` tokens and
projected to ``C`` channels; a linear embedding of the speed and a learned positional embedding
(one per camera and token) are added; a transformer encoder mixes all ``S·T·P`` tokens.

In training, images go through the ResNet in channels-last layout (oneDNN's fast path on CPUs;
in inference it did not change the latency, so inference keeps the contiguous layout). With
:attr:`Encoder.compute_dtype` set to ``torch.bfloat16`` (mixed-precision training, see
:mod:`nmr_agent.training.precision`) the ResNet runs under autocast; its features are cast back to
float32, so the transformer (whose bfloat16 attention backward is slower on CPUs than float32's)
and everything downstream (attention field, surface, declarative layer) compute in float32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from nmr_agent.model.config import ModelConfig
from nmr_agent.model.resnet import ResNet

#: ImageNet-style normalisation of the uint8 RGB input.
PIXEL_MEAN = (0.485, 0.456, 0.406)
PIXEL_STD = (0.229, 0.224, 0.225)
SPEED_SCALE = 10.0  # [m/s] speeds are divided by this before the embedding


class Encoder(nn.Module):
    """Images and speed → tokens ``Z`` ``(B, S·T·P, C)``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = ResNet(cfg.resnet_layers, cfg.resnet_widths)
        self.side = cfg.token_side
        self.project = nn.Linear(self.backbone.out_channels, cfg.channels)
        self.speed = nn.Linear(1, cfg.channels)
        self.position = nn.Parameter(torch.zeros(1, cfg.tokens, cfg.channels))
        nn.init.normal_(self.position, std=0.02)
        layer = nn.TransformerEncoderLayer(
            cfg.channels,
            cfg.transformer_heads,
            dim_feedforward=2 * cfg.channels,
            dropout=0.0,
            batch_first=True,
            norm_first=True,
        )
        self.mixer = nn.TransformerEncoder(
            layer, cfg.transformer_layers, enable_nested_tensor=False
        )
        # (x − mean) / std as one multiply-add: x · gain + shift
        mean = torch.tensor(PIXEL_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(PIXEL_STD).view(1, 3, 1, 1)
        self.register_buffer("gain", 1.0 / std, persistent=False)
        self.register_buffer("gain_uint8", 1.0 / (255.0 * std), persistent=False)
        self.register_buffer("shift", -mean / std, persistent=False)
        #: dtype the ResNet computes in under autocast; ``None``: float32.
        self.compute_dtype: torch.dtype | None = None

    def forward(self, images: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Tokens of ``images`` ``(B, S, H, W, 3)`` and ``speed`` ``(B, 1)`` [m/s].

        Images are uint8 (or float in [0, 1]), in the rig's camera order.
        """
        return self.encode(images, speed)[0]

    def encode(
        self, images: torch.Tensor, speed: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor], torch.Tensor]:
        """Tokens (as :meth:`forward`), ResNet maps and speed-free per-camera tokens.

        The third output holds the per-camera tokens before the speed and the mixer
        (``(B, S·P, C)``: projected features plus the position embedding; they depend on the
        images alone). The maps, of ``projected_stages``, are ``(B·S, C_k, H_k, W_k)`` each,
        float32, camera-minor.
        """
        b, n, h, w, _ = images.shape
        if n != self.cfg.images_per_frame:
            raise ValueError(
                f"images: expected S = {self.cfg.images_per_frame} images per sample, got {n}"
            )
        x = images.reshape(b * n, h, w, 3).permute(0, 3, 1, 2)
        gain = self.gain_uint8 if images.dtype == torch.uint8 else self.gain
        x = torch.addcmul(self.shift, x.float(), gain)
        feat, maps = self._backbone(x)
        feat = F.adaptive_avg_pool2d(feat.float(), (self.side, self.side))  # (BS, C', s, s)
        tokens = self.project(feat.flatten(2).transpose(1, 2))  # (BS, P, C)
        local = tokens.reshape(b, n * tokens.shape[1], -1) + self.position
        tokens = local + self.speed(speed / SPEED_SCALE)[:, None, :]
        return self.mixer(tokens), [m.float() for m in maps], local

    def _backbone(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The ResNet's output on normalised images ``x`` and its maps of ``projected_stages``."""
        if self.training:  # channels-last pays in training only (inference: same latency)
            x = x.contiguous(memory_format=torch.channels_last)
        dtype = self.compute_dtype
        with torch.autocast(x.device.type, dtype=dtype, enabled=dtype is not None):
            return self.backbone.forward_keeping(x, self.cfg.projected_stages)
