"""The frame-level decision heads of both models: the governing light and the expert's brake.

One learned query attends over the frame's tokens (every camera, the narrow one included) and an
MLP reads it out into

* ``light_logits`` ``(B, 4)``: the state of the light governing the ego's lane within
  :data:`nmr_env.labels.LIGHT_RANGE` (:data:`~nmr_env.labels.LIGHT_CLASSES`: none, green,
  yellow, red);
* ``light_distance`` ``(B,)``: the route distance from the front bumper to its stop line [m],
  in ``[0, LIGHT_RANGE]``;
* ``brake_logits`` ``(B, 4)``: what the expert would brake or stay stopped for in this state
  (:data:`~nmr_env.labels.BRAKE_CAUSES`: none, red light, pedestrian, vehicle);
  ``1 − p(none)`` is the probability of a brake decision.

The tokens are the per-camera ones before the speed and the mixer, unless
``ModelConfig.decision_speed`` gives the heads the mixed tokens, which carry the speed (files
trained before the option). Supervised directly by the collector's privileged labels
(``light_state``, ``light_distance``, ``brake_cause``), so the controller's stop decision no
longer rests on counting query points.
"""

from __future__ import annotations

import torch
from torch import nn

from nmr_agent.model.attention_field import mlp
from nmr_agent.model.config import ModelConfig
from nmr_env.labels import BRAKE_CAUSES, LIGHT_CLASSES, LIGHT_RANGE


class DecisionHeads(nn.Module):
    """Tokens ``(B, T, C)`` → ``light_logits``, ``light_distance`` [m], ``brake_logits``."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.channels
        self.query = nn.Parameter(torch.randn(1, 1, c) * 0.02)
        self.attend = nn.MultiheadAttention(c, cfg.transformer_heads, batch_first=True)
        self.norm = nn.LayerNorm(c)
        self.lights, self.causes = len(LIGHT_CLASSES), len(BRAKE_CAUSES)
        self.out = mlp([c, cfg.hidden, self.lights + 1 + self.causes])

    def forward(self, tokens: torch.Tensor) -> dict[str, torch.Tensor]:
        """The decision outputs of each frame (see the module docstring)."""
        q = self.query.expand(tokens.shape[0], -1, -1)
        pooled, _ = self.attend(q, tokens, tokens, need_weights=False)
        y = self.out(self.norm(pooled[:, 0]))
        n = self.lights
        return {
            "light_logits": y[:, :n],
            "light_distance": torch.sigmoid(y[:, n]) * LIGHT_RANGE,
            "brake_logits": y[:, n + 1 :],
        }
