"""The NMR model and the planar-BEV baseline: same encoder, same attention field.

**NMR** predicts the road surface as a ``E × F`` Bézier net (an MLP, plus a linear path, on every
token reduced and flattened beside the tokens' mean, so it knows which camera saw what; a
residual on the flat regular net),
inverts every query point onto it with the declarative layer (:mod:`nmr_agent.model.declarative`),
maps the closest point's ``(u, v)`` to arc-length coordinates ``(s_u, s_v)`` with an MLP
conditioned on the surface, and predicts at every attention-field iteration the class of the
query point and the offset from it to the waypoint of time ``t`` in ``(s_u, s_v)`` [m] (with
``path_head``, also the offset to the route's path point of a path prior,
:func:`nmr_agent.driving.queries.path_queries`).

**Planar** (NEAT's coplanar design, the control): queries ``(x, y, t, x', y')`` on the ego plane,
no surface; class and offset in ``(x, y)`` [m].

Both split into :meth:`encode` (once per frame) and :meth:`query` (any number of points).
Coordinates are in the ego frame [m]; ``t`` is the label-time index 0..H_z.
"""

from __future__ import annotations

import torch
from torch import nn

from nmr_agent.model.attention_field import AttentionField, Fourier, mlp
from nmr_agent.model.config import MODELS, ModelConfig
from nmr_agent.model.decision import DecisionHeads
from nmr_agent.model.declarative import project
from nmr_agent.model.encoder import Encoder
from nmr_agent.model.projection import TokenSampler
from nmr_env import bezier

POS_SCALE = 24.0  # [m] plan coordinates are divided by this
POS_CENTRE_X = 16.0  # [m] centre of the ego region along X
Z_SCALE = 4.0  # [m] heights are divided by this
TARGET_CLIP = 3.0  # normalised route-target coordinates are clipped to ±this
#: The per-query heads: occupancy class logits, waypoint offsets, path offsets.
HEADS = frozenset({"logits", "offsets", "path_offsets"})


def _norm_xy(xy: torch.Tensor) -> torch.Tensor:
    return torch.stack([(xy[..., 0] - POS_CENTRE_X) / POS_SCALE, xy[..., 1] / POS_SCALE], -1)


class _Base(nn.Module):
    """Encoder, attention field and the per-iteration heads shared by both models."""

    kind = ""
    query_dims = 0
    coord_dims = 2  # dims of the coordinates the heads are conditioned on

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.sampler = TokenSampler(cfg) if cfg.projected_tokens else None
        extra = self.sampler.out_dim if self.sampler is not None else 0
        self.field = AttentionField(cfg, self.query_dims, extra)
        self.coords = Fourier(self.coord_dims, cfg.fourier_bands)
        width = cfg.hidden + self.coords.out_dim + 1
        self.decision = DecisionHeads(cfg) if cfg.decision_heads else None
        self.cls_head = mlp([width, cfg.hidden, cfg.classes])
        self.off_head = mlp([width, cfg.hidden, 2])
        self.path_head = mlp([width, cfg.hidden, 2]) if cfg.path_head else None
        # Per-class logit offsets of the decision rule: zeros in training, fitted afterwards on
        # training frames by ``nmr calibrate`` (:mod:`nmr_agent.training.calibration`). A buffer,
        # so it travels in the state dict and every consumer of the logits (eval, planner) sees it.
        self.register_buffer("class_bias", torch.zeros(cfg.classes))

    def _field(self, enc: dict, queries: torch.Tensor, points: torch.Tensor) -> list:
        """The attention field on the frame ``enc``'s tokens at normalised ``queries``.

        With ``projected_tokens`` it also reads the tokens (and ``enc["maps"]``) at the pixels of
        ``points`` ``(B, Q, 3)`` [m, ego frame].
        """
        tokens = enc["tokens"]
        extra = None
        if self.sampler is not None:
            extra = self.sampler(tokens, points, enc.get("maps"))
        return self.field(tokens, queries, extra)

    def _heads(
        self, field_out, coords: torch.Tensor, t: torch.Tensor, heads: frozenset[str] | None = None
    ) -> dict:
        """Per iteration the heads' outputs on the field's hidden states.

        ``heads`` (a subset of :data:`HEADS`) runs only those heads, on the last iteration only
        (the outputs keep their leading iteration axis, of length one): what the planner's step
        reads. ``None``: every head on every iteration (training, offline evaluation).
        """
        if heads is not None:
            if not heads <= HEADS:
                raise ValueError(f"heads must be a subset of {sorted(HEADS)}, got {sorted(heads)}")
            field_out = field_out[-1:]
        run = HEADS if heads is None else heads
        enc = self.coords(coords)
        tt = (t.float() / self.cfg.horizon)[..., None]
        logits, offsets, paths, attention = [], [], [], []
        for hidden, att in field_out:
            x = torch.cat([hidden, enc, tt], -1)
            if "logits" in run:
                logits.append(self.cls_head(x) + self.class_bias)
            if "offsets" in run:
                offsets.append(self.off_head(x) * POS_SCALE / 4)
            if self.path_head is not None and "path_offsets" in run:
                paths.append(self.path_head(x) * POS_SCALE / 4)
            attention.append(att)
        out: dict = {"attention": attention}
        if logits:
            out["logits"] = torch.stack(logits)  # (N, B, Q, M)
        if offsets:
            out["offsets"] = torch.stack(offsets)  # (N, B, Q, 2) [m]
        if paths:  # offsets to the path points of the path priors (meaningful only there)
            out["path_offsets"] = torch.stack(paths)  # (N, B, Q, 2) [m]
        return out

    @staticmethod
    def _target(target: torch.Tensor, dims: int) -> torch.Tensor:
        t = torch.cat(
            [_norm_xy(target[..., :2] + 0 * target[..., :2]), target[..., 2:3] / Z_SCALE], -1
        )
        return t[..., :dims].clamp(-TARGET_CLIP, TARGET_CLIP)

    def forward(self, images, speed, target, points, t) -> dict:
        """Encode and query in one call (training); see :meth:`encode` and :meth:`query`.

        With ``decision_heads`` the output also holds the frame's decision outputs.
        """
        enc = self.encode(images, speed)
        out = self.query(enc, target, points, t)
        return {**out, **enc.get("decision", {})}

    def _encoded(self, tokens: torch.Tensor, maps: list, local: torch.Tensor, **extra) -> dict:
        """The encoding of a frame: tokens, maps, ``extra`` and the decision outputs.

        The decision heads read the mixed ``tokens`` (with the speed) when
        :attr:`~nmr_agent.model.config.ModelConfig.decision_speed`, else the speed-free
        per-camera ``local`` tokens.
        """
        enc = {"tokens": tokens, "maps": maps, **extra}
        if self.decision is not None:
            enc["decision"] = self.decision(tokens if self.cfg.decision_speed else local)
        return enc

    def for_inference(self):
        """This model, in place, ready for the agent's step: eval mode, batch norms folded.

        The ResNet's batch norms go into its convolutions
        (:func:`~nmr_agent.model.resnet.fuse_batch_norm`); not for training.
        """
        from nmr_agent.model.resnet import fuse_batch_norm

        self.eval()
        fuse_batch_norm(self.encoder.backbone)
        return self

    def parameter_count(self) -> int:
        """Trainable parameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)


class NMRModel(_Base):
    """Surround images + speed → surface, semantics and waypoint offsets on the manifold."""

    kind = "nmr"
    query_dims = 7

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__(cfg)
        e, f = cfg.net_e, cfg.net_f
        prior = torch.zeros(e, f, 3)
        prior[..., :2] = torch.as_tensor(bezier.regular_net_xy(e, f), dtype=torch.float32)
        self.register_buffer("prior", prior, persistent=False)
        width = cfg.channels + cfg.tokens * cfg.surface_token_channels
        self.ctrl_reduce = nn.Linear(cfg.channels, cfg.surface_token_channels)
        self.ctrl_norm = nn.LayerNorm(width)
        # A linear path beside the MLP: it cannot die, so the surface loss always reaches the
        # encoder (without it the MLP's first GELU layer went all-negative in training).
        self.ctrl_linear = nn.Linear(width, e * f * 3)
        nn.init.zeros_(self.ctrl_linear.weight)
        nn.init.zeros_(self.ctrl_linear.bias)
        self.ctrl_head = mlp([width, cfg.hidden, cfg.hidden, e * f * 3], "gelu")
        nn.init.zeros_(self.ctrl_head[-1].weight)
        nn.init.zeros_(self.ctrl_head[-1].bias)
        self.arc_uv = Fourier(2, cfg.fourier_bands)
        self.arc_mlp = mlp([self.arc_uv.out_dim + e * f * 3, cfg.hidden, cfg.hidden, 2], "gelu")

    def encode(self, images: torch.Tensor, speed: torch.Tensor) -> dict:
        """Tokens, ResNet ``maps`` and the predicted surface ``ctrl`` ``(B, E, F, 3)`` [m]."""
        tokens, maps, local = self.encoder.encode(images, speed)
        return self._encoded(tokens, maps, local, ctrl=self.surface(tokens))

    def surface(self, tokens: torch.Tensor) -> torch.Tensor:
        """Control points ``(B, E, F, 3)`` [m, ego frame] from the tokens ``(B, S·P, C)``."""
        features = torch.cat([tokens.mean(1), self.ctrl_reduce(tokens).flatten(1)], -1)
        features = self.ctrl_norm(features)
        residual = self.ctrl_head(features) + self.ctrl_linear(features)
        return self.prior + residual.view(-1, self.cfg.net_e, self.cfg.net_f, 3)

    def arc_length(self, uv: torch.Tensor, ctrl: torch.Tensor) -> torch.Tensor:
        """``(s_u, s_v)`` [m] of parameters ``uv`` ``(B, Q, 2)`` on surfaces ``ctrl``.

        The MLP predicts the correction to the flat patch's arc lengths
        ``((u − u_ego)(Y_max − Y_min), (v − v_ego)(X_max − X_min))``.
        """
        flat = torch.stack(
            [
                (uv[..., 0] - bezier.U_EGO) * (bezier.Y_MAX - bezier.Y_MIN),
                (uv[..., 1] - bezier.V_EGO) * (bezier.X_MAX - bezier.X_MIN),
            ],
            -1,
        )
        shape = ((ctrl - self.prior) / Z_SCALE).flatten(1)[:, None, :].expand(-1, uv.shape[1], -1)
        return flat + self.arc_mlp(torch.cat([self.arc_uv(uv * 2 - 1), shape], -1))

    def query(
        self,
        enc: dict,
        target: torch.Tensor,
        points: torch.Tensor,
        t: torch.Tensor,
        heads: frozenset[str] | None = None,
    ) -> dict:
        """Query ``points`` ``(B, Q, 3)`` [m] at label times ``t`` ``(B, Q)``.

        Returns the surface ``ctrl``, the points' ``uv`` and arc lengths ``s`` ``(B, Q, 2)``,
        and per iteration ``logits`` ``(N, B, Q, M)``, ``offsets`` ``(N, B, Q, 2)`` in
        ``(s_u, s_v)`` [m] and the ``attention`` rows (``heads``: as :meth:`_heads`).
        """
        ctrl = enc["ctrl"]
        uv = project(points, ctrl, self.cfg.newton_iterations)
        s = self.arc_length(uv, ctrl)
        q = torch.cat(
            [
                _norm_xy(points[..., :2]),
                points[..., 2:3] / Z_SCALE,
                (t.float() / self.cfg.horizon)[..., None],
                self._target(target, 3)[:, None, :].expand(-1, points.shape[1], -1),
            ],
            -1,
        )
        out = self._heads(self._field(enc, q, points), s / POS_SCALE, t, heads)
        return {"ctrl": ctrl, "uv": uv, "s": s, **out}


class PlanarModel(_Base):
    """The planar-BEV baseline: queries on the ego plane, no surface."""

    kind = "planar"
    query_dims = 5

    def encode(self, images: torch.Tensor, speed: torch.Tensor) -> dict:
        """Tokens and the ResNet maps of ``projected_stages`` of a frame."""
        tokens, maps, local = self.encoder.encode(images, speed)
        return self._encoded(tokens, maps, local)

    def query(
        self,
        enc: dict,
        target: torch.Tensor,
        points: torch.Tensor,
        t: torch.Tensor,
        heads: frozenset[str] | None = None,
    ) -> dict:
        """Query plan ``points`` ``(B, Q, 2+)`` [m] (z ignored) at label times ``t`` ``(B, Q)``.

        Offsets are in ``(x, y)`` [m]; with ``projected_tokens`` the points are projected from
        the ego plane (``z = 0``); ``heads``: as :meth:`_heads`.
        """
        xy = _norm_xy(points[..., :2])
        plane = torch.cat([points[..., :2], torch.zeros_like(points[..., :1])], -1)
        q = torch.cat(
            [
                xy,
                (t.float() / self.cfg.horizon)[..., None],
                self._target(target, 2)[:, None, :].expand(-1, points.shape[1], -1),
            ],
            -1,
        )
        return self._heads(self._field(enc, q, plane), xy, t, heads)


def build_model(kind: str, cfg: ModelConfig) -> _Base:
    """``nmr`` or ``planar`` with config ``cfg``."""
    if kind == "nmr":
        return NMRModel(cfg)
    if kind == "planar":
        return PlanarModel(cfg)
    raise ValueError(f"unknown model {kind!r}; valid: {', '.join(MODELS)}")
