"""The iterative attention field (after NEAT): queries attend to the encoder's tokens.

For a query ``q`` (NMR: ``(x, y, z, t, x', y', z')``; planar: ``(x, y, t, x', y')``), iteration
``i`` pools the tokens with attention ``A_i`` (``A_0`` uniform), ``c_i = Σ_j A_i[j] Z_j``, runs
a shared MLP on ``(enc(q), c_i)`` (and, when given, per-query features that stay fixed over the
iterations: :mod:`nmr_agent.model.projection`'s tokens at the point's pixels) and outputs its hidden
state (for the heads) and the logits of ``A_{i+1}``. The weights are shared across the ``N``
iterations.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from nmr_agent.model.config import ModelConfig


class Fourier(nn.Module):
    """``x ↦ (x, sin(2^k π x), cos(2^k π x))`` for ``k < bands`` (inputs roughly in [−1, 1])."""

    def __init__(self, dims: int, bands: int) -> None:
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(bands)) * math.pi, persistent=False)
        self.out_dim = dims * (1 + 2 * bands)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(..., dims)`` → ``(..., out_dim)``."""
        arg = x[..., None] * self.freqs  # (..., dims, bands)
        return torch.cat([x, arg.sin().flatten(-2), arg.cos().flatten(-2)], -1)


ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "gelu": nn.GELU}


def mlp(sizes: list[int], activation: str = "relu") -> nn.Sequential:
    """Linear layers with ``activation`` (relu or gelu) between them, none after the last."""
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), ACTIVATIONS[activation]()]
    return nn.Sequential(*layers[:-1])


class AttentionField(nn.Module):
    """``(Z, q) →`` per iteration: hidden state ``(B, Q, hidden)`` and the attention used."""

    def __init__(self, cfg: ModelConfig, query_dims: int, extra_dims: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        self.encode = Fourier(query_dims, cfg.fourier_bands)
        width = self.encode.out_dim + cfg.channels + extra_dims
        self.trunk = mlp([width, cfg.hidden, cfg.hidden, cfg.hidden])
        # the trunk reads (encoded query, extra, pooled tokens); these columns read ``extra``
        self.extra_columns = slice(self.encode.out_dim, self.encode.out_dim + extra_dims)
        self.attend = nn.Linear(cfg.hidden, cfg.tokens)

    def forward(
        self, tokens: torch.Tensor, queries: torch.Tensor, extra: torch.Tensor | None = None
    ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Run the ``N`` iterations of the field for ``queries``.

        ``tokens`` ``(B, T, C)``, normalised ``queries`` ``(B, Q, query_dims)``, ``extra``
        ``(B, Q, extra_dims)`` or ``None`` (when built with ``extra_dims = 0``).

        Returns ``[(hidden_i, attention_i)]`` for ``i = 0..N-1``; ``attention_0`` is uniform and
        every attention row sums to one.
        """
        b, q = queries.shape[:2]
        n_tok = tokens.shape[1]
        attention = tokens.new_full((b, q, n_tok), 1.0 / n_tok)
        encoded = self.encode(queries)
        if extra is not None:
            encoded = torch.cat([encoded, extra], -1)
        out = []
        for i in range(self.cfg.iterations):
            pooled = attention @ tokens  # (B, Q, C)
            hidden = torch.relu(self.trunk(torch.cat([encoded, pooled], -1)))
            out.append((hidden, attention))
            if i + 1 < self.cfg.iterations:  # the last iteration's attention is never used
                attention = torch.softmax(self.attend(hidden), -1)
        return out
