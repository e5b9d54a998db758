"""A ResNet image backbone written with torch (no pretrained weights can be downloaded here)."""

from __future__ import annotations

import torch
from torch import nn


class BasicBlock(nn.Module):
    """Two 3×3 convolutions with batch norm and an identity (or 1×1 projection) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.short = None
        if stride != 1 or c_in != c_out:
            self.short = nn.Sequential(
                nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(N, c_in, H, W)`` → ``(N, c_out, H/stride, W/stride)``."""
        y = torch.relu_(self.bn1(self.conv1(x)))  # in place: nothing else reads these maps
        y = self.bn2(self.conv2(y))
        return torch.relu_(y + (x if self.short is None else self.short(x)))


class ResNet(nn.Module):
    """ResNet of :class:`BasicBlock` stages, output stride 16.

    ``layers=(3, 4, 6, 3)`` with widths 64…512 is ResNet-34 (the stem's max-pool is dropped
    for small images).

    Args:
        layers: blocks per stage.
        widths: channels per stage.
    """

    def __init__(self, layers: tuple[int, ...], widths: tuple[int, ...]) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, widths[0], 7, 2, 3, bias=False),
            nn.BatchNorm2d(widths[0]),
            nn.ReLU(inplace=True),
        )
        stages, c = [], widths[0]
        for i, (n, w) in enumerate(zip(layers, widths, strict=True)):
            stride = 1 if i == 0 else 2
            blocks = [BasicBlock(c, w, stride)]
            blocks += [BasicBlock(w, w, 1) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
            c = w
        self.stages = nn.Sequential(*stages)
        self.out_channels = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Images ``(N, 3, H, W)`` → features ``(N, C, H/16, W/16)``."""
        return self.forward_keeping(x, ())[0]

    def forward_keeping(
        self, x: torch.Tensor, keep: tuple[int, ...]
    ) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """:meth:`forward`, plus the output maps of stages ``keep`` (0-based), in stage order."""
        x, maps = self.stem(x), []
        for i, stage in enumerate(self.stages):
            x = stage(x)
            if i in keep:
                maps.append(x)
        return x, maps


def fuse_batch_norm(net: ResNet) -> ResNet:
    """Fold every eval-mode batch norm of ``net`` into the convolution before it, in place.

    For inference only (the agent's step): the fused network computes the same function up to
    float rounding, with one op less per convolution. Training must use the unfused network.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    if net.training:
        raise ValueError("fuse_batch_norm needs the network in eval mode")

    def fused(seq: nn.Sequential) -> None:
        seq[0], seq[1] = fuse_conv_bn_eval(seq[0], seq[1]), nn.Identity()

    fused(net.stem)
    for stage in net.stages:
        for block in stage:
            block.conv1, block.bn1 = fuse_conv_bn_eval(block.conv1, block.bn1), nn.Identity()
            block.conv2, block.bn2 = fuse_conv_bn_eval(block.conv2, block.bn2), nn.Identity()
            if block.short is not None:
                fused(block.short)
    return net
