import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from expert.reader import FrameReader
from nmr_agent.cli import app
from nmr_agent.evaluation.offline import near_region
from nmr_agent.model.checkpoint import (
    CheckpointError,
    load_checkpoint,
    model_from_checkpoint,
    save_checkpoint,
)
from nmr_agent.training.config import TrainConfig
from nmr_agent.training.data import TrainingFrames
from nmr_agent.training.train import train

runner = CliRunner()


def _cfg(data, out, **kw):
    base = dict(
        model="nmr", data=str(data), val=str(data), out=str(out), batch_size=4, epochs=2,
        workers=0, threads=1, val_frames=8, log_every=1, checkpoint_every=0, warmup_steps=2,
    )  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.slow
def test_resume_gives_the_same_parameters_as_an_uninterrupted_run(tiny_dataset, tmp_path):
    full = train(_cfg(tiny_dataset, tmp_path, run_name="full", max_steps=6), progress=False)
    assert full["step"] == 6
    cfg = _cfg(tiny_dataset, tmp_path, run_name="cut", max_steps=6)
    assert train(cfg, progress=False, stop_after=4)["stopped"]
    train(cfg, resume=True, progress=False)
    a = load_checkpoint(tmp_path / "full" / "model.pt")["state_dict"]
    b = load_checkpoint(tmp_path / "cut" / "model.pt")["state_dict"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    rows = (tmp_path / "cut" / "metrics.csv").read_text().splitlines()
    assert sum(r.startswith("3,train/total") for r in rows) == 1  # no duplicate after resume
    assert (tmp_path / "cut" / "tb").is_dir()


def test_an_aggregate_runs_through_its_datasets_in_order(tiny_dataset):
    cfg = TrainConfig().model_config()
    one = TrainingFrames(tiny_dataset, cfg)
    two = TrainingFrames([tiny_dataset, str(tiny_dataset)], cfg)
    assert len(two) == 2 * len(one)
    for i in (0, len(one) - 1):
        a, b = one.frame(i), two.frame(len(one) + i)
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert two.fingerprint() != one.fingerprint()
    with pytest.raises(IndexError):
        two.frame(len(two))


@pytest.mark.slow
def test_fine_tuning_starts_from_the_init_checkpoint(tiny_dataset, tmp_path):
    train(_cfg(tiny_dataset, tmp_path, run_name="base", max_steps=2), progress=False)
    base = tmp_path / "base" / "model.pt"
    data = (str(tiny_dataset), str(tiny_dataset))
    # One step at a vanishing learning rate: the weights stay the init's, not a fresh draw.
    cfg = _cfg(tiny_dataset, tmp_path, run_name="ft", max_steps=1, lr=1e-12, seed=7, init=str(base))
    train(dataclasses.replace(cfg, data=data), progress=False)
    a = load_checkpoint(base)["state_dict"]
    b = load_checkpoint(tmp_path / "ft" / "model.pt")["state_dict"]
    differ = [k for k in a if not torch.allclose(a[k].float(), b[k].float(), atol=1e-6)]
    assert all("running_" in k or "num_batches" in k for k in differ), differ  # BN statistics
    assert list(load_checkpoint(tmp_path / "ft" / "model.pt")["train"]["data"]) == list(data)
    with pytest.raises(CheckpointError, match="expected 'planar'"):
        train(_cfg(tiny_dataset, tmp_path, run_name="bad", model="planar", init=str(base)),
              progress=False)  # fmt: skip


def test_a_run_saved_without_an_option_refuses_to_resume_naming_it(tiny_dataset, tmp_path):
    cfg = _cfg(tiny_dataset, tmp_path, run_name="old", max_steps=3)
    assert train(cfg, progress=False, stop_after=2)["stopped"]
    last = tmp_path / "old" / "last.pt"
    ckpt = load_checkpoint(last)
    del ckpt["train"]["precision"]  # as written before the option existed
    save_checkpoint(last, ckpt)
    with pytest.raises(ValueError, match="other options.*precision"):
        train(cfg, resume=True, progress=False)


@pytest.mark.slow
def test_cli_train_then_eval_writes_every_key(tiny_dataset, tmp_path, cli_eval):
    args = ["train", "--model", "planar", "--data", str(tiny_dataset), "--val", str(tiny_dataset)]
    args += ["--out", str(tmp_path), "--batch-size", "4", "--max-steps", "3", "--workers", "0"]
    args += ["--set", "tokens_per_image=4", "--set", "hidden=64"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    ckpt = tmp_path / "planar-cpu-edge-s0" / "model.pt"
    saved = load_checkpoint(ckpt)
    assert saved["config"]["tokens_per_image"] == 4 and saved["config"]["hidden"] == 64
    assert model_from_checkpoint(ckpt)[0].cfg.tokens == 20  # 4 tokens × 5 cameras
    bad = runner.invoke(app, [*args[:-4], "--set", "tokens_per_image=four"])
    assert bad.exit_code != 0 and "tokens_per_image" in bad.output
    metrics = cli_eval(ckpt, tiny_dataset, 3)
    keys = ["miou", "iou_none", "iou_road", "iou_obstacle", "iou_red_light", "iou_green_light",
            "ade_m", "fde_m", "ctrl_l1_m", "height_rmse_m", "arclen_err_m",
            "red_light_precision", "red_light_recall"]  # fmt: skip
    assert set(keys) <= set(metrics)
    assert 0.0 <= metrics["miou"] <= 1.0
    for name in ("none", "road"):  # present near and far in every tiny frame
        iou, p, r = (metrics[f"{k}_{name}"] for k in ("iou", "precision", "recall"))
        if p > 0 and r > 0:  # IoU = TP / (TP + FP + FN) = 1 / (1/P + 1/R − 1)
            assert iou == pytest.approx(1 / (1 / p + 1 / r - 1), rel=1e-9)
        else:
            assert iou == 0.0
        for part in (("near", "far"), ("resolved", "subpixel")):  # two partitions of the cells
            a, b = (metrics[f"iou_{name}_{k}"] for k in part)
            if a is None or b is None:  # one side holds none of the class
                assert iou == (b if a is None else a)
            else:
                assert min(a, b) - 1e-12 <= iou <= max(a, b) + 1e-12  # the pooled mediant
    # the default rig (four 128 × 96 cameras of 100°, the narrow one of 34° and the signal
    # camera, its optics yawed 22° right) shows 2685 of the 9216 cells at ≥ 1 px² (2250
    # without the signal camera, 1590 without either)
    assert metrics["resolved_cell_share"] == pytest.approx(2685 / 9216, abs=1e-12)
    # planar's surface is the ego plane z = 0: its height error is the true height itself
    reader = FrameReader(tiny_dataset)
    picks = np.linspace(0, len(reader) - 1, 3).round().astype(int)
    near = near_region()
    sq = [np.mean(reader[int(i)]["height"][near] ** 2) for i in picks]
    assert metrics["height_rmse_near_m"] == pytest.approx(np.sqrt(np.mean(sq)), rel=1e-6)
    # a rerun without --resume refuses to overwrite the run
    result = runner.invoke(app, args)
    assert result.exit_code != 0 and "--resume" in result.output


def test_tampered_and_mismatched_checkpoints_fail_clearly(tiny_dataset, tmp_path):
    train(_cfg(tiny_dataset, tmp_path, run_name="r", max_steps=1, val=None), progress=False)
    good = tmp_path / "r" / "model.pt"
    with pytest.raises(CheckpointError, match="expected 'planar'"):
        load_checkpoint(good, "planar")
    bad = tmp_path / "evil.pt"
    torch.save({"format": "nmr-checkpoint", "payload": subprocess.Popen}, bad)  # a code object
    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(bad)
    broken = tmp_path / "broken.pt"
    broken.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="broken.pt"):
        load_checkpoint(broken)
    ckpt = torch.load(good, weights_only=True)
    ckpt["config"]["channels"] = 64  # weights no longer fit
    wrong = tmp_path / "wrong.pt"
    torch.save(ckpt, wrong)
    with pytest.raises(CheckpointError, match="do not fit"):
        model_from_checkpoint(wrong)
    result = runner.invoke(app, ["eval", "--ckpt", str(bad), "--data", str(tiny_dataset)])
    assert result.exit_code == 2 and "evil.pt" in result.output


@pytest.mark.slow
def test_two_process_ddp_smoke_run(tiny_dataset, tmp_path):
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
        "--master_port", "29517", "-m", "nmr_agent.cli", "train", "--data", str(tiny_dataset),
        "--val", "", "--out", str(tmp_path), "--batch-size", "4", "--max-steps", "2",
        "--workers", "0", "--threads", "1",
    ]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ckpt = load_checkpoint(tmp_path / "nmr-cpu-edge-s0" / "model.pt")
    assert ckpt["step"] == 2


@pytest.mark.slow
def test_perf_train_measures_the_overridden_preset(tiny_dataset, tmp_path):
    out = tmp_path / "perf.json"
    args = ["perf", "train", "--data", str(tiny_dataset), "--batch-size", "2", "--steps", "1"]
    result = runner.invoke(app, [*args, "--set", "tokens_per_image=4", "--json", str(out)])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert figures["overrides"] == ["tokens_per_image=4"]
    for key in ("nmr_samples_per_s", "planar_samples_per_s", "loader_samples_per_s"):
        assert figures[key] > 0
    bad = runner.invoke(app, [*args, "--set", "hidden=wide"])
    assert bad.exit_code != 0 and "hidden" in bad.output and "--set" in bad.output


@pytest.mark.slow
def test_decision_heads_train_and_their_losses_fall(tiny_dataset, tmp_path):
    heads = ("decision_heads=true", "tokens_per_image=4", "hidden=64")
    short = train(_cfg(tiny_dataset, tmp_path, overrides=heads, epochs=1, run_name="short"))
    long = train(_cfg(tiny_dataset, tmp_path, overrides=heads, epochs=8, run_name="long"))
    for term in ("light", "brake"):
        assert 0 < long[f"val/{term}"] < short[f"val/{term}"]
    model, _ = model_from_checkpoint(tmp_path / "long" / "model.pt", "nmr")
    assert model.cfg.decision_heads
    images = torch.zeros(2, model.cfg.images_per_frame, 96, 128, 3, dtype=torch.uint8)
    d = model.encode(images, torch.zeros(2, 1))["decision"]
    assert d["light_logits"].shape == (2, 4) and d["brake_logits"].shape == (2, 4)
    assert torch.all((d["light_distance"] >= 0) & (d["light_distance"] <= 40.0))
    from nmr_agent.evaluation.offline import evaluate

    metrics = evaluate(tmp_path / "long" / "model.pt", tiny_dataset, frames=4, progress=False)
    assert metrics["decision_frames"] == 4 and 0 <= metrics["light_state_accuracy"] <= 1
    assert "brake_precision" in metrics and "brake_recall" in metrics
    from nmr_agent.evaluation.offline import inclination_bin_names

    bins = inclination_bin_names()  # every frame in one inclination bin; every figure reported
    assert sum(metrics[f"frames_{b}"] for b in bins) == 4
    assert all(f"light_distance_mae_m_{b}" in metrics and f"iou_road_{b}" in metrics for b in bins)
    assert metrics["obstacle_distance_frames"] >= 0 and "iou_road_x0_10" in metrics
    confusion = np.array(metrics["light_confusion"])  # rows: the label, columns: the argmax
    assert confusion.shape == (4, 4) and confusion.sum() == 4
    assert np.trace(confusion) / 4 == pytest.approx(metrics["light_state_accuracy"])
    heads = evaluate(
        tmp_path / "long" / "model.pt", tiny_dataset, frames=4, progress=False, heads_only=True
    )  # one encoding a frame: the same decision figures, no cell query
    decision = [k for k in metrics if k.startswith(("light_", "brake_", "decision_"))]
    assert {k: heads[k] for k in decision} == {k: metrics[k] for k in decision}
    assert "miou" not in heads and "iou_road" not in heads


@pytest.mark.slow
def test_a_path_head_fine_tunes_from_a_file_without_one_and_learns_the_path(tiny_dataset, tmp_path):
    small = ("tokens_per_image=4", "hidden=64", "path_head=false")
    path = ("tokens_per_image=4", "hidden=64")  # the default: with the path head
    train(_cfg(tiny_dataset, tmp_path, overrides=small, max_steps=2, run_name="base"))
    base = str(tmp_path / "base" / "model.pt")
    short = train(
        _cfg(tiny_dataset, tmp_path, overrides=path, epochs=1, run_name="short", init=base)
    )
    long = train(_cfg(tiny_dataset, tmp_path, overrides=path, epochs=8, run_name="long", init=base))
    assert 0 < long["val/path"] < short["val/path"]
    with pytest.raises(ValueError, match="do not fit.*path_head"):  # the head cannot be dropped
        train(_cfg(tiny_dataset, tmp_path, overrides=small, run_name="x",
                   init=str(tmp_path / "long" / "model.pt")))  # fmt: skip
    from nmr_agent.driving.planner import plan

    model, _ = model_from_checkpoint(tmp_path / "long" / "model.pt", "nmr")
    model.eval()
    images = torch.zeros(1, model.cfg.images_per_frame, 96, 128, 3, dtype=torch.uint8)
    enc = model.encode(images, torch.full((1, 1), 5.0))
    out = plan(model, enc, torch.tensor([[30.0, 0.0, 0.0]]), 5.0)
    assert out["path"].shape == (1, 10, 3) and out["waypoints"].shape == (1, 4, 3)
    from nmr_agent.evaluation.offline import evaluate

    metrics = evaluate(tmp_path / "long" / "model.pt", tiny_dataset, frames=3, progress=False)
    assert metrics["path_frames"] == 3 and 0 < metrics["path_err_xy_m"] < 10
