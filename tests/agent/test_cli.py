import json

import cv2
import pytest
from typer.testing import CliRunner

from nmr_agent.cli import app

runner = CliRunner()


@pytest.mark.slow
def test_drive_writes_video_and_score(tmp_path):
    video, score, still = tmp_path / "drive.mp4", tmp_path / "score.json", tmp_path / "still.png"
    args = ["drive", "--max-steps", "15", "--out", str(video), "--json", str(score)]
    result = runner.invoke(app, [*args, "--still", str(still)])
    assert result.exit_code == 0, result.output
    assert "driving score" in result.output
    cap = cv2.VideoCapture(str(video))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    cap.release()
    assert ok and frames == 15 and frame.shape[1] > frame.shape[0]
    assert cv2.imread(str(still)).shape == frame.shape  # the last frame, as a picture
    data = json.loads(score.read_text())
    assert {"driving_score", "route_completion", "infraction_penalty"} <= set(data)


def test_drive_rejects_unknown_agent(tmp_path):
    result = runner.invoke(app, ["drive", "--agent", "nope", "--out", str(tmp_path / "x.mp4")])
    assert result.exit_code != 0
    assert "agent" in result.output


@pytest.mark.slow
def test_perf_env_writes_figures(tmp_path):
    out = tmp_path / "perf.json"
    result = runner.invoke(
        app, ["perf", "env", "--steps", "5", "--steps-no-cameras", "20", "--json", str(out)]
    )
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    for key in ("steps_per_s", "steps_per_s_no_cameras", "reset_s"):
        assert figures[key] > 0


def test_perf_model_applies_set_to_every_measured_preset():
    from nmr_agent.perf import measure_model

    small = ("tokens_per_image=16",)
    figures = measure_model(1, 1, small, ("cpu",))
    assert set(figures["models"]["nmr"]) == {"cpu"}
    assert figures["latency_ms"] > 0 and figures["planar_latency_ms"] > 0
    assert "latency_ms_paper" not in figures
    from nmr_agent.model import build_model, preset

    expected = build_model("nmr", preset("cpu").with_overrides(small)).parameter_count()
    assert figures["models"]["nmr"]["cpu"]["params"] == expected == 980_086
    assert build_model("nmr", preset("cpu")).parameter_count() == 1_378_586  # the shipped NMR
    bad = runner.invoke(app, ["perf", "model", "--presets", "cpu,huge"])
    assert bad.exit_code != 0 and "--presets" in bad.output and "huge" in bad.output
    bad = runner.invoke(app, ["perf", "model", "--presets", "paper", "--set", "hidden=wide"])
    assert bad.exit_code != 0 and "--set" in bad.output and "hidden" in bad.output


def test_train_and_collect_options_are_their_configs_fields():
    """Every config field is an option with the field's default and docstring help."""
    import dataclasses

    import typer.main

    from expert.collect import CollectConfig
    from nmr_agent.cli_options import field_help
    from nmr_agent.evaluation.config import BenchConfig, DriveConfig, ResultsConfig, TraceConfig
    from nmr_agent.training.config import TrainConfig

    for name, cls, skip in (
        ("train", TrainConfig, {"overrides", "data"}),
        ("collect", CollectConfig, {"checkpoint_sha256"}),
        ("bench", BenchConfig, set()),
        ("trace", TraceConfig, set()),
        ("results", ResultsConfig, set()),
        ("drive", DriveConfig, set()),
    ):
        command = typer.main.get_command(app).commands[name]
        params = {p.name: p for p in command.params}
        helps = field_help(cls)
        for f in dataclasses.fields(cls):
            if f.name in skip:
                continue
            default = f.default
            if isinstance(default, tuple):  # a variadic tuple: comma-separated text
                default = ",".join(str(v) for v in default)
            assert params[f.name].default == default, (name, f.name)
            assert helps[f.name] and helps[f.name] in params[f.name].help, (name, f.name)
    data = {p.name: p for p in typer.main.get_command(app).commands["train"].params}["data"]
    assert tuple(data.default) == TrainConfig().data and data.multiple
    assert field_help(TrainConfig)["max_steps"].startswith("stop after this many optimizer steps")
    bad = runner.invoke(app, ["collect", "--out", "x", "--max-grade", "0.9"])
    assert bad.exit_code != 0 and "max_grade" in bad.output


def test_bench_help_lists_every_agent_it_accepts():
    from nmr_agent.driving.registry import AGENTS
    from nmr_agent.evaluation.config import BenchConfig

    for agent in AGENTS:
        assert agent in BenchConfig.__doc__
        BenchConfig(agent=agent)  # accepted
    text = runner.invoke(app, ["bench", "--help"], terminal_width=200).output
    assert "nmr-oracle-surface" in text and "planar-oracle-obstacles" in text


def test_drive_on_a_hills_route_and_a_bad_suite(tmp_path):
    score = tmp_path / "score.json"
    args = ["drive", "--agent", "expert", "--suite", "hills", "--max-steps", "5"]
    result = runner.invoke(app, [*args, "--out", str(tmp_path / "d.mp4"), "--json", str(score)])
    assert result.exit_code == 0, result.output
    assert "hills" in result.output
    assert json.loads(score.read_text())["relief"] == "hills"
    bad = runner.invoke(app, ["drive", "--suite", "alps", "--out", str(tmp_path / "x.mp4")])
    assert bad.exit_code != 0 and "suite" in bad.output
    clash = runner.invoke(app, ["drive", "--flat", "--suite", "hills"])
    assert clash.exit_code != 0 and "--flat" in clash.output


def test_relief_prints_the_profile_figures_and_the_crest_table(tmp_path):
    out = tmp_path / "relief.json"
    result = runner.invoke(app, ["relief", "--suites", "graded,hills", "--routes", "2",
                                 "--json", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    hills, graded = figures["hills"], figures["graded"]
    assert hills["routes"] == graded["routes"] == 2
    assert hills["mean_rel_inclination_deg"] > 2 * graded["mean_rel_inclination_deg"]
    assert hills["median_block_grade"] > 0.08 > graded["median_block_grade"]
    assert hills["crests"] > 0 and "crests of hills by grade break" in result.output
    bad = runner.invoke(app, ["relief", "--suites", "flat"])
    assert bad.exit_code != 0 and "--suites" in bad.output
