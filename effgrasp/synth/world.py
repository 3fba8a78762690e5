"""Shared pybullet helpers of the synthetic dataset (:mod:`effgrasp.synth`) and the grasp trials (:mod:`effgrasp.synth.trials`).

World frame: metres, z up, the ground plane at z = 0.  The camera looks straight down from ``eye`` =
(x, y, height) at (x, y, 0) with its image *up* along world +y, so image column u grows with world +x and
image row v grows with world -y.  An effgrasp grasp angle ``a`` (from the image x-axis toward image up) is
therefore the world yaw of the gripper's opening direction, ``(cos a, sin a, 0)``.

Pixel coordinates are those of the rest of the project: pixel (row i, column j) has its centre at
``(x, y) = (j, i)``, so the principal point is ``((W - 1) / 2, (H - 1) / 2)`` and a pixel (u, v) of depth d
(z-distance from the camera, metres) sees the world point
``X = eye_x + (u - cx) d / fx``, ``Y = eye_y - (v - cy) d / fy``, ``Z = eye_z - d``.

A scene is a plain dict (what ``scene.json`` holds): ``camera`` (:class:`Camera` fields and its intrinsics),
``objects`` (a list of object records, see :func:`add_object`), ``physics`` and ``gripper``
(:class:`effgrasp.synth.scene_gripper.SceneGripper` fields).  The host-independent arithmetic the camera and the
generator use (`matmul`, `norm`, ...) is `effgrasp.synth.arithmetic`.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pybullet
import pybullet_data

from effgrasp.synth.arithmetic import matmul, norm
from effgrasp.synth.families import compound_body

TIMESTEP_S = 1.0 / 240.0
GRAVITY = -9.81


@dataclass(frozen=True)
class Camera:
    """A top-down pinhole camera.

    Attributes:
        width, height: image size in pixels.
        fov_deg: vertical (= horizontal, square pixels) field of view in degrees.
        eye: camera position (x, y, z) in metres; it looks at (x, y, 0) with image up = world +y.
        near, far: clipping planes in metres (used to linearise the z-buffer).
        look_at: where the optical axis points (metres, world); ``None`` = straight down at (x, y, 0).  Any
            other point tilts the camera off vertical (image up stays as near world +y as the tilt allows).
        principal_offset: (du, dv) pixels the principal point moves from the image centre (a decentred
            lens); (0, 0) = the centre.

    The defaults of ``look_at`` and ``principal_offset`` are the plain top-down camera (:attr:`top_down`);
    :meth:`to_dict` writes them only when they differ from it, so that top-down scenes keep their bytes.
    """

    width: int = 300
    height: int = 300
    fov_deg: float = 2.0 * math.degrees(math.atan(0.2 / 0.6))
    eye: tuple[float, float, float] = (0.0, 0.0, 0.6)
    near: float = 0.1
    far: float = 2.0
    look_at: tuple[float, float, float] | None = None
    principal_offset: tuple[float, float] = (0.0, 0.0)

    @property
    def fx(self) -> float:
        """Focal length in pixels along x (the FOV spans the image height; pixels are square)."""
        return self.height / (2.0 * math.tan(math.radians(self.fov_deg) / 2.0))

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0 + self.principal_offset[0]

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0 + self.principal_offset[1]

    @property
    def top_down(self) -> bool:
        """True for the plain camera: straight down, principal point at the image centre."""
        return self.look_at is None and tuple(self.principal_offset) == (0.0, 0.0)

    @property
    def target(self) -> tuple[float, float, float]:
        if self.look_at is not None:
            return tuple(float(v) for v in self.look_at)
        return (self.eye[0], self.eye[1], 0.0)

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` world → camera rotation (OpenCV camera frame: rows are the camera's x right, y down and
        z forward axes in world coordinates); the same frame as pybullet's view matrix (gluLookAt)."""
        forward = np.subtract(self.target, self.eye).astype(np.float64)
        forward /= norm(forward)
        right = np.cross(forward, self.up)
        right /= norm(right)
        down = np.cross(forward, right)
        return np.stack([right, down, forward])

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points ``(N, 3)`` metres → ``(N, 3)`` rows ``(u, v, z)``: pixel coordinates (this project's
        pixel-centre convention) and z-distance from the camera in metres."""
        local = matmul(np.asarray(points, dtype=np.float64).reshape(-1, 3) - np.asarray(self.eye), self.rotation.T)
        z = local[:, 2]
        return np.stack([self.cx + self.fx * local[:, 0] / z, self.cy + self.fy * local[:, 1] / z, z], axis=1)

    def back_project(self, u: np.ndarray, v: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels ``(u, v)`` seen at z-distance ``depth`` (metres; arrays of one shape S) → world points
        ``S + (3,)`` metres."""
        local = np.stack([(np.asarray(u, dtype=np.float64) - self.cx) * depth / self.fx,
                          (np.asarray(v, dtype=np.float64) - self.cy) * depth / self.fy,
                          np.asarray(depth, dtype=np.float64)], axis=-1)
        return matmul(local, self.rotation) + np.asarray(self.eye)

    @property
    def up(self) -> tuple[float, float, float]:
        return (0.0, 1.0, 0.0)

    def view_matrix(self) -> list[float]:
        """pybullet's 16-float column-major view matrix."""
        return list(pybullet.computeViewMatrix(self.eye, self.target, self.up))

    def projection_matrix(self) -> list[float]:
        """pybullet's 16-float column-major OpenGL projection matrix (square pixels)."""
        matrix = list(pybullet.computeProjectionMatrixFOV(self.fov_deg, self.width / self.height, self.near, self.far))
        # a principal point moved by (du, dv) pixels: NDC x shifts by 2 du / W, NDC y (up) by -2 dv / H; the
        # third column multiplies z_eye (< 0 in front of the camera), hence the signs
        du, dv = self.principal_offset
        matrix[8] -= 2.0 * du / self.width
        matrix[9] += 2.0 * dv / self.height
        return matrix

    def to_dict(self) -> dict[str, Any]:
        """Everything needed to replay the camera: fields, intrinsics and both matrices."""
        record = asdict(self)
        record["eye"] = list(self.eye)
        for key in ("look_at", "principal_offset"):
            if getattr(self, key) == getattr(Camera, key):
                del record[key]
            else:
                record[key] = list(getattr(self, key))
        record.update(fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy, target=list(self.target), up=list(self.up),
                      view_matrix=self.view_matrix(), projection_matrix=self.projection_matrix())
        return record

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> Camera:
        return cls(width=int(record["width"]), height=int(record["height"]), fov_deg=float(record["fov_deg"]),
                   eye=tuple(float(v) for v in record["eye"]), near=float(record["near"]), far=float(record["far"]),
                   look_at=None if record.get("look_at") is None else tuple(float(v) for v in record["look_at"]),
                   principal_offset=tuple(float(v) for v in record.get("principal_offset", (0.0, 0.0))))

    @property
    def plane_px_per_m(self) -> float:
        """Image pixels per metre on the ground plane (z = 0) of the top-down camera."""
        return self.fx / self.eye[2]


@dataclass(frozen=True)
class Table:
    """The support plane: height of its centre (world z, metres) and a tilt of ``tilt_deg`` about the
    horizontal axis at ``azimuth_deg`` from world +x.  The default is the ground plane z = 0, endless.

    A finite table (``size`` given): a 4 cm thick slab whose top face is the support plane, ``size`` (x, y)
    metres in the table's own frame, its centre at ``offset`` (x, y) metres from ``origin`` in that frame;
    then the floor (flat, world z = ``height - drop``) lies below it and ``background`` holds static boxes
    (walls, a second table, clutter on the floor): records ``{"half_extents", "position", "orientation",
    "rgba"}`` in world metres.  ``floor_rgba`` colours the floor.
    """

    height: float = 0.0
    tilt_deg: float = 0.0
    azimuth_deg: float = 0.0
    size: tuple[float, float] | None = None
    offset: tuple[float, float] = (0.0, 0.0)
    drop: float = 0.0
    background: tuple[dict[str, Any], ...] = ()
    floor_rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)

    @property
    def flat(self) -> bool:
        return self.height == 0.0 and self.tilt_deg == 0.0 and self.size is None

    @property
    def finite(self) -> bool:
        return self.size is not None

    @property
    def origin(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.height])

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` table → world rotation: columns are the table's x, y (in the plane) and normal."""
        return np.asarray(pybullet.getMatrixFromQuaternion(self.quaternion), dtype=np.float64).reshape(3, 3)

    @property
    def quaternion(self) -> list[float]:
        azimuth = math.radians(self.azimuth_deg)
        axis = (math.cos(azimuth), math.sin(azimuth), 0.0)
        return list(pybullet.getQuaternionFromAxisAngle(axis, math.radians(self.tilt_deg)))

    def height_at(self, x: float, y: float) -> float:
        """World z of the table surface at world (x, y)."""
        normal = self.rotation[:, 2]
        return float(self.height - (normal[0] * x + normal[1] * y) / normal[2])

    def to_dict(self) -> dict[str, Any]:
        record = asdict(self)
        if self.size is None:  # the endless plane: the fields it had before finite tables existed
            for key in ("size", "offset", "drop", "background", "floor_rgba"):
                del record[key]
        else:
            record.update(size=list(self.size), offset=list(self.offset), background=list(self.background),
                          floor_rgba=list(self.floor_rgba))
        return record

    @classmethod
    def from_dict(cls, record: dict[str, Any] | None) -> Table:
        values = dict(record or {})
        for key in ("size", "offset", "floor_rgba"):
            if values.get(key) is not None:
                values[key] = tuple(float(v) for v in values[key])
        if "background" in values:
            values["background"] = tuple(dict(box) for box in values["background"])
        return cls(**values)


TABLE_THICKNESS = 0.04  # metres, the slab of a finite table


def _static_box(client: int, half_extents: list[float], position: list[float], orientation: list[float],
                rgba: list[float]) -> int:
    collision = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half_extents, physicsClientId=client)
    visual = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba,
                                        physicsClientId=client)
    body = pybullet.createMultiBody(0.0, collision, visual, position, orientation, physicsClientId=client)
    pybullet.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=client)
    return body


def connect(renderer: str = "tiny") -> tuple[int, str]:
    """Open a DIRECT pybullet client; with ``renderer="egl"`` try to load the EGL plugin first.

    Returns:
        ``(client id, renderer actually used: "tiny" | "egl")``; falls back to TinyRenderer with a warning
        when the plugin cannot be loaded.
    """
    client = pybullet.connect(pybullet.DIRECT)
    pybullet.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=client)
    used = "tiny"
    if renderer == "egl":
        plugin = -1
        try:
            import pkgutil

            egl = pkgutil.get_loader("eglRenderer")
            if egl is not None:
                plugin = pybullet.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=client)
            else:
                plugin = pybullet.loadPlugin("eglRendererPlugin", physicsClientId=client)
        except Exception:  # the plugin raises or returns -1 depending on what is missing
            plugin = -1
        if plugin >= 0:
            used = "egl"
        else:
            warnings.warn("pybullet EGL renderer plugin unavailable; falling back to TinyRenderer", stacklevel=2)
    elif renderer != "tiny":
        raise ValueError(f"renderer must be 'tiny' or 'egl', got {renderer!r}")
    return client, used


def reset_world(client: int, table: Table | None = None) -> int:
    """Empty the world, set gravity and the time step, and build the support: the ground plane (at the
    ``table`` pose, default z = 0 and flat), or for a finite table the floor, the ``background`` boxes and
    then the table slab.  Returns the support's body id; every body with a smaller id is floor or background.
    """
    pybullet.resetSimulation(physicsClientId=client)
    pybullet.setGravity(0.0, 0.0, GRAVITY, physicsClientId=client)
    pybullet.setTimeStep(TIMESTEP_S, physicsClientId=client)
    if table is not None and table.finite:
        floor = pybullet.loadURDF("plane.urdf", [0.0, 0.0, table.height - table.drop], physicsClientId=client)
        pybullet.changeVisualShape(floor, -1, rgbaColor=list(table.floor_rgba), physicsClientId=client)
        for box in table.background:
            _static_box(client, list(box["half_extents"]), list(box["position"]), list(box["orientation"]),
                        list(box["rgba"]))
        centre = table.origin + matmul(table.rotation, np.array([*table.offset, -TABLE_THICKNESS / 2.0]))
        half = [table.size[0] / 2.0, table.size[1] / 2.0, TABLE_THICKNESS / 2.0]
        return _static_box(client, half, [float(v) for v in centre], table.quaternion, [0.8, 0.8, 0.8, 1.0])
    if table is None or table.flat:
        plane = pybullet.loadURDF("plane.urdf", physicsClientId=client)
    else:
        plane = pybullet.loadURDF("plane.urdf", list(table.origin), table.quaternion, physicsClientId=client)
    pybullet.changeDynamics(plane, -1, lateralFriction=1.0, physicsClientId=client)
    return plane


def add_object(client: int, record: dict[str, Any]) -> int:
    """Create one object from its record and return its body id (-1 when pybullet cannot load it).

    Records: ``{"kind": "urdf", "urdf": path relative to pybullet_data, "scale": globalScaling, ...}`` or
    ``{"kind": "box", "half_extents": [hx, hy, hz] metres, "mass": kg, ...}`` or ``{"kind": "cylinder",
    "radius": m, "length": m, "mass": kg, ...}`` (axis along its local z) or ``{"kind": "compound", "parts":
    [...], "mass": kg, ...}`` (boxes, cylinders and spheres in the body frame:
    :func:`effgrasp.synth.families.compound_body`); all with ``position`` (x, y, z) and ``orientation``
    (quaternion x, y, z, w) and optionally ``rgba``; other keys (``family``, ``look`` ...) are not read here.
    """
    position = record["position"]
    orientation = record["orientation"]
    if record["kind"] == "urdf":
        try:
            body = pybullet.loadURDF(record["urdf"], position, orientation, globalScaling=float(record["scale"]),
                                     physicsClientId=client)
        except pybullet.error:
            return -1
    elif record["kind"] in ("box", "cylinder"):
        rgba = record.get("rgba", [0.8, 0.3, 0.2, 1.0])
        if record["kind"] == "box":
            half = [float(v) for v in record["half_extents"]]
            collision = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half, physicsClientId=client)
            visual = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=rgba,
                                                physicsClientId=client)
            rolling = {}
        else:
            radius, length = float(record["radius"]), float(record["length"])
            collision = pybullet.createCollisionShape(pybullet.GEOM_CYLINDER, radius=radius, height=length,
                                                      physicsClientId=client)
            visual = pybullet.createVisualShape(pybullet.GEOM_CYLINDER, radius=radius, length=length,
                                                rgbaColor=rgba, physicsClientId=client)
            # some rolling resistance, as a real pen's (without it a cylinder rolls 20-50 cm out of view)
            rolling = {"rollingFriction": 0.002, "spinningFriction": 0.002}
        body = pybullet.createMultiBody(float(record.get("mass", 0.1)), collision, visual, position, orientation,
                                        physicsClientId=client)
        pybullet.changeDynamics(body, -1, lateralFriction=1.0, **rolling, physicsClientId=client)
    elif record["kind"] == "compound":
        body = compound_body(client, record)
    else:
        raise ValueError(f"unknown object kind {record['kind']!r}")
    if "rgba" in record and record["kind"] == "urdf":
        pybullet.changeVisualShape(body, -1, rgbaColor=record["rgba"], physicsClientId=client)
    return body


def build_scene(client: int, scene: dict[str, Any]) -> list[int]:
    """Reset the world (with the scene's ``table``, if any) and place the scene's objects at their saved
    (settled) poses; returns their body ids."""
    reset_world(client, Table.from_dict(scene.get("table")))
    bodies = []
    for record in scene["objects"]:
        body = add_object(client, record)
        if body < 0:
            raise RuntimeError(f"cannot load object {record}")
        bodies.append(body)
    return bodies


def render(client: int, camera: Camera, renderer: str = "tiny",
           light: dict[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render the camera view; ``light`` (optional) holds ``getCameraImage``'s lighting arguments
    (``lightDirection``, ``lightColor``, ``lightDistance``, ``lightAmbientCoeff``, ``lightDiffuseCoeff``,
    ``lightSpecularCoeff``, ``shadow``).

    Returns:
        ``rgb (H, W, 3) uint8``, ``depth (H, W) float32`` metres (z-distance from the camera, linearised from
        the z-buffer as ``far·near / (far - (far - near)·zbuf)``), ``segmentation (H, W) int32`` body ids
        (-1 where nothing is seen).
    """
    engine = pybullet.ER_BULLET_HARDWARE_OPENGL if renderer == "egl" else pybullet.ER_TINY_RENDERER
    _, _, rgba, zbuf, seg = pybullet.getCameraImage(camera.width, camera.height, camera.view_matrix(),
                                                   camera.projection_matrix(), renderer=engine,
                                                   physicsClientId=client, **(light or {}))
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)[..., :3].copy()
    zbuf = np.asarray(zbuf, dtype=np.float64).reshape(camera.height, camera.width)
    near, far = camera.near, camera.far
    depth = (far * near / (far - (far - near) * zbuf)).astype(np.float32)
    segmentation = np.asarray(seg, dtype=np.int32).reshape(camera.height, camera.width)
    return rgb, depth, segmentation


def pixel_to_world(camera: Camera, u: float, v: float, depth: float) -> tuple[float, float, float]:
    """World point (metres) seen at image pixel (u, v) at z-distance ``depth`` from the camera."""
    if not camera.top_down:
        return tuple(float(c) for c in camera.back_project(np.asarray(u), np.asarray(v), np.asarray(depth)))
    ex, ey, ez = camera.eye
    return (ex + (u - camera.cx) * depth / camera.fx, ey - (v - camera.cy) * depth / camera.fy, ez - depth)


def load_scene(scene: str | Path | dict[str, Any]) -> dict[str, Any]:
    """A scene dict from a scene directory, a ``scene.json`` path, or the dict itself (returned as is).

    The dict gets ``"directory"`` (the scene directory) when it was read from disk.
    """
    if isinstance(scene, dict):
        return scene
    path = Path(scene)
    if path.is_dir():
        path = path / "scene.json"
    record = json.loads(path.read_text())
    record["directory"] = str(path.parent)
    return record


def scene_depth(scene: dict[str, Any]) -> np.ndarray:
    """The saved perfect depth image ``(H, W)`` float32 metres of a scene (``scene["depth"]`` if present)."""
    if "depth" in scene:
        return np.asarray(scene["depth"], dtype=np.float32)
    import tifffile

    directory = Path(scene["directory"])
    return tifffile.imread(str(directory / f"0_{scene['id']}_perfect_depth.tiff")).astype(np.float32)
