"""The declarative layer: a query point's closest point on a Bézier surface, differentiably.

``(u*, v*) = argmin_{0 ≤ u, v ≤ 1} f(u, v),  f = ½ |q − S(u, v; P)|²``

**Forward**: a batched, bounded Newton solve. Each iteration takes the Newton step on the free
coordinates (a coordinate on a bound whose gradient pushes outward is held there), with the full
Hessian ``H = JᵀJ + Σ_k r_k ∇²S_k`` (``J = [S_u, S_v]``, ``r = S − q``) where it is positive
definite and the Gauss-Newton ``JᵀJ`` where it is not, a step length bound, and a projection
onto the box, until a step moves no coordinate by :data:`STEP_TOL` (at most ``iterations``).
It runs without building a graph.

**Backward**: the implicit function theorem on the optimality condition ``g(x*, θ) = ∇_x f = 0``
on the free coordinates (``θ = (q, P)``): ``dx*/dθ = −H⁻¹ ∂g/∂θ``, so the vector-Jacobian product
is ``−(∂g/∂θ)ᵀ λ`` with ``H λ = w`` — one 2 × 2 solve per point and one autograd pass through
``g``, never through the iterations. A coordinate held at a bound has zero derivative.
"""

from __future__ import annotations

from functools import lru_cache
from math import comb

import torch
import torch.nn.functional as F

from nmr_env import bezier

ITERATIONS = 8  # Newton iterations of the forward solve, at most
STEP_TOL = 1e-5  # the solve stops after a step this small in every coordinate (0.6 mm on 60 m)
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


#: The jets ``S, S_u, S_v, S_uu, S_uv, S_vv``: the degree drop of each in ``u`` and in ``v``.
_JET_DROP_U = (0, 1, 0, 2, 1, 0)
_JET_DROP_V = (0, 0, 1, 0, 1, 2)


@lru_cache(maxsize=16)
def _basis_tables(
    n: int, dtype: torch.dtype, device: torch.device
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Exponents of ``t`` and ``1 − t`` and the coefficients of the bases of degree ``n − d``.

    Each ``(3, n + 1)``, row ``d`` for the degree ``n − d`` basis, zero-padded at the end (a
    padded entry is ``1 · 0 = 0``).
    """
    kt, ks, c = torch.zeros(3, n + 1), torch.zeros(3, n + 1), torch.zeros(3, n + 1)
    for d in range(3):
        m = max(n - d, 0)
        for i in range(m + 1):
            kt[d, i], ks[d, i], c[d, i] = i, m - i, comb(m, i)
    with torch.inference_mode(False):  # usable under autograd when first made in inference
        return tuple(a.to(device=device, dtype=dtype) for a in (kt, ks, c))


def _bases(n: int, t: torch.Tensor) -> torch.Tensor:
    """Bernstein bases of degrees ``n``, ``n − 1``, ``n − 2`` at ``t`` ``(B, Q)``.

    ``(B, Q, 3, n + 1)``, zero-padded at the end, to pair with :func:`_difference_nets`.
    """
    kt, ks, c = _basis_tables(n, t.dtype, t.device)
    t = t[..., None, None]
    return c * t**kt * (1 - t) ** ks


def _difference_nets(ctrl: torch.Tensor) -> torch.Tensor:
    """The nets of the six jets of ``ctrl`` ``(B, E, F, 3)``: ``(B, 6, E, F, 3)``.

    ``S_u = (E−1) Σ B^{E−2}_i(u) B^{F−1}_j(v) (P[i+1, j] − P[i, j])`` and likewise: each jet is
    the patch of a scaled difference net, zero-padded to ``E × F`` (in the order of
    :data:`_JET_DROP_U`).
    """
    n, m = ctrl.shape[-3] - 1, ctrl.shape[-2] - 1
    du = n * (ctrl[:, 1:] - ctrl[:, :-1])
    dv = m * (ctrl[:, :, 1:] - ctrl[:, :, :-1])
    duu = (n - 1) * (du[:, 1:] - du[:, :-1])
    duv = n * (dv[:, 1:] - dv[:, :-1])
    dvv = (m - 1) * (dv[:, :, 1:] - dv[:, :, :-1])

    def pad(a: torch.Tensor) -> torch.Tensor:
        return F.pad(a, (0, 0, 0, m + 1 - a.shape[2], 0, n + 1 - a.shape[1]))

    return torch.stack([ctrl, pad(du), pad(dv), pad(duu), pad(duv), pad(dvv)], 1)


def _surface_jets(nets: torch.Tensor, u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``S, S_u, S_v, S_uu, S_uv, S_vv`` at ``(u, v)`` ``(B, Q)``: ``(B, Q, 6, 3)``.

    ``nets`` are :func:`_difference_nets`; one contraction over the ``v`` bases, then one sum
    over the ``u`` bases.
    """
    e, f = nets.shape[-3], nets.shape[-2]
    bu = _bases(e - 1, u)[..., _JET_DROP_U, :].transpose(1, 2)  # (B, 6, Q, E)
    bv = _bases(f - 1, v)[..., _JET_DROP_V, :].transpose(1, 2)  # (B, 6, Q, F)
    w = (bv @ nets.transpose(-3, -2).flatten(-2)).unflatten(-1, (e, 3))  # (B, 6, Q, E, 3)
    return (bu[..., None, :] @ w)[..., 0, :].transpose(1, 2)


def solve(q: torch.Tensor, ctrl: torch.Tensor, iterations: int = ITERATIONS) -> torch.Tensor:
    """The constrained minimiser ``(u, v)`` ``(B, Q, 2)`` for queries ``q`` ``(B, Q, 3)``.

    At most ``iterations`` Newton steps; fewer once a step moves no coordinate by
    :data:`STEP_TOL`.
    """
    with torch.no_grad():
        u0, v0 = bezier.xy_to_uv(q[..., 0], q[..., 1])  # exact for a regular net, a start else
        uv = torch.stack([u0, v0], -1).clamp(0.0, 1.0)
        nets = _difference_nets(ctrl)
        for _ in range(iterations):
            jets = _surface_jets(nets, uv[..., 0], uv[..., 1])
            r = jets[..., 0, :] - q
            # g_u, g_v, then the curvature terms r·S_uu, r·S_uv, r·S_vv
            dots = (jets[..., 1:, :] * r[..., None, :]).sum(-1)
            # Gauss-Newton JᵀJ as (h_uu, h_uv, h_vv)
            gn = (jets[..., (1, 1, 2), :] * jets[..., (1, 2, 2), :]).sum(-1)
            full = gn + dots[..., 2:]
            convex = (full[..., 0] > 0) & (full[..., 0] * full[..., 2] > full[..., 1] ** 2)
            h = torch.where(convex[..., None], full, gn)
            g = dots[..., :2]
            step = -_solve_2x2(h, g, _free(uv, g)).clamp(-MAX_STEP, MAX_STEP)
            uv = (uv + step).clamp(0.0, 1.0)
            if float(step.abs().max()) < STEP_TOL:  # converged (quadratically: the next is ~0)
                break
    return uv


def _solve_2x2(h: torch.Tensor, w: torch.Tensor, free: torch.Tensor) -> torch.Tensor:
    """:func:`_masked_solve` for symmetric ``H`` as ``(h_uu, h_uv, h_vv)`` ``(..., 3)``, damped.

    The diagonal gets :data:`DAMPING` of the trace (plus 1e-12); the 2 × 2 system in closed form.
    """
    f = free.to(h.dtype)
    damp = DAMPING * (h[..., 0] + h[..., 2]) + 1e-12
    a = (h[..., 0] + damp) * f[..., 0] + (1 - f[..., 0])
    d = (h[..., 2] + damp) * f[..., 1] + (1 - f[..., 1])
    b = h[..., 1] * f[..., 0] * f[..., 1]
    r = w * f
    det = a * d - b * b
    x = torch.stack([d * r[..., 0] - b * r[..., 1], a * r[..., 1] - b * r[..., 0]], -1)
    return x / det[..., None] * f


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
