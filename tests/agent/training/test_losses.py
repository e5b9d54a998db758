from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F

from nmr_agent.training.config import LossWeights, TrainConfig
from nmr_agent.training.losses import compute_losses


def _decision_batch(causes):
    """A planar model's outputs and labels for ``len(causes)`` frames with decision heads."""
    torch.manual_seed(0)
    b, q = len(causes), 6
    model = SimpleNamespace(
        kind="planar", cfg=SimpleNamespace(classes=5, path_head=False, decision_heads=True)
    )
    out = {
        "logits": [torch.randn(b, q, 5)],
        "offsets": [torch.randn(b, q, 2)],
        "light_logits": torch.randn(b, 4),
        "light_distance": torch.rand(b) * 20,
        "brake_logits": torch.randn(b, 4),
    }
    batch = {
        "query_class": torch.randint(0, 5, (b, q)),
        "offset_target_planar": torch.randn(b, q, 2),
        "offset_mask": torch.ones(b, q, dtype=torch.bool),
        "light_state": torch.zeros(b, dtype=torch.long),
        "light_distance": torch.zeros(b),
        "brake_cause": torch.tensor(causes),
    }
    return model, out, batch


def test_the_brake_cross_entropy_weighs_each_cause_by_its_class_weight():
    causes = [0, 0, 0, 2, 3, 1]  # none ×3, a pedestrian, a vehicle, a red
    model, out, batch = _decision_batch(causes)
    per_frame = F.cross_entropy(out["brake_logits"], batch["brake_cause"], reduction="none")
    plain = compute_losses(model, out, batch)["brake"]
    assert plain.item() == pytest.approx(per_frame.mean().item(), rel=1e-6)
    w = torch.tensor([1.0, 1.0, 4.0, 4.0])[batch["brake_cause"]]
    weighted = compute_losses(model, out, batch, LossWeights(brake_weights=(1, 1, 4, 4)))["brake"]
    assert weighted.item() == pytest.approx((w * per_frame).sum().item() / w.sum().item(), rel=1e-6)


def test_brake_weights_are_one_positive_weight_per_cause():
    assert TrainConfig(brake_weights=[1, 1, 4, 4]).loss_weights().brake_weights == (1, 1, 4, 4)
    for bad in ((1, 1, 4), (1, 0, 1, 1)):
        with pytest.raises(ValueError, match="brake_weights must be 4 positive weights"):
            TrainConfig(brake_weights=bad)
