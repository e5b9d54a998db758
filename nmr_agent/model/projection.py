"""Tokens at a query point's image: the rig's pinhole geometry as an input to the attention field.

With ``ModelConfig.projected_tokens`` on, every query point ``(X, Y, Z)`` [m, ego frame] is
projected through the surround rig (:class:`nmr_env.camera.CameraRig`, ``docs/design.md``: the
env's cameras, field of view and mount) into each camera; the present frame's mixed tokens of
that camera, laid out as their ``√P × √P`` grid over the image, are sampled bilinearly at the
pixel, and the samples of the cameras that show the point (in front of the near plane, inside
the image) are averaged. The attention field reads this beside its attention-pooled tokens, so
where a point lies in the images is given by geometry instead of learned from data alone. With
``ModelConfig.projected_stages`` the ResNet's finer feature maps of those stages are sampled at
the same pixels and concatenated to the tokens' channels.

NMR's points carry their height on the road surface (the true one in training, the predicted
one in evaluation and driving); the planar baseline projects its points on the ego plane
``Z = 0``, the coplanar assumption, so on a grade its points land on the wrong pixel rows.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from nmr_agent.model.config import ModelConfig
from nmr_env.camera import CameraRig
from nmr_env.config import EnvConfig


def model_rig(cfg: ModelConfig) -> CameraRig:
    """The surround rig the model's images come from.

    ``cfg``'s cameras and image size, the env's field of view (``EnvConfig.camera_fov_deg``) and
    the rig's mount (:class:`nmr_env.camera.CameraRig`).
    """
    env = dataclasses.replace(
        EnvConfig(),
        cameras=cfg.surround_cameras,
        narrow_camera=cfg.narrow_camera,
        signal_camera=cfg.signal_camera,
        camera_width=cfg.image_width,
        camera_height=cfg.image_height,
    )
    return CameraRig.of(env)


class TokenSampler(nn.Module):
    """``(tokens, points, maps) →`` ``(B, Q, C + ΣC_k + 1)``: features at the points' pixels.

    ``C`` channels of tokens, the ``C_k`` channels of each map of ``projected_stages`` (in stage
    order), and one that says whether any camera shows the point (1 / 0; the features are zeros
    where none does).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.side = cfg.token_side
        rig = model_rig(cfg)
        ego_to_cam = np.linalg.inv(rig.extrinsics())  # (S, 4, 4)
        self.register_buffer(
            "ego_to_cam", torch.tensor(ego_to_cam, dtype=torch.float32), persistent=False
        )
        self.register_buffer(
            "intrinsics", torch.tensor(rig.intrinsics(), dtype=torch.float32), persistent=False
        )
        self.near = float(rig.near)
        widths = sum(cfg.resnet_widths[k] for k in cfg.projected_stages)
        self.out_dim = cfg.channels + widths + 1

    def pixels(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Image coordinates of ``points`` ``(B, Q, 3)`` [m, ego frame] in every camera.

        Returns ``grid`` ``(B, Q, S, 2)``: ``(u / W, v / H)`` mapped to [−1, 1] (``grid_sample``'s
        convention; finite but meaningless where the point is behind the near plane), and
        ``shown`` ``(B, Q, S)``.
        """
        rot, trans = self.ego_to_cam[:, :3, :3], self.ego_to_cam[:, :3, 3]
        cam = torch.einsum("sij,bqj->bqsi", rot, points) + trans  # (B, Q, S, 3)
        depth = cam[..., 2]
        front = depth > self.near
        safe = torch.where(front, depth, torch.ones_like(depth))
        k = self.intrinsics  # (S, 3, 3)
        u = (k[:, 0, 0] * cam[..., 0] / safe + k[:, 0, 2]) / self.cfg.image_width
        v = (k[:, 1, 1] * cam[..., 1] / safe + k[:, 1, 2]) / self.cfg.image_height
        grid = torch.stack([u, v], -1) * 2 - 1
        shown = front & (grid.abs() <= 1).all(-1)
        return grid, shown

    def forward(
        self, tokens: torch.Tensor, points: torch.Tensor, maps: list[torch.Tensor] | None = None
    ) -> torch.Tensor:
        """Sample ``tokens`` ``(B, S·T·P, C)`` and ``maps`` at ``points`` ``(B, Q, 3)``.

        ``tokens``: in camera order; ``maps``: ``Encoder.encode``'s stage maps,
        ``(B·S, C_k, H_k, W_k)`` each.
        """
        b, q = points.shape[:2]
        s, p = self.cfg.images_per_frame, self.cfg.tokens_per_image
        c = tokens.shape[-1]
        token_map = tokens[:, : s * p].reshape(b * s, self.side, self.side, c).permute(0, 3, 1, 2)
        grids = [token_map, *(maps or [])]
        grid, shown = self.pixels(points)
        # contiguous: grid_sample reads a strided grid some 10x slower on CPUs
        grid = grid.permute(0, 2, 1, 3).reshape(b * s, q, 1, 2).contiguous()
        feat = torch.cat(
            [
                F.grid_sample(m, grid, mode="bilinear", padding_mode="border", align_corners=False)
                for m in grids
            ],
            1,
        )
        feat = feat.reshape(b, s, feat.shape[1], q).permute(0, 3, 1, 2)  # (B, Q, S, C…)
        w = shown.to(feat.dtype)
        count = w.sum(-1, keepdim=True)
        pooled = (feat * w[..., None]).sum(2) / count.clamp(min=1.0)
        return torch.cat([pooled, (count > 0).to(feat.dtype)], -1)  # (B, Q, C… + 1)
