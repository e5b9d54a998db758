import importlib.util
from pathlib import Path

import gymnasium as gym
import pytest

import nmr_env  # noqa: F401

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


@pytest.fixture
def load_script():
    """Imports ``scripts/{name}.py`` (the reference writers are scripts, not package modules)."""

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture
def state_env():
    """A state-only graded env on a fixed town (fast)."""
    env = gym.make("NMR-Graded-v0", cameras=None, town_seed=3)
    try:
        yield env
    finally:
        env.close()


@pytest.fixture
def blind_driver():
    """A route follower that ignores actors and lights: pure pursuit, fixed throttle."""
    import numpy as np

    from expert.controllers import lookahead_distance, pure_pursuit_steer
    from nmr_env.dynamics import VehicleParams

    params = VehicleParams()

    def act(snap, throttle=0.45):
        ego, route = snap.ego, snap.route
        s_aim = min(snap.route_progress + lookahead_distance(ego.speed), route.length)
        aim = np.array([np.interp(s_aim, route.s, route.points[:, k]) for k in (0, 1)])
        rel = aim - ego.position[:2]
        c, s = np.cos(ego.yaw), np.sin(ego.yaw)
        steer = pure_pursuit_steer(params, c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1])
        return np.array([steer, throttle if ego.speed < 8 else 0.0, 0.0], np.float32)

    return act


TINY_COLLECT = [
    "--route-length", "40", "--max-steps", "25", "--workers", "1", "--town-seeds", "0-5",
]  # fmt: skip


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A 2-episode, 50-frame dataset made by ``nmr collect`` (shared by the tests)."""
    from typer.testing import CliRunner

    from nmr_agent.cli import app

    out = tmp_path_factory.mktemp("data") / "nmr-tiny-v0"
    result = CliRunner().invoke(
        app, ["collect", "--out", str(out), "--episodes", "2", *TINY_COLLECT]
    )
    assert result.exit_code == 0, result.output
    return out


@pytest.fixture
def cli_eval(tmp_path):
    """``cli_eval(ckpt, data, frames)``: the metrics ``nmr eval --json`` writes (asserts exit 0)."""
    import json

    from typer.testing import CliRunner

    from nmr_agent.cli import app

    def run(ckpt, data, frames: int = 3) -> dict:
        out = tmp_path / f"eval-{frames}.json"
        args = ["eval", "--ckpt", str(ckpt), "--data", str(data), "--frames", str(frames)]
        result = CliRunner().invoke(app, [*args, "--json", str(out)])
        assert result.exit_code == 0, result.output
        return json.loads(out.read_text())

    return run
