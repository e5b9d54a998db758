"""The declarative layer: a query point's closest point on a Bézier surface, differentiably.

``(u*, v*) = argmin_{0 ≤ u, v ≤ 1} f(u, v),  f = ½ |q − S(u, v; P)|²``

**Forward**: a batched, bounded Newton solve. Each iteration takes the Newton step on the free
coordinates (a coordinate on a bound whose gradient pushes outward is held there), with the full
Hessian ``H = JᵀJ + Σ_k r_k ∇²S_k`` (``J = [S_u, S_v]``, ``r = S − q``) where it is positive
definite and the Gauss-Newton ``JᵀJ`` where it is not, a step length bound, and a projection
onto the box. It runs without building a graph.

**Backward**: the implicit function theorem on the optimality condition ``g(x*, θ) = ∇_x f = 0``
on the free coordinates (``θ = (q, P)``): ``dx*/dθ = −H⁻¹ ∂g/∂θ``, so the vector-Jacobian product
is ``−(∂g/∂θ)ᵀ λ`` with ``H λ = w`` — one 2 × 2 solve per point and one autograd pass through
``g``, never through the iterations. A coordinate held at a bound has zero derivative.
"""

from __future__ import annotations

import torch

from nmr_env import bezier

ITERATIONS = 8  # Newton iterations of the forward solve
MAX_STEP = 0.3  # bound on each coordinate's step per iteration (parameter units)
DAMPING = 1e-6  # relative diagonal damping of the Hessian


def _gradient(q: torch.Tensor, ctrl: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """``∇_{(u,v)} ½|q − S|²`` ``(B, Q, 2)``, differentiable in all arguments."""
    u, v = uv[..., 0], uv[..., 1]
    r = bezier.evaluate(ctrl, u, v) - q
    su, sv = bezier.partials(ctrl, u, v)
    return torch.stack([(r * su).sum(-1), (r * sv).sum(-1)], -1)


def _free(uv: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Coordinates not held by an active bound (bool ``(B, Q, 2)``)."""
    at_low = (uv <= 0.0) & (g > 0.0)
    at_high = (uv >= 1.0) & (g < 0.0)
    return ~(at_low | at_high)


def _masked_solve(h: torch.Tensor, w: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
    """Solve ``H x = w`` on the free coordinates; held coordinates get 0. Shapes (..., 2[, 2])."""
    f = free.to(h.dtype)
    pair = f[..., :, None] * f[..., None, :]
    eye = torch.eye(2, dtype=h.dtype, device=h.device)
    hm = h * pair + eye * (1 - f)[..., None]
    return torch.linalg.solve(hm, (w * f)[..., None])[..., 0] * f


def _basis(n: int, t: torch.Tensor) -> torch.Tensor:
    """Bernstein basis of degree ``n`` and its first two derivatives: ``(3, ..., n + 1)``."""
    return torch.stack(
        [
            bezier.bernstein(n, t),
            bezier.bernstein_derivative(n, t),
            bezier.bernstein_second_derivative(n, t),
        ]
    )


def _surface_jets(ctrl: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> tuple:
    """``S, S_u, S_v, S_uu, S_uv, S_vv`` at ``(u, v)`` ``(B, Q)``, each ``(B, Q, 3)``.

    One contraction over the ``v`` basis, then cheap sums over the ``u`` basis.
    """
    bu = _basis(ctrl.shape[-3] - 1, u)  # (3, B, Q, E)
    bv = _basis(ctrl.shape[-2] - 1, v)  # (3, B, Q, F)
    w = torch.einsum("kbqj,bijc->kbqic", bv, ctrl)  # (3, B, Q, E, 3)

    def along(a: int, b: int) -> torch.Tensor:
        return (bu[a][..., None] * w[b]).sum(-2)

    return along(0, 0), along(1, 0), along(0, 1), along(2, 0), along(1, 1), along(0, 2)


def solve(q: torch.Tensor, ctrl: torch.Tensor, iterations: int = ITERATIONS) -> torch.Tensor:
    """The constrained minimiser ``(u, v)`` ``(B, Q, 2)`` for queries ``q`` ``(B, Q, 3)``."""
    with torch.no_grad():
        u0, v0 = bezier.xy_to_uv(q[..., 0], q[..., 1])  # exact for a regular net, a start else
        uv = torch.stack([u0, v0], -1).clamp(0.0, 1.0)
        eye = torch.eye(2, dtype=q.dtype, device=q.device)
        for _ in range(iterations):
            s, su, sv, suu, suv, svv = _surface_jets(ctrl, uv[..., 0], uv[..., 1])
            r = s - q
            g = torch.stack([(r * su).sum(-1), (r * sv).sum(-1)], -1)
            j = torch.stack([su, sv], -1)  # (B, Q, 3, 2)
            gn = j.transpose(-1, -2) @ j  # Gauss-Newton JᵀJ
            curv = torch.stack([(r * suu).sum(-1), (r * suv).sum(-1), (r * svv).sum(-1)], -1)
            full = gn + torch.stack(
                [curv[..., :2], torch.stack([curv[..., 1], curv[..., 2]], -1)], -2
            )
            convex = (full[..., 0, 0] > 0) & (torch.linalg.det(full) > 0)
            h = torch.where(convex[..., None, None], full, gn)
            h = h + eye * (DAMPING * h.diagonal(dim1=-2, dim2=-1).sum(-1) + 1e-12)[..., None, None]
            step = -_masked_solve(h, g, _free(uv, g))
            uv = (uv + step.clamp(-MAX_STEP, MAX_STEP)).clamp(0.0, 1.0)
    return uv


class _Projection(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q: torch.Tensor, ctrl: torch.Tensor, iterations: int) -> torch.Tensor:
        uv = solve(q, ctrl, iterations)
        ctx.save_for_backward(q, ctrl, uv)
        return uv

    @staticmethod
    def backward(ctx, grad_uv: torch.Tensor):
        q, ctrl, uv = ctx.saved_tensors
        with torch.enable_grad():
            qd = q.detach().requires_grad_(True)
            cd = ctrl.detach().requires_grad_(True)
            x = uv.detach().requires_grad_(True)
            g = _gradient(qd, cd, x)
            rows = [torch.autograd.grad(g[..., a].sum(), x, retain_graph=True)[0] for a in (0, 1)]
            h = torch.stack(rows, -2)  # h[..., a, b] = ∂g_a / ∂x_b
            lam = _masked_solve(h.transpose(-1, -2), grad_uv, _free(uv, g.detach()))
            grad_q, grad_ctrl = torch.autograd.grad(
                g, (qd, cd), grad_outputs=-lam, allow_unused=True
            )
        if not ctx.needs_input_grad[0]:
            grad_q = None
        if not ctx.needs_input_grad[1]:
            grad_ctrl = None
        return grad_q, grad_ctrl, None


def project(q: torch.Tensor, ctrl: torch.Tensor, iterations: int = ITERATIONS) -> torch.Tensor:
    """Closest-point parameters ``(u, v)`` ``(B, Q, 2)`` of queries on surfaces.

    ``q`` ``(B, Q, 3)`` and the patches ``ctrl`` ``(B, E, F, 3)`` are in the ego frame [m];
    the result is differentiable in both by implicit differentiation.
    """
    if q.shape[0] != ctrl.shape[0] or q.shape[-1] != 3 or ctrl.shape[-1] != 3:
        raise ValueError(
            f"q must be (B, Q, 3) and ctrl (B, E, F, 3); got {tuple(q.shape)}, {tuple(ctrl.shape)}"
        )
    return _Projection.apply(q, ctrl, iterations)
