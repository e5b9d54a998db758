import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from nmr_agent.cli import app
from nmr_agent.evaluation.figures import flat_error, ray_plane, ray_surface
from nmr_agent.evaluation.metrics import paired_differences
from nmr_agent.training.config import TrainConfig
from nmr_agent.training.train import train
from nmr_env import bezier

runner = CliRunner()


def test_flat_assumption_error_closed_form():
    assert flat_error(np.array([0.0]))[0] == pytest.approx(0.0)
    th = np.radians(10.0)
    x_flat = np.cos(th) / (1 - np.sin(th))  # h = d = 1
    assert flat_error(np.array([th]))[0] == pytest.approx(np.hypot(x_flat - np.cos(th), np.sin(th)))
    assert flat_error(np.array([th]))[0] > flat_error(np.array([-th]))[0] > 0  # uphill is worse


def test_rays_meet_the_plane_and_an_inclined_surface_exactly():
    cam = np.array([0.4, 0.0, 1.6])
    p = np.array([[20.0, 1.0, 1.0]])  # a point on the road 1 m above the ego plane
    flat = ray_plane(cam, p)
    assert flat[0, 2] == pytest.approx(0.0) and flat[0, 0] > p[0, 0]  # placed too far
    xy = torch.tensor(bezier.regular_net_xy(), dtype=torch.float64)
    ctrl = torch.cat([xy, (0.05 * xy[..., :1])], -1)[None]  # z = 0.05 x
    hit = ray_surface(cam, p, ctrl)
    assert hit[0, 2] == pytest.approx(0.05 * hit[0, 0], abs=1e-6)
    assert np.allclose(hit, p, atol=1e-6)  # p lies on that plane: the ray meets it at p


@pytest.fixture(scope="module")
def tiny_checkpoints(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt")
    paths = {}
    for kind in ("nmr", "planar"):
        cfg = TrainConfig(model=kind, data=str(tiny_dataset), val=None, out=str(out),
                          batch_size=4, max_steps=1, workers=0, threads=1)  # fmt: skip
        train(cfg, progress=False)
        paths[kind] = out / cfg.name / "model.pt"
    return paths


@pytest.mark.slow
def test_results_on_two_short_routes_per_suite_writes_its_table(tiny_checkpoints, tmp_path):
    args = ["results", "--out", str(tmp_path), "--routes", "2", "--route-length", "30",
            "--max-steps", "8", "--workers", "1",
            "--nmr-ckpt", str(tiny_checkpoints["nmr"]),
            "--planar-ckpt", str(tiny_checkpoints["planar"])]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    table = (tmp_path / "results.md").read_text()
    for suite in ("graded", "flat", "steep", "crest", "hills", "hard"):
        for agent in ("expert", "nmr", "planar"):
            assert table.count(f"| {suite} | {agent} |") == 3  # scores, metrics and the analysis
        for pair in ("expert − nmr", "expert − planar", "nmr − planar"):
            assert f"| {suite} | {pair} |" in table  # every two agents, paired
        paired = next(r for r in table.split("NMR − planar")[1].splitlines() if f"| {suite} |" in r)
        # the steeper and the more inclined half: one route of two each; none where all are flat
        assert paired.count("(1)") == (0 if suite == "flat" else 2)
    data = json.loads((tmp_path / "results.json").read_text())
    assert len(data["runs"]["nmr/steep"]["routes"]) == 2
    grades = data["runs"]["nmr/crest"]["routes"][0]["grades"]
    assert grades["max_abs_pitch"] >= 0 and 0 < grades["route_max_abs_grade"] <= 0.12
    assert data["runs"]["nmr/crest"]["suite"]["relief"] == "crest"
    assert data["runs"]["nmr/steep"]["suite"]["max_grade"] == 0.18
    assert (tmp_path / "results.png").stat().st_size > 1000
    assert (tmp_path / "results_inclination.png").stat().st_size > 1000
    assert "| route's mean relative inclination |" in table
    # a rerun with the same parameters and checkpoints reuses what is there
    data["runs"]["nmr/steep"]["marker"] = 1
    (tmp_path / "results.json").write_text(json.dumps(data))
    assert runner.invoke(app, [*args, "--suites", "steep", "--agents", "nmr"]).exit_code == 0
    assert json.loads((tmp_path / "results.json").read_text())["runs"]["nmr/steep"]["marker"] == 1
    # runs from another machine are not paired with this one's unless told to
    data["runs"]["nmr/steep"]["machine"] = {**data["runs"]["nmr/steep"]["machine"], "isa": "x"}
    (tmp_path / "results.json").write_text(json.dumps(data))
    again = runner.invoke(app, [*args, "--suites", "steep", "--agents", "nmr"])
    assert (
        again.exit_code != 0 and "another machine" in again.output and "nmr/steep" in again.output
    )
    told = runner.invoke(app, [*args, "--suites", "steep", "--agents", "nmr", "--across-machines"])
    assert told.exit_code == 0, told.output


def test_drive_with_a_learned_agent_writes_a_playable_video(tiny_checkpoints, tmp_path):
    import cv2

    video, score = tmp_path / "nmr.mp4", tmp_path / "score.json"
    ckpt = str(tiny_checkpoints["nmr"])
    args = ["drive", "--agent", "nmr", "--ckpt", ckpt, "--max-steps", "6"]
    result = runner.invoke(app, [*args, "--out", str(video), "--json", str(score)])
    assert result.exit_code == 0, result.output
    cap = cv2.VideoCapture(str(video))
    ok, frame = cap.read()
    assert ok and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    assert frame.shape[1] > 1000  # cameras, top-down truth and the prediction panel
    assert "driving_score" in json.loads(score.read_text())


@pytest.mark.slow
def test_figures_command_writes_the_steep_sample_and_rejects_other_suites(tmp_path):
    result = runner.invoke(app, ["figures", "--suite", "steep", "--routes", "1", "--no-model",
                                 "--out", str(tmp_path)])  # fmt: skip
    assert result.exit_code == 0, result.output
    data = json.loads((tmp_path / "coplanarity_steep.json").read_text())
    assert data["summary"]["samples"] == len(data["rows"]) > 0
    assert all(r["flat_error"] >= 0 for r in data["rows"])
    assert {r["kind"] for r in data["rows"]} == {"actor", "road"}
    assert data["summary"]["theta_min_deg"] <= data["summary"]["theta_max_deg"]
    assert (tmp_path / "coplanarity_steep.png").stat().st_size > 1000
    bad = runner.invoke(app, ["figures", "--suite", "flat", "--out", str(tmp_path)])
    assert bad.exit_code != 0 and "--suite" in bad.output


def test_paired_differences_by_hand():
    a = [{"index": i, "driving_score": v} for i, v in enumerate([50.0, 30.0, 40.0])]
    b = [{"index": i, "driving_score": v} for i, v in enumerate([40.0, 30.0, 46.0])]
    p = paired_differences(a, b)
    # d = (10, 0, -6): mean 4/3, sample sd sqrt(((26/3)² + (4/3)² + (22/3)²) / 2)
    sd = np.sqrt(((26 / 3) ** 2 + (4 / 3) ** 2 + (22 / 3) ** 2) / 2)
    assert p["mean"] == pytest.approx(4 / 3) and p["se"] == pytest.approx(sd / np.sqrt(3))
    assert (p["better"], p["worse"], p["n"]) == (1, 1, 3)
    with pytest.raises(ValueError, match="same routes"):
        paired_differences(a, b[::-1])


def test_oracles_are_paired_with_the_learned_agent_they_drive():
    from nmr_agent.evaluation.results import paired_table

    def run(scores):
        return {"routes": [{"index": i, "driving_score": s} for i, s in enumerate(scores)]}

    runs = {"nmr/graded": run([10.0, 20.0, 30.0]), "nmr-oracle-lights/graded": run([40, 20, 60])}
    table = paired_table(runs)
    assert (
        "| graded | nmr-oracle-lights − nmr | +20.0 ± 10.0 | 2 / 0 / 3 |" in table
    )  # d = 30, 0, 30
    assert "oracle" not in paired_table({"nmr/graded": run([1.0])})


def _route(index: int, ds: float, rel_deg: float | None) -> dict:
    grades = {} if rel_deg is None else {"route_mean_rel_inclination": np.radians(rel_deg)}
    return {"index": index, "driving_score": ds, "grades": grades}


def test_nmr_minus_planar_is_binned_by_the_routes_inclination_over_the_suites(tmp_path):
    from nmr_agent.evaluation.inclination import (
        inclination_bins,
        inclination_table,
        plot_inclination,
    )

    runs = {  # two suites; a route without its inclination (an older run) is left out
        "nmr/graded": {"routes": [_route(0, 90, 0.5), _route(1, 80, 1.5), _route(2, 70, None)]},
        "planar/graded": {"routes": [_route(0, 80, 0.5), _route(1, 90, 1.5), _route(2, 0, None)]},
        "nmr/hills": {"routes": [_route(0, 60, 9.0), _route(1, 50, 1.2)]},
        "planar/hills": {"routes": [_route(0, 30, 9.0), _route(1, 40, 1.2)]},
        "expert/hills": {"routes": [_route(0, 100, 9.0), _route(1, 100, 1.2)]},
    }
    bins = inclination_bins(runs)
    assert [(b["lo"], b["hi"], b["n"]) for b in bins] == [(0, 1, 1), (1, 2, 2), (8, np.inf, 1)]
    assert bins[0]["mean"] == 10.0 and bins[2]["mean"] == 30.0
    assert bins[1]["mean"] == 0.0 and bins[1]["se"] == pytest.approx(10.0)  # −10 and +10
    assert (bins[1]["better"], bins[1]["worse"]) == (1, 1)
    table = inclination_table(runs)
    assert "| 0–1° | +10.0 ± 0.0 | 1 / 0 / 1 |" in table and "| ≥ 8° | +30.0" in table
    plot_inclination(runs, tmp_path / "incl.png")
    assert (tmp_path / "incl.png").stat().st_size > 1000
    runs["planar/hills"]["routes"].reverse()  # other routes cannot be paired
    with pytest.raises(ValueError, match="hills"):
        inclination_bins(runs)
    assert inclination_table({"nmr/flat": runs["nmr/graded"]}) == ""  # no planar: no table


def test_a_run_is_reused_only_with_the_same_checkpoint_and_driving_numbers(tmp_path):
    from nmr_agent.driving.config import DEFAULT
    from nmr_agent.evaluation.results import agent_identity

    ckpt = tmp_path / "a.pt"
    ckpt.write_bytes(b"weights")
    same = agent_identity("nmr", str(ckpt))
    assert same == agent_identity("nmr", str(ckpt), DEFAULT) and same.startswith("nmr:")
    assert agent_identity("nmr", str(ckpt), DEFAULT.with_changes({"red_hold_gap": 3.0})) != same
    ckpt.write_bytes(b"other weights")
    assert agent_identity("nmr", str(ckpt)) != same
    assert agent_identity("expert", None) == "expert"  # no checkpoint, no learned driving stack
