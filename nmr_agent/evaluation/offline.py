"""``nmr eval``: offline metrics of a checkpoint on a dataset.

On ``frames`` frames spread evenly over the dataset:

* **semantic occupancy**: every cell of the 96 × 96 region at every label time is queried
  (NMR: at the height of its *predicted* surface); IoU per class and time, pooled over frames;
  ``miou`` is the mean over the classes present; beside them, per class, the IoU in the
  :func:`near_region` and outside it (``iou_{class}_near`` / ``_far``) and the pooled
  ``precision_{class}`` / ``recall_{class}`` (so ``1/IoU = 1/P + 1/R − 1``); and the IoU over
  the cells the recording rig resolves (``iou_{class}_resolved``: a cell of the flat ego plane
  covers at least :data:`RESOLVED_PX2` px² in its best camera, :meth:`CameraRig.ground_footprint`)
  and over the rest (``_subpixel``), with ``resolved_cell_share`` the share of the region's
  cells that are resolved and ``resolved_share_{class}`` that of the class's labelled cells;
  the IoU by distance ahead (``iou_{class}_x{lo}_{hi}``, bands of ego X, :data:`DISTANCE_BANDS`);
  and by the frame's relative inclination (``iou_{class}_incl{lo}_{hi}``, all label times: the
  road :data:`~nmr_env.terrain.INCLINATION_LOOKAHEAD` ahead against the road under the car on
  the labelled surface, :func:`frame_inclination`, binned at :data:`FRAME_INCLINATION_BINS_DEG`;
  ``frames_incl{lo}_{hi}`` frames each);
* **localisation** (t = 0): the nearest obstacle in the corridor ahead (:func:`_corridor`,
  :func:`nearest_obstacle`), where the label and the prediction both hold one:
  ``obstacle_distance_mae_m``, its distance ahead predicted against labelled, overall and per
  inclination bin (``obstacle_distance_mae_m_incl{lo}_{hi}``), with ``obstacle_distance_frames``;
  the light head's stop-line distance error per bin too (``light_distance_mae_m_incl…``);
* **waypoints** (frames whose next 2 s are inside the episode and unperturbed): the planner's
  waypoints (:func:`nmr_agent.driving.planner.plan`) against the expert's, 3-D Euclidean [m]:
  ``ade_m`` (mean over t = 1..4) and ``fde_m`` (t = 4, 2 s); ``ade_xy_m``/``fde_xy_m`` in the plan;
* **path** (models with a path head, frames with a ``path`` label): ``path_err_xy_m``, the mean
  plan distance [m] of the predicted path's points from the label's (1..10 m along the route);
* **surface** (NMR): ``ctrl_l1_m`` (control points), ``height_rmse_m`` (the predicted surface's
  height at the cell centres; for planar, the ego plane ``z = 0``), ``arclen_err_m`` (the arc-length
  MLP on the predicted surface against quadrature on the true surface, at the cells),
  ``height_rmse_near_m`` over the near region;
* **red light ahead** (frame-level, t = 0): is a red-light stop zone in the corridor ahead
  (X ∈ [0, 30] m, |Y| ≤ 2 m, at least :data:`RED_MIN_CELLS` cells)? ``red_light_precision``,
  ``red_light_recall`` of the predicted grid against the label.

Classes are the ``argmax`` of the logits with the checkpoint's ``class_bias`` (zeros unless
``nmr calibrate`` fitted them), reported as ``class_bias``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from expert.dataset import data_dir_of, read_metadata
from expert.reader import FrameReader
from nmr_agent.driving.config import DEFAULT
from nmr_agent.driving.planner import plan
from nmr_agent.driving.queries import cell_points, lift_to_surface
from nmr_agent.evaluation.decision_heads import decision_metrics, decision_of
from nmr_agent.model.checkpoint import CheckpointError, model_from_checkpoint
from nmr_env import bezier
from nmr_env.camera import CameraRig
from nmr_env.config import EnvConfig
from nmr_env.labels import CLASSES, OBSTACLE, RED_LIGHT
from nmr_env.terrain import INCLINATION_LOOKAHEAD

RED_MIN_CELLS = 2
CHUNK = 4608  # queries per model call
RESOLVED_PX2 = 1.0  # [px²] image area from which a ground cell counts as resolved
#: [m] bands of ego X ahead the IoU is also reported in (``iou_{class}_x{lo}_{hi}``).
DISTANCE_BANDS = ((0, 10), (10, 20), (20, 30), (30, 40))
#: The cell subsets reported beside the whole region (rows 1, 2, … of :func:`_regions`).
REGIONS = ("near", "far", "resolved", "subpixel", *(f"x{a}_{b}" for a, b in DISTANCE_BANDS))
#: [°] edges of the bins of a frame's relative inclination (:func:`frame_inclination`; the last
#: bin is open).
FRAME_INCLINATION_BINS_DEG = (0, 2, 5, 10)
#: [m] half width of the stretch along ego X a slope of the labelled surface is fitted over.
SLOPE_HALF_WIDTH = 2.0


def near_region() -> np.ndarray:
    """Cells within −4 < X < 24 m, |Y| < 8 m of the ego, ``(96, 96)`` bool: where it drives next."""
    x, y = bezier.cell_centres()
    return (x > -4) & (x < 24) & (np.abs(y) < 8)


def recording_rig(data: Path) -> CameraRig:
    """The camera rig that recorded the dataset ``data`` (its env spec's options, else defaults)."""
    spec = read_metadata(data_dir_of(Path(data))).get("env_spec")
    kwargs = json.loads(spec).get("kwargs", {}) if spec else {}
    kwargs.setdefault("signal_camera", False)  # recorded before the camera existed
    return CameraRig.of(EnvConfig.from_kwargs(**kwargs))


def _regions(rig: CameraRig) -> np.ndarray:
    """``(1 + len(REGIONS), 96·96)`` bool: every cell, then the cells of each of :data:`REGIONS`."""
    near = near_region().ravel()
    x_edges = bezier.X_MIN + bezier.CELL * np.arange(bezier.GRID_X + 1)
    y_edges = bezier.Y_MIN + bezier.CELL * np.arange(bezier.GRID_Y + 1)
    resolved = (rig.ground_footprint(x_edges, y_edges) >= RESOLVED_PX2).ravel()
    x = bezier.cell_centres()[0].ravel()
    bands = [(x >= a) & (x < b) for a, b in DISTANCE_BANDS]
    return np.stack([np.ones_like(near), near, ~near, resolved, ~resolved, *bands])


def inclination_bin_names() -> list[str]:
    """The key suffixes of :data:`FRAME_INCLINATION_BINS_DEG`' bins: ``incl0_2`` … ``incl10_up``."""
    edges = [*FRAME_INCLINATION_BINS_DEG, "up"]
    return [f"incl{a}_{b}" for a, b in zip(edges[:-1], edges[1:], strict=True)]


def frame_inclination(height: np.ndarray) -> float:
    """|θ(25 m) − θ(0)| [rad] of a frame's labelled surface ``height`` ``(96, 96)`` [m, ego z].

    The road's inclination ``θ = atan(dz/dx)`` along the ego's axis (the two cell columns
    beside ``y = 0``), fitted over ±:data:`SLOPE_HALF_WIDTH` around
    :data:`~nmr_env.terrain.INCLINATION_LOOKAHEAD` ahead and around the contact point: what a
    plane through the car gets wrong about the road ahead (as the benchmark's
    ``route_mean_rel_inclination``, on the frame).
    """
    x, _ = bezier.cell_centres()
    mid = bezier.GRID_Y // 2
    xs, zs = x[:, mid], np.asarray(height, float)[:, mid - 1 : mid + 1].mean(1)

    def theta(at: float) -> float:
        near = np.abs(xs - at) <= SLOPE_HALF_WIDTH
        return float(np.arctan(np.polyfit(xs[near], zs[near], 1)[0]))

    return abs(theta(INCLINATION_LOOKAHEAD) - theta(0.0))


def inclination_bin(theta: float) -> int:
    """The bin of :data:`FRAME_INCLINATION_BINS_DEG` the inclination ``theta`` [rad] is in."""
    return int(np.searchsorted(FRAME_INCLINATION_BINS_DEG, np.degrees(theta), side="right") - 1)


def nearest_obstacle(classes: np.ndarray, corridor: np.ndarray) -> float | None:
    """Ego X [m] of the nearest obstacle cell in ``corridor`` of a ``(96, 96)`` class grid.

    ``None`` unless at least ``min_hazard_points`` corridor cells hold an obstacle (the path
    checks' rule, :class:`~nmr_agent.driving.config.DrivingConfig`).
    """
    cells = (classes == OBSTACLE) & corridor
    if cells.sum() < DEFAULT.min_hazard_points:
        return None
    x, _ = bezier.cell_centres()
    return float(x[cells].min())


def _corridor() -> np.ndarray:
    x, y = bezier.cell_centres()
    return (x >= 0) & (x <= 30) & (np.abs(y) <= 2.0)


def frame_picks(total: int, frames: int) -> np.ndarray:
    """Indices of ``frames`` frames spread evenly over ``total`` (0: all of them)."""
    n = min(frames, total) if frames else total
    return np.linspace(0, total - 1, n).round().astype(int)


def encode_frame(model, f: dict) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """Encode the dataset frame ``f``: encoding, route target ``(1, 3)`` and cell points.

    The points are the region's cell centres ``(1, 96·96, 3)`` [m, ego frame], lifted onto the
    predicted surface for NMR (on the ego plane for planar).
    """
    pts = cell_points()
    enc = _encoding(model, f)
    if model.kind == "nmr":
        pts = lift_to_surface(pts, enc["ctrl"])
    target = np.asarray(f["target_point"], np.float32)
    return enc, torch.from_numpy(target)[None], pts


def _encoding(model, f: dict) -> dict:
    """The model's encoding of the dataset frame ``f`` (its cameras of the rig, its speed)."""
    images = model.cfg.views(torch.from_numpy(f["images"])[None])
    return model.encode(images, torch.from_numpy(f["speed"])[None])


def query_cells(model, enc: dict, target: torch.Tensor, pts: torch.Tensor, t: int) -> dict:
    """Query ``pts`` ``(1, Q, 3)`` [m] at label time ``t``, :data:`CHUNK` points per call.

    Returns the last iteration's ``logits`` ``(Q, M)`` and, for NMR, the arc lengths ``s``
    ``(Q, 2)`` [m].
    """
    logits, arc = [], []
    for a in range(0, pts.shape[1], CHUNK):
        chunk = pts[:, a : a + CHUNK]
        out = model.query(enc, target, chunk, torch.full(chunk.shape[:2], t))
        logits.append(out["logits"][-1][0])
        if "s" in out:
            arc.append(out["s"][0])
    return {"logits": torch.cat(logits), **({"s": torch.cat(arc)} if arc else {})}


@torch.no_grad()
def evaluate(
    ckpt: Path, data: Path, frames: int = 100, progress: bool = True, heads_only: bool = False
) -> dict:
    """The metrics of the checkpoint ``ckpt`` on the dataset ``data``.

    With ``heads_only`` only the frame-level decision heads are evaluated (light state,
    stop-line distance, brake cause: :func:`~nmr_agent.evaluation.decision_heads.decision_metrics`);
    no query is made, so a frame costs one encoding.
    """
    from tqdm import tqdm

    model, meta = model_from_checkpoint(ckpt)
    if heads_only and not model.cfg.decision_heads:
        raise CheckpointError(f"{ckpt}: the model has no decision heads (--heads-only)")
    reader = FrameReader(data)
    picks = frame_picks(len(reader), frames)
    tally = _Tally(model.cfg.classes, model.cfg.horizon, _regions(recording_rig(data)))
    for i in tqdm(picks, desc="eval", disable=not progress):
        if heads_only:
            _evaluate_heads(model, reader[int(i)], tally)
        else:
            _evaluate_frame(model, reader[int(i)], tally)
    return {
        "checkpoint": str(ckpt),
        "model": model.kind,
        "frames": int(len(picks)),
        **(tally.decision_metrics() if heads_only else tally.metrics()),
        "train_step": int(meta.get("step", 0)),
        "class_bias": model.class_bias.tolist(),  # zeros unless ``nmr calibrate`` fitted them
    }


def _evaluate_heads(model: torch.nn.Module, f: dict, tally: _Tally) -> None:
    """Add the frame ``f``'s decision-head outputs alone to ``tally``."""
    tally.start_frame(frame_inclination(f["height"]))
    tally.add_decision(*decision_of(_encoding(model, f)["decision"], f))


def _evaluate_frame(model: torch.nn.Module, f: dict, tally: _Tally) -> None:
    """Add the frame ``f``'s cells, red-light decision, surface and waypoints to ``tally``."""
    enc, target, pts = encode_frame(model, f)
    tally.start_frame(frame_inclination(f["height"]))
    pred = np.zeros((tally.horizon + 1, pts.shape[1]), np.int64)
    for t in range(tally.horizon + 1):
        if not f["label_valid"][t]:
            continue
        out = query_cells(model, enc, target, pts, t)
        pred[t] = out["logits"].argmax(-1).numpy()
        if model.kind == "nmr" and t == 0:
            true_s = bezier.arc_lengths(
                torch.from_numpy(f["surface_ctrl"]).double()[None],
                *bezier.xy_to_uv(pts[..., 0].double(), pts[..., 1].double()),
            )
            tally.arc_err.append((out["s"].double() - torch.stack(true_s, -1)[0]).abs().mean(-1))
        tally.add_cells(t, pred[t], f["semantics"][t].ravel())
    tally.add_red_light(f["semantics"][0], pred[0].reshape(tally.grid))
    if f["label_valid"][0]:
        tally.add_obstacle(f["semantics"][0], pred[0].reshape(tally.grid))
    if model.kind == "nmr":
        ctrl = torch.from_numpy(f["surface_ctrl"])
        tally.ctrl_err.append(float((enc["ctrl"][0] - ctrl).abs().mean()))
        z = pts[0, :, 2].numpy().reshape(tally.grid)
    else:
        z = np.zeros(tally.grid)  # the coplanar assumption
    tally.add_height(z, f["height"])
    if "decision" in enc:
        tally.add_decision(*decision_of(enc["decision"], f))
    has_path = model.cfg.path_head and bool(np.abs(f["path"]).max() > 0)
    if (f["label_valid"].all() and f["clean_future"]) or has_path:
        out = plan(model, enc, target, float(f["speed"][0]))
    if f["label_valid"].all() and f["clean_future"]:
        w = out["waypoints"][0].numpy()
        tally.disp.append(np.linalg.norm(w - f["waypoints"], axis=-1))
        tally.disp_xy.append(np.linalg.norm(w[:, :2] - f["waypoints"][:, :2], axis=-1))
    if has_path:
        p = out["path"][0].numpy()
        tally.path_err.append(float(np.linalg.norm(p[:, :2] - f["path"][:, :2], axis=-1).mean()))


class _Tally:
    """Running counts and errors of an evaluation; :meth:`metrics` turns them into figures.

    Args:
        classes: M.
        horizon: H_z.
        regions: ``(1 + len(REGIONS), cells)`` 0/1 masks: the whole region, then each of
            :data:`REGIONS`.
    """

    def __init__(self, classes: int, horizon: int, regions: np.ndarray) -> None:
        self.classes, self.horizon = classes, horizon
        self.regions = regions.astype(np.int64)
        # cell counts per label time, class and cell set: hits, predicted, true
        shape = (horizon + 1, classes, len(regions))
        self.hits, self.predicted, self.true = np.zeros(shape), np.zeros(shape), np.zeros(shape)
        cx, _ = bezier.cell_centres()
        self.grid = cx.shape
        self.corridor = _corridor()
        self.near = near_region().ravel().reshape(self.grid)
        self.tp = self.fp = self.fn = 0
        self.disp: list[np.ndarray] = []
        self.disp_xy: list[np.ndarray] = []
        self.path_err: list[float] = []  # [m] per frame with a path label (path heads)
        self.ctrl_err: list[float] = []
        self.h_err: list[float] = []
        self.h_err_near: list[float] = []
        self.arc_err: list[torch.Tensor] = []
        self.decisions: list[tuple[int, int, float, float, int, int]] = []
        # per inclination bin: cell counts (all label times, the whole region), frames
        bins = len(FRAME_INCLINATION_BINS_DEG)
        self.incl_hits = np.zeros((bins, classes))
        self.incl_pred, self.incl_true = np.zeros((bins, classes)), np.zeros((bins, classes))
        self.incl_frames = np.zeros(bins, np.int64)
        self.frame_bin = 0
        self.obstacle_err: list[tuple[int, float]] = []  # (bin, |Δ distance| [m]) per frame
        self.decision_bins: list[int] = []

    def start_frame(self, inclination: float) -> None:
        """A new frame, whose labelled road ahead is inclined ``inclination`` [rad] to the car's."""
        self.frame_bin = inclination_bin(inclination)
        self.incl_frames[self.frame_bin] += 1

    def add_obstacle(self, label: np.ndarray, pred: np.ndarray) -> None:
        """The nearest obstacle ahead at t = 0 (:func:`nearest_obstacle`), predicted vs true."""
        truth, guess = nearest_obstacle(label, self.corridor), nearest_obstacle(pred, self.corridor)
        if truth is not None and guess is not None:
            self.obstacle_err.append((self.frame_bin, abs(guess - truth)))

    def add_decision(
        self,
        light: int,
        light_true: int,
        distance: float,
        distance_true: float,
        cause: int,
        cause_true: int,
    ) -> None:
        """One frame's decision-head outputs (argmax classes, distance [m]) against the labels."""
        self.decisions.append((light, light_true, distance, distance_true, cause, cause_true))
        self.decision_bins.append(self.frame_bin)

    def add_cells(self, t: int, pred: np.ndarray, label: np.ndarray) -> None:
        """Count the predicted and true classes of every cell at label time ``t``."""
        hit, b = pred == label, self.frame_bin
        for k in range(self.classes):
            p, q = pred == k, label == k
            counts = [self.regions @ (p & hit), self.regions @ p, self.regions @ q]
            self.hits[t, k] += counts[0]
            self.predicted[t, k] += counts[1]
            self.true[t, k] += counts[2]
            # the whole region is row 0 of ``regions``: the frame's inclination bin counts it
            self.incl_hits[b, k] += counts[0][0]
            self.incl_pred[b, k] += counts[1][0]
            self.incl_true[b, k] += counts[2][0]

    def add_red_light(self, label: np.ndarray, pred: np.ndarray) -> None:
        """The t = 0 decision "a red light ahead" (:func:`_corridor`), predicted against true."""
        truth = np.sum((label == RED_LIGHT) & self.corridor) >= RED_MIN_CELLS
        guess = np.sum((pred == RED_LIGHT) & self.corridor) >= RED_MIN_CELLS
        self.tp += truth and guess
        self.fp += guess and not truth
        self.fn += truth and not guess

    def add_height(self, z: np.ndarray, height: np.ndarray) -> None:
        """Squared height errors [m²] of the cells (all, and the near region)."""
        sq = (z - height) ** 2
        self.h_err.append(float(np.mean(sq)))
        self.h_err_near.append(float(np.mean(sq[self.near])))

    def metrics(self) -> dict:
        """The IoUs, precisions and recalls per class, time and region, and the errors."""
        hits, predicted, true = self.hits, self.predicted, self.true
        present = true[..., 0].sum(0) > 0
        pooled = iou_from_counts(hits[..., 0].sum(0), predicted[..., 0].sum(0), true[..., 0].sum(0))
        resolved = 1 + REGIONS.index("resolved")  # its row in ``regions`` and the count arrays
        out = {
            "miou": float(np.mean(pooled[present])),
            "resolved_cell_share": float(self.regions[resolved].mean()),
        }
        per_time = iou_from_counts(hits[..., 0], predicted[..., 0], true[..., 0])
        per_region = iou_from_counts(hits.sum(0), predicted.sum(0), true.sum(0))
        for k, name in enumerate(CLASSES):
            out[f"iou_{name}"] = float(pooled[k]) if present[k] else None
            for t in range(self.horizon + 1):
                out[f"iou_{name}_t{t}"] = finite_or_none(per_time[t, k])
            for r, region_name in enumerate(REGIONS):
                out[f"iou_{name}_{region_name}"] = finite_or_none(per_region[k, 1 + r])
            n_hit, n_pred = hits[:, k, 0].sum(), predicted[:, k, 0].sum()
            n_true, n_resolved = true[:, k, 0].sum(), true[:, k, resolved].sum()
            out[f"resolved_share_{name}"] = float(n_resolved / n_true) if n_true else None
            out[f"precision_{name}"] = float(n_hit / n_pred) if n_pred else None
            out[f"recall_{name}"] = float(n_hit / n_true) if n_true else None
        return {**out, **self._inclination_metrics(), **self._errors(), **self.decision_metrics()}

    def _inclination_metrics(self) -> dict:
        """IoU per class and the nearest obstacle's distance error per inclination bin."""
        iou = iou_from_counts(self.incl_hits, self.incl_pred, self.incl_true)
        err = np.array(self.obstacle_err).reshape(-1, 2)
        out: dict = {
            "obstacle_distance_mae_m": float(err[:, 1].mean()) if len(err) else None,
            "obstacle_distance_frames": int(len(err)),
        }
        for b, suffix in enumerate(inclination_bin_names()):
            out[f"frames_{suffix}"] = int(self.incl_frames[b])
            for k, name in enumerate(CLASSES):
                out[f"iou_{name}_{suffix}"] = finite_or_none(iou[b, k])
            mine = err[err[:, 0] == b, 1]
            out[f"obstacle_distance_mae_m_{suffix}"] = float(mine.mean()) if len(mine) else None
        return out

    def decision_metrics(self) -> dict:
        """The decision heads' figures over the frames so far (:func:`decision_metrics`)."""
        return decision_metrics(self.decisions, self.decision_bins, inclination_bin_names())

    def _errors(self) -> dict:
        h, tp, fp, fn = self.horizon, self.tp, self.fp, self.fn
        disp = np.array(self.disp) if self.disp else np.full((0, h), np.nan)
        disp_xy = np.array(self.disp_xy) if self.disp_xy else np.full((0, h), np.nan)
        out = {
            "ade_m": float(np.mean(disp)) if len(disp) else None,
            "fde_m": float(np.mean(disp[:, -1])) if len(disp) else None,
            "ade_xy_m": float(np.mean(disp_xy)) if len(disp_xy) else None,
            "fde_xy_m": float(np.mean(disp_xy[:, -1])) if len(disp_xy) else None,
            "waypoint_frames": int(len(disp)),
            "path_err_xy_m": float(np.mean(self.path_err)) if self.path_err else None,
            "path_frames": len(self.path_err),
            "ctrl_l1_m": float(np.mean(self.ctrl_err)) if self.ctrl_err else None,
            "height_rmse_m": float(np.sqrt(np.mean(self.h_err))),
            "height_rmse_near_m": float(np.sqrt(np.mean(self.h_err_near))),
            "arclen_err_m": float(torch.cat(self.arc_err).mean()) if self.arc_err else None,
            "red_light_precision": float(tp / (tp + fp)) if tp + fp else None,
            "red_light_recall": float(tp / (tp + fn)) if tp + fn else None,
            "red_light_frames": int(tp + fn),
        }
        for t in range(h):
            out[f"de_m_t{t + 1}"] = float(np.mean(disp[:, t])) if len(disp) else None
        return out


def iou_from_counts(hits: np.ndarray, predicted: np.ndarray, true: np.ndarray) -> np.ndarray:
    """IoU from cell counts; NaN where the class is neither predicted nor true."""
    union = predicted + true - hits
    return np.where(union > 0, hits / np.maximum(union, 1), np.nan)


def finite_or_none(x: float) -> float | None:
    """``x`` as a float, ``None`` where it is NaN (a class absent: JSON has no NaN)."""
    return None if np.isnan(x) else float(x)
