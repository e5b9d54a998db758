"""Environment configuration: one frozen dataclass, validated, built from ``gym.make`` kwargs."""

from __future__ import annotations

import dataclasses
import numbers
import types
import typing
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nmr_env.dynamics import VehicleParams
from nmr_env.event_kinds import EVENT_KINDS
from nmr_env.suites import GRADED_MAX_GRADE, ROUTE_LENGTH, check_hills_grade
from nmr_env.terrain import RELIEF_NAMES

ROUTE_LENGTHS = (20.0, 5000.0)  # [m] the range of ``route_length``


@dataclass(frozen=True)
class EnvConfig:
    """Options of the NMR environments (every field is a ``gym.make`` keyword).

    Attributes:
        max_grade: bound of the terrain gradient, hence of every lane's grade [m/m].
        flat: zero terrain height (same layout as the graded town of the same seed).
        relief: the terrain's shape: ``rolling`` (every default), ``crest`` (vertical curves;
            :data:`nmr_env.terrain.RELIEFS`) or ``hills`` (a steep street grid with tabled
            junctions, ``max_grade`` up to 0.35; :mod:`nmr_env.streets`).
        town_seed: fix the town; ``None`` draws one per reset from the episode's seed.
        town_pool: with ``town_seed=None``, towns are drawn from ``range(town_pool)``.
        grid: junctions per side of the town.
        lanes_per_direction: lanes each way on every road.
        route_length: length of the ego's route [m].
        target_spacing: distance between sparse route targets [m].
        traffic_density: background vehicles per kilometre of lane [1/km].
        num_walkers: pedestrians on the sidewalks.
        num_jaywalkers: pedestrians that cross mid-block, preferably just past crests.
        cameras: number of surround cameras; ``None`` disables images (state-only).
        camera_width: image width [px].
        camera_height: image height [px].
        camera_fov_deg: horizontal field of view of the surround cameras [deg].
        narrow_camera: add the narrow forward camera for the signal heads (the last image;
            :data:`nmr_env.camera.NARROW_FOV_DEG`).
        signal_camera: add the signal camera, the narrow camera's optics yawed
            :data:`nmr_env.camera.SIGNAL_YAW_DEG` to the right (after the narrow camera), so
            that a light beyond a bend is seen from 30 m.
        event_spacing: mean route distance between scenario events [m]; 0 turns them off
            (:mod:`nmr_env.events`).
        event_kinds: the scenario kinds drawn (:data:`nmr_env.events.EVENT_KINDS`).
        policy_dt: duration of one ``step`` [s].
        physics_substeps: ego integration steps per ``step``.
        vehicle: physical parameters of the ego.
    """

    max_grade: float = GRADED_MAX_GRADE
    flat: bool = False
    relief: str = "rolling"
    town_seed: int | None = None
    town_pool: int = 1000
    grid: tuple[int, int] = (3, 3)
    lanes_per_direction: int = 2
    route_length: float = ROUTE_LENGTH
    target_spacing: float = 30.0
    traffic_density: float = 4.0
    num_walkers: int = 10
    num_jaywalkers: int = 3
    cameras: int | None = 4
    camera_width: int = 128
    camera_height: int = 96
    camera_fov_deg: float = 100.0
    narrow_camera: bool = True
    signal_camera: bool = True
    event_spacing: float = 0.0
    event_kinds: tuple[str, ...] = EVENT_KINDS
    policy_dt: float = 0.1
    physics_substeps: int = 5
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    def __post_init__(self) -> None:
        _check_types(self)
        checks = {
            "max_grade": self.max_grade >= 0 and np.isfinite(self.max_grade),
            "town_pool": self.town_pool >= 1,
            "route_length": ROUTE_LENGTHS[0] <= self.route_length <= ROUTE_LENGTHS[1],
            "target_spacing": 5.0 <= self.target_spacing,
            "traffic_density": self.traffic_density >= 0 and np.isfinite(self.traffic_density),
            "num_walkers": self.num_walkers >= 0,
            "num_jaywalkers": self.num_jaywalkers >= 0,
            "camera_width": self.camera_width >= 8,
            "camera_height": self.camera_height >= 8,
            "camera_fov_deg": 10.0 <= self.camera_fov_deg <= 170.0,
            "policy_dt": 0.0 < self.policy_dt <= 1.0,
            "physics_substeps": self.physics_substeps >= 1,
            "lanes_per_direction": self.lanes_per_direction >= 1,
            "relief": self.relief in RELIEF_NAMES,
            "event_spacing": self.event_spacing == 0 or 60.0 <= self.event_spacing <= 5000.0,
            "event_kinds": len(self.event_kinds) > 0 and set(self.event_kinds) <= set(EVENT_KINDS),
        }
        for name, ok in checks.items():
            if not ok:
                hint = f"; valid kinds: {', '.join(EVENT_KINDS)}" if name == "event_kinds" else ""
                raise ValueError(f"invalid value for {name!r}: {getattr(self, name)!r}{hint}")
        check_hills_grade(self.max_grade, self.relief)
        if self.cameras is not None and self.cameras < 1:
            raise ValueError(
                f"invalid value for 'cameras': {self.cameras!r}; use cameras=None to turn "
                "images off, or at least one camera"
            )

    @classmethod
    def from_kwargs(cls, **kwargs) -> EnvConfig:
        """Build from keyword options; an unknown option raises naming it."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ValueError(f"unknown option(s) {unknown} for the NMR env; valid: {sorted(names)}")
        for name in ("grid", "event_kinds"):
            if isinstance(kwargs.get(name), list):
                kwargs[name] = tuple(kwargs[name])
        return cls(**kwargs)


def _accepts(kind: Any, value: object) -> bool:
    """Whether ``value`` is of the annotated type ``kind`` (the kinds EnvConfig's fields use)."""
    if kind is type(None):
        return value is None
    if kind is bool:
        return isinstance(value, (bool, np.bool_))
    if kind is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
    if kind is float:
        return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
    origin = typing.get_origin(kind)
    if origin in (typing.Union, types.UnionType):
        return any(_accepts(k, value) for k in typing.get_args(kind))
    if origin is tuple:
        args = typing.get_args(kind)
        if len(args) == 2 and args[1] is Ellipsis:
            return isinstance(value, tuple) and all(_accepts(args[0], v) for v in value)
        return (
            isinstance(value, tuple)
            and len(value) == len(args)
            and all(_accepts(k, v) for k, v in zip(args, value, strict=True))
        )
    return isinstance(value, kind)


def _describe(kind: Any) -> str:
    """``int | None``, ``tuple[int, int]``: a field's type as a user reads it."""
    if typing.get_origin(kind) is None:
        return getattr(kind, "__name__", str(kind))
    return str(kind).replace("typing.", "")


def _check_types(cfg: EnvConfig) -> None:
    """``ValueError`` naming the first field whose value is not of its declared type."""
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if not _accepts(hints[f.name], value):
            raise ValueError(
                f"invalid value for {f.name!r}: {value!r}; expected {_describe(hints[f.name])}"
            )
