"""The rig shows the ego its own light: the lamp-pixel criterion on the expert's drives."""

import numpy as np
import pytest

from expert.autopilot import Autopilot
from nmr_env.camera import CameraRig
from nmr_env.config import EnvConfig
from nmr_env.visibility import MIN_LAMP_PIXELS, lamp_pixels_along_routes, summarise_visibility


@pytest.mark.slow
def test_own_light_covers_enough_pixels_at_every_distance():
    rows = lamp_pixels_along_routes(Autopilot(), [901, 906], every=3, max_steps=450)
    bins = summarise_visibility(rows, CameraRig.of(EnvConfig()).names)
    assert all(b["frames"] >= 3 for b in bins), bins
    assert all(b["best_p10"] >= MIN_LAMP_PIXELS for b in bins), bins


@pytest.mark.slow
def test_lamp_pixels_count_only_the_lit_lamps_of_that_approach():
    rows = lamp_pixels_along_routes(Autopilot(), [901], every=5, max_steps=150)
    assert rows and all(len(r["pixels"]) == 6 for r in rows)  # surround, narrow, signal
    # far from its line the wide front camera shows the lamp smaller than the narrow one
    far = [r for r in rows if r["distance"] > 15 and r["best"] > 0]
    assert far and np.median([r["pixels"][4] for r in far]) > np.median(
        [r["pixels"][0] for r in far]
    )
