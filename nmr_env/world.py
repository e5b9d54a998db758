"""The pybullet scene: bodies for the town and its actors, collision queries, camera rendering.

pybullet here is the collision detector and the renderer; motion is integrated by
:mod:`nmr_env.dynamics` (ego), :mod:`nmr_env.traffic` and :mod:`nmr_env.pedestrians`, and every
body is placed on the terrain each step. The ego is the only dynamic body (mass > 0, never
stepped), so ``performCollisionDetection`` reports exactly the contacts between the ego and the
other (static) bodies. The ground is a textured pybullet heightfield of the analytic terrain,
sampled every ``TERRAIN_MESH_STEP`` metres; TinyRenderer's cost grows with its triangle count.
"""

from __future__ import annotations

import os
import tempfile

import cv2
import numpy as np
import pybullet as p

from nmr_env.camera import CameraRig
from nmr_env.town import LIGHT_POLE_SIZE, TEXTURE_RESOLUTION, Town, draw_ground

LIGHT_POLE_HEIGHT = LIGHT_POLE_SIZE[2]  # [m]

TERRAIN_MESH_STEP = 5.0  # [m] between heightfield vertices (rendering only)
BODY_CLEARANCE = 0.3  # [m] from the ground to the underside of vehicle boxes
LAMP_SIZE = 0.4  # [m] edge of a lamp cube (a signal head's lens housing)
LAMP_GAP = 0.05  # [m] between two lamps of a head
BACKPLATE = 0.06  # [m] thickness of a head's backplate
PALETTE = {  # BGR for cv2 (the texture is written as a PNG)
    "grass": (60, 125, 70),
    "road": (70, 70, 70),
    "sidewalk": (165, 170, 172),
    "white": (235, 235, 235),
    "yellow": (40, 190, 225),
}
LAMP_ON = {0: (0.1, 1.0, 0.2, 1.0), 1: (1.0, 0.85, 0.0, 1.0), 2: (1.0, 0.05, 0.05, 1.0)}
LAMP_OFF = (0.12, 0.12, 0.12, 1.0)


def _clearance(size: tuple) -> float:
    """Gap [m] between the ground and a box's underside: cars ride high, pedestrians stand."""
    return BODY_CLEARANCE if size[2] > 1.0 and size[0] > 2.0 else 0.05


def rotation_to_quaternion(rot: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotation matrices → ``(N, 4)`` quaternions ``(x, y, z, w)``."""
    rot = rot.reshape(-1, 3, 3)
    w = np.sqrt(np.maximum(0.0, 1.0 + rot[:, 0, 0] + rot[:, 1, 1] + rot[:, 2, 2])) / 2
    # Bodies are near upright, so w is far from zero and this branch is well conditioned.
    x = (rot[:, 2, 1] - rot[:, 1, 2]) / (4 * w)
    y = (rot[:, 0, 2] - rot[:, 2, 0]) / (4 * w)
    z = (rot[:, 1, 0] - rot[:, 0, 1]) / (4 * w)
    return np.stack([x, y, z, w], axis=1)


class Scene:
    """One pybullet client holding a town and its actors.

    Args:
        rig: the camera rig, or ``None`` for a state-only scene (no ground mesh, no texture).
    """

    def __init__(self, rig: CameraRig | None) -> None:
        self.rig = rig
        self.client = p.connect(p.DIRECT)
        self._tmp = tempfile.TemporaryDirectory(prefix="nmr_scene_")
        self._town_key: tuple | None = None
        self.static_bodies: dict[int, int] = {}  # body id -> static actor id
        self.actor_bodies: dict[int, int] = {}  # body id -> actor id
        self._actor_body: dict[int, int] = {}  # actor id -> body id
        self._placed: dict[int, tuple[float, float]] = {}  # body -> plan point last placed [m]
        self._lamps: list[tuple[tuple[int, int, int], ...]] = []  # per approach, per head
        self._lamp_state: np.ndarray | None = None
        self.ego_body = -1
        if rig is not None:
            self._proj = [
                p.computeProjectionMatrixFOV(
                    np.degrees(rig.vertical_fov(k)),
                    rig.width / rig.height,
                    rig.near,
                    rig.far,
                    physicsClientId=self.client,
                )
                for k in range(len(rig))
            ]

    # -- construction -------------------------------------------------------------------
    def load_town(self, town: Town, static_ids: list[int]) -> None:
        """Build the town's static bodies (once per town; kept across episodes)."""
        key = (town.seed, town.config)
        if key == self._town_key:
            self._clear_actors()
            return
        p.resetSimulation(physicsClientId=self.client)
        self._town_key = key
        self.static_bodies, self.actor_bodies, self._actor_body = {}, {}, {}
        self._lamps, self._lamp_state, self.ego_body = [], None, -1
        if self.rig is not None:
            self._build_ground(town)
        ids = iter(static_ids)
        terrain = town.terrain
        for b in town.buildings:
            z = float(terrain.height(b.centre[0], b.centre[1]))
            body = self._box(
                b.size / 2,
                (*b.centre, z + b.size[2] / 2 - 1.0),
                b.yaw,
                (0.72, 0.62, 0.5, 1.0),
                collide=True,
                mass=0.0,
            )
            self.static_bodies[body] = next(ids)
        for ap in town.approaches:
            heads = []
            for x, y in ap.signal_poles:
                z = float(terrain.height(x, y))
                pole = self._box(
                    (LIGHT_POLE_SIZE[0] / 2, LIGHT_POLE_SIZE[1] / 2, LIGHT_POLE_HEIGHT / 2),
                    (x, y, z + LIGHT_POLE_HEIGHT / 2),
                    ap.heading,
                    (0.25, 0.25, 0.25, 1.0),
                    collide=True,
                    mass=0.0,
                )
                self.static_bodies[pole] = next(ids)
                if self.rig is not None:
                    heads.append(self._signal_head(x, y, z, ap.heading))
            self._lamps.append(tuple(heads))

    def _signal_head(self, x: float, y: float, z: float, heading: float) -> tuple[int, int, int]:
        """A signal head on the pole at ``(x, y, z)`` [m]; the lamps' body ids (red, yellow, green).

        It faces traffic that travels along ``heading`` [rad]: a dark backplate (so the lamps do
        not show from behind) and three lamp cubes, red on top.
        """
        back = -np.array([np.cos(heading), np.sin(heading)])  # towards the incoming traffic
        top = z + LIGHT_POLE_HEIGHT - 0.15
        height = 3 * LAMP_SIZE + 2 * LAMP_GAP + 0.2
        plate_off = LIGHT_POLE_SIZE[0] / 2 + BACKPLATE / 2
        self._box(
            (BACKPLATE / 2, LAMP_SIZE / 2 + 0.08, height / 2),
            (x + back[0] * plate_off, y + back[1] * plate_off, top - height / 2),
            heading,
            LAMP_OFF,
            collide=False,
            mass=0.0,
        )
        lamp_off = plate_off + BACKPLATE / 2 + LAMP_SIZE / 2
        lamps = []
        for k in range(3):  # red, yellow, green from the top
            cz = top - 0.1 - LAMP_SIZE / 2 - k * (LAMP_SIZE + LAMP_GAP)
            lp = (x + back[0] * lamp_off, y + back[1] * lamp_off, cz)
            lamps.append(
                self._box((LAMP_SIZE / 2,) * 3, lp, heading, LAMP_OFF, collide=False, mass=0.0)
            )
        return tuple(lamps)

    def _build_ground(self, town: Town) -> None:
        x0, y0, x1, y1 = town.bounds
        nx = int(np.ceil((x1 - x0) / TERRAIN_MESH_STEP)) + 1
        ny = int(np.ceil((y1 - y0) / TERRAIN_MESH_STEP)) + 1
        xs = x0 + TERRAIN_MESH_STEP * np.arange(nx)
        ys = y0 + TERRAIN_MESH_STEP * np.arange(ny)
        gx, gy = np.meshgrid(xs, ys, indexing="xy")  # (ny, nx): pybullet's row-major layout
        z = town.terrain.height(gx, gy)
        shape = p.createCollisionShape(
            p.GEOM_HEIGHTFIELD,
            meshScale=[TERRAIN_MESH_STEP, TERRAIN_MESH_STEP, 1.0],
            heightfieldData=z.ravel().tolist(),
            numHeightfieldRows=nx,
            numHeightfieldColumns=ny,
            physicsClientId=self.client,
        )
        centre = [(xs[0] + xs[-1]) / 2, (ys[0] + ys[-1]) / 2, (z.max() + z.min()) / 2]
        self.ground_body = p.createMultiBody(
            0, shape, basePosition=centre, physicsClientId=self.client
        )
        # Texture over exactly the mesh's extent; pybullet maps u to -x and v to +y.
        res = TEXTURE_RESOLUTION
        w = int(round((xs[-1] - xs[0]) / res))
        h = int(round((ys[-1] - ys[0]) / res))
        img = np.empty((h, w, 3), np.uint8)
        img[:] = PALETTE["grass"]
        draw_ground(img, np.array([xs[0], ys[0]]), res, town.layout, palette=PALETTE)
        path = os.path.join(self._tmp.name, f"ground_{town.seed}.png")
        cv2.imwrite(path, img[:, ::-1])
        tex = p.loadTexture(path, physicsClientId=self.client)
        p.changeVisualShape(
            self.ground_body,
            -1,
            textureUniqueId=tex,
            rgbaColor=[1, 1, 1, 1],
            physicsClientId=self.client,
        )

    def _box(self, half, pos, yaw, rgba, collide: bool, mass: float) -> int:
        cid = (
            p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
            if collide
            else -1
        )
        vid = -1
        if self.rig is not None and rgba is not None:
            vid = p.createVisualShape(
                p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=self.client
            )
        orn = p.getQuaternionFromEuler([0, 0, yaw])
        return p.createMultiBody(
            mass, cid, vid, basePosition=pos, baseOrientation=orn, physicsClientId=self.client
        )

    def _clear_actors(self) -> None:
        for body in [*self.actor_bodies, self.ego_body]:
            if body >= 0:
                p.removeBody(body, physicsClientId=self.client)
        self.actor_bodies, self._actor_body, self.ego_body = {}, {}, -1
        self._placed = {}  # bodies spawn below the ground, far from everything

    def spawn(
        self, ego_size: tuple[float, float, float], actors: list[tuple[int, tuple, tuple]]
    ) -> None:
        """Create the ego's body and one body per moving actor ``(actor_id, size, rgba)``."""
        self._clear_actors()
        # No visual shape; TinyRenderer would still draw its collision box, so render() moves
        # it out of view (the cameras sit just above its roof).
        self.ego_body = self._actor_box(ego_size, None, mass=1.0)
        for actor_id, size, rgba in actors:
            body = self._actor_box(size, rgba, mass=0.0)
            self.actor_bodies[body] = actor_id
            self._actor_body[actor_id] = body
        self._lamp_state = None

    def _actor_box(self, size: tuple, rgba: tuple | None, mass: float) -> int:
        half = (size[0] / 2, size[1] / 2, (size[2] - _clearance(size)) / 2)
        return self._box(half, (0, 0, -100), 0.0, rgba, collide=True, mass=mass)

    # -- per step ----------------------------------------------------------------------
    def place(self, body: int, origin: np.ndarray, rot: np.ndarray, size: tuple) -> None:
        """Put a body's box on the ground point ``origin`` [m] with body→world ``rot``."""
        self._place_bodies([body], origin[None], rot[None], [size])

    def place_actors(
        self,
        ids: list[int],
        sizes: list,
        origins: np.ndarray,
        rots: np.ndarray,
        near: tuple[np.ndarray, float] | None = None,
    ) -> None:
        """Place actors' bodies on ``(N, 3)`` ground points [m] with ``(N, 3, 3)`` rotations.

        With ``near = (centre, reach)`` only the bodies whose new ground point or last placed
        one lies within ``reach`` [m] of the plan point ``centre`` are moved: every body near
        there is where it should be, the others are too far to touch a body at ``centre``
        (for steps that render nothing and only detect the ego's contacts).
        """
        bodies = [self._actor_body[i] for i in ids]
        xy = np.asarray(origins)[:, :2]
        if near is not None:
            centre, reach = near
            last = np.array([self._placed.get(b, (np.inf, np.inf)) for b in bodies]).reshape(-1, 2)
            keep = (np.hypot(*(xy - centre).T) < reach) | (np.hypot(*(last - centre).T) < reach)
            idx = np.flatnonzero(keep)
            bodies, sizes = [bodies[k] for k in idx], [sizes[k] for k in idx]
            origins, rots, xy = origins[idx], rots[idx], xy[idx]
        self._place_bodies(bodies, origins, rots, sizes)
        self._placed.update(zip(bodies, map(tuple, xy.tolist()), strict=True))

    def _place_bodies(
        self, bodies: list[int], origins: np.ndarray, rots: np.ndarray, sizes: list
    ) -> None:
        if not bodies:
            return
        quats = rotation_to_quaternion(rots)
        for body, o, r, q, size in zip(bodies, origins, rots, quats, sizes, strict=True):
            lift = _clearance(size) + (size[2] - _clearance(size)) / 2
            p.resetBasePositionAndOrientation(
                body, (o + r[:, 2] * lift).tolist(), q.tolist(), physicsClientId=self.client
            )

    def ego_contact_depths(self) -> dict[tuple[str, int], float]:
        """``("actor" | "static", id)`` → contact distance [m] of every body touching the ego.

        pybullet's distance at the deepest contact point: negative where the boxes overlap.
        """
        p.performCollisionDetection(physicsClientId=self.client)
        depths: dict[tuple[str, int], float] = {}
        for c in p.getContactPoints(bodyA=self.ego_body, physicsClientId=self.client):
            other = c[2]
            if other in self.actor_bodies:
                key = ("actor", self.actor_bodies[other])
            elif other in self.static_bodies:
                key = ("static", self.static_bodies[other])
            else:
                continue
            depths[key] = min(depths.get(key, np.inf), float(c[8]))
        return depths

    def set_lights(self, states: np.ndarray) -> None:
        """Light up the lamp of each approach's state (0 green, 1 yellow, 2 red)."""
        if self.rig is None or not self._lamps:
            return
        old = self._lamp_state
        for aid, heads in enumerate(self._lamps):
            if old is not None and old[aid] == states[aid]:
                continue
            for lamps in heads:
                for body, lamp_state in zip(lamps, (2, 1, 0), strict=True):
                    rgba = LAMP_ON[lamp_state] if lamp_state == states[aid] else LAMP_OFF
                    p.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=self.client)
        self._lamp_state = np.array(states, copy=True)

    def render(self, origin: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Images ``(S, H, W, 3)`` uint8 of the rig on a body at ``origin`` with ``rot``."""
        return self._render(origin, rot, segmentation=False)[0]

    def lamp_pixels(self, origin: np.ndarray, rot: np.ndarray, approach_id: int) -> np.ndarray:
        """Pixels ``(S,)`` each camera shows of approach ``approach_id``'s lit lamps (any head).

        Rendered with pybullet's segmentation mask, so a lamp hidden behind a vehicle or a
        building does not count; the measurement behind the rig's signal-visibility criterion.
        """
        states = self._lamp_state
        if states is None:
            raise RuntimeError("set_lights() before lamp_pixels()")
        lit = {lamps[(2, 1, 0).index(int(states[approach_id]))]
               for lamps in self._lamps[approach_id]}  # fmt: skip
        _, seg = self._render(origin, rot, segmentation=True)
        body = seg & ((1 << 24) - 1)  # pybullet packs the link index above bit 24
        return np.isin(np.where(seg >= 0, body, -1), list(lit)).sum(axis=(1, 2))

    def _render(
        self, origin: np.ndarray, rot: np.ndarray, segmentation: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        rig = self.rig
        if rig is None:
            raise RuntimeError("this scene has no cameras (cameras=None)")
        out = np.empty((len(rig.yaws), rig.height, rig.width, 3), np.uint8)
        seg = np.empty((len(rig.yaws), rig.height, rig.width), np.int64) if segmentation else None
        eye = origin + rot @ np.array(rig.mount)
        if self.ego_body >= 0:
            ego_pose = p.getBasePositionAndOrientation(self.ego_body, physicsClientId=self.client)
            p.resetBasePositionAndOrientation(
                self.ego_body, [0, 0, -1000.0], ego_pose[1], physicsClientId=self.client
            )
        for k, cam in enumerate(rig.extrinsics()):
            fwd = rot @ cam[:3, 2]
            up = -(rot @ cam[:3, 1])
            view = p.computeViewMatrix(
                eye.tolist(), (eye + fwd).tolist(), up.tolist(), physicsClientId=self.client
            )
            _, _, rgba, _, mask = p.getCameraImage(
                rig.width,
                rig.height,
                view,
                self._proj[k],
                renderer=p.ER_TINY_RENDERER,
                flags=0 if segmentation else p.ER_NO_SEGMENTATION_MASK,
                shadow=0,
                lightDirection=[0.4, 0.3, 1.0],
                # No specular term: at a camera's grazing angle it washes the road out to white.
                lightSpecularCoeff=0.0,
                lightAmbientCoeff=0.6,
                lightDiffuseCoeff=0.4,
                physicsClientId=self.client,
            )
            out[k] = np.asarray(rgba, np.uint8).reshape(rig.height, rig.width, 4)[..., :3]
            if seg is not None:
                seg[k] = np.asarray(mask, np.int64).reshape(rig.height, rig.width)
        if self.ego_body >= 0:
            p.resetBasePositionAndOrientation(
                self.ego_body, ego_pose[0], ego_pose[1], physicsClientId=self.client
            )
        return out, seg

    def close(self) -> None:
        """Disconnect the pybullet client and remove temporary files."""
        if self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self.client = -1
        self._tmp.cleanup()
