"""Training losses: ``η_PC·L1(control points) + η_Off·L1(offsets) + η_CE·CE(semantics)``.

The offset and class terms are averaged over all attention-field iterations; NMR adds the
arc-length supervision ``η_arc·L1(MLP(u, v | P*), quadrature on P*)`` on the true surface ``P*``.
Offsets count only for queries whose label time has a waypoint (t ≥ 1, inside the episode, and
no perturbation acting on it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from nmr_agent.model.config import ModelConfig


def compute_losses(model, out: dict, batch: dict, cfg: ModelConfig) -> dict[str, torch.Tensor]:
    """The weighted loss terms and their sum ``total`` for one batch."""
    m = cfg.classes
    cls = batch["query_class"].reshape(-1)
    ce = torch.stack([F.cross_entropy(lg.reshape(-1, m), cls) for lg in out["logits"]]).mean()
    target = batch["offset_target_" + model.kind]
    mask = batch["offset_mask"].float()[..., None]
    denom = mask.sum().clamp_min(1.0) * 2
    off = torch.stack([((o - target).abs() * mask).sum() / denom for o in out["offsets"]]).mean()
    terms = {"ce": cfg.eta_ce * ce, "off": cfg.eta_off * off}
    if model.kind == "nmr":
        terms["pc"] = cfg.eta_pc * (out["ctrl"] - batch["surface_ctrl"]).abs().mean()
        s_pred = model.arc_length(batch["arc_uv"], batch["surface_ctrl"])
        terms["arc"] = cfg.eta_arc * (s_pred - batch["arc_s"]).abs().mean()
    terms["total"] = sum(terms.values())
    return terms
