"""The training loader's targets against direct evaluations on the frame's labels."""

import numpy as np
import pytest

from nmr_agent.model.config import preset
from nmr_agent.training.config import QuerySampling
from nmr_agent.training.data import ARC_POINTS, TrainingFrames
from nmr_env import bezier


@pytest.mark.parametrize("sampler", ["edge", "uniform"])
def test_sample_targets_match_the_labels(tiny_dataset, sampler):
    import dataclasses

    cfg = dataclasses.replace(preset("cpu"), path_head=False)  # the sampled queries alone
    sampling = QuerySampling(sampler)
    frames = TrainingFrames(tiny_dataset, cfg, sampling, seed=5)
    index = 17
    s, f = frames[index], frames.reader[index]
    pts = s["query_points"].numpy().astype(np.float64)
    t = s["query_t"].numpy()
    ix = np.floor((pts[:, 0] - bezier.X_MIN) / bezier.CELL).astype(int)
    iy = np.floor((pts[:, 1] - bezier.Y_MIN) / bezier.CELL).astype(int)
    np.testing.assert_allclose(pts[:, 2], f["height"][ix, iy], atol=1e-6)
    np.testing.assert_array_equal(s["query_class"].numpy(), f["semantics"][t, ix, iy])
    # Each class's block of K queries lies on that class (edge: after its coverage share).
    k_per, n_cover = (
        sampling.queries_per_class,
        round(sampling.queries_per_class * sampling.coverage),
    )
    first = n_cover if sampler == "edge" else 0
    for k in range(cfg.classes):
        block = slice(k * k_per + first, (k + 1) * k_per)
        present = (f["semantics"][t[block]] == k).reshape(len(t[block]), -1).any(1)
        assert (s["query_class"].numpy()[block][present] == k).all()
    # Arc-length offsets: s(w_t) − s(q), each point integrated on its own.
    ctrl = f["surface_ctrl"].astype(np.float64)

    def arc(x, y):
        u, v = bezier.xy_to_uv(np.atleast_1d(x), np.atleast_1d(y))
        return np.stack(bezier.arc_lengths(ctrl, np.clip(u, 0, 1), np.clip(v, 0, 1)), -1)[0]

    mask = s["offset_mask"].numpy()
    assert mask.any() == bool(f["clean_future"])
    for q in np.nonzero(mask)[0][::7]:
        w = f["waypoints"][t[q] - 1].astype(np.float64)
        expected = arc(w[0], w[1]) - arc(pts[q, 0], pts[q, 1])
        np.testing.assert_allclose(s["offset_target_nmr"][q].numpy(), expected, atol=1e-4)
        np.testing.assert_allclose(
            s["offset_target_planar"][q].numpy(), w[:2] - pts[q, :2], atol=1e-4
        )
    uv = s["arc_uv"].numpy().astype(np.float64)
    assert uv.shape == (ARC_POINTS, 2)
    direct = np.stack(bezier.arc_lengths(ctrl, uv[:, 0], uv[:, 1]), -1)
    np.testing.assert_allclose(s["arc_s"].numpy(), direct, atol=1e-4)


def test_path_priors_follow_the_queries_with_their_offsets_to_the_path_label(tiny_dataset):
    import dataclasses

    from nmr_agent.driving.queries import path_queries
    from nmr_env.labels import PATH_POINTS

    cfg = dataclasses.replace(preset("cpu"), path_head=True)
    frames = TrainingFrames(tiny_dataset, cfg, seed=5)
    s, f = frames[17], frames.reader[17]
    slots = slice(-PATH_POINTS, None)
    pts = s["query_points"].numpy().astype(np.float64)
    ctrl = f["surface_ctrl"].astype(np.float64)
    prior = path_queries()[0].numpy()
    u, v = bezier.xy_to_uv(prior[:, 0].astype(np.float64), prior[:, 1].astype(np.float64))
    np.testing.assert_allclose(pts[slots, :2], prior[:, :2])
    np.testing.assert_allclose(pts[slots, 2], bezier.evaluate(ctrl, u, v)[:, 2], atol=1e-5)
    assert (s["query_t"].numpy()[slots] == 0).all() and (
        s["query_class"].numpy()[slots] == -100
    ).all()
    assert not s["offset_mask"].numpy()[slots].any()
    mask = s["path_mask"].numpy()
    assert mask[slots].all() and not mask[:-PATH_POINTS].any()
    path = f["path"].astype(np.float64)
    np.testing.assert_allclose(
        s["path_target_planar"].numpy()[slots], path[:, :2] - prior[:, :2], atol=1e-5
    )

    def arc(x, y):
        u, v = bezier.xy_to_uv(x, y)
        return np.stack(bezier.arc_lengths(ctrl, np.clip(u, 0, 1), np.clip(v, 0, 1)), -1)

    expected = arc(path[:, 0], path[:, 1]) - arc(pts[slots, 0], pts[slots, 1])
    np.testing.assert_allclose(s["path_target_nmr"].numpy()[slots], expected, atol=1e-4)
