"""The camera rig: mount, intrinsics, extrinsics and projection, in pure numpy.

Up to four surround cameras of one wide field of view (front, left, right, rear) and, by
default, a narrow forward camera tilted up for the signal heads (:data:`NARROW_FOV_DEG`) and
a signal camera of the same optics yawed right (:data:`SIGNAL_YAW_DEG`), all
rendering images of one size so that ``images`` stays one array.

One home for the rig's geometry, shared by the renderer (:mod:`nmr_env.world`) and the model
(:mod:`nmr_agent.model.projection`), so importing it loads neither pybullet nor torch.

Frames: the ego frame (X forward, Y left, Z up, origin at the ground contact point, rigid with
the body) and each camera's frame (x right, y down, z forward along the optical axis). Pixels
``(u, v)`` count from the image's top-left corner, ``u`` along the width [px].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nmr_env.config import EnvConfig

SURROUND_TILT = float(np.radians(6.0))  # [rad] downward pitch of the surround cameras
SURROUND_NAMES = ("front", "left", "right", "rear")  # of the surround rig of up to four
#: ``(x, y, z)`` [m] of the rig's optical centre in the ego frame (above the car's roof).
RIG_MOUNT = (0.4, 0.0, 1.6)


#: The narrow forward camera (``EnvConfig.narrow_camera``): horizontal field of view and
#: upward pitch, so the signal heads of the ego's junction stay in view from 30 m before the stop
#: line to the line itself (a real rig's telephoto forward camera, about 30°).
NARROW_FOV_DEG = 34.0
NARROW_PITCH_UP_DEG = 5.0
#: The signal camera (``EnvConfig.signal_camera``): the narrow camera's field of view and pitch,
#: yawed this far to the right [deg], after the narrow camera. On a road that bends right before
#: its junction the signal heads (on the right kerb and across the junction on the right) lie
#: 20–30° right of the car's axis 25–30 m before the line: outside the narrow camera (±17°) and a
#: pixel or two in the wide front camera. A left bend brings them towards the axis.
SIGNAL_YAW_DEG = 22.0


@dataclass(frozen=True)
class CameraRig:
    """Cameras mounted on the ego body, sharing one optical centre and one image size.

    Attributes:
        yaws: mounting yaw of each camera about body Z [rad] (0 forward, +π/2 left).
        width: image width [px].
        height: image height [px].
        fovs: horizontal field of view of each camera [rad].
        mount: ``(x, y, z)`` of the camera centre in the ego frame [m] (same for all; the
            cameras share one optical centre above the car, as a compact surround rig).
        tilts: downward pitch of each camera [rad] (negative: looking up).
        near: near clip distance [m].
        far: far clip distance [m].
        names: each camera's name (``front``, ``left``, ``right``, ``rear``, ``narrow``; the
            dataset's image fields).
    """

    yaws: tuple[float, ...]
    width: int = 128
    height: int = 96
    fovs: tuple[float, ...] = ()
    mount: tuple[float, float, float] = RIG_MOUNT
    tilts: tuple[float, ...] = ()
    near: float = 0.3
    far: float = 120.0
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.yaws)
        if not self.names:
            object.__setattr__(self, "names", tuple(f"cam{k}" for k in range(n)))
        if not len(self.fovs) == len(self.tilts) == len(self.names) == n:
            raise ValueError(
                f"a rig of {n} cameras needs {n} fovs, tilts and names, got "
                f"{len(self.fovs)}, {len(self.tilts)} and {len(self.names)}"
            )

    @staticmethod
    def surround(
        count: int,
        width: int,
        height: int,
        fov: float,
        narrow: bool = False,
        tilt: float = SURROUND_TILT,
        signal: bool = False,
    ) -> CameraRig:
        """A rig of ``count`` surround cameras, then the narrow and the signal camera if asked.

        Front, left, right, rear for ``count <= 4`` (evenly spaced yaws otherwise), all of
        horizontal field of view ``fov`` [rad].
        """
        table = {
            1: (0.0,),
            2: (0.0, np.pi),
            3: (0.0, np.pi / 2, -np.pi / 2),
            4: (0.0, np.pi / 2, -np.pi / 2, np.pi),
        }
        yaws = [float(y) for y in table.get(count, [2 * np.pi * k / count for k in range(count)])]
        fovs, tilts = [fov] * count, [tilt] * count
        names = list(SURROUND_NAMES[:count] if count <= 4 else (f"cam{k}" for k in range(count)))
        if narrow:
            yaws.append(0.0)
            fovs.append(float(np.radians(NARROW_FOV_DEG)))
            tilts.append(-float(np.radians(NARROW_PITCH_UP_DEG)))
            names.append("narrow")
        if signal:
            yaws.append(-float(np.radians(SIGNAL_YAW_DEG)))
            fovs.append(float(np.radians(NARROW_FOV_DEG)))
            tilts.append(-float(np.radians(NARROW_PITCH_UP_DEG)))
            names.append("signal")
        return CameraRig(
            tuple(yaws), width, height, tuple(fovs), tilts=tuple(tilts), names=tuple(names)
        )

    @staticmethod
    def of(cfg: EnvConfig) -> CameraRig:
        """The rig an env with options ``cfg`` renders with (``cfg.cameras`` ≥ 1)."""
        if cfg.cameras is None:
            raise ValueError("cameras is None: this env config renders no images")
        return CameraRig.surround(
            cfg.cameras,
            cfg.camera_width,
            cfg.camera_height,
            np.radians(cfg.camera_fov_deg),
            narrow=cfg.narrow_camera,
            signal=cfg.signal_camera,
        )

    def __len__(self) -> int:
        """Number of cameras (images per frame)."""
        return len(self.yaws)

    def vertical_fov(self, k: int = 0) -> float:
        """Vertical field of view [rad] of camera ``k`` for the image's aspect ratio."""
        return 2 * np.arctan(np.tan(self.fovs[k] / 2) * self.height / self.width)

    def intrinsics(self) -> np.ndarray:
        """Pinhole matrices ``K`` ``(S, 3, 3)`` [px] of the cameras."""
        f = self.width / 2 / np.tan(np.asarray(self.fovs) / 2)
        k = np.zeros((len(self), 3, 3))
        k[:, 0, 0] = k[:, 1, 1] = f
        k[:, 0, 2], k[:, 1, 2], k[:, 2, 2] = self.width / 2, self.height / 2, 1.0
        return k

    def ground_footprint(self, x_edges: np.ndarray, y_edges: np.ndarray) -> np.ndarray:
        """Image area [px²] of each ground cell in the camera that shows it largest.

        The cells are the rectangles between consecutive ``x_edges`` and ``y_edges`` [m, ego
        frame] on the plane ``Z = 0``. A camera counts for a cell when the cell's four corners
        lie beyond its near plane and the cell's centre projects inside its image; the area is
        that of the projected quadrilateral (exact: a pinhole maps the rectangle to one). Flat
        ground and no occlusion, so this bounds what the images can resolve at each cell; it is
        not visibility. Cells no camera shows get 0. Returns ``(len(x_edges) − 1,
        len(y_edges) − 1)``.
        """
        gx, gy = np.meshgrid(np.asarray(x_edges, float), np.asarray(y_edges, float), indexing="ij")
        corners = np.stack([gx, gy, np.zeros_like(gx), np.ones_like(gx)], -1)
        centres = (corners[:-1, :-1] + corners[1:, 1:]) / 2
        best = np.zeros((gx.shape[0] - 1, gx.shape[1] - 1))
        for ego_to_cam, k in zip(np.linalg.inv(self.extrinsics()), self.intrinsics(), strict=True):
            cam, c = corners @ ego_to_cam.T, centres @ ego_to_cam.T
            depth = cam[..., 2]
            # points on the camera plane divide by zero; such cells are not shown (below)
            with np.errstate(divide="ignore", invalid="ignore"):
                u, v = (cam[..., :3] @ k[0]) / depth, (cam[..., :3] @ k[1]) / depth
                cu, cv = (c[..., :3] @ k[0]) / c[..., 2], (c[..., :3] @ k[1]) / c[..., 2]
                # shoelace on the diagonals: ½ |(p11 − p00) × (p01 − p10)|
                area = 0.5 * np.abs(
                    (u[1:, 1:] - u[:-1, :-1]) * (v[:-1, 1:] - v[1:, :-1])
                    - (v[1:, 1:] - v[:-1, :-1]) * (u[:-1, 1:] - u[1:, :-1])
                )
            front = np.minimum.reduce(
                [depth[:-1, :-1], depth[1:, :-1], depth[:-1, 1:], depth[1:, 1:]]
            )
            shown = (
                (front > self.near)
                & (c[..., 2] > self.near)
                & (cu >= 0)
                & (cu < self.width)
                & (cv >= 0)
                & (cv < self.height)
            )
            best = np.maximum(best, np.where(shown, area, 0.0))
        return best

    def extrinsics(self) -> np.ndarray:
        """``(S, 4, 4)`` camera → ego transforms; camera axes x right, y down, z forward."""
        out = []
        for yaw, tilt in zip(self.yaws, self.tilts, strict=True):
            cy, sy, ct, st = np.cos(yaw), np.sin(yaw), np.cos(tilt), np.sin(tilt)
            fwd = np.array([cy * ct, sy * ct, -st])
            left = np.array([-sy, cy, 0.0])
            up = np.cross(fwd, left)
            m = np.eye(4)
            m[:3, :3] = np.stack([-left, -up, fwd], axis=1)
            m[:3, 3] = self.mount
            out.append(m)
        return np.stack(out)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of ego-frame ``points`` ``(..., 3)`` [m] in every camera.

        Returns ``uv`` ``(..., S, 2)`` [px] (meaningless where not shown) and ``shown``
        ``(..., S)``: in front of the near plane and inside the image.
        """
        pts = np.asarray(points, float)
        homo = np.concatenate([pts, np.ones((*pts.shape[:-1], 1))], -1)
        cam = np.einsum("sij,...j->...si", np.linalg.inv(self.extrinsics()), homo)[..., :3]
        depth = cam[..., 2]
        front = depth > self.near
        safe = np.where(front, depth, 1.0)
        k = self.intrinsics()
        uv = np.stack(
            [
                k[:, 0, 0] * cam[..., 0] / safe + k[:, 0, 2],
                k[:, 1, 1] * cam[..., 1] / safe + k[:, 1, 2],
            ],
            -1,
        )
        inside = (uv[..., 0] >= 0) & (uv[..., 0] <= self.width)
        inside &= (uv[..., 1] >= 0) & (uv[..., 1] <= self.height)
        return uv, front & inside
