import numpy as np
import pytest
import torch

from nmr_env import bezier


def _plane_fit(slope_x=0.0, slope_y=0.0):
    gx, gy = bezier.cell_centres()
    fitter = bezier.SurfaceFitter(gx.ravel(), gy.ravel())
    return fitter.fit(slope_x * gx.ravel() + slope_y * gy.ravel())


def test_fit_of_inclined_plane_is_exact():
    ctrl = _plane_fit(np.tan(0.1), np.tan(-0.05))
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 1, 50), rng.uniform(0, 1, 50)
    pts = bezier.evaluate(ctrl, u, v)
    np.testing.assert_allclose(
        pts[:, 0], bezier.X_MIN + v * (bezier.X_MAX - bezier.X_MIN), atol=1e-9
    )
    np.testing.assert_allclose(
        pts[:, 1], bezier.Y_MIN + u * (bezier.Y_MAX - bezier.Y_MIN), atol=1e-9
    )
    np.testing.assert_allclose(
        pts[:, 2], np.tan(0.1) * pts[:, 0] + np.tan(-0.05) * pts[:, 1], atol=1e-9
    )


@pytest.mark.parametrize("theta", [0.0, 0.06, 0.15])
def test_arc_lengths_on_inclined_plane_equal_length_over_cos(theta):
    ctrl = _plane_fit(np.tan(theta), 0.0)
    u = np.array([0.5, 0.2, 0.9])
    v = np.array([1.0, 0.0, 0.6])
    s_u, s_v = bezier.arc_lengths(ctrl, u, v)
    x = bezier.X_MIN + v * (bezier.X_MAX - bezier.X_MIN)
    y = bezier.Y_MIN + u * (bezier.Y_MAX - bezier.Y_MIN)
    np.testing.assert_allclose(s_v, x / np.cos(theta), rtol=1e-9)
    np.testing.assert_allclose(s_u, y, rtol=1e-9, atol=1e-9)  # no slope across


def test_cross_slope_stretches_s_u():
    phi = 0.08
    ctrl = _plane_fit(0.0, np.tan(phi))
    s_u, s_v = bezier.arc_lengths(ctrl, np.array([1.0]), np.array([bezier.V_EGO]))
    assert s_u[0] == pytest.approx(bezier.Y_MAX / np.cos(phi), rel=1e-9)
    assert s_v[0] == pytest.approx(0.0, abs=1e-12)


def test_torch_matches_numpy_and_is_differentiable():
    rng = np.random.default_rng(1)
    ctrl = np.concatenate([bezier.regular_net_xy(), rng.normal(0, 0.5, (5, 7, 1))], -1)
    u, v = rng.uniform(0, 1, 8), rng.uniform(0, 1, 8)
    ref = bezier.arc_lengths(ctrl, u, v)
    ct = torch.tensor(ctrl, requires_grad=True)
    out = bezier.arc_lengths(ct, torch.tensor(u), torch.tensor(v))
    for a, b in zip(ref, out, strict=True):
        np.testing.assert_allclose(a, b.detach().numpy(), rtol=1e-10)
    (out[0].sum() + out[1].sum()).backward()
    assert torch.isfinite(ct.grad).all()
    np.testing.assert_allclose(
        bezier.evaluate(ctrl, u, v),
        bezier.evaluate(ct, torch.tensor(u), torch.tensor(v)).detach().numpy(),
    )


def test_arc_lengths_on_a_curved_net_equal_the_polyline_length():
    """On a bumpy, non-regular net, s_u and s_v are the lengths of the iso-lines to the point."""
    rng = np.random.default_rng(2)
    ctrl = np.concatenate([bezier.regular_net_xy(), rng.normal(0, 3.0, (5, 7, 1))], -1)
    ctrl[..., :2] += rng.normal(0, 1.0, (5, 7, 2))
    u, v = np.array([0.9, 0.1, 0.3]), np.array([0.05, 0.7, 1.0])
    s_u, s_v = bezier.arc_lengths(ctrl, u, v)
    line = np.linspace(0, 1, 20_001)
    for k in range(len(u)):
        along_v = bezier.V_EGO + (v[k] - bezier.V_EGO) * line
        pts = bezier.evaluate(ctrl, np.full_like(line, u[k]), along_v)
        length = np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum()
        assert s_v[k] == pytest.approx(np.sign(v[k] - bezier.V_EGO) * length, rel=1e-6)
        along_u = bezier.U_EGO + (u[k] - bezier.U_EGO) * line
        pts = bezier.evaluate(ctrl, along_u, np.full_like(line, v[k]))
        length = np.linalg.norm(np.diff(pts, axis=0), axis=-1).sum()
        assert s_u[k] == pytest.approx(np.sign(u[k] - bezier.U_EGO) * length, rel=1e-6)


def test_partials_match_finite_differences():
    rng = np.random.default_rng(2)
    ctrl = np.concatenate([bezier.regular_net_xy(), rng.normal(0, 1, (5, 7, 1))], -1)
    u, v, h = np.array([0.3]), np.array([0.7]), 1e-6
    su, sv = bezier.partials(ctrl, u, v)
    fd_u = (bezier.evaluate(ctrl, u + h, v) - bezier.evaluate(ctrl, u - h, v)) / (2 * h)
    fd_v = (bezier.evaluate(ctrl, u, v + h) - bezier.evaluate(ctrl, u, v - h)) / (2 * h)
    np.testing.assert_allclose(su, fd_u, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(sv, fd_v, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("n", [0, 1, 4, 6])
def test_bernstein_basis_is_the_closed_form_in_numpy_and_torch(n):
    from math import comb

    t = np.concatenate([[0.0, 1.0], np.random.default_rng(n).uniform(0, 1, 40)])
    exact = np.array([[comb(n, i) * x**i * (1 - x) ** (n - i) for i in range(n + 1)] for x in t])
    np.testing.assert_allclose(bezier.bernstein(n, t), exact, atol=1e-14)
    tt = torch.tensor(t, requires_grad=True)
    basis = bezier.bernstein(n, tt)
    np.testing.assert_allclose(basis.detach().numpy(), exact, atol=1e-14)
    np.testing.assert_allclose(basis.detach().sum(-1).numpy(), 1.0, atol=1e-14)  # unity
    (basis * torch.arange(n + 1.0)).sum().backward()  # Σ k B_k = n t, so the gradient is n
    np.testing.assert_allclose(tt.grad.numpy(), n, atol=1e-12)


def test_basis_first_built_in_inference_mode_still_serves_autograd():
    """An agent's step (inference mode) may build the cached basis constants first; a later
    training step in the same process (``nmr dagger``) must still backpropagate through them."""
    import torch

    from nmr_env import bezier

    bezier._tensors.cache_clear()
    with torch.inference_mode():
        bezier.bernstein(5, torch.rand(4, dtype=torch.float64))
    t = torch.rand(4, dtype=torch.float64, requires_grad=True)
    bezier.bernstein(5, t).sum().backward()
    assert t.grad is not None and torch.isfinite(t.grad).all()


def test_arc_to_uv_inverts_the_arc_lengths_on_steep_relief():
    from nmr_agent.driving.planner import arc_to_uv

    g = torch.Generator().manual_seed(3)
    ctrl = torch.zeros(2, bezier.NET_E, bezier.NET_F, 3)
    ctrl[..., :2] = torch.as_tensor(bezier.regular_net_xy(), dtype=torch.float32)
    ctrl[..., 2] = 6.0 * torch.randn(ctrl.shape[:-1], generator=g)  # grades of 30 % and more
    uv = 0.15 + 0.7 * torch.rand(2, 30, 2, generator=g)  # inside the patch: no clamp
    s = torch.stack(bezier.arc_lengths(ctrl, uv[..., 0], uv[..., 1]), -1)
    back = arc_to_uv(ctrl, s)
    assert torch.allclose(back, uv, atol=1e-5)  # 1e-5 of the patch: under a millimetre
