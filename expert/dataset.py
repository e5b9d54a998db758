"""The NMR dataset on disk: Minari's ``arrow`` format, written atomically, read by index.

Layout (``DIR`` is a Minari dataset directory; ``minari.load_dataset(DIR.name)`` reads it with
``MINARI_DATASETS_PATH=DIR.parent``)::

    DIR/data/metadata.json        Minari's dataset metadata (+ the collection plan under "nmr")
    DIR/data/<id>/part-0.arrow    one episode: one Arrow IPC record batch of N + 1 rows
    DIR/data/<id>/metadata.json   Minari's episode metadata (+ town, route, grades, score, sha256)

Each row is one observation; ``actions``, ``rewards``, ``terminations`` and ``truncations`` are
padded by one row at the end, as Minari's arrow storage does. The dataset's observation space
stores every camera as its own ``(H, W, 3)`` image so it is PNG-encoded (lossless; Minari decodes
it with PIL), named after the rig's cameras (:attr:`nmr_env.camera.CameraRig.names`); ``images``
of the environment is their stack in that order. The
labels of ``docs/design.md`` are per-row ``infos``:

==================  ================  ========================================================
``surface_ctrl``    float32 (5, 7, 3) Bézier control points of the road surface, ego frame [m]
``height``          float32 (96, 96)  terrain ego-frame Z at each cell centre [m]
``semantics``       uint8 (5, 96, 96) class per cell at t = 0..4 (0 none … 4 green light)
``waypoints``       float32 (4, 3)    the expert's positions at t = 1..4, ego frame [m]
``path``            float32 (10, 3)   the route's lane centre 1..10 m ahead, ego frame [m]
                                      (``nmr_env.labels.route_path``; zeros in datasets before it)
``label_valid``     uint8 (5,)        1 where label time t lies inside the episode
``clean_future``    uint8             1 if no perturbation acts on the next 2 s (waypoints are
                                      the expert's own driving)
``executed_action`` float32 (3,)      what was applied (differs from ``actions`` in spells)
``perturbed``       uint8             1 while a perturbation spell acts on the executed action
                                      (in on-policy rows: while the learner's action is executed)
``time``            float32           simulation time [s]
``pitch``, ``roll`` float32           the ego's attitude [rad]
``light_state``     uint8             light governing the ego's lane within 40 m (0 none,
                                      1 green, 2 yellow, 3 red; ``nmr_env.labels.light_label``)
``light_distance``  float32           front bumper to that light's stop line along the route [m]
``brake_cause``     uint8             what the expert brakes or holds for at this state (0 none,
                                      1 red light, 2 pedestrian, 3 vehicle)
``learner_drove``   uint8             1 if the learned driver's action was executed (on-policy
                                      rows of ``nmr collect --driver``; 0 in datasets before it)
==================  ================  ========================================================

In on-policy rows the future labels (t = 1..4) are the expert's counterfactual future from the
row's state (:func:`expert.onpolicy.expert_future`), not the recorded one, and ``actions`` is
the expert's action at that state.

An episode becomes visible only by the atomic rename of its finished temporary directory, so a
killed writer never leaves a half episode where a reader looks; ``metadata.json`` counts only the
contiguous run of finished episodes from id 0, so Minari and the reader always see a valid
dataset. Nothing is ever unpickled.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections import OrderedDict
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pyarrow as pa
from gymnasium import spaces

from nmr_env import bezier
from nmr_env.labels import CLASSES, H_Z, PATH_POINTS
from nmr_env.records import write_json_atomic

FORMAT_VERSION = 1
EPISODE_FILE = "part-0.arrow"
METADATA = "metadata.json"
PNG_LEVEL = 1  # zlib level of the PNG images: fast, and the rendered views compress well
READER_OPEN_FILES = 64  # episode files the reader keeps memory-mapped at once

#: Per-row label fields: name → (dtype, shape).
LABEL_FIELDS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "surface_ctrl": (np.dtype(np.float32), (bezier.NET_E, bezier.NET_F, 3)),
    "height": (np.dtype(np.float32), (bezier.GRID_X, bezier.GRID_Y)),
    "semantics": (np.dtype(np.uint8), (1 + H_Z, bezier.GRID_X, bezier.GRID_Y)),
    "waypoints": (np.dtype(np.float32), (H_Z, 3)),
    "path": (np.dtype(np.float32), (PATH_POINTS, 3)),
    "label_valid": (np.dtype(np.uint8), (1 + H_Z,)),
    "clean_future": (np.dtype(np.uint8), ()),
    "executed_action": (np.dtype(np.float32), (3,)),
    "perturbed": (np.dtype(np.uint8), ()),
    "time": (np.dtype(np.float32), ()),
    "pitch": (np.dtype(np.float32), ()),
    "roll": (np.dtype(np.float32), ()),
    "light_state": (np.dtype(np.uint8), ()),
    "light_distance": (np.dtype(np.float32), ()),
    "brake_cause": (np.dtype(np.uint8), ()),
    "learner_drove": (np.dtype(np.uint8), ()),
}
#: Label fields added after the first datasets: read as zeros from an episode without them.
OPTIONAL_LABELS = ("learner_drove", "path")


class DatasetError(ValueError):
    """A dataset file is missing, truncated or inconsistent; the message names the file."""


def camera_names(env: gym.Env) -> tuple[str, ...]:
    """The image fields of a dataset recorded by ``env``: its rig's camera names, in order."""
    from nmr_env.camera import CameraRig

    cfg = env.unwrapped.config
    return CameraRig.of(cfg).names if cfg.cameras else ()


def dataset_observation_space(env_space: spaces.Dict, names: tuple[str, ...]) -> spaces.Dict:
    """The dataset's observation space: the env's, with one image space per camera ``names``."""
    out = OrderedDict()
    for key, space in env_space.spaces.items():
        if key == "images":
            s, h, w, c = space.shape
            if len(names) != s:
                raise ValueError(f"{s} images per frame need {s} camera names, got {names}")
            out[key] = spaces.Dict({n: spaces.Box(0, 255, (h, w, c), np.uint8) for n in names})
        else:
            out[key] = space
    return spaces.Dict(out)


# -- writing ------------------------------------------------------------------------------------
def _fixed_list(values: np.ndarray) -> pa.FixedSizeListArray:
    values = np.ascontiguousarray(values)
    flat = values.reshape(len(values), -1)
    dtype = pa.list_(pa.from_numpy_dtype(values.dtype), list_size=flat.shape[1])
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), type=dtype)


def _png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def episode_batch(
    images: np.ndarray | None,
    speed: np.ndarray,
    target_point: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    terminations: np.ndarray,
    truncations: np.ndarray,
    labels: dict[str, np.ndarray],
    names: tuple[str, ...] = (),
    next_target_point: np.ndarray | None = None,
) -> pa.RecordBatch:
    """One episode as the record batch Minari's arrow storage reads.

    Args:
        images: ``(N+1, S, H, W, 3)`` uint8, or ``None`` for a state-only dataset.
        speed: ``(N+1, 1)`` [m/s].
        target_point: ``(N+1, 3)`` ego frame [m].
        actions: ``(N, 3)`` the expert's actions.
        rewards: ``(N,)``.
        terminations: ``(N,)`` bool.
        truncations: ``(N,)`` bool.
        labels: every field of :data:`LABEL_FIELDS`, ``N+1`` rows each.
        names: the ``S`` camera names (:func:`camera_names`), with ``images``.
        next_target_point: ``(N+1, 3)`` ego frame [m], the route target after
            ``target_point`` (recordings made before the env observed it have none).
    """
    rows = len(speed)
    if len(actions) != rows - 1:
        raise ValueError(f"actions must have {rows - 1} rows, got {len(actions)}")
    obs_arrays, obs_names = [], []
    if images is not None:
        if len(names) != images.shape[1]:
            raise ValueError(f"{images.shape[1]} images per frame need as many names, got {names}")
        cams = [
            pa.array([_png(f[k]) for f in images], type=pa.binary()) for k in range(images.shape[1])
        ]
        obs_arrays.append(pa.StructArray.from_arrays(cams, names=list(names)))
        obs_names.append("images")
    obs_arrays += [
        _fixed_list(speed.astype(np.float32)),
        _fixed_list(target_point.astype(np.float32)),
    ]
    obs_names += ["speed", "target_point"]
    if next_target_point is not None:
        obs_arrays.append(_fixed_list(next_target_point.astype(np.float32)))
        obs_names.append("next_target_point")
    pad = lambda a: np.concatenate([a, np.zeros((1, *a.shape[1:]), a.dtype)])  # noqa: E731
    arrays, fields = _label_columns(labels, rows)
    return pa.RecordBatch.from_pydict(
        {
            "observations": pa.StructArray.from_arrays(obs_arrays, names=obs_names),
            "actions": _fixed_list(pad(actions.astype(np.float32))),
            "rewards": pa.array(pad(rewards.astype(np.float64))),
            "terminations": pa.array(pad(terminations.astype(bool))),
            "truncations": pa.array(pad(truncations.astype(bool))),
            "infos": pa.StructArray.from_arrays(arrays, fields=fields),
        }
    )


def _label_columns(labels: dict[str, np.ndarray], rows: int) -> tuple[list, list]:
    """The ``infos`` columns of :data:`LABEL_FIELDS` (``rows`` each; shapes in the metadata)."""
    fields, arrays = [], []
    for name, (dtype, shape) in LABEL_FIELDS.items():
        value = np.asarray(labels[name], dtype)
        if value.shape != (rows, *shape):
            raise ValueError(f"label {name!r} must have shape {(rows, *shape)}, got {value.shape}")
        if shape:
            arrays.append(_fixed_list(value))
            meta = {"shape": ",".join(str(n) for n in shape)}
            fields.append(pa.field(name, arrays[-1].type, metadata=meta))
        else:
            arrays.append(pa.array(value))
            fields.append(pa.field(name, arrays[-1].type))
    return arrays, fields


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_episode(data_dir: Path, episode_id: int, batch: pa.RecordBatch, metadata: dict) -> Path:
    """Write one episode so that it appears whole or not at all; returns its directory.

    The batch and its metadata (with the file's SHA-256) go to a hidden temporary directory,
    are flushed to disk, and the directory is renamed to ``data/<episode_id>`` in one step.
    """
    final = data_dir / str(episode_id)
    tmp = data_dir / f".tmp-{episode_id}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    path = tmp / EPISODE_FILE
    with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, batch.schema) as writer:
        writer.write_batch(batch)
    with open(path, "rb+") as f:
        os.fsync(f.fileno())
    meta = {
        "id": episode_id,
        "total_steps": batch.num_rows - 1,
        **metadata,
        "nmr_format": FORMAT_VERSION,
        "sha256": sha256(path),
        "bytes": path.stat().st_size,
    }
    write_json_atomic(tmp / METADATA, meta, indent=1)
    if final.exists():  # written by an earlier run that died before counting it
        shutil.rmtree(tmp)
        return final
    os.rename(tmp, final)
    return final


def finished_episodes(data_dir: Path) -> dict[int, dict]:
    """Episode id → metadata of every finished episode directory (temporary ones ignored)."""
    out = {}
    if not data_dir.is_dir():
        return out
    for child in data_dir.iterdir():
        if not child.is_dir() or not child.name.isdigit():
            continue
        meta = child / METADATA
        if not (child / EPISODE_FILE).is_file() or not meta.is_file():
            continue
        try:
            out[int(child.name)] = json.loads(meta.read_text())
        except (json.JSONDecodeError, OSError) as err:
            raise DatasetError(f"{meta}: unreadable episode metadata ({err})") from None
    return out


def remove_temporaries(data_dir: Path) -> list[Path]:
    """Delete the temporary directories a killed writer left behind; returns them."""
    stale = [p for p in data_dir.glob(".tmp-*") if p.is_dir()] if data_dir.is_dir() else []
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return stale


def contiguous_prefix(ids) -> int:
    """Number of ids ``0, 1, 2, …`` present without a gap."""
    present, n = set(ids), 0
    while n in present:
        n += 1
    return n


def create_metadata(
    data_dir: Path,
    dataset_id: str,
    env: gym.Env,
    plan: dict,
) -> None:
    """Write Minari's dataset metadata for a new, empty dataset (``total_episodes`` = 0)."""
    import minari
    from minari.serialization import serialize_space

    data_dir.mkdir(parents=True, exist_ok=True)
    obs_space = dataset_observation_space(env.observation_space, camera_names(env))
    meta = {
        "dataset_id": dataset_id,
        "minari_version": minari.__version__,
        "total_episodes": 0,
        "total_steps": 0,
        "data_format": "arrow",
        "jpeg_encoding": True,  # Minari's flag for "image spaces are stored encoded" (here PNG)
        "observation_space": serialize_space(obs_space),
        "action_space": serialize_space(env.action_space),
        "env_spec": env.spec.to_json() if env.spec is not None else None,
        "algorithm_name": "nmr-expert-autopilot",
        "author": ["NMR"],
        "author_email": [],
        "code_permalink": "",
        "description": "Expert demonstrations in NMR graded towns with manifold labels.",
        "requirements": [],
        "dataset_size": 0.0,
        "nmr": {"format": FORMAT_VERSION, "plan": plan, "classes": list(CLASSES)},
    }
    write_json_atomic(data_dir / METADATA, meta, indent=1)


def refresh_metadata(data_dir: Path) -> dict:
    """Recount the finished contiguous episodes into ``metadata.json``; returns it."""
    meta = read_metadata(data_dir)
    done = finished_episodes(data_dir)
    n = contiguous_prefix(done)
    meta["total_episodes"] = n
    meta["total_steps"] = int(sum(done[k]["total_steps"] for k in range(n)))
    size = sum(done[k].get("bytes", 0) for k in range(n))
    meta["dataset_size"] = round(size / 1e6, 3)  # [MB], as Minari reports it
    write_json_atomic(data_dir / METADATA, meta, indent=1)
    return meta


def read_metadata(data_dir: Path) -> dict:
    """The dataset's ``metadata.json``; a clear error if it is missing or corrupt."""
    path = data_dir / METADATA
    if not path.is_file():
        raise DatasetError(f"{path}: not found (not an NMR/Minari dataset directory)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{path}: corrupt JSON ({err})") from None


def data_dir_of(root: Path) -> Path:
    """``root/data`` for a dataset directory (``root`` itself if it already is the data dir)."""
    root = Path(root)
    return root if (root / METADATA).is_file() and root.name == "data" else root / "data"
