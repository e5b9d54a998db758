"""Mixed-precision training: the encoder's ResNet in bfloat16 under autocast.

The ResNet is where a training step spends most of its time (its convolutions, batch norms and
their gradients: about 60 % of a float32 step on the ``cpu`` preset in a one-thread profile).
CPUs with native bfloat16 (AVX512-BF16, AMX) run its forward and backward about twice as fast.
Its features are cast back to float32, so the transformer (whose bfloat16 attention backward
was slower than float32's on this project's CPU) and everything after the tokens (attention
field, control points, declarative layer, losses) stay float32: positions of up to 40 m need
more than bfloat16's 8-bit mantissa (0.25 m steps at 40 m). Weights and optimizer state are
float32 either way, so checkpoints do not depend on it and inference (``nmr eval``,
``nmr drive``) runs in float32.

torch is imported inside the functions, so importing this module stays cheap.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

PRECISIONS = ("auto", "bf16", "fp32")


def native_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX512-BF16 or AMX tiles)."""
    import torch

    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in checks)


def resolve(precision: str) -> str:
    """``bf16`` or ``fp32`` for the option ``precision``; ``auto`` is ``bf16`` where native."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "bf16" if native_bf16() else "fp32"
    return precision


def apply(model: torch.nn.Module, precision: str) -> str:
    """Set the encoder of ``model`` (NMR or planar) to ``precision``; returns the resolved one."""
    import torch

    resolved = resolve(precision)
    model.encoder.compute_dtype = torch.bfloat16 if resolved == "bf16" else None
    return resolved
