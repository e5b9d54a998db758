import json
import os
import signal
import subprocess
import sys
import time

import minari
import numpy as np
import pytest
from conftest import TINY_COLLECT
from typer.testing import CliRunner

from expert.collect import CollectConfig, make_plan
from expert.dataset import DatasetError
from expert.perturb import Perturber
from expert.reader import FrameReader
from expert.verify import verify_dataset
from nmr_agent.cli import app

runner = CliRunner()
TINY = TINY_COLLECT


@pytest.fixture
def tiny(tiny_dataset, tmp_path):
    """A private copy of the shared tiny dataset (these tests modify it)."""
    out = tmp_path / tiny_dataset.name
    subprocess.run(["cp", "-r", str(tiny_dataset), str(out)], check=True)
    return out


def test_minari_reads_the_dataset(tiny, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tiny.parent))
    data = minari.load_dataset(tiny.name)
    assert data.total_episodes == 2
    ep = data[0]
    assert ep.observations["images"]["front"].shape == (26, 96, 128, 3)
    assert ep.actions.shape == (25, 3)
    assert ep.infos["semantics"].shape == (26, 5, 96, 96)
    assert ep.infos["surface_ctrl"].shape == (26, 5, 7, 3)
    assert data.observation_space["images"]["rear"].shape == (96, 128, 3)


def test_reader_matches_minari_and_the_label_format(tiny, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tiny.parent))
    ep = minari.load_dataset(tiny.name)[1]
    reader = FrameReader(tiny)
    assert len(reader) == 50  # final observations carry no action and are not frames
    frame = reader[25 + 7]
    assert reader.locate(32) == (1, 7)
    names = ["front", "left", "right", "rear", "narrow", "signal"]
    assert sorted(ep.observations["images"]) == sorted(names)  # gymnasium sorts Dict keys
    for k, name in enumerate(names):
        assert np.array_equal(frame["images"][k], ep.observations["images"][name][7])
    assert np.array_equal(frame["semantics"], ep.infos["semantics"][7])
    assert np.allclose(frame["action"], ep.actions[7])
    assert frame["semantics"].max() < 5 and frame["label_valid"][0] == 1
    assert frame["height"].dtype == np.float32 and frame["waypoints"].shape == (4, 3)
    # the decision labels: a light state with its stop-line distance, the expert's brake cause
    states = np.array([reader[i]["light_state"] for i in range(50)])
    dist = np.array([reader[i]["light_distance"] for i in range(50)])
    assert set(states.tolist()) <= {0, 1, 2, 3} and reader[0]["brake_cause"] in (0, 1, 2, 3)
    assert np.all((dist >= -0.5) & (dist <= 40.0)) and np.all(dist[states == 0] == 40.0)
    # the last label times of the final frames lie past the episode's end
    assert reader[24]["label_valid"].tolist() == [1, 0, 0, 0, 0]
    with pytest.raises(IndexError):
        reader[50]


def test_verify_passes_and_names_a_truncated_file(tiny, tmp_path):
    assert verify_dataset(tiny).ok
    broken = tmp_path / "nmr-broken-v0"
    subprocess.run(["cp", "-r", str(tiny), str(broken)], check=True)
    victim = broken / "data" / "1" / "part-0.arrow"
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    result = runner.invoke(app, ["verify", str(broken)])
    assert result.exit_code == 1
    assert str(victim) in result.output
    reader = FrameReader(broken)
    with pytest.raises(DatasetError, match=str(victim)):
        reader[30]


def test_verify_counts_metadata_lagging_behind_as_a_note_not_a_problem(tiny):
    meta_path = tiny / "data" / "metadata.json"
    meta = json.loads(meta_path.read_text())
    first = json.loads((tiny / "data" / "0" / "metadata.json").read_text())
    # what a writer killed between episode 1's rename and the metadata update leaves
    meta.update(total_episodes=1, total_steps=first["total_steps"])
    meta_path.write_text(json.dumps(meta))
    report = verify_dataset(tiny)
    assert report.ok and report.episodes == 1
    assert any("not yet counted" in msg for _, msg in report.notes)
    meta.update(total_episodes=5)  # claims more than is there: a real problem
    meta_path.write_text(json.dumps(meta))
    assert any("total_episodes is 5" in msg for _, msg in verify_dataset(tiny).problems)


def test_rerun_skips_finished_episodes_and_rejects_other_options(tiny):
    before = (tiny / "data" / "0" / "metadata.json").read_text()
    result = runner.invoke(app, ["collect", "--out", str(tiny), "--episodes", "2", *TINY])
    assert result.exit_code == 0 and "2 already there" in result.output
    assert (tiny / "data" / "0" / "metadata.json").read_text() == before
    result = runner.invoke(app, ["collect", "--out", str(tiny), "--episodes", "3", *TINY[:-2]])
    assert result.exit_code != 0 and "episodes" in result.output


@pytest.mark.slow
def test_killed_collection_resumes_to_a_complete_dataset(tmp_path):
    out = tmp_path / "nmr-killed-v0"
    args = ["collect", "--out", str(out), "--episodes", "3", *TINY]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "nmr_agent.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        start_new_session=True,
    )
    deadline = time.time() + 120
    while not (out / "data" / "0").exists() and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # mid-way through episode 1
    proc.wait()
    meta = json.loads((out / "data" / "metadata.json").read_text())
    assert meta["total_episodes"] < 3
    assert verify_dataset(out).ok  # what is there is whole
    result = runner.invoke(app, ["collect", "--out", str(out), *args[3:]])
    assert result.exit_code == 0, result.output
    report = verify_dataset(out)
    assert report.ok and report.episodes == 3 and not report.notes
    assert len(FrameReader(out)) == 75


@pytest.mark.slow
def test_killed_parent_takes_its_workers_with_it_and_a_rerun_completes(tmp_path):
    psutil = pytest.importorskip("psutil")
    out = tmp_path / "nmr-orphans-v0"
    # episodes long enough (~8 s of recording each) that a worker left alive would still record
    args = ["collect", "--out", str(out), "--episodes", "2", "--route-length", "300",
            "--max-steps", "400", "--workers", "2", "--town-seeds", "0-5"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "nmr_agent.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    parent = psutil.Process(proc.pid)
    deadline = time.time() + 120
    workers: list = []
    while time.time() < deadline and len(workers) < 2:
        workers = [c for c in parent.children(recursive=True) if "resource_tracker" not in
                   " ".join(c.cmdline())]  # fmt: skip
        time.sleep(0.05)
    assert len(workers) >= 2, "the collection did not start two workers"
    while not (out / "data" / ".workers.lock").exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # the workers are recording
    proc.kill()  # SIGKILL to the parent alone
    proc.wait()
    gone, alive = psutil.wait_procs(workers, timeout=3)
    assert not alive, f"workers outlived the collector: {[p.pid for p in alive]}"
    result = runner.invoke(app, ["collect", "--out", str(out), *args[3:]])
    assert result.exit_code == 0, result.output
    report = verify_dataset(out)
    assert report.ok and report.episodes == 2 and not report.notes


def test_plan_is_deterministic_and_splits_are_disjoint():
    a = make_plan(CollectConfig(episodes=10, seed=3))
    assert a == make_plan(CollectConfig(episodes=10, seed=3))
    assert all(p.town_seed < 800 for p in a)
    val = make_plan(CollectConfig(episodes=10, town_seeds="val"))
    assert all(800 <= p.town_seed < 900 for p in val)
    with pytest.raises(ValueError, match="town_seeds"):
        CollectConfig(town_seeds="nope!")
    with pytest.raises(ValueError, match="half-open.*'5' or '5-6'"):  # a one-town range
        CollectConfig(town_seeds="5-5")
    assert CollectConfig(town_seeds="5").town_seed_list() == [5]
    assert CollectConfig(town_seeds="5-6").town_seed_list() == [5]
    with pytest.raises(ValueError, match="flat_fraction"):
        CollectConfig(flat_fraction=2.0)


def test_perturber_changes_executed_action_only_in_spells():
    p = Perturber(np.random.default_rng(0), 0.1)
    action = np.array([0.1, 0.3, 0.0], np.float32)
    flags = []
    for _ in range(2000):
        executed, spell = p.apply(action)
        flags.append(spell)
        assert spell or np.array_equal(executed, action)
    share = np.mean(flags)
    assert 0.05 < share < 0.3  # about mean spell length / (gap + length)


@pytest.mark.slow
def test_ray_backend_on_a_local_two_cpu_cluster(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    out = tmp_path / "nmr-ray-v0"
    args = ["collect", "--out", str(out), "--episodes", "2", *TINY[:-4], "--workers", "2"]
    result = runner.invoke(app, [*args, "--backend", "ray", *TINY[-2:]])
    assert result.exit_code == 0, result.output
    report = verify_dataset(out)
    assert report.ok and report.episodes == 2


@pytest.mark.slow
def test_a_crest_collection_records_its_relief_and_refuses_an_unknown_one(tmp_path):
    out = tmp_path / "crest-v0"
    args = ["collect", "--out", str(out), "--episodes", "1", "--flat-fraction", "0", *TINY]
    result = runner.invoke(app, [*args, "--relief", "crest"])
    assert result.exit_code == 0, result.output
    meta = json.loads((out / "data" / "0" / "metadata.json").read_text())
    assert meta["relief"] == "crest" and meta["max_grade"] == 0.12
    bad = runner.invoke(app, [*args, "--relief", "alpine"])
    assert bad.exit_code != 0 and "relief" in bad.output


def test_hills_fraction_mixes_hills_towns_into_the_graded_episodes():
    from dataclasses import replace

    from expert.collect import make_plan
    from expert.config import CollectConfig

    base = CollectConfig(episodes=40, seed=3)
    mixed = replace(base, hills_fraction=0.5)
    before, after = make_plan(base), make_plan(mixed)
    strip = [(p.town_seed, p.seed, p.flat, p.perturbed) for p in before]
    assert strip == [(p.town_seed, p.seed, p.flat, p.perturbed) for p in after]  # same draws
    assert not any(p.hills for p in before)
    hills = [p for p in after if p.hills]
    assert 8 <= len(hills) <= 24 and not any(p.flat for p in hills)
    assert mixed.terrain(False, True) == {"flat": False, "max_grade": 0.30, "relief": "hills"}
    assert mixed.terrain(True, True)["flat"] and mixed.terrain(False, False)["relief"] == "rolling"
    with pytest.raises(ValueError, match="hills_fraction"):
        CollectConfig(hills_fraction=1.5)


def test_a_dataset_from_before_the_signal_camera_resumes_only_without_it(tiny):
    from expert.dataset import METADATA

    path = tiny / "data" / METADATA
    meta = json.loads(path.read_text())
    plan = meta["nmr"]["plan"]
    assert plan.pop("signal_camera") is True  # recorded with the rig's six cameras
    path.write_text(json.dumps(meta))  # as a collection stored before the field
    args = ["collect", "--out", str(tiny), "--episodes", "2", *TINY]
    refused = runner.invoke(app, args)
    assert refused.exit_code != 0 and "signal_camera" in refused.output
    resumed = runner.invoke(app, [*args, "--no-signal-camera"])
    assert resumed.exit_code == 0 and "2 already there" in resumed.output


def test_hard_fraction_drives_some_hills_episodes_in_the_hard_world():
    from dataclasses import replace

    from expert.collect import make_plan
    from expert.config import CollectConfig
    from nmr_env.suites import SUITE_WORLDS

    hills = CollectConfig(episodes=60, seed=3, hills_fraction=0.5)
    mixed = replace(hills, hard_fraction=0.5)
    before, after = make_plan(hills), make_plan(mixed)
    strip = [(p.town_seed, p.seed, p.flat, p.perturbed, p.hills) for p in before]
    assert strip == [(p.town_seed, p.seed, p.flat, p.perturbed, p.hills) for p in after]
    hard = [p for p in after if p.hard]
    assert hard and all(p.hills for p in hard) and len(hard) < sum(p.hills for p in after)
    opts = hard[0].env_options(mixed)
    world = SUITE_WORLDS["hard"]
    assert opts["relief"] == "hills" and opts["lanes_per_direction"] == 1
    assert opts["event_spacing"] == world.event_spacing and opts["num_walkers"] == world.num_walkers
    assert "route_length" not in opts  # the collection's own
    assert next(p for p in after if p.hills and not p.hard).env_options(mixed) == mixed.terrain(
        False, True
    )
    with pytest.raises(ValueError, match="hard_fraction"):
        CollectConfig(hard_fraction=-0.1)


@pytest.mark.slow
def test_a_hard_world_episode_is_recorded_as_one_with_its_events(tmp_path):
    out = tmp_path / "hard-v0"
    args = ["collect", "--out", str(out), "--episodes", "1", "--flat-fraction", "0",
            "--hills-fraction", "1", "--hard-fraction", "1", *TINY[2:],
            "--route-length", "160", "--max-steps", "60"]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    meta = json.loads((out / "data" / "0" / "metadata.json").read_text())
    assert meta["hard"] is True and meta["relief"] == "hills"
    assert meta["events"] and {"kind", "state"} <= set(meta["events"][0])  # planned on the route
    assert verify_dataset(out).ok
