"""``nmr dagger`` on a tiny budget: a round runs end to end, and a rerun resumes from its files."""

import json

import pytest
from typer.testing import CliRunner

from expert.dataset import read_metadata
from expert.reader import FrameReader
from nmr_agent.cli import app
from nmr_agent.model.checkpoint import load_checkpoint

runner = CliRunner()


@pytest.mark.slow
def test_one_tiny_round_then_a_rerun_reuses_every_stage(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["dagger", "--model", "planar", "--rounds", "1", "--episodes", "1"]
    args += ["--episode-steps", "8", "--route-length", "40", "--train-steps", "2"]
    args += ["--routes", "1", "--workers", "1", "--calibrate-frames", "2", "--threads", "1"]
    args += ["--expert-data", str(tiny_dataset), "--val", str(tiny_dataset)]
    args += ["--data-root", str(tmp_path / "data"), "--out", str(tmp_path / "dagger")]
    args += ["--hills-fraction", "1", "--hard-fraction", "1"]  # the training mix's worlds
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "round 0: DS" in result.output and "round 1: DS" in result.output
    curve = json.loads((tmp_path / "dagger" / "planar-curve.json").read_text())
    assert [r["round"] for r in curve["rounds"]] == [0, 1]
    assert all(0.0 <= r["driving_score"] <= 100.0 for r in curve["rounds"])
    # Round 1's data was driven by the shipped file and labelled by the expert.
    onpolicy = tmp_path / "data" / "planar-dagger-r1"
    plan = read_metadata(onpolicy / "data")["nmr"]["plan"]
    assert plan["driver"] == "planar" and plan["hills_fraction"] == plan["hard_fraction"] == 1.0
    assert len(FrameReader(onpolicy)) == 8
    # Its checkpoint was fine-tuned on the aggregate and calibrated.
    ckpt = load_checkpoint(tmp_path / "dagger" / "planar-r1.pt")
    assert list(ckpt["train"]["data"]) == [str(tiny_dataset), str(onpolicy)]
    assert ckpt["train"]["init"].endswith("planar.pt") and "calibration" in ckpt
    assert ckpt["train"]["threads"] == 1  # --threads reaches the fine-tuning
    assert (tmp_path / "dagger" / "train" / "planar-dagger-r1" / "model.pt").is_file()
    again = runner.invoke(app, args)
    assert again.exit_code == 0 and "0 new frames" in again.output
    assert "fine-tune" not in again.output and "bench" not in again.output
    assert json.loads((tmp_path / "dagger" / "planar-curve.json").read_text()) == curve
    # Without the closed-loop checks the round makes its file only (reproducing a shipped one).
    files_only = [a if a != str(tmp_path / "dagger") else str(tmp_path / "files") for a in args]
    result = runner.invoke(app, [*files_only, "--no-bench"])
    assert result.exit_code == 0, result.output
    assert "round 1: not benched" in result.output
    assert "fine-tune" in result.output  # another --out: its own run, not the first one's weights
    assert (tmp_path / "files" / "planar-r1.pt").is_file()
    assert not list((tmp_path / "files").glob("*-graded.json"))
