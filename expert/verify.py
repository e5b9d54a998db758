"""``nmr verify DIR``: check a dataset and name every bad episode and file.

Checks the dataset metadata (counts consistent with the finished episodes), then every episode:
its metadata, the SHA-256 of its file, that the file opens as one Arrow record batch of the
expected rows, the dtypes and shapes of every field, the label ranges (classes, finite heights
and control points, validity masks), the actions inside the action space, and that every image
decodes. Temporary directories of interrupted writers are reported as notes: readers ignore them
and the next ``nmr collect`` removes them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from expert import dataset as ds
from expert import reader
from nmr_env.dynamics import ACTION_HIGH, ACTION_LOW
from nmr_env.labels import CLASSES

HEIGHT_LIMIT = 50.0  # |ego-frame height| above this is not a terrain label [m]


@dataclass
class Report:
    """What ``verify`` found.

    Attributes:
        problems: ``(path, message)`` of every defect.
        notes: ``(path, message)`` of harmless findings (leftover temporaries, planned episodes
            not yet collected).
        episodes: episodes that passed.
        frames: frames in the episodes that passed.
    """

    problems: list[tuple[str, str]] = field(default_factory=list)
    notes: list[tuple[str, str]] = field(default_factory=list)
    episodes: int = 0
    frames: int = 0

    @property
    def ok(self) -> bool:
        """No problem found."""
        return not self.problems


def verify_dataset(root: Path, check_images: bool = True) -> Report:
    """Verify the dataset at ``root`` (``DIR`` or ``DIR/data``)."""
    report = Report()
    data_dir = ds.data_dir_of(Path(root))
    try:
        meta = ds.read_metadata(data_dir)
    except ds.DatasetError as err:
        report.problems.append((str(data_dir / ds.METADATA), str(err).split(": ", 1)[-1]))
        return report
    try:
        done = ds.finished_episodes(data_dir)
    except ds.DatasetError as err:
        report.problems.append((str(data_dir), str(err)))
        return report
    for tmp in sorted(data_dir.glob(".tmp-*")):
        report.notes.append((str(tmp), "unfinished episode of an interrupted run (ignored)"))
    n = prefix = ds.contiguous_prefix(done)
    counted = meta.get("total_episodes")
    if not isinstance(counted, int) or counted > n:
        report.problems.append(
            (
                str(data_dir / ds.METADATA),
                f"total_episodes is {counted} but {n} episodes are finished",
            )
        )
    elif counted < n:
        # A writer killed between an episode's rename and the metadata update: the episode is
        # whole but not yet counted (readers and Minari see ``counted``); a rerun counts it.
        report.notes.append(
            (str(data_dir / ds.METADATA), f"{n - counted} finished episode(s) not yet counted")
        )
        n = counted
    planned = meta.get("nmr", {}).get("plan", {}).get("episodes")
    if planned is not None and n < planned:
        report.notes.append((str(data_dir), f"{n} of {planned} planned episodes collected"))
    for k in sorted(done):
        if k >= prefix:
            report.notes.append((str(data_dir / str(k)), "finished but after a gap (not counted)"))
    steps = 0
    for k in range(n):
        problems = _verify_episode(data_dir / str(k), done[k], check_images)
        report.problems += problems
        if not problems:
            report.episodes += 1
            report.frames += int(done[k]["total_steps"])
        steps += int(done[k].get("total_steps", 0))
    if meta.get("total_steps") != steps:
        report.problems.append(
            (
                str(data_dir / ds.METADATA),
                f"total_steps is {meta.get('total_steps')} but the episodes hold {steps}",
            )
        )
    return report


def _verify_episode(ep_dir: Path, meta: dict, check_images: bool) -> list[tuple[str, str]]:
    path = ep_dir / ds.EPISODE_FILE
    where = str(path)
    for key in ("sha256", "total_steps", "town_seed"):
        if key not in meta:
            return [(str(ep_dir / ds.METADATA), f"missing field {key!r}")]
    if ds.sha256(path) != meta["sha256"]:
        return [(where, "checksum mismatch (file changed or truncated after it was written)")]
    try:
        batch = reader.open_episode(path)
        ep = reader.episode_views(batch, path)
    except ds.DatasetError as err:
        return [(where, str(err).split(": ", 1)[-1])]
    out = []
    rows = batch.num_rows
    if rows != meta["total_steps"] + 1:
        out.append((where, f"{rows} rows, metadata says {meta['total_steps']} steps + 1"))
    lab = ep.labels
    checks = {
        "semantics": lambda a: a.max(initial=0) < len(CLASSES),
        "height": lambda a: np.all(np.isfinite(a)) and np.abs(a).max(initial=0) < HEIGHT_LIMIT,
        "surface_ctrl": lambda a: np.all(np.isfinite(a)),
        "waypoints": lambda a: np.all(np.isfinite(a)),
        "label_valid": lambda a: np.isin(a, (0, 1)).all() and np.all(a[:, 0] == 1),
        "perturbed": lambda a: np.isin(a, (0, 1)).all(),
    }
    for name, ok in checks.items():
        if not ok(lab[name]):
            out.append((where, f"label {name!r} out of range"))
    actions = ep.actions[:-1]
    lo, hi = np.array(ACTION_LOW), np.array(ACTION_HIGH)
    if not (np.all(np.isfinite(actions)) and np.all(actions >= lo) and np.all(actions <= hi)):
        out.append((where, "actions outside the action space"))
    if check_images:
        import cv2

        for c, (offsets, data) in enumerate(ep.cameras):
            for r in range(rows):
                img = cv2.imdecode(data[offsets[r] : offsets[r + 1]], cv2.IMREAD_COLOR)
                if img is None:
                    out.append((where, f"image {c} of row {r} does not decode"))
                    break
    return out
