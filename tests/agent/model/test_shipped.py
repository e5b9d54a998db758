"""The shipped checkpoints: the default recipe builds them, and they compute what they did.

``data/shipped_outputs.npz`` holds the shipped files' logits, offsets, path offsets and surface
on the fixed inputs below, computed with one torch thread by the code that shipped them (both
files: the five-camera rig with decision and path heads, the path-head DAgger round of
``scripts/reproduce.sh``).
"""

from pathlib import Path

import numpy as np
import pytest
import torch

from nmr_agent.model import ModelConfig, load_checkpoint, model_from_checkpoint
from nmr_agent.model.checkpoint import default_checkpoint
from nmr_agent.training.config import TrainConfig
from nmr_agent.training.dagger import DaggerConfig

REFERENCE = Path(__file__).parent / "data" / "shipped_outputs.npz"
#: Options of a run that say where it ran or how it is named, not what it trains.
RUN_PLACES = {"data", "val", "out", "run_name", "workers", "threads", "log_every"}
#: The training options of the shipped files that differ from the defaults on purpose: the
#: seed of the draw and the precision ``auto`` picks on this machine's CPUs.
CHOSEN = {"seed", "precision", "overrides"}
#: The model options the shipped recipe sets over ``nmr train``'s defaults: its fine-tuning stage
#: adds the path head (``scripts/reproduce.sh``).
SHIPPED_OVERRIDES = ("path_head=true",)


def _inputs(cameras: int = 4):
    rng = np.random.default_rng(0)
    images = torch.from_numpy(rng.integers(0, 256, (1, cameras, 96, 128, 3), dtype=np.uint8))
    speed = torch.tensor([[5.0]])
    target = torch.tensor([[20.0, 1.0, 0.5]])
    xy = rng.uniform([-8, -24], [40, 24], (24, 2))
    points = torch.tensor(np.c_[xy, rng.uniform(-1, 1, 24)], dtype=torch.float32)[None]
    t = torch.from_numpy(rng.integers(0, 5, (1, 24)))
    return images, speed, target, points, t


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_the_default_recipe_is_the_shipped_one(kind):
    ckpt = load_checkpoint(default_checkpoint(kind), kind)
    stored = ModelConfig.from_dict(ckpt["config"]).to_dict()
    built = TrainConfig(model=kind, overrides=SHIPPED_OVERRIDES).model_config().to_dict()
    assert stored == built and tuple(ckpt["train"]["overrides"]) == SHIPPED_OVERRIDES
    defaults = TrainConfig(model=kind).__dict__
    trained = {k: v for k, v in ckpt["train"].items() if k not in RUN_PLACES | CHOSEN}
    if trained.get("init"):  # a DAgger round: fine-tuned by nmr dagger with its defaults
        dagger = DaggerConfig(model=kind)
        assert (trained.pop("max_steps"), trained.pop("lr")) == (dagger.train_steps, dagger.lr)
        rounds = [Path(d).name for d in ckpt["train"]["data"]][1:]
        k = len(rounds)
        assert rounds == [f"{kind}-dagger-r{j}" for j in range(1, k + 1)]
        init = Path(trained.pop("init")).name  # round 1 starts from the path-head fine-tune
        assert init == (f"{kind}-ft-path.pt" if k == 1 else f"{kind}-r{k - 1}.pt")
    assert trained == {k: defaults[k] for k in trained}


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_shipped_checkpoints_give_the_same_outputs(kind):
    reference = np.load(REFERENCE)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, _ = model_from_checkpoint(default_checkpoint(kind), kind)
        with torch.no_grad():
            out = model(*_inputs(model.cfg.cameras))
    finally:
        torch.set_num_threads(threads)
    np.testing.assert_allclose(out["logits"].numpy(), reference[f"{kind}_logits"], atol=1e-5)
    np.testing.assert_allclose(out["offsets"].numpy(), reference[f"{kind}_offsets"], atol=1e-5)
    paths = reference[f"{kind}_path_offsets"]
    np.testing.assert_allclose(out["path_offsets"].numpy(), paths, atol=1e-5)
    if kind == "nmr":
        np.testing.assert_allclose(out["ctrl"].numpy(), reference["nmr_ctrl"], atol=1e-6)
