"""The shipped checkpoints: the default recipe builds them, and they compute what they did.

``data/shipped_outputs.npz`` holds the shipped files' logits, offsets, path offsets and surface
on the script's fixed inputs, computed with one torch thread by the code that shipped them (both
files: the five-camera rig with decision and path heads, the DAgger round of
``scripts/reproduce.sh``); ``scripts/shipped_outputs_reference.py`` writes it.
"""

from pathlib import Path

import numpy as np
import pytest

from nmr_agent.model import ModelConfig, load_checkpoint
from nmr_agent.model.checkpoint import default_checkpoint
from nmr_agent.training.config import TrainConfig
from nmr_agent.training.dagger import DaggerConfig

REFERENCE = Path(__file__).parent / "data" / "shipped_outputs.npz"
#: Tolerance of a stored float32 output, relative to the largest |value| of its tensor. Another
#: CPU's kernels (AVX-512 against AVX2, another summation order) round each float32 sum anew, at
#: ``eps = 1.19e-7`` of its largest terms, and the rounding of the large terms spreads to the
#: small elements: 1e-5 is about 84 eps of the tensor's scale, ten times what an AMD EPYC gave
#: (1.5e-6 at magnitude 24) and a thousand times below any change of the weights that matters.
REFERENCE_REL = 1e-5
#: Options of a run that say where it ran or how it is named, not what it trains.
RUN_PLACES = {"data", "val", "out", "run_name", "workers", "threads", "log_every"}
#: The training options of the shipped files that differ from the defaults on purpose: the
#: seed of the draw and the precision ``auto`` picks on this machine's CPUs.
CHOSEN = {"seed", "precision"}


def assert_matches_reference(actual: np.ndarray, reference: np.ndarray, name: str) -> None:
    """``actual`` equals the stored ``reference`` to :data:`REFERENCE_REL` of its magnitude."""
    assert actual.shape == reference.shape, name
    scale = float(np.abs(reference).max())
    np.testing.assert_allclose(actual, reference, rtol=0, atol=REFERENCE_REL * scale, err_msg=name)


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_the_default_recipe_is_the_shipped_one(kind):
    ckpt = load_checkpoint(default_checkpoint(kind), kind)
    stored = ModelConfig.from_dict(ckpt["config"]).to_dict()
    built = TrainConfig(model=kind).model_config().to_dict()  # the defaults, no override
    assert stored == built
    defaults = TrainConfig(model=kind).__dict__
    trained = {k: v for k, v in ckpt["train"].items() if k not in RUN_PLACES | CHOSEN}
    if trained.get("init"):  # a DAgger round: fine-tuned by nmr dagger with its defaults
        dagger = DaggerConfig(model=kind)
        assert (trained.pop("max_steps"), trained.pop("lr")) == (dagger.train_steps, dagger.lr)
        rounds = [Path(d).name for d in ckpt["train"]["data"]][1:]
        k = len(rounds)
        assert rounds == [f"{kind}-dagger-r{j}" for j in range(1, k + 1)]
        init = Path(trained.pop("init")).name  # round 1 starts from the calibrated base run
        assert init == (f"{kind}-mix.pt" if k == 1 else f"{kind}-r{k - 1}.pt")
    assert trained == {k: defaults[k] for k in trained}


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_shipped_checkpoints_give_the_same_outputs(kind, load_script):
    reference = np.load(REFERENCE)
    for name, value in load_script("shipped_outputs_reference").outputs(kind).items():
        assert_matches_reference(value, reference[f"{kind}_{name}"], f"{kind}_{name}")


def test_the_reference_tolerance_follows_the_magnitude_and_still_catches_a_change():
    reference = np.array([24.0, 0.023, -3.0], np.float32)
    rounded = reference + np.array([1.5e-6, 5e-5 * 0.023, 0.0], np.float32)  # another CPU
    assert_matches_reference(rounded, reference, "rounded")
    with pytest.raises(AssertionError):  # a change of 0.1 % of the scale is a change
        assert_matches_reference(reference + np.float32(0.024), reference, "changed")
