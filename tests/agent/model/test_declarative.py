import numpy as np
import pytest
import torch

from nmr_agent.model.declarative import _difference_nets, _surface_jets, project, solve
from nmr_env import bezier


def _plane(a, b, dtype=torch.float64):
    xy = torch.tensor(bezier.regular_net_xy(), dtype=dtype)
    z = a * xy[..., 0] + b * xy[..., 1]
    return torch.cat([xy, z[..., None]], -1)[None]


def _wavy(seed=0):
    g = torch.Generator().manual_seed(seed)
    xy = torch.tensor(bezier.regular_net_xy(), dtype=torch.float64)
    z = 0.8 * torch.randn(5, 7, 1, generator=g, dtype=torch.float64)
    jitter = 0.3 * torch.randn(5, 7, 2, generator=g, dtype=torch.float64)
    return torch.cat([xy + jitter, z], -1)[None]


def test_the_jets_are_the_surface_its_partials_and_their_finite_differences():
    ctrl = _wavy(3)
    uv = torch.rand(1, 40, 2, dtype=torch.float64) * 0.9 + 0.05
    u, v = uv[..., 0], uv[..., 1]
    jets = _surface_jets(_difference_nets(ctrl), u, v)  # S, S_u, S_v, S_uu, S_uv, S_vv
    su, sv = bezier.partials(ctrl, u, v)
    torch.testing.assert_close(jets[..., 0, :], bezier.evaluate(ctrl, u, v), rtol=0, atol=1e-12)
    torch.testing.assert_close(jets[..., 1, :], su, rtol=0, atol=1e-11)
    torch.testing.assert_close(jets[..., 2, :], sv, rtol=0, atol=1e-11)
    h = 1e-5
    suu = (bezier.partials(ctrl, u + h, v)[0] - bezier.partials(ctrl, u - h, v)[0]) / (2 * h)
    suv = (bezier.partials(ctrl, u, v + h)[0] - bezier.partials(ctrl, u, v - h)[0]) / (2 * h)
    svv = (bezier.partials(ctrl, u, v + h)[1] - bezier.partials(ctrl, u, v - h)[1]) / (2 * h)
    for k, fd in ((3, suu), (4, suv), (5, svv)):
        torch.testing.assert_close(jets[..., k, :], fd, rtol=0, atol=1e-5)


def test_points_on_the_surface_come_back_with_their_own_uv():
    ctrl = _wavy()
    uv0 = torch.rand(1, 50, 2, dtype=torch.float64) * 0.9 + 0.05
    p = bezier.evaluate(ctrl, uv0[..., 0], uv0[..., 1])
    assert torch.allclose(solve(p, ctrl), uv0, atol=1e-9)


def test_off_surface_point_gets_the_closest_point():
    ctrl = _wavy(1)
    q = torch.tensor([[[12.0, -3.0, 1.5], [30.0, 10.0, -1.0]]], dtype=torch.float64)
    uv = solve(q, ctrl, 30)
    best = bezier.evaluate(ctrl, uv[..., 0], uv[..., 1])
    d_best = (best - q).norm(dim=-1)
    # brute force on a dense parameter grid never finds a closer point
    grid = torch.linspace(0, 1, 301, dtype=torch.float64)
    gu, gv = torch.meshgrid(grid, grid, indexing="ij")
    dense = bezier.evaluate(ctrl, gu.reshape(1, -1), gv.reshape(1, -1))  # (1, G, 3)
    d_dense = (dense[:, None] - q[:, :, None]).norm(dim=-1).min(-1).values
    assert torch.all(d_best <= d_dense + 1e-6)


def test_inclined_plane_projection_and_arc_lengths_match_closed_forms():
    a, b = 0.1, -0.05  # grades along X and Y
    ctrl = _plane(a, b)
    q = torch.tensor([[[10.0, 4.0, 2.0], [25.0, -6.0, -1.0]]], dtype=torch.float64)
    n = torch.tensor([-a, -b, 1.0], dtype=torch.float64)
    p = q - ((q @ n) / (n @ n))[..., None] * n  # orthogonal projection onto z = a x + b y
    u, v = bezier.xy_to_uv(p[..., 0], p[..., 1])
    uv = project(q, ctrl)
    assert torch.allclose(uv, torch.stack([u, v], -1), atol=1e-9)
    s_u, s_v = bezier.arc_lengths(ctrl, uv[..., 0], uv[..., 1])
    assert torch.allclose(s_v, p[..., 0] * np.sqrt(1 + a * a), atol=1e-9)  # X / cos(pitch)
    assert torch.allclose(s_u, p[..., 1] * np.sqrt(1 + b * b), atol=1e-9)


@pytest.mark.slow
def test_gradcheck_inside_the_domain():
    ctrl = _wavy(2).requires_grad_(True)
    uv0 = torch.rand(1, 6, 2, dtype=torch.float64) * 0.8 + 0.1
    q = bezier.evaluate(ctrl.detach(), uv0[..., 0], uv0[..., 1]) + torch.tensor(
        [0.2, -0.1, 0.6], dtype=torch.float64
    )
    q.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, c: project(a, c, 30), (q, ctrl), eps=1e-6, atol=1e-5)


@pytest.mark.slow
def test_gradcheck_at_active_bounds():
    ctrl = _wavy(3).requires_grad_(True)
    q = torch.tensor(
        [[[-12.0, 3.0, 0.2], [50.0, -30.0, 1.0], [10.0, 30.0, -0.5]]],
        dtype=torch.float64,
        requires_grad=True,
    )
    uv = project(q, ctrl, 30)
    assert uv[0, 0, 1] == 0.0 and uv[0, 1, 0] == 0.0 and uv[0, 1, 1] == 1.0 and uv[0, 2, 0] == 1.0
    assert torch.autograd.gradcheck(lambda a, c: project(a, c, 30), (q, ctrl), eps=1e-6, atol=1e-5)
    # a coordinate held at a bound does not move with the query
    (grad_q,) = torch.autograd.grad(uv[0, 0, 1], q)
    assert torch.all(grad_q == 0)


def test_backward_does_not_unroll_the_solver():
    ctrl = _wavy(4).requires_grad_(True)
    q = torch.tensor([[[10.0, 2.0, 0.5]]], dtype=torch.float64, requires_grad=True)
    uv = project(q, ctrl)
    assert type(uv.grad_fn).__name__ == "_ProjectionBackward"
    # the projection's inputs are the leaves themselves: no graph of iterations in between
    kinds = [type(fn).__name__ for fn, _ in uv.grad_fn.next_functions]
    assert kinds == ["AccumulateGrad", "AccumulateGrad"]


def test_bad_shapes_name_the_arguments():
    with pytest.raises(ValueError, match="ctrl"):
        project(torch.zeros(1, 4, 2), torch.zeros(1, 5, 7, 3))


def test_the_solve_stops_once_a_step_is_below_the_tolerance(monkeypatch):
    from nmr_agent.model import declarative

    calls = []
    jets = declarative._surface_jets
    monkeypatch.setattr(declarative, "_surface_jets", lambda *a: calls.append(1) or jets(*a))
    # on a regular net the start is the answer: one step, of ~0, and the solve stops
    q = torch.tensor([[[3.0, -2.0, 0.5], [10.0, 4.0, -0.2]]], dtype=torch.float64)
    solve(q, _plane(0.0, 0.0), 8)
    assert len(calls) == 1
    # on a wavy net it takes more steps, and stopping early loses nothing
    calls.clear()
    ctrl = _wavy(1)
    q = torch.rand(1, 30, 3, dtype=torch.float64) * torch.tensor([40.0, 30.0, 1.0]) - 15.0
    uv = solve(q, ctrl, 8)
    assert 1 < len(calls) < 8
    monkeypatch.setattr(declarative, "STEP_TOL", 0.0)  # every iteration
    torch.testing.assert_close(uv, solve(q, ctrl, 8), rtol=0, atol=1e-8)
