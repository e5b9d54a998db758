import numpy as np
import pytest

from nmr_env.camera import CameraRig
from nmr_env.config import EnvConfig


def test_ground_footprint_is_the_projected_trapezoid():
    # One level camera at height h: a cell X ∈ [x1, x2], |Y| ≤ a straight ahead projects to a
    # trapezoid of height f·h·(1/x1 − 1/x2) and parallel sides 2·a·f/x1, 2·a·f/x2.
    h, a, x1, x2 = 1.6, 0.25, 10.0, 10.5
    rig = CameraRig((0.0,), 128, 96, (np.radians(100.0),), mount=(0.0, 0.0, h), tilts=(0.0,))
    f = rig.intrinsics()[0, 0, 0]
    area = rig.ground_footprint(np.array([x1, x2]), np.array([-a, a]))
    assert area.shape == (1, 1)
    assert area[0, 0] == pytest.approx(a * f**2 * h * (1 / x1**2 - 1 / x2**2), rel=1e-9)
    # behind the camera, and below its field of view right under it: no camera shows the cell
    assert rig.ground_footprint(np.array([-x2, -x1]), np.array([-a, a]))[0, 0] == 0.0
    assert rig.ground_footprint(np.array([0.0, 0.5]), np.array([-a, a]))[0, 0] == 0.0


def test_ground_footprint_of_the_surround_rig_is_symmetric_and_shrinks_with_distance():
    rig = CameraRig.of(EnvConfig(narrow_camera=False, signal_camera=False))
    edges = np.arange(-20.0, 20.5, 0.5)
    x0 = rig.mount[0]  # the cameras' common centre is x0 ahead of the ego origin
    area = rig.ground_footprint(x0 + edges, edges)
    # four cameras 90° apart on one centre: a quarter turn about it maps the grid to itself
    assert np.allclose(area, np.rot90(area), rtol=1e-9, atol=1e-12)
    ahead = area[edges[:-1] >= 4.0, 40]  # straight ahead (0 ≤ Y ≤ 0.5 m), from 4 m out
    assert np.all(np.diff(ahead) < 0)
    assert ahead[0] > 1.0 > ahead[-1] > 0.0  # resolved at 4 m, sub-pixel at 20 m


def test_rig_of_an_imageless_config_fails_clearly():
    with pytest.raises(ValueError, match="cameras"):
        CameraRig.of(EnvConfig(cameras=None))


def test_the_signal_camera_shows_a_head_beyond_a_right_bend_the_narrow_one_misses():
    rig = CameraRig.of(EnvConfig())
    assert rig.names == ("front", "left", "right", "rear", "narrow", "signal")
    # a lamp 2.4 m above the rig, 27 m away, 27° right of the axis (a bend before the line)
    az, r = np.radians(-27.0), 27.0
    lamp = np.array(rig.mount) + np.array([r * np.cos(az), r * np.sin(az), 2.4])
    _, shown = rig.project(lamp)
    names = dict(zip(rig.names, shown, strict=True))
    assert names["signal"] and not names["narrow"]
    f = rig.intrinsics()[:, 0, 0]
    assert f[5] == f[4] > 3 * f[0]  # the narrow optics: a lamp ≥ 3× the front camera's width
    # straight ahead the narrow camera shows it, and a left bend keeps it near the axis
    for deg in (0.0, 12.0):
        a = np.radians(deg)
        p = np.array(rig.mount) + np.array([r * np.cos(a), r * np.sin(a), 2.4])
        assert rig.project(p)[1][4]
