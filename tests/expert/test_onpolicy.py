"""On-policy collection: counterfactual expert futures, the mixed driver, collect --driver."""

import json

import minari
import numpy as np
import pytest
from conftest import TINY_COLLECT
from typer.testing import CliRunner

from expert.autopilot import Autopilot
from expert.dataset import read_metadata, sha256
from expert.onpolicy import MixedDriver, expert_future
from expert.reader import FrameReader
from nmr_agent.cli import app
from nmr_agent.model.checkpoint import default_checkpoint
from nmr_env.rollout import rollout

runner = CliRunner()


class _Peeking:
    """A learner that is the expert in disguise: it reads the snapshot it is not given."""

    privileged = False
    needs_images = False

    def __init__(self, env) -> None:
        self.env = env
        self.autopilot = Autopilot(env.unwrapped.config.vehicle, env.unwrapped.config.policy_dt)

    def reset(self) -> None:
        self.autopilot.reset()

    def act(self, obs, snapshot):
        assert snapshot is None
        return self.autopilot.act(obs, self.env.unwrapped.snapshot())


@pytest.mark.slow
def test_counterfactual_future_is_what_the_expert_then_does(state_env):
    """With a learner that drives like the expert, each row's counterfactual future is the
    recorded future itself, bit for bit: the look-ahead restores the world exactly."""
    u = state_env.unwrapped
    dt = u.config.policy_dt
    driver = MixedDriver(
        _Peeking(state_env), Autopilot(u.config.vehicle, dt), state_env, 0.0,
        np.random.default_rng(0), dt,
    )  # fmt: skip
    snaps, futures = [], []

    def keep(step):
        assert driver.learner_drove
        snaps.append(step.snapshot)
        futures.append((driver.future, driver.future_valid))

    rollout(state_env, driver, seed=4, max_steps=45, on_step=keep)
    stride = 5
    checked = 0
    for i, (future, valid) in enumerate(futures):
        assert len(future) == 4
        for k, snap in enumerate(future):
            j = i + stride * (k + 1)
            if j >= len(snaps) or not valid[k]:
                continue
            assert np.array_equal(snap.ego.position, snaps[j].ego.position)
            assert snap.time == snaps[j].time
            for a, b in zip(snap.actors, snaps[j].actors, strict=True):
                assert np.array_equal(a.position, b.position)
            checked += 1
    assert checked > 50
    assert any(s.ego.speed > 2.0 for s in snaps)  # the car moved


def test_future_past_the_episode_end_is_invalid(state_env):
    state_env.reset(seed=1)
    u = state_env.unwrapped
    u._timeout = u.time + 1.2  # the route times out after 12 steps
    expert = Autopilot(u.config.vehicle, u.config.policy_dt)
    future, valid = expert_future(state_env, expert, u.config.policy_dt)
    assert valid == [True, True, False, False]
    assert future[2].time == future[3].time == pytest.approx(1.2)
    assert u.time == 0.0  # restored


@pytest.mark.slow
def test_mixed_driver_spells_follow_beta(state_env):
    u = state_env.unwrapped
    dt = u.config.policy_dt
    learner = _Peeking(state_env)
    for beta, want in ((0.0, 1.0), (1.0, 0.0)):
        driver = MixedDriver(learner, Autopilot(u.config.vehicle, dt), state_env, beta,
                             np.random.default_rng(1), dt)  # fmt: skip
        drove = []
        rollout(state_env, driver, seed=2, max_steps=15,
                on_step=lambda s, d=driver, out=drove: out.append(d.learner_drove))  # fmt: skip
        assert np.mean(drove) == want
    with pytest.raises(ValueError, match="beta"):
        MixedDriver(learner, Autopilot(), state_env, 1.5, np.random.default_rng(0), dt)


@pytest.mark.slow
def test_collect_with_a_learned_driver_records_on_policy_rows(tmp_path, monkeypatch):
    out = tmp_path / "nmr-onpolicy-v0"
    args = ["collect", "--out", str(out), "--episodes", "1", "--driver", "planar"]
    args += ["--beta", "0.5", *TINY_COLLECT]
    args[args.index("--max-steps") + 1] = "12"
    summary = tmp_path / "s.json"
    result = runner.invoke(app, [*args, "--json", str(summary)])
    assert result.exit_code == 0, result.output
    assert json.loads(summary.read_text())["driver"] == "planar"
    plan = read_metadata(out / "data")["nmr"]["plan"]
    assert plan["driver"] == "planar" and plan["beta"] == 0.5
    assert plan["checkpoint_sha256"] == sha256(default_checkpoint("planar"))
    reader = FrameReader(out)
    rows = [reader[i] for i in range(len(reader))]
    assert len(rows) == 12
    assert all(r["clean_future"] == 1 for r in rows)
    assert all(r["perturbed"] == r["learner_drove"] for r in rows)  # executed ≠ the label
    assert all(r["label_valid"].tolist() == [1, 1, 1, 1, 1] for r in rows)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    ep = minari.load_dataset(out.name)[0]
    assert ep.infos["learner_drove"].shape == (13,)
    again = runner.invoke(app, args)  # resumes: nothing left to do
    assert again.exit_code == 0 and "0 episodes recorded (1 already there)" in again.output
    other = runner.invoke(app, [*args[: -len(TINY_COLLECT)], "--beta", "0.4", *TINY_COLLECT])
    assert other.exit_code != 0 and "beta" in other.output


def test_collect_rejects_a_checkpoint_without_a_learned_driver(tmp_path):
    args = ["collect", "--out", str(tmp_path / "x"), "--ckpt", "nmr.pt", *TINY_COLLECT]
    result = runner.invoke(app, args)
    assert result.exit_code != 0 and "--ckpt" in result.output
    args = ["collect", "--out", str(tmp_path / "y"), "--driver", "nmr"]
    missing = runner.invoke(app, [*args, "--ckpt", str(tmp_path / "none.pt"), *TINY_COLLECT])
    assert missing.exit_code != 0 and "not found" in missing.output


@pytest.mark.slow
def test_counterfactual_expert_rows_keep_their_labels_through_perturbations(tmp_path):
    """An expert collection with ``--counterfactual``: rows near a perturbation spell regain
    clean waypoint labels, and every other row's labels equal the recorded future's."""
    base = ["collect", "--episodes", "1", "--perturb-fraction", "1", *TINY_COLLECT]
    base[base.index("--max-steps") + 1] = "60"
    plain, cf = tmp_path / "plain-v0", tmp_path / "cf-v0"
    assert runner.invoke(app, [*base, "--out", str(plain)]).exit_code == 0
    result = runner.invoke(app, [*base, "--out", str(cf), "--counterfactual"])
    assert result.exit_code == 0, result.output
    a, b = FrameReader(plain), FrameReader(cf)
    rows_a = [a[i] for i in range(len(a))]
    rows_b = [b[i] for i in range(len(b))]
    assert len(rows_a) == len(rows_b) == 60
    assert all(r["clean_future"] == 1 for r in rows_b)
    dirty = [i for i, r in enumerate(rows_a) if not r["clean_future"]]
    assert dirty, "no perturbation spell in this episode: pick another plan"
    for ra, rb in zip(rows_a, rows_b, strict=True):
        assert np.array_equal(ra["executed_action"], rb["executed_action"])  # same drive
        if ra["clean_future"] and ra["label_valid"].all():
            assert np.array_equal(ra["waypoints"], rb["waypoints"])
            assert np.array_equal(ra["semantics"], rb["semantics"])
    assert any(not np.array_equal(rows_a[i]["waypoints"], rows_b[i]["waypoints"]) for i in dirty)
