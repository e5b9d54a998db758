"""The driving stack as one component drives as the code before it did.

``data/short_route.npz`` holds every action of the shipped agents and the expert on a short
Graded route, written by the code before the refactor (``scripts/short_route_reference.py``,
at commit 56315bc). On the machine that wrote it the drive is bit-identical; on another CPU
float32 rounding of the model (about 1e-5 of its outputs) moves the actions by far less than
the tolerance below over these 60 steps, while any change of a rule or a gain moves them by
more (or flips a followed hazard).
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]
REFERENCE = Path(__file__).parent / "data" / "short_route.npz"
ACTION_ATOL = 1e-3  # [1] of actions in [-1, 1]


def _script():
    spec = importlib.util.spec_from_file_location(
        "short_route_reference", ROOT / "scripts" / "short_route_reference.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("name", ["nmr", "planar", "expert"])
def test_the_short_route_is_driven_as_before(name):
    reference = np.load(REFERENCE)
    actions, hazards = _script().drive(name)
    np.testing.assert_allclose(actions, reference[f"{name}_actions"], rtol=0, atol=ACTION_ATOL)
    assert hazards == reference[f"{name}_hazards"].tolist()
