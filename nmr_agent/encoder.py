"""The encoder ``E: R^{S×T×H×W×3} × R → R^{(S·T·P)×C}``: ResNet tokens + speed + position, mixed.

Every image goes through one shared ResNet; its feature map is pooled to ``P`` tokens and
projected to ``C`` channels; a linear embedding of the speed and a learned positional embedding
(one per camera, frame and token) are added; a transformer encoder mixes all ``S·T·P`` tokens.

In training, images go through the ResNet in channels-last layout (oneDNN's fast path on CPUs;
in inference it did not change the latency, so inference keeps the contiguous layout). With
:attr:`Encoder.compute_dtype` set to ``torch.bfloat16`` (mixed-precision training, see
:mod:`nmr_agent.precision`) the ResNet runs under autocast; its features are cast back to
float32, so the transformer (whose bfloat16 attention backward is slower on CPUs than float32's)
and everything downstream (attention field, surface, declarative layer) compute in float32.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from nmr_agent.config import ModelConfig
from nmr_agent.resnet import ResNet

#: ImageNet-style normalisation of the uint8 RGB input.
PIXEL_MEAN = (0.485, 0.456, 0.406)
PIXEL_STD = (0.229, 0.224, 0.225)
SPEED_SCALE = 10.0  # [m/s] speeds are divided by this before the embedding


class Encoder(nn.Module):
    """Images and speed → tokens ``Z`` ``(B, S·T·P, C)``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = ResNet(cfg.resnet_layers, cfg.resnet_widths, cfg.output_stride)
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
        self.register_buffer("mean", torch.tensor(PIXEL_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(PIXEL_STD).view(1, 3, 1, 1), persistent=False)
        #: dtype the ResNet computes in under autocast; ``None``: float32.
        self.compute_dtype: torch.dtype | None = None

    def forward(self, images: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Tokens of ``images`` ``(B, S·T, H, W, 3)`` and ``speed`` ``(B, 1)`` [m/s].

        Images are uint8 (or float in [0, 1]), frame-major with the present first.
        """
        return self.encode(images, speed)[0]

    def encode(
        self, images: torch.Tensor, speed: torch.Tensor
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """Tokens (as :meth:`forward`) and the present frame's maps of ``projected_stages``.

        The maps are the ResNet's, ``(B·S, C_k, H_k, W_k)`` each, float32, camera-minor.
        """
        b, n, h, w, _ = images.shape
        if n != self.cfg.cameras * self.cfg.frames:
            raise ValueError(
                f"images: expected S·T = {self.cfg.cameras}·{self.cfg.frames} images per sample "
                f"(cameras · frames), got {n}"
            )
        x = images.reshape(b * n, h, w, 3).permute(0, 3, 1, 2)
        x = x.float() / 255.0 if images.dtype == torch.uint8 else x.float()
        x = (x - self.mean) / self.std
        feat, maps = self._features(x, b)
        feat = F.adaptive_avg_pool2d(feat.float(), (self.side, self.side))  # (BN, C', s, s)
        tokens = self.project(feat.flatten(2).transpose(1, 2))  # (BN, P, C)
        tokens = tokens.reshape(b, n * tokens.shape[1], -1)
        tokens = tokens + self.position + self.speed(speed / SPEED_SCALE)[:, None, :]
        return self.mixer(tokens), [m.float() for m in maps]

    def _features(self, x: torch.Tensor, b: int) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """ResNet features of the normalised images ``x`` ``(B·T·S, 3, H, W)``, frame-major.

        Also the present frame's maps of ``projected_stages``. With ``past_frames_grad`` off,
        the earlier frames' images go through the ResNet without a graph (their features still
        feed the transformer; only the present's train it).
        """
        t, s = self.cfg.frames, self.cfg.cameras
        split = t > 1 and not self.cfg.past_frames_grad and torch.is_grad_enabled()
        if not split:
            feat, maps = self._backbone(x)
            present = [m.reshape(b, t * s, *m.shape[1:])[:, :s].flatten(0, 1) for m in maps]
            return feat, present
        x = x.reshape(b, t, s, *x.shape[1:])
        now, maps = self._backbone(x[:, 0].reshape(b * s, *x.shape[3:]))
        with torch.no_grad():
            past, _ = self._backbone(x[:, 1:].reshape(b * (t - 1) * s, *x.shape[3:]), ())
        feat = torch.cat(
            [now.reshape(b, 1, s, *now.shape[1:]), past.reshape(b, t - 1, s, *past.shape[1:])], 1
        )
        return feat.reshape(b * t * s, *now.shape[1:]), maps

    def _backbone(
        self, x: torch.Tensor, keep: tuple[int, ...] | None = None
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The ResNet's output and its maps of stages ``keep`` (default ``projected_stages``)."""
        if self.training:  # channels-last pays in training only (inference: same latency)
            x = x.contiguous(memory_format=torch.channels_last)
        dtype = self.compute_dtype
        with torch.autocast(x.device.type, dtype=dtype, enabled=dtype is not None):
            return self.backbone.forward_keeping(
                x, self.cfg.projected_stages if keep is None else keep
            )
