"""The driving stack drives as the code that wrote its reference did.

``data/short_route.npz`` holds every action of the shipped agents and the expert on a short
Graded route (``scripts/short_route_reference.py``; first written by the code before the
driving stack became one component, at commit 56315bc, and rewritten when the shipped files
or the default stack changed). The test replays those actions, so the car passes through the
stored states on any CPU, and compares the action the agent chooses at each step: float32
rounding of the model on another CPU (about 1e-5 of its outputs) moves it by far less than the
tolerance, while any change of a rule or a gain moves it by more (or flips a followed hazard).
(Driving the agent's own actions instead, another CPU's rounding grows over the closed loop: on
an AVX-512 machine the first step off by more than 1e-3 was step 23.)
"""

from pathlib import Path

import numpy as np
import pytest

REFERENCE = Path(__file__).parent / "data" / "short_route.npz"
ACTION_ATOL = 1e-3  # [1] of actions in [-1, 1]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nmr", "planar", "expert"])
def test_the_short_route_is_driven_as_before(name, load_script):
    reference = np.load(REFERENCE)
    drive = load_script("short_route_reference").drive
    actions, hazards = drive(name, replay=reference[f"{name}_actions"])
    np.testing.assert_allclose(actions, reference[f"{name}_actions"], rtol=0, atol=ACTION_ATOL)
    assert hazards == reference[f"{name}_hazards"].tolist()
