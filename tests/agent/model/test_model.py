import numpy as np
import pytest
import torch

from nmr_agent.model.config import PRESETS, RETIRED, ModelConfig, preset
from nmr_agent.model.networks import build_model
from nmr_agent.model.projection import TokenSampler, model_rig
from nmr_agent.model.resnet import fuse_batch_norm
from nmr_agent.training.losses import compute_losses
from nmr_agent.training.sampling import boundary_distance, sample_queries

#: The surround rig alone (the recipe before the narrow camera), for geometry tests.
SURROUND = ["images_per_frame=4", "narrow_camera=false"]


def _inputs(cfg, b=2, q=10):
    torch.manual_seed(0)
    images = torch.randint(0, 255, (b, cfg.images_per_frame, cfg.image_height, cfg.image_width, 3))
    points = torch.rand(b, q, 3) * torch.tensor([40.0, 40.0, 2.0]) + torch.tensor([-4, -20, -1])
    return (
        images.to(torch.uint8),
        torch.rand(b, 1) * 8,
        torch.tensor([[20.0, 2.0, 0.5]] * b),
        points,
        torch.randint(0, cfg.horizon + 1, (b, q)),
    )


@pytest.mark.parametrize("name", sorted(PRESETS))
@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_shapes_and_attention(kind, name):
    cfg = preset(name)
    model = build_model(kind, cfg).eval()
    with torch.no_grad():
        out = model(*_inputs(cfg))
    n = cfg.iterations
    assert out["logits"].shape == (n, 2, 10, cfg.classes)
    assert out["offsets"].shape == (n, 2, 10, 2)
    assert len(out["attention"]) == n
    for att in out["attention"]:
        assert att.shape == (2, 10, cfg.tokens)
        assert torch.allclose(att.sum(-1), torch.ones(2, 10), atol=1e-5)
    assert torch.allclose(out["attention"][0], torch.full_like(out["attention"][0], 1 / cfg.tokens))
    assert not torch.allclose(out["attention"][1], out["attention"][0])
    if kind == "nmr":
        assert out["ctrl"].shape == (2, cfg.net_e, cfg.net_f, 3)
        assert out["uv"].shape == (2, 10, 2) and out["s"].shape == (2, 10, 2)
        assert torch.all((out["uv"] >= 0) & (out["uv"] <= 1))


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_a_query_for_some_heads_is_the_full_querys_last_iteration(kind):
    cfg = preset("cpu")
    model = build_model(kind, cfg).eval()
    images, speed, target, points, t = _inputs(cfg)
    with torch.no_grad():
        enc = model.encode(images, speed)
        full = model.query(enc, target, points, t)
        some = model.query(enc, target, points, t, heads=frozenset({"logits", "path_offsets"}))
        with pytest.raises(ValueError, match="heads"):
            model.query(enc, target, points, t, heads=frozenset({"logit"}))
    assert "offsets" not in some and some["logits"].shape == (1, 2, 10, cfg.classes)
    assert torch.allclose(some["logits"][0], full["logits"][-1], atol=1e-6)
    assert torch.allclose(some["path_offsets"][0], full["path_offsets"][-1], atol=1e-6)


def test_config_round_trip_and_errors():
    cfg = preset("paper")
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        ModelConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    with pytest.raises(ValueError, match="preset"):
        preset("huge")
    with pytest.raises(ValueError, match="tokens_per_image"):
        ModelConfig(tokens_per_image=10)
    with pytest.raises(ValueError, match="model"):
        build_model("bev", cfg)


def test_stored_configs_may_name_retired_options_only_with_the_computed_value():
    stored = preset("cpu").to_dict()
    old = {**stored, **{k: list(v) if isinstance(v, tuple) else v for k, v in RETIRED.items()}}
    assert ModelConfig.from_dict(old) == preset("cpu")
    # a file stored before the loss weights moved to training and ``cameras`` was renamed
    older = {k: v for k, v in stored.items() if k != "images_per_frame"}
    older.update(cameras=stored["images_per_frame"], eta_pc=10.0, light_weights=[1, 1, 8, 1])
    assert ModelConfig.from_dict(older) == preset("cpu")
    with pytest.raises(ValueError, match="removed option target_switch"):
        ModelConfig.from_dict({**stored, "target_switch": 7.5})
    with pytest.raises(ValueError, match="removed option output_stride"):
        ModelConfig.from_dict({**stored, "output_stride": 8})
    with pytest.raises(ValueError, match="removed option surface_head"):
        ModelConfig.from_dict({**stored, "surface_head": "mean"})
    del stored["projected_tokens"]
    with pytest.raises(ValueError, match="lacks.*projected_tokens"):
        ModelConfig.from_dict(stored)
    with pytest.raises(ValueError, match="unknown ModelConfig field 'frames'"):
        preset("cpu").with_overrides(["frames=2"])


def test_the_surface_head_knows_where_a_token_came_from():
    """Swapping two cameras' tokens leaves their mean alone but moves the predicted surface."""
    torch.manual_seed(0)
    model = build_model("nmr", preset("cpu"))
    torch.nn.init.normal_(model.ctrl_head[-1].weight, std=0.1)  # zero-initialised
    p = preset("cpu").tokens_per_image
    tokens = torch.randn(1, preset("cpu").tokens, preset("cpu").channels)
    swapped = torch.cat([tokens[:, p : 2 * p], tokens[:, :p], tokens[:, 2 * p :]], 1)
    assert torch.allclose(tokens.mean(1), swapped.mean(1), atol=1e-6)
    assert not torch.allclose(model.surface(tokens), model.surface(swapped), atol=1e-6)


def test_resnet_has_output_stride_16():
    net = build_model("nmr", preset("cpu"))
    x = torch.zeros(1, 3, 96, 128)
    assert net.encoder.backbone(x).shape[-2:] == (6, 8)


def test_batch_norm_folded_for_inference_computes_the_same_encoding():
    import copy

    cfg = preset("cpu").with_overrides(["images_per_frame=2", "resnet_layers=1,1",
                                        "resnet_widths=8,16", "projected_stages=1"])  # fmt: skip
    torch.manual_seed(0)
    model = build_model("nmr", cfg)
    for m in model.modules():  # statistics and affine parameters away from the identity
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.3, 0.3), m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5), m.bias.data.uniform_(-0.2, 0.2)
    model.eval()
    fused = copy.deepcopy(model).for_inference()
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
    images = torch.randint(0, 256, (2, 2, cfg.image_height, cfg.image_width, 3), dtype=torch.uint8)
    speed = torch.tensor([[3.0], [7.0]])
    with torch.no_grad():
        a, b = model.encode(images, speed), fused.encode(images, speed)
    for key in ("tokens", "ctrl"):
        torch.testing.assert_close(a[key], b[key], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(a["maps"][0], b["maps"][0], atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="eval"):
        fuse_batch_norm(build_model("nmr", cfg).encoder.backbone.train())


@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_decision_heads_see_the_speed_only_when_told(kind):
    """Speed-free by default: the light state and the brake cause come from the images."""
    torch.manual_seed(0)
    images = torch.randint(0, 256, (1, 2, 96, 128, 3), dtype=torch.uint8)
    small = ["images_per_frame=2", "resnet_layers=1,1", "resnet_widths=8,16", "projected_stages=1",
             "decision_heads=true"]  # fmt: skip
    for speed_seen in (False, True):
        cfg = preset("cpu").with_overrides([*small, f"decision_speed={str(speed_seen).lower()}"])
        model = build_model(kind, cfg).eval()
        with torch.no_grad():
            slow, fast = (model.encode(images, torch.tensor([[v]])) for v in (0.0, 9.0))
        assert not torch.equal(slow["tokens"], fast["tokens"])  # the field reads the speed
        same = torch.equal(slow["decision"]["light_logits"], fast["decision"]["light_logits"])
        assert same != speed_seen, speed_seen
    assert ModelConfig.from_dict({k: v for k, v in ModelConfig().to_dict().items()
                                  if k != "decision_speed"}).decision_speed  # fmt: skip


def test_projected_tokens_read_the_token_under_a_points_pixel():
    """A point back-projected from a token's centre samples that token; planar ignores z."""
    cfg = preset("cpu").with_overrides(["projected_stages=", *SURROUND])  # the tokens alone
    sampler = TokenSampler(cfg)
    rig, side, p = model_rig(cfg), cfg.token_side, cfg.tokens_per_image
    width, height = cfg.image_width / side, cfg.image_height / side  # [px] per token
    tokens = torch.zeros(1, cfg.tokens, cfg.channels)
    points, expected = [], []
    for cam, to_ego in enumerate(rig.extrinsics()):
        for row in range(side):
            for col in range(1, side - 1):  # the outer columns overlap the next camera's image
                tokens[0, cam * p + row * side + col, :3] = torch.tensor([cam, row, col])
                pixel = [(col + 0.5) * width, (row + 0.5) * height]
                ray = np.linalg.solve(rig.intrinsics()[cam], [*pixel, 1.0]) * 15.0  # 15 m deep
                points.append((to_ego @ [*ray, 1.0])[:3])
                expected.append([cam, row, col])
    points = torch.tensor(np.array(points), dtype=torch.float32)[None]
    out = sampler(tokens, points)
    assert out.shape == (1, len(expected), cfg.channels + 1)
    assert torch.allclose(out[0, :, :3], torch.tensor(expected, dtype=torch.float32), atol=1e-4)
    assert torch.all(out[0, :, -1] == 1)
    # below the car, under every camera's image: no camera shows it
    hidden = sampler(tokens, torch.tensor([[[0.4, 0.0, 0.0]]]))
    assert torch.all(hidden == 0)
    planar = build_model("planar", cfg).eval()
    images, speed, target, pts, t = _inputs(cfg)
    with torch.no_grad():
        enc = planar.encode(images, speed)
        raised = pts.clone()
        raised[..., 2] += 3.0
        a, b = planar.query(enc, target, pts, t), planar.query(enc, target, raised, t)
    assert torch.equal(a["logits"], b["logits"])
    nmr = build_model("nmr", cfg)
    out = nmr(images, speed, target, pts, t)
    out["logits"].sum().backward()
    extra = nmr.field.extra_columns  # the sampler's output: (tokens, flag)
    assert extra.stop - extra.start == cfg.channels + 1
    assert nmr.field.trunk[0].weight.grad[:, extra].abs().sum() > 0
    off = preset("cpu").with_overrides(["projected_tokens=false", "projected_stages="])
    assert build_model("nmr", off).sampler is None


def test_projected_stages_sample_the_finer_resnet_map_at_the_same_pixel():
    """A stage-2 map (stride 8) is read at a point's pixel, beside the tokens; bad stages fail."""
    cfg = preset("cpu").with_overrides(SURROUND)  # the shipped recipe: tokens and stage-2 map
    assert cfg.projected_tokens and cfg.projected_stages == (2,)
    stride, width, rig = 8, cfg.resnet_widths[2], model_rig(cfg)
    rows, cols = cfg.image_height // stride, cfg.image_width // stride
    fine = torch.zeros(cfg.images_per_frame, width, rows, cols)
    points, expected = [], []
    for cam, to_ego in enumerate(rig.extrinsics()):
        for row in range(rows):
            for col in range(3, cols - 3):  # the outer columns overlap the next camera's image
                fine[cam, :3, row, col] = torch.tensor([cam, row, col])
                pixel = [(col + 0.5) * stride, (row + 0.5) * stride]
                ray = np.linalg.solve(rig.intrinsics()[cam], [*pixel, 1.0]) * 15.0  # 15 m deep
                points.append((to_ego @ [*ray, 1.0])[:3])
                expected.append([cam, row, col])
    points = torch.tensor(np.array(points), dtype=torch.float32)[None]
    c = cfg.channels
    out = TokenSampler(cfg)(torch.zeros(1, cfg.tokens, c), points, [fine])
    assert out.shape == (1, len(expected), c + width + 1)
    assert torch.allclose(out[0, :, c : c + 3], torch.tensor(expected).float(), atol=1e-4)
    assert torch.all(out[0, :, :c] == 0) and torch.all(out[0, :, -1] == 1)
    images, speed, target, pts, t = _inputs(cfg)
    nmr = build_model("nmr", cfg)
    enc = nmr.encode(images, speed)
    assert [m.shape for m in enc["maps"]] == [(2 * cfg.images_per_frame, width, rows, cols)]
    nmr.query(enc, target, pts, t)["logits"].sum().backward()
    start = nmr.field.extra_columns.start + c  # the sampler's output: (tokens, stage map, flag)
    assert nmr.field.trunk[0].weight.grad[:, start : start + width].abs().sum() > 0
    with pytest.raises(ValueError, match="projected_stages"):
        cfg.with_overrides(["projected_stages=4"])  # the cpu preset's stages are 0..3
    with pytest.raises(ValueError, match="projected_tokens"):
        preset("cpu").with_overrides(["projected_tokens=false", "projected_stages=1"])


def test_config_overrides_parse_as_the_field_types_and_name_bad_fields():
    cfg = preset("cpu").with_overrides(
        ["tokens_per_image=36", "hidden=64", "resnet_widths=8,16,32,64"]
    )
    assert (cfg.tokens_per_image, cfg.hidden, cfg.resnet_widths) == (36, 64, (8, 16, 32, 64))
    assert cfg.resnet_layers == preset("cpu").resnet_layers  # the rest is the preset's
    for bad, name in (("bogus=1", "bogus"), ("hidden", "FIELD=VALUE"), ("hidden=wide", "hidden"),
                      ("eta_pc=10", "training option now: nmr train --eta-pc"),
                      ("cameras=4", "renamed images_per_frame")):  # fmt: skip
        with pytest.raises(ValueError, match=name):
            preset("cpu").with_overrides([bad])


def test_nmr_gradients_reach_the_surface_head_through_the_declarative_layer():
    cfg = preset("cpu")
    model = build_model("nmr", cfg)
    out = model(*_inputs(cfg))
    # only the class logits: their dependence on the surface goes through (u, v) -> (s_u, s_v)
    out["logits"].sum().backward()
    grad = model.ctrl_head[-1].weight.grad
    assert grad is not None and grad.abs().sum() > 0


def _grid_with_two_classes():
    sem = np.zeros((5, 96, 96), np.uint8)
    sem[:, 30:60, :] = 1  # a road band
    sem[:, 40:44, 50:54] = 2  # an obstacle
    return sem


def test_boundary_distance_is_zero_on_edges():
    sem = _grid_with_two_classes()[0]
    d = boundary_distance(sem)
    assert d[30, 10] == 0 and d[29, 10] == 0
    assert d[45, 10] == pytest.approx(14.0, abs=0.5)


def test_edge_aware_samples_concentrate_near_boundaries_and_cover_the_region():
    sem = _grid_with_two_classes()
    valid = np.ones(5, np.uint8)
    rng = np.random.default_rng(0)
    dist = boundary_distance(sem[0])
    edge_d, uni_d, cover = [], [], np.zeros((12, 12), bool)
    for _ in range(20):
        ix, iy, t = sample_queries(sem, valid, 5, 128, rng, "edge")
        road = sem[t, ix, iy] == 1
        edge_d.append((dist[ix, iy][road] <= 3).mean())
        cover[ix // 8, iy // 8] = True
        ix, iy, t = sample_queries(sem, valid, 5, 128, rng, "uniform")
        road = sem[t, ix, iy] == 1
        uni_d.append((dist[ix, iy][road] <= 3).mean())
    # share of road queries within 3 cells of a class boundary
    assert np.mean(edge_d) > 1.6 * np.mean(uni_d)
    assert cover.all()  # every 4 m block of the region got queries
    ix, iy, t = sample_queries(sem, valid, 5, 128, rng, "uniform")
    assert np.bincount(sem[t, ix, iy], minlength=5)[2] >= 128  # the obstacle class gets its K


def test_losses_have_every_term():
    cfg = preset("cpu").with_overrides(["decision_heads=false", "path_head=false"])  # test_train
    for kind in ("nmr", "planar"):
        model = build_model(kind, cfg)
        images, speed, target, points, t = _inputs(cfg)
        batch = {
            "query_class": torch.randint(0, 5, (2, 10)),
            "offset_target_nmr": torch.randn(2, 10, 2),
            "offset_target_planar": torch.randn(2, 10, 2),
            "offset_mask": torch.ones(2, 10, dtype=torch.bool),
            "surface_ctrl": torch.zeros(2, 5, 7, 3),
            "arc_uv": torch.rand(2, 8, 2),
            "arc_s": torch.randn(2, 8, 2),
        }
        terms = compute_losses(model, model(images, speed, target, points, t), batch)
        expected = {"ce", "off", "total"} | ({"pc", "arc"} if kind == "nmr" else set())
        assert set(terms) == expected
        assert torch.isfinite(terms["total"])


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["nmr", "planar"])
def test_overfits_one_small_batch_of_real_labels(kind, tiny_dataset):
    from nmr_agent.training.data import TrainingFrames, model_inputs

    torch.manual_seed(0)
    cfg = preset("cpu")
    frames = TrainingFrames(tiny_dataset, cfg)
    batch = torch.utils.data.default_collate([frames[3], frames[30]])
    model = build_model(kind, cfg)
    opt = torch.optim.Adam(model.parameters(), 2e-3)
    losses = []
    for _ in range(150):
        terms = compute_losses(model, model(*model_inputs(batch)), batch)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        losses.append(terms["total"].item())
    assert losses[-1] < 0.1 * losses[0]


def test_token_sampler_pixels_are_the_rigs_projection():
    """The model projects points through the env's rig geometry (nmr_env.camera), in torch."""
    cfg = preset("cpu")
    sampler, rig = TokenSampler(cfg), model_rig(cfg)
    rng = np.random.default_rng(0)
    points = np.c_[rng.uniform(-8, 40, 200), rng.uniform(-24, 24, 200), rng.uniform(-2, 3, 200)]
    uv, shown = rig.project(points)
    grid, shown_t = sampler.pixels(torch.tensor(points, dtype=torch.float32)[None])
    size = np.array([cfg.image_width, cfg.image_height])
    pixels = (grid[0].numpy() + 1) / 2 * size  # grid_sample's [-1, 1] back to pixels
    np.testing.assert_array_equal(shown_t[0].numpy(), shown)
    np.testing.assert_allclose(pixels[shown], uv[shown], atol=1e-3)
    assert shown.any(0).all()  # every camera sees some of the points


def test_views_select_the_surround_images_of_the_full_rig_and_refuse_others():
    surround, full = ModelConfig(images_per_frame=4, narrow_camera=False), ModelConfig()
    images = torch.arange(5).view(1, 5, 1, 1, 1).expand(1, 5, 2, 2, 3)
    assert surround.views(images)[0, :, 0, 0, 0].tolist() == [0, 1, 2, 3]
    assert full.views(images) is images
    with pytest.raises(ValueError, match="reads 5 images"):
        full.views(images[:, :4])
    assert model_rig(full).names == ("front", "left", "right", "rear", "narrow")
    old = {k: v for k, v in surround.to_dict().items() if k != "narrow_camera"}
    assert ModelConfig.from_dict(old) == surround  # files stored before the field: no narrow
    # the env's rig now ends with the signal camera: a model of the narrow rig reads its prefix
    rig6 = torch.arange(6).view(1, 6, 1, 1, 1).expand(1, 6, 2, 2, 3)
    assert full.views(rig6)[0, :, 0, 0, 0].tolist() == [0, 1, 2, 3, 4]
    assert surround.views(rig6)[0, :, 0, 0, 0].tolist() == [0, 1, 2, 3]
    signal = ModelConfig(images_per_frame=6, signal_camera=True)
    assert signal.views(rig6) is rig6
    assert model_rig(signal).names == ("front", "left", "right", "rear", "narrow", "signal")
    with pytest.raises(ValueError, match="signal camera"):
        signal.views(images)
    with pytest.raises(ValueError, match="needs narrow_camera"):
        ModelConfig(images_per_frame=5, narrow_camera=False, signal_camera=True)
    no_signal = {k: v for k, v in full.to_dict().items() if k != "signal_camera"}
    assert ModelConfig.from_dict(no_signal) == full  # stored before the field: no signal camera


def test_overrides_from_a_base_rebuild_the_config():
    import dataclasses

    cpu, paper = preset("cpu"), preset("paper")
    changed = dataclasses.replace(cpu, path_head=False, hidden=64, projected_stages=())
    items = changed.overrides_from(cpu)
    assert set(items) == {"path_head=false", "hidden=64", "projected_stages="}
    assert cpu.with_overrides(items) == changed
    assert cpu.with_overrides(paper.overrides_from(cpu)) == dataclasses.replace(paper, name="cpu")
    assert cpu.overrides_from(cpu) == ()
