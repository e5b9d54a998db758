"""Reading an NMR dataset by frame index (:class:`FrameReader`), and one episode's file.

The format is :mod:`expert.dataset`'s. Episode files are memory-mapped Arrow IPC files; images
stay PNG-encoded until a frame is read. Nothing is ever unpickled.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa

from expert.dataset import (
    EPISODE_FILE,
    LABEL_FIELDS,
    OPTIONAL_LABELS,
    READER_OPEN_FILES,
    DatasetError,
    data_dir_of,
    finished_episodes,
    read_metadata,
)


# -- reading ------------------------------------------------------------------------------------
def open_episode(path: Path) -> pa.RecordBatch:
    """Memory-map an episode file; its single record batch, without copying the data."""
    try:
        source = pa.memory_map(str(path), "r")
        reader = pa.ipc.open_file(source)
        if reader.num_record_batches != 1:
            raise DatasetError(
                f"{path}: expected 1 record batch, found {reader.num_record_batches}"
            )
        return reader.get_batch(0)
    except (pa.ArrowInvalid, pa.ArrowIOError, OSError) as err:
        raise DatasetError(f"{path}: truncated or not an Arrow IPC file ({err})") from None


@dataclass
class _Episode:
    """Zero-copy numpy views of one memory-mapped episode."""

    batch: pa.RecordBatch
    cameras: list[tuple[np.ndarray, np.ndarray]]  # (offsets, bytes) per camera
    speed: np.ndarray
    target_point: np.ndarray
    actions: np.ndarray
    labels: dict[str, np.ndarray]
    next_target_point: np.ndarray  # the target itself in recordings without the field


def episode_views(batch: pa.RecordBatch, path: Path) -> _Episode:
    """Zero-copy numpy views of an episode's record batch; ``path`` names it in errors."""
    try:
        obs = batch.column("observations")
        infos = batch.column("infos")
        cams = []
        if obs.type.get_field_index("images") >= 0:
            images = obs.field("images")
            for k in range(images.type.num_fields):
                arr = images.field(k)
                offsets = np.frombuffer(arr.buffers()[1], np.int32)[
                    arr.offset : arr.offset + len(arr) + 1
                ]
                cams.append((offsets, np.frombuffer(arr.buffers()[2], np.uint8)))

        def fixed(arr: pa.Array, dtype, shape) -> np.ndarray:
            flat = arr.values.to_numpy(zero_copy_only=True) if shape else arr.to_numpy()
            return flat.reshape(len(batch), *shape).astype(dtype, copy=False)

        labels = {
            name: fixed(infos.field(name), dtype, shape)
            if infos.type.get_field_index(name) >= 0 or name not in OPTIONAL_LABELS
            else np.zeros((len(batch), *shape), dtype)
            for name, (dtype, shape) in LABEL_FIELDS.items()
        }
        target = fixed(obs.field("target_point"), np.float32, (3,))
        has_next = obs.type.get_field_index("next_target_point") >= 0
        return _Episode(
            batch,
            cams,
            fixed(obs.field("speed"), np.float32, (1,)),
            target,
            fixed(batch.column("actions"), np.float32, (3,)),
            labels,
            fixed(obs.field("next_target_point"), np.float32, (3,)) if has_next else target,
        )
    except (KeyError, ValueError, pa.ArrowInvalid) as err:
        raise DatasetError(f"{path}: unexpected layout ({err})") from None


class FrameReader:
    """Random access to the frames of a dataset with their labels, without loading it.

    Episode files are memory-mapped on first use (at most :data:`READER_OPEN_FILES` at a time)
    and frames are decoded on demand: PNG images with OpenCV, labels as zero-copy views. The
    final observation of each episode (which has no action) is not a frame. The reader pickles
    without its open files, so DataLoader workers each map their own.

    Args:
        root: the dataset directory (``DIR`` or ``DIR/data``).
        episodes: restrict to these episode ids (default: every counted episode).
    """

    def __init__(self, root: Path | str, episodes: list[int] | None = None) -> None:
        self.data_dir = data_dir_of(Path(root))
        self.metadata = read_metadata(self.data_dir)
        done = finished_episodes(self.data_dir)
        n = int(self.metadata.get("total_episodes", 0))
        ids = list(range(n)) if episodes is None else list(episodes)
        for k in ids:
            if k not in done:
                raise DatasetError(
                    f"{self.data_dir / str(k)}: episode {k} is missing or unfinished"
                )
        self.episode_ids = ids
        self.episode_metadata = {k: done[k] for k in ids}
        steps = np.array([done[k]["total_steps"] for k in ids], np.int64)
        self._starts = np.concatenate([[0], np.cumsum(steps)])
        self._open: OrderedDict[int, _Episode] = OrderedDict()

    def __len__(self) -> int:
        return int(self._starts[-1])

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_open"] = OrderedDict()
        return state

    def locate(self, index: int) -> tuple[int, int]:
        """``(episode_id, row)`` of frame ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(f"frame index {index} out of range [0, {len(self)})")
        e = int(np.searchsorted(self._starts, index, side="right")) - 1
        return self.episode_ids[e], int(index - self._starts[e])

    def _episode(self, episode_id: int) -> _Episode:
        ep = self._open.get(episode_id)
        if ep is None:
            path = self.data_dir / str(episode_id) / EPISODE_FILE
            ep = episode_views(open_episode(path), path)
            self._open[episode_id] = ep
            if len(self._open) > READER_OPEN_FILES:
                self._open.popitem(last=False)
        else:
            self._open.move_to_end(episode_id)
        return ep

    def __getitem__(self, index: int) -> dict[str, np.ndarray]:
        """Frame ``index`` as a dict of arrays (copies, safe to modify).

        Keys: ``images`` (S, H, W, 3) uint8 RGB, ``speed``, ``target_point``,
        ``next_target_point`` (``target_point`` again in recordings without it), ``action`` and
        every label of :data:`LABEL_FIELDS`.
        """
        episode_id, row = self.locate(index)
        ep = self._episode(episode_id)
        out = {
            "speed": ep.speed[row].copy(),
            "target_point": ep.target_point[row].copy(),
            "next_target_point": ep.next_target_point[row].copy(),
            "action": ep.actions[row].copy(),
        }
        if ep.cameras:
            out["images"] = self._stack(ep, episode_id, [row])
        for name, arr in ep.labels.items():
            out[name] = np.array(arr[row])
        return out

    def _stack(self, ep: _Episode, episode_id: int, rows: list[int]) -> np.ndarray:
        """Every camera's image of each of ``rows``, ``(len(rows)·S, H, W, 3)``, row-major."""
        cams = range(len(ep.cameras))
        return np.stack([self._decode(ep, k, row, episode_id) for row in rows for k in cams])

    def _decode(self, ep: _Episode, cam: int, row: int, episode_id: int) -> np.ndarray:
        offsets, data = ep.cameras[cam]
        png = data[offsets[row] : offsets[row + 1]]
        image = cv2.imdecode(png, cv2.IMREAD_COLOR)
        if image is None:
            path = self.data_dir / str(episode_id) / EPISODE_FILE
            raise DatasetError(f"{path}: image {cam} of row {row} does not decode")
        return image[..., ::-1]
