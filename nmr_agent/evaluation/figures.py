"""``nmr figures``: the paper's coplanarity analysis.

The localisation error under a flat-ground assumption, against road inclination. A monocular
camera at height ``h`` sees the ground contact point of an object at distance ``d`` on a road
inclined by ``θ`` (relative to the ego's plane). Assuming flat ground, the point is put where
the viewing ray meets the ego plane::

    x_flat = h d cos θ / (h − d sin θ),   error = |(x_flat, 0) − (d cos θ, d sin θ)|

(``h = d = 1`` as in the paper). *Measured*: in the environment, the ground points of vehicles
and pedestrians in view of the front camera, on graded test towns, with the rig's real mount;
``θ = atan2(Z, |XY|)`` of the point in the ego frame; and the route's own points every 3 m
ahead (the road surface itself, where a plane through the car puts it). *NMR*: the same rays
intersected with the manifold NMR predicts from the frame's images instead of the plane. Errors
are divided by ``d`` so different distances share one axis.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from nmr_env import bezier
from nmr_env.camera import CameraRig
from nmr_env.config import EnvConfig
from nmr_env.rollout import Transition, rollout
from nmr_env.suites import ROUTE_LENGTH

MIN_DIST, MAX_DIST = 5.0, 38.0  # [m] objects used for the measured points
ROAD_STEP = 3.0  # [m] between the route points measured ahead of the ego
RAY_NEWTON = 12  # iterations of the ray-surface intersection


def flat_error(theta: np.ndarray, h: float = 1.0, d: float = 1.0) -> np.ndarray:
    """Localisation error [m] of the flat assumption on a road inclined by ``theta`` [rad]."""
    denom = h - d * np.sin(theta)
    x_flat = np.where(denom > 1e-9, h * d * np.cos(theta) / np.maximum(denom, 1e-9), np.inf)
    return np.hypot(x_flat - d * np.cos(theta), d * np.sin(theta))


def ray_plane(camera: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Where the ray from ``camera`` through ``point`` (ego frame) meets the plane Z = 0."""
    s = camera[2] / (camera[2] - point[..., 2])
    return camera + s[..., None] * (point - camera)


def ray_surface(camera: np.ndarray, point: np.ndarray, ctrl: torch.Tensor) -> np.ndarray:
    """Where the ray from ``camera`` through ``point`` meets the Bézier surface ``ctrl``.

    Newton on ``g(λ) = c_z + λ r_z − S_z(c + λ r)`` with ``S_z`` at the regular-net parameters
    of the ray point's ``(x, y)``; starts from the plane intersection.
    """
    c = torch.as_tensor(camera, dtype=torch.float64)
    r = torch.as_tensor(point, dtype=torch.float64) - c
    ctrl = ctrl.double()
    lam = torch.as_tensor(camera[2] / (camera[2] - point[..., 2]), dtype=torch.float64)
    for _ in range(RAY_NEWTON):
        lam = lam.detach().requires_grad_(True)
        p = c + lam[..., None] * r
        u, v = bezier.xy_to_uv(p[..., 0], p[..., 1])
        z = bezier.evaluate(ctrl, u.clamp(0, 1)[None], v.clamp(0, 1)[None])[0, :, 2]
        g = p[..., 2] - z
        (dg,) = torch.autograd.grad(g.sum(), lam)
        safe = torch.where(dg.abs() < 1e-6, torch.full_like(dg, -1e-6), dg)
        lam = (lam - g / safe).clamp(0.05, 4.0)
    return (c + lam[..., None].detach() * r).numpy()


def measure(
    routes: int = 3,
    steps: int = 300,
    every: int = 10,
    agent=None,
    seed: int = 0,
    suite: str = "graded",
    max_grade: float | None = None,
) -> dict:
    """Measured flat-assumption errors (and NMR's, with ``agent``) on ``suite``'s test routes.

    ``max_grade`` overrides the suite's grade bound (as ``nmr bench --max-grade``).
    """
    from expert.autopilot import Autopilot
    from nmr_agent.evaluation.bench import Suite

    rows = []
    for spec in Suite(suite, routes, seed, ROUTE_LENGTH, max_grade).specs():
        env = gym.make(
            "NMR-Graded-v0",
            town_seed=spec.town_seed,
            max_grade=spec.max_grade,
            relief=spec.relief,
            cameras=4 if agent is not None else None,  # images only for the model
        )
        u = env.unwrapped
        rig = u.rig or CameraRig.of(EnvConfig())  # the rig's geometry, rendered or not
        cam = np.array(rig.mount)
        half_fov = rig.fovs[0] / 2  # the front camera's
        taken = 0

        def measure(step: Transition, cam=cam, half_fov=half_fov) -> None:
            nonlocal taken, rows
            if taken % every == 0:
                rows += _frame_rows(step.snapshot, step.obs, cam, half_fov, agent)
            taken += 1

        rollout(env, Autopilot(), seed=spec.seed, max_steps=steps, on_step=measure)
        env.close()
    return {"rows": rows}


def _road_points(snap) -> np.ndarray:
    """World points ``(K, 3)`` [m] of the route every :data:`ROAD_STEP` ahead of the ego."""
    r = snap.route
    s = snap.route_progress + np.arange(MIN_DIST, MAX_DIST + 1e-9, ROAD_STEP)
    s = s[s <= r.s[-1]]
    x, y = np.interp(s, r.s, r.points[:, 0]), np.interp(s, r.s, r.points[:, 1])
    return np.stack([x, y, snap.terrain.height(x, y)], axis=1)


def _relative_inclination(snap, world: np.ndarray) -> np.ndarray:
    """The road's relative inclination [rad] at world points ``(K, 3)`` [m].

    Its inclination there along the ego's heading against the ego's pitch: the road there
    against the road under the car (as :func:`nmr_env.terrain.profile_stats` measures it 25 m
    ahead along the route).
    """
    hx, hy = snap.terrain.gradient(world[:, 0], world[:, 1])
    grade = hx * np.cos(snap.ego.yaw) + hy * np.sin(snap.ego.yaw)
    return np.arctan(grade) - snap.ego.pitch


def _frame_rows(snap, obs, cam, half_fov, agent) -> list[dict]:
    o, rot = snap.ego.position, snap.ego.rotation
    pts, kinds, kept = [], [], []
    world = [(a.position, "actor") for a in snap.actors if a.kind != "static"]
    world += [(p, "road") for p in _road_points(snap)]
    for w, kind in world:
        p = rot.T @ (w - o)
        d = float(np.linalg.norm(p[:2]))
        bearing = abs(np.arctan2(p[1], p[0] - cam[0]))
        if MIN_DIST <= d <= MAX_DIST and p[0] > 0 and bearing < 0.9 * half_fov:
            pts.append(p)
            kinds.append(kind)
            kept.append(w)
    if not pts:
        return []
    pts = np.array(pts)
    rel_incl = _relative_inclination(snap, np.array(kept))
    flat = ray_plane(cam, pts)
    nmr = None
    if agent is not None:  # the surface NMR predicts from this frame, as the agent reads it
        agent.act(obs, None)
        nmr = ray_surface(cam, pts, torch.from_numpy(agent.explain().surface)[None])
    out = []
    for i, p in enumerate(pts):
        d = float(np.linalg.norm(p[:2]))
        row = {
            "kind": kinds[i],
            "distance": d,
            "theta": float(np.arctan2(p[2], d)),
            "flat_error": float(np.linalg.norm(flat[i] - p)),
            "rel_inclination": float(rel_incl[i]),
        }
        if nmr is not None:
            row["nmr_error"] = float(np.linalg.norm(nmr[i] - p))
        out.append(row)
    return out


def make_figures(
    out: Path,
    routes: int = 3,
    ckpt: Path | None = None,
    suite: str = "graded",
    every: int = 10,
    steps: int = 300,
    max_grade: float | None = None,
) -> dict:
    """Write ``coplanarity.png`` (+ ``.json``; ``coplanarity_<suite>.*`` for another suite).

    Returns the summary and the PNG's path (``png``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agent = None
    if ckpt is not None:
        from nmr_agent.driving.learned import LearnedAgent

        agent = LearnedAgent("nmr", ckpt)
    data = measure(routes, steps, every, agent=agent, suite=suite, max_grade=max_grade)
    name = "coplanarity" if suite == "graded" else f"coplanarity_{suite}"
    if max_grade is not None:
        name += f"_grade{round(100 * max_grade)}"
    png = out / f"{name}.png"
    rows = data["rows"]
    out.mkdir(parents=True, exist_ok=True)
    theta = np.radians(np.linspace(-20, 20, 401))
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.6))
    axes[0].plot(np.degrees(theta), flat_error(theta), "k-", label="analytic, h = d = 1")
    axes[0].set_xlabel("road inclination θ [deg]")
    axes[0].set_ylabel("localisation error [m]")
    axes[0].set_title("flat-ground assumption (paper's setting)")
    axes[0].set_ylim(0, 1.0)
    axes[0].legend()
    summary = {"samples": len(rows), **_plot_measured(axes, rows, theta)}
    _label_measured(axes, suite)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)
    (out / f"{name}.json").write_text(json.dumps({"summary": summary, **data}, indent=1))
    return {**summary, "png": str(png)}


def _plot_measured(axes, rows: list[dict], theta: np.ndarray) -> dict:
    """Scatter the measured errors by θ (``axes[1]``) and relative inclination (``axes[2]``).

    Returns the summary figures (ranges in degrees, errors over distance).
    """
    summary: dict = {}
    if not rows:
        return summary
    th = np.degrees([r["theta"] for r in rows])
    rel = np.array([r["flat_error"] / r["distance"] for r in rows])
    actor = np.array([r.get("kind", "actor") == "actor" for r in rows])
    ri = np.degrees([r["rel_inclination"] for r in rows])
    for ax, x in ((axes[1], th), (axes[2], ri)):
        ax.scatter(x[actor], rel[actor], s=6, alpha=0.5, c="tab:red",
                   label="measured, flat assumption: actors")  # fmt: skip
        ax.scatter(x[~actor], rel[~actor], s=4, alpha=0.3, c="tab:orange",
                   label="measured, flat assumption: the route ahead")  # fmt: skip
    summary["actor_samples"] = int(actor.sum())
    if actor.any():
        summary["actor_theta_min_deg"] = float(th[actor].min())
        summary["actor_theta_max_deg"] = float(th[actor].max())
    h = 1.6
    for d, style in ((10.0, "k--"), (25.0, "k:")):
        axes[1].plot(np.degrees(theta), flat_error(theta, h, d) / d, style, lw=1,
                     label=f"analytic (flat) h = {h} m, d = {d:.0f} m")  # fmt: skip
    summary["flat_relative_error_mean"] = float(rel.mean())
    summary["theta_min_deg"], summary["theta_max_deg"] = float(th.min()), float(th.max())
    summary["rel_inclination_min_deg"] = float(ri.min())
    summary["rel_inclination_max_deg"] = float(ri.max())
    summary["beyond_10_deg"] = int((np.abs(th) > 10).sum())
    if "nmr_error" in rows[0]:
        nrel = np.array([r["nmr_error"] / r["distance"] for r in rows])
        for ax, x in ((axes[1], th), (axes[2], ri)):
            ax.scatter(x, nrel, s=6, alpha=0.5, c="tab:blue", label="measured, NMR surface")
        summary["nmr_relative_error_mean"] = float(nrel.mean())
    return summary


def _label_measured(axes, suite: str) -> None:
    """Axes, titles and legends of the two measured panels."""
    axes[1].set_xlabel("inclination of the object's ground point θ [deg]")
    axes[1].set_title(f"in the environment (front camera, {suite} routes)")
    axes[2].set_xlabel("relative inclination: the road at the point against the car's [deg]")
    axes[2].set_title("the same errors by the road's relative inclination")
    for ax in axes[1:]:
        ax.set_ylim(0, 1.0)
        ax.set_ylabel("error / distance")
        ax.legend(fontsize=7)
