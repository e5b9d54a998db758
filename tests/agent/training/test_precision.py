import pytest
import torch
from typer.testing import CliRunner

from nmr_agent.cli import app
from nmr_agent.model.config import preset
from nmr_agent.model.networks import build_model
from nmr_agent.training import precision
from nmr_agent.training.config import TrainConfig
from nmr_agent.training.losses import compute_losses


def _batch(cfg, seed=0):
    g = torch.Generator().manual_seed(seed)
    b, q = 2, 24
    return {
        "images": torch.randint(0, 256, (b, cfg.images_per_frame, cfg.image_height,
                                         cfg.image_width, 3), generator=g, dtype=torch.uint8),
        "speed": torch.rand(b, 1, generator=g) * 8,
        "target": torch.randn(b, 3, generator=g) * 10,
        "points": torch.rand(b, q, 3, generator=g) * 30,
        "t": torch.randint(0, cfg.horizon + 1, (b, q), generator=g),
        "query_class": torch.randint(0, cfg.classes, (b, q), generator=g),
        "offset_target_nmr": torch.randn(b, q, 2, generator=g),
        "offset_target_planar": torch.randn(b, q, 2, generator=g),
        "offset_mask": torch.ones(b, q, dtype=torch.bool),
        "surface_ctrl": torch.randn(b, cfg.net_e, cfg.net_f, 3, generator=g) * 0.3,
        "arc_uv": torch.rand(b, 8, 2, generator=g),
        "arc_s": torch.rand(b, 8, 2, generator=g) * 20,
    }  # fmt: skip


def test_resolve_names_the_option_and_auto_follows_the_cpu():
    assert precision.resolve("auto") == ("bf16" if precision.native_bf16() else "fp32")
    assert precision.resolve("fp32") == "fp32"
    with pytest.raises(ValueError, match="precision"):
        precision.resolve("fp16")
    with pytest.raises(ValueError, match="precision"):
        TrainConfig(precision="half")
    bad = CliRunner().invoke(app, ["perf", "train", "--precision", "half"])
    assert bad.exit_code != 0 and "--precision" in bad.output


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_bf16_encoder_keeps_float32_outputs_and_gradients_close_to_float32(kind):
    cfg = preset("cpu").with_overrides(["decision_heads=false", "path_head=false"])  # as _batch
    torch.manual_seed(0)
    model = build_model(kind, cfg)
    b = _batch(cfg)
    inputs = (b["images"], b["speed"], b["target"], b["points"], b["t"])
    grads, outs = {}, {}
    for mode in ("fp32", "bf16"):
        assert precision.apply(model, mode) == mode
        model.zero_grad()
        out = model(*inputs)
        compute_losses(model, out, b)["total"].backward()
        outs[mode] = out
        grads[mode] = torch.cat(
            [p.grad.flatten() for p in model.parameters() if p.grad is not None]
        )
    for name in ("logits", "offsets") + (("ctrl",) if kind == "nmr" else ()):
        assert outs["bf16"][name].dtype == torch.float32, name
    # bfloat16 rounds to ~3 significant digits: outputs and the gradient move little.
    diff = (outs["bf16"]["logits"] - outs["fp32"]["logits"]).abs().max()
    assert 0 < diff < 0.05
    cos = torch.nn.functional.cosine_similarity(grads["bf16"], grads["fp32"], dim=0)
    assert cos > 0.99
    assert model.encoder.compute_dtype == torch.bfloat16
    precision.apply(model, "fp32")
    assert model.encoder.compute_dtype is None
