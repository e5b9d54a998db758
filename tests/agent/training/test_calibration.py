import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from nmr_agent.cli import app
from nmr_agent.model.checkpoint import load_checkpoint, save_checkpoint
from nmr_agent.model.config import preset
from nmr_agent.model.networks import build_model
from nmr_agent.training.calibration import class_ious, fit_class_bias

runner = CliRunner()


def test_class_ious_from_a_hand_counted_confusion():
    labels = np.array([0, 0, 1, 1, 1, 2])
    pred = np.array([0, 1, 1, 1, 0, 0])
    # class 0: TP 1, FP 2, FN 1 → 1/4; class 1: TP 2, FP 1, FN 1 → 2/4; class 2: TP 0 → 0/1
    assert class_ious(pred, labels, 4)[:3] == pytest.approx([0.25, 0.5, 0.0])
    assert np.isnan(class_ious(pred, labels, 4)[3])  # neither true nor predicted


def test_fit_undoes_a_known_shift_of_one_class():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 5, 50_000)
    logits = 2.0 * np.eye(5)[labels] + rng.normal(0, 1, (labels.size, 5))
    logits[:, 2] -= 1.0  # the head under-predicts class 2 by one logit
    fit = fit_class_bias(logits.astype(np.float32), labels.astype(np.uint8))
    bias = np.array(fit["class_bias"])
    assert bias[0] == 0.0  # the reference class
    # symmetric classes: the best rule shifts class 2 back up by 1, the others stay
    assert bias[2] == pytest.approx(1.0, abs=0.125)
    assert np.abs(bias[[1, 3, 4]]).max() <= 0.125
    assert fit["miou_after"] > fit["miou_before"] + 0.02


def test_class_bias_shifts_every_logit():
    cfg = preset("cpu").with_overrides(["tokens_per_image=4", "hidden=32"])
    torch.manual_seed(0)
    model = build_model("planar", cfg).eval()
    images = torch.rand(1, cfg.images_per_frame, cfg.image_height, cfg.image_width, 3)
    points, t = torch.rand(1, 5, 3) * 10, torch.zeros(1, 5, dtype=torch.long)
    with torch.no_grad():
        enc = model.encode(images, torch.ones(1, 1))
        base = model.query(enc, torch.zeros(1, 3), points, t)["logits"]
        model.class_bias.copy_(torch.tensor([0.0, 1.0, -0.5, 0.25, 2.0]))
        shifted = model.query(enc, torch.zeros(1, 3), points, t)["logits"]
    torch.testing.assert_close(shifted - base, model.class_bias.expand_as(base))
    assert torch.equal(build_model("planar", cfg).class_bias, torch.zeros(cfg.classes))


@pytest.mark.slow
def test_cli_calibrate_writes_offsets_that_eval_applies(tiny_dataset, tmp_path, cli_eval):
    args = ["train", "--model", "planar", "--data", str(tiny_dataset), "--val", "", "--out"]
    args += [str(tmp_path), "--batch-size", "4", "--max-steps", "2", "--workers", "0"]
    args += ["--set", "tokens_per_image=4", "--set", "hidden=64", "--run-name", "p"]
    assert runner.invoke(app, args).exit_code == 0
    src, out, fit_json = tmp_path / "p" / "model.pt", tmp_path / "cal.pt", tmp_path / "fit.json"
    result = runner.invoke(
        app, ["calibrate", "--ckpt", str(src), "--out", str(out), "--data", str(tiny_dataset),
              "--frames", "3", "--json", str(fit_json)]
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    fit = json.loads(fit_json.read_text())
    ckpt = load_checkpoint(out)
    assert ckpt["state_dict"]["class_bias"].tolist() == pytest.approx(fit["class_bias"])
    assert ckpt["calibration"]["frames"] == 3 and fit["miou_after"] >= fit["miou_before"]
    # eval on the same three frames pools the same cells: its IoUs are the fit's
    metrics = cli_eval(out, tiny_dataset, 3)
    for name, iou in fit["iou_after"].items():
        if iou is not None:
            assert metrics[f"iou_{name}"] == pytest.approx(iou, abs=1e-3), name
    # refused: writing over the source, and offsets fitted on data the model was not trained on
    same = runner.invoke(app, ["calibrate", "--ckpt", str(src), "--out", str(src)])
    assert same.exit_code != 0 and "--out" in same.output
    other = load_checkpoint(src)
    other["dataset_fingerprint"] = "another dataset"
    save_checkpoint(tmp_path / "other.pt", {k: v for k, v in other.items() if k != "format"})
    result = runner.invoke(
        app, ["calibrate", "--ckpt", str(tmp_path / "other.pt"), "--out", str(tmp_path / "x.pt"),
              "--data", str(tiny_dataset), "--frames", "1"]
    )  # fmt: skip
    assert result.exit_code == 2 and "training data" in result.output
