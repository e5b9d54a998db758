"""Training losses: ``η_PC·L1(control points) + η_Off·L1(offsets) + η_CE·CE(semantics)``.

The offset and class terms are averaged over all attention-field iterations; NMR adds the
arc-length supervision ``η_arc·L1(MLP(u, v | P*), quadrature on P*)`` on the true surface ``P*``.
With ``decision_heads``: ``η_light·CE(light state, class-weighted)``
``+ η_light_distance·L1(stop-line distance)`` (frames a light governs)
``+ η_brake·CE(brake cause, class-weighted)``.
With ``path_head``: ``+ η_path·L1(path offsets)`` at the path priors of frames with a ``path``
label, averaged over the iterations.
Offsets count only for queries whose label time has a waypoint (t ≥ 1, inside the episode, and
no perturbation acting on it).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from nmr_agent.training.config import LossWeights

DEFAULT_WEIGHTS = LossWeights()


def compute_losses(
    model, out: dict, batch: dict, weights: LossWeights = DEFAULT_WEIGHTS
) -> dict[str, torch.Tensor]:
    """The weighted loss terms and their sum ``total`` for one batch of ``model``'s outputs."""
    cfg, w = model.cfg, weights
    m = cfg.classes
    cls = batch["query_class"].reshape(-1)
    ce = torch.stack([F.cross_entropy(lg.reshape(-1, m), cls) for lg in out["logits"]]).mean()
    off = _masked_l1(out["offsets"], batch["offset_target_" + model.kind], batch["offset_mask"])
    terms = {"ce": w.eta_ce * ce, "off": w.eta_off * off}
    if cfg.path_head:
        path = _masked_l1(
            out["path_offsets"], batch["path_target_" + model.kind], batch["path_mask"]
        )
        terms["path"] = w.eta_path * path
    if model.kind == "nmr":
        terms["pc"] = w.eta_pc * (out["ctrl"] - batch["surface_ctrl"]).abs().mean()
        s_pred = model.arc_length(batch["arc_uv"], batch["surface_ctrl"])
        terms["arc"] = w.eta_arc * (s_pred - batch["arc_s"]).abs().mean()
    if cfg.decision_heads:
        light_ce = _weighted_ce(out["light_logits"], batch["light_state"], w.light_weights)
        terms["light"] = w.eta_light * light_ce
        governed = (batch["light_state"] > 0).float()
        dist = ((out["light_distance"] - batch["light_distance"]).abs() * governed).sum()
        terms["light_distance"] = w.eta_light_distance * dist / governed.sum().clamp_min(1.0)
        brake_ce = _weighted_ce(out["brake_logits"], batch["brake_cause"], w.brake_weights)
        terms["brake"] = w.eta_brake * brake_ce
    terms["total"] = sum(terms.values())
    return terms


def _weighted_ce(logits: torch.Tensor, labels: torch.Tensor, weights: tuple[float, ...]):
    """Cross-entropy of ``logits`` ``(B, C)`` against ``labels`` ``(B,)``, class-weighted.

    In float32 whatever the logits' precision; the mean is weighted by each frame's class weight.
    """
    w = torch.tensor(weights, dtype=torch.float32, device=logits.device)
    return F.cross_entropy(logits.float(), labels, weight=w)


def _masked_l1(per_iteration: torch.Tensor, target: torch.Tensor, mask: torch.Tensor):
    """Mean L1 [m] of per-iteration 2-D offsets ``(N, B, Q, 2)`` against ``target``.

    Over the queries ``mask`` ``(B, Q)`` selects (``target`` ``(B, Q, 2)``), averaged over the N
    iterations.
    """
    m = mask.float()[..., None]
    denom = m.sum().clamp_min(1.0) * 2
    return torch.stack([((o - target).abs() * m).sum() / denom for o in per_iteration]).mean()
