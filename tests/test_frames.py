"""Several observed frames (``ModelConfig.frames`` T > 1): the stack in the data, eval and agent."""

import numpy as np
import pytest
import torch

from expert.dataset import FrameReader
from nmr_agent.agent import ImageHistory, LearnedAgent
from nmr_agent.config import preset
from nmr_agent.data import TrainingFrames
from nmr_agent.encoder import Encoder
from nmr_agent.train import TrainConfig, train


def test_reader_stacks_earlier_frames_and_clamps_at_the_episode_start(tiny_dataset):
    reader = FrameReader(tiny_dataset)
    first = next(i for i in range(1, len(reader)) if reader.locate(i)[1] == 0)  # episode 2
    stack = reader.images(first + 7, (0, 5, 10))
    assert stack.shape == (12, 96, 128, 3)
    for k, row in enumerate((7, 2, 0)):  # 7 − 10 reaches before the start: its first frame
        assert np.array_equal(stack[4 * k : 4 * k + 4], reader[first + row]["images"])
    with pytest.raises(ValueError, match="lags"):
        reader.images(first, (-1,))


def test_training_samples_carry_the_present_then_the_earlier_frame(tiny_dataset):
    cfg = preset("cpu").with_overrides(["frames=2", "frame_gap=3"])
    assert cfg.frame_lags == (0, 3) and cfg.tokens == 2 * 4 * 36
    frames = TrainingFrames(tiny_dataset, cfg)
    images = frames[10]["images"].numpy()
    assert images.shape == (8, 96, 128, 3)
    assert np.array_equal(images[:4], frames.reader[10]["images"])
    assert np.array_equal(images[4:], frames.reader[7]["images"])


def test_image_history_matches_the_reader_at_a_route_start():
    history = ImageHistory((0, 5))
    steps = [np.full((4, 2, 2, 3), k, np.uint8) for k in range(8)]
    first = history.push(steps[0])
    assert first.shape == (8, 2, 2, 3) and (first == 0).all()  # only the first frame so far
    for k in range(1, 8):
        out = history.push(steps[k])
        assert (out[:4] == k).all() and (out[4:] == max(k - 5, 0)).all()
    history.reset()
    buffer = steps[3].copy()
    history.push(buffer)
    buffer[:] = 9  # an env that renders into the same array next step
    assert (history.push(buffer)[4:] == 3).all()


def test_encoder_names_a_wrong_image_count():
    cfg = preset("cpu").with_overrides(["frames=2"])
    with pytest.raises(ValueError, match="images: expected S·T = 4·2"):
        Encoder(cfg)(torch.zeros(1, 4, 96, 128, 3, dtype=torch.uint8), torch.ones(1, 1))
    with pytest.raises(ValueError, match="frame_gap"):
        preset("cpu").with_overrides(["frame_gap=0"])


def test_two_frame_model_trains_evaluates_and_drives(tiny_dataset, tmp_path, cli_eval):
    cfg = TrainConfig(
        model="planar", data=str(tiny_dataset), val=None, out=str(tmp_path), batch_size=4,
        max_steps=2, workers=0, threads=1, checkpoint_every=0, warmup_steps=1, run_name="t2",
        overrides=("frames=2", "tokens_per_image=4", "hidden=64"),
    )  # fmt: skip
    train(cfg, progress=False)
    ckpt = tmp_path / "t2" / "model.pt"
    metrics = cli_eval(ckpt, tiny_dataset, 2)
    assert 0.0 <= metrics["miou"] <= 1.0
    agent = LearnedAgent("planar", ckpt)
    assert agent.model.cfg.frame_lags == (0, 5)
    reader = FrameReader(tiny_dataset)
    for i in range(3):
        f = reader[i]
        obs = {"images": f["images"], "speed": f["speed"], "target_point": f["target_point"]}
        action = agent.act(obs)
        assert action.shape == (3,) and np.isfinite(action).all()
    assert len(agent.history.frames) == 3
    agent.reset()
    assert len(agent.history.frames) == 0


def test_past_frames_without_grad_compute_the_same_tokens_and_train_only_the_present():
    torch.manual_seed(0)
    small = ["frames=2", "resnet_widths=8,8,8,8", "tokens_per_image=4", "channels=16"]
    on = Encoder(preset("cpu").with_overrides(small)).eval()  # BN on running stats
    off = Encoder(preset("cpu").with_overrides([*small, "past_frames_grad=false"])).eval()
    off.load_state_dict(on.state_dict())
    images = torch.rand(2, 8, 96, 128, 3)
    grads = []
    for enc in (on, off):
        x = images.clone().requires_grad_(True)
        out = enc(x, torch.ones(2, 1))
        out.square().sum().backward()
        grads.append(x.grad.abs().sum(dim=(0, 2, 3, 4)))  # per image of the stack
        if enc is on:
            ref = out.detach()
        else:
            assert torch.allclose(out, ref, atol=1e-5)
    assert (grads[0] > 0).all()  # every image, present and past, gets a gradient
    assert (grads[1][:4] > 0).all() and (grads[1][4:] == 0).all()  # only the present's
