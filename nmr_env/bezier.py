"""The road-surface manifold: tensor-product Bézier patches over the ego region.

One home for the geometry that the labeller and the agent share. A patch has ``E × F`` control
points ``P[i, j] ∈ R³`` in the ego frame; ``u ∈ [0, 1]`` and the ``E`` points run across (ego Y,
from ``Y_MIN`` at ``u = 0`` to ``Y_MAX`` at ``u = 1``), ``v ∈ [0, 1]`` and the ``F`` points along
(ego X, from ``X_MIN`` to ``X_MAX``)::

    S(u, v) = Σ_i Σ_j B_i^{E-1}(u) B_j^{F-1}(v) P[i, j]

The labels' nets have x, y on a regular grid, so ``S_x = X_MIN + v (X_MAX - X_MIN)`` and
``S_y = Y_MIN + u (Y_MAX - Y_MIN)`` exactly (Bernstein polynomials reproduce linear functions)
and only z is fitted. Arc-length coordinates are measured from the ego's parameters
``(u_ego, v_ego)`` (the ego frame's origin): ``s_v(u, v) = ∫_{v_ego}^{v} |∂S/∂v(u, w)| dw`` along
an iso-u line and ``s_u(u, v) = ∫_{u_ego}^{u} |∂S/∂u(w, v)| dw`` along an iso-v line, signed.

Every function accepts numpy arrays or torch tensors (and returns the same kind).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from math import comb
from typing import Any

import numpy as np

# The ego region (docs/design.md): X ∈ [−8, 40] m, Y ∈ [−24, 24] m, 0.5 m cells.
X_MIN, X_MAX = -8.0, 40.0
Y_MIN, Y_MAX = -24.0, 24.0
CELL = 0.5
GRID_X = int(round((X_MAX - X_MIN) / CELL))  # 96 cells along X
GRID_Y = int(round((Y_MAX - Y_MIN) / CELL))  # 96 cells across
NET_E, NET_F = 5, 7  # control points across (u) and along (v)
U_EGO = (0.0 - Y_MIN) / (Y_MAX - Y_MIN)
V_EGO = (0.0 - X_MIN) / (X_MAX - X_MIN)
QUADRATURE_NODES = 16  # Gauss-Legendre nodes per arc-length integral


def _is_torch(a: Any) -> bool:
    return type(a).__module__.startswith("torch")


def _like(a: Any, values: np.ndarray) -> Any:
    """``values`` as the same array type, dtype and device as ``a``."""
    if _is_torch(a):
        import torch

        return torch.as_tensor(values, dtype=a.dtype, device=a.device)
    return np.asarray(
        values, dtype=np.asarray(a).dtype if np.asarray(a).dtype.kind == "f" else float
    )


def _rows(b: Any, ctrl: Any) -> Any:
    """``Σ_i b[..., n, i] ctrl[..., i, j, c]``: ``(..., N, J, C)`` (torch: one matmul)."""
    if _is_torch(b):
        return (b @ ctrl.flatten(-2)).unflatten(-1, tuple(ctrl.shape[-2:]))
    return np.einsum("...ni,...ijc->...njc", b, ctrl)


def _columns(b: Any, ctrl: Any) -> Any:
    """``Σ_j b[..., n, j] ctrl[..., i, j, c]``: ``(..., N, I, C)`` (torch: one matmul)."""
    if _is_torch(b):
        flat = ctrl.transpose(-3, -2).flatten(-2)  # (..., J, I·C)
        return (b @ flat).unflatten(-1, (ctrl.shape[-3], ctrl.shape[-1]))
    return np.einsum("...nj,...ijc->...nic", b, ctrl)


def _weigh(b: Any, rows: Any) -> Any:
    """``Σ_j b[..., n, j] rows[..., n, j, c]``: ``(..., N, C)``."""
    if _is_torch(b):
        return (b[..., None, :] @ rows)[..., 0, :]
    return np.einsum("...nj,...njc->...nc", b, rows)


def _contract(bu: Any, bv: Any, ctrl: Any) -> Any:
    """``Σ_ij bu[..., n, i] bv[..., n, j] ctrl[..., i, j, c]`` in two cheap contractions."""
    return _weigh(bv, _rows(bu, ctrl))


def bernstein(n: int, t: Any) -> Any:
    """Bernstein basis of degree ``n`` at ``t``: shape ``(..., n + 1)``."""
    k, c = _constants_like(_constants, n, t)
    t = t[..., None]
    return c * t**k * (1 - t) ** (n - k)


@lru_cache(maxsize=16)
def _constants(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Exponents ``0..n`` and binomial coefficients of the degree-``n`` basis."""
    return np.arange(n + 1, dtype=float), np.array([comb(n, i) for i in range(n + 1)], float)


def _constants_like(source: Callable[[int], tuple], n: int, a: Any) -> tuple:
    """The arrays ``source(n)`` as the same array type, dtype and device as ``a``.

    Tensors are cached per source, ``n``, dtype and device (callers must not modify them).
    """
    if _is_torch(a):
        return _tensors(source, n, a.dtype, a.device)
    return tuple(_like(a, v) for v in source(n))


@lru_cache(maxsize=64)
def _tensors(source: Callable[[int], tuple], n: int, dtype: Any, device: Any) -> tuple:
    import torch

    # Made outside inference mode even when first asked inside it (an agent's step), so that a
    # process that drives and then trains (``nmr dagger``) can use them under autograd.
    with torch.inference_mode(False):
        return tuple(torch.as_tensor(v, dtype=dtype, device=device) for v in source(n))


def bernstein_derivative(n: int, t: Any) -> Any:
    """``d/dt`` of the Bernstein basis of degree ``n``: shape ``(..., n + 1)``."""
    low = bernstein(n - 1, t)  # (..., n)
    zero = low[..., :1] * 0
    if _is_torch(t):
        import torch

        pad_left, pad_right = torch.cat([zero, low], -1), torch.cat([low, zero], -1)
    else:
        pad_left, pad_right = np.concatenate([zero, low], -1), np.concatenate([low, zero], -1)
    return n * (pad_left - pad_right)


def evaluate(ctrl: Any, u: Any, v: Any) -> Any:
    """Surface points ``S(u, v)``: ctrl ``(..., E, F, 3)``, u, v ``(..., N)`` → ``(..., N, 3)``."""
    e, f = ctrl.shape[-3], ctrl.shape[-2]
    return _contract(bernstein(e - 1, u), bernstein(f - 1, v), ctrl)


def partials(ctrl: Any, u: Any, v: Any) -> tuple[Any, Any]:
    """``(∂S/∂u, ∂S/∂v)`` at ``(u, v)``, each ``(..., N, 3)``."""
    e, f = ctrl.shape[-3], ctrl.shape[-2]
    bu, bv = bernstein(e - 1, u), bernstein(f - 1, v)
    du, dv = bernstein_derivative(e - 1, u), bernstein_derivative(f - 1, v)
    return _contract(du, bv, ctrl), _contract(bu, dv, ctrl)


def xy_to_uv(x: Any, y: Any) -> tuple[Any, Any]:
    """Patch parameters of ego-frame plan coordinates [m] on a regular net (linear map)."""
    return (y - Y_MIN) / (Y_MAX - Y_MIN), (x - X_MIN) / (X_MAX - X_MIN)


def regular_net_xy(e: int = NET_E, f: int = NET_F) -> np.ndarray:
    """``(E, F, 2)`` x, y [m] of a regular control net over the ego region."""
    y = np.linspace(Y_MIN, Y_MAX, e)
    x = np.linspace(X_MIN, X_MAX, f)
    gy, gx = np.meshgrid(y, x, indexing="ij")
    return np.stack([gx, gy], axis=-1)


class SurfaceFitter:
    """Least-squares fit of a regular-net patch's z to heights sampled at fixed points.

    Args:
        x: ``(N,)`` ego X of the samples [m].
        y: ``(N,)`` ego Y of the samples [m].
        e, f: net size.
    """

    def __init__(self, x: np.ndarray, y: np.ndarray, e: int = NET_E, f: int = NET_F) -> None:
        u, v = xy_to_uv(np.asarray(x, float), np.asarray(y, float))
        basis = np.einsum("ni,nj->nij", bernstein(e - 1, u), bernstein(f - 1, v)).reshape(
            len(u), -1
        )
        self._pinv = np.linalg.pinv(basis)  # (E·F, N)
        self._xy = regular_net_xy(e, f)
        self.shape = (e, f)

    def fit(self, z: np.ndarray) -> np.ndarray:
        """Control points ``(E, F, 3)`` [m] whose surface best fits heights ``z`` ``(N,)`` [m]."""
        cz = (self._pinv @ np.asarray(z, float)).reshape(self.shape)
        return np.concatenate([self._xy, cz[..., None]], axis=-1)


def arc_lengths(
    ctrl: Any, u: Any, v: Any, u0: float = U_EGO, v0: float = V_EGO, nodes: int = QUADRATURE_NODES
) -> tuple[Any, Any]:
    """Signed arc-length coordinates ``(s_u, s_v)`` [m] of ``(u, v)`` ``(..., N)`` on a patch.

    ``s_v`` integrates ``|∂S/∂v|`` from ``v0`` to ``v`` along the iso-u line through the point,
    ``s_u`` integrates ``|∂S/∂u|`` from ``u0`` to ``u`` along the iso-v line (Gauss-Legendre).
    """
    xi, w = _constants_like(_gauss_legendre, nodes, u)
    half = (xi + 1) / 2  # (Q,)
    e, f = ctrl.shape[-3], ctrl.shape[-2]
    # Along the iso-u line the u-basis is constant: contract it first, (..., N, F, 3), then
    # differentiate in v at the Q nodes only; s_u likewise with the roles swapped.
    vq = v0 + (v[..., None] - v0) * half  # (..., N, Q)
    along_u = _rows(bernstein(e - 1, u), ctrl)  # (..., N, F, 3)
    dv = bernstein_derivative(f - 1, vq) @ along_u  # (..., N, Q, 3)
    s_v = (v - v0) / 2 * (_norm(dv) * w).sum(-1)
    uq = u0 + (u[..., None] - u0) * half
    along_v = _columns(bernstein(f - 1, v), ctrl)  # (..., N, E, 3)
    du = bernstein_derivative(e - 1, uq) @ along_v
    s_u = (u - u0) / 2 * (_norm(du) * w).sum(-1)
    return s_u, s_v


@lru_cache(maxsize=8)
def _gauss_legendre(nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [−1, 1] (cached: callers must not modify them)."""
    return np.polynomial.legendre.leggauss(nodes)


def _norm(a: Any) -> Any:
    return (a**2).sum(-1) ** 0.5


def cell_centres() -> tuple[np.ndarray, np.ndarray]:
    """Ego X and Y [m] of the ``(GRID_X, GRID_Y)`` cell centres (index ``[ix, iy]``)."""
    x = X_MIN + CELL * (np.arange(GRID_X) + 0.5)
    y = Y_MIN + CELL * (np.arange(GRID_Y) + 0.5)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    return gx, gy
