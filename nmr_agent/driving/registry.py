"""The registry of drivers ``nmr bench`` / ``nmr drive`` / ``nmr perf env`` build by name.

Every driver implements :class:`nmr_env.agent.Agent` (the interface the drive loop runs, with
the typed :class:`~nmr_env.agent.Explanation` of each step); the benchmark never looks inside an
agent.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

from nmr_env.agent import Agent
from nmr_env.dynamics import VehicleParams

LEARNED = ("nmr", "planar")
#: Truth an oracle agent can be given, one part or all (:mod:`nmr_agent.driving.oracle`).
ORACLE_VARIANTS = {"": ("lights", "obstacles", "surface"), "-lights": ("lights",),
                   "-obstacles": ("obstacles",), "-surface": ("surface",)}  # fmt: skip
#: Agents ``make_agent`` knows: the expert, the learned agents and their privileged-perception
#: variants (``nmr-oracle``: every part; ``nmr-oracle-lights``: the light classes only; …).
AGENTS = (
    "expert",
    *LEARNED,
    *(
        f"{k}-oracle{v}"
        for k in LEARNED
        for v in ORACLE_VARIANTS
        if (k, v) != ("planar", "-surface")
    ),
)


def learned_kind(name: str) -> str | None:
    """The model kind (``nmr`` / ``planar``) an agent called ``name`` drives with, if any."""
    kind = name.split("-", 1)[0]
    return kind if kind in LEARNED and name in AGENTS else None


def make_agent(
    name: str,
    ckpt: Path | None = None,
    dt: float = 0.1,
    params: VehicleParams | None = None,
    settings: dict[str, object] | None = None,
) -> Agent:
    """Build the agent called ``name`` (one of :data:`AGENTS`) for control period ``dt`` [s].

    ``settings`` change a learned agent's driving stack: field name → value of its
    :class:`~nmr_agent.driving.config.DrivingConfig` (``ValueError`` names a bad one).
    """
    if name == "expert":
        from expert.autopilot import Autopilot

        if ckpt is not None:
            raise ValueError("--ckpt applies to learned agents, not to 'expert'")
        if settings:
            raise ValueError("agent settings apply to learned agents, not to 'expert'")
        return Autopilot(params, dt)
    if name in LEARNED:
        from nmr_agent.driving.learned import LearnedAgent

        return LearnedAgent(name, ckpt, dt, settings)
    if name in AGENTS:
        from nmr_agent.driving.oracle import OracleAgent

        kind, _, variant = name.partition("-oracle")
        return OracleAgent(kind, ckpt, dt, ORACLE_VARIANTS[variant], settings)
    raise ValueError(f"unknown agent {name!r}; available: {', '.join(AGENTS)}")


def camera_options(agent: Agent) -> dict[str, bool]:
    """The env's camera options ``agent`` needs beyond ``cameras``: ``{"signal_camera": …}``.

    The signal camera renders only for a model that reads them (the shipped files read the
    surround rig and the narrow camera); the others' images are the same either way.
    """
    from nmr_agent.driving.learned import LearnedAgent

    reads = isinstance(agent, LearnedAgent) and agent.model.cfg.signal_camera
    return {"signal_camera": bool(reads)}


def learner_factory(name: str, ckpt: Path | None = None) -> tuple[Callable[..., Agent], str]:
    """The learned agent ``name`` driving ``ckpt`` (default: the shipped file) for a collection.

    Returns a picklable factory (``factory(dt=…)`` builds the agent in a collector's worker)
    and the checkpoint's SHA-256 (the collection plan names it). ``ValueError`` for a name that
    is not a learned agent, ``CheckpointError`` for a missing file.
    """
    from expert.dataset import sha256
    from nmr_agent.model.checkpoint import CheckpointError, default_checkpoint

    if name not in LEARNED:
        raise ValueError(f"a learned driver is one of {LEARNED}, got {name!r}")
    path = Path(ckpt) if ckpt else default_checkpoint(name)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    path = path.resolve()
    return functools.partial(make_agent, name, path), sha256(path)
