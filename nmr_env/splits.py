"""Disjoint town-seed ranges for training data, validation data and closed-loop benchmarks.

One home for the split of the town space, so a benchmark suite never drives a town the model was
trained or validated on.
"""

from __future__ import annotations

#: name → ``range`` of town seeds.
SPLITS: dict[str, range] = {
    "train": range(0, 800),
    "val": range(800, 900),
    "test": range(900, 1000),
}


def split_seeds(name: str) -> range:
    """The town seeds of split ``name``; raises ``ValueError`` naming the valid splits."""
    try:
        return SPLITS[name]
    except KeyError:
        raise ValueError(f"unknown split {name!r}; valid: {', '.join(SPLITS)}") from None
