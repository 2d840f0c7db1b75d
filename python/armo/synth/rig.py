"""The synthetic rig: a spherical treadmill, a head post, and four D435-like stereo cameras.

World frame: the treadmill's centre at the origin, +z up; the mouse sits on top of the sphere
facing +x (its nose), its left towards +y. Each of the four cameras (front-left, front-right,
back-left, back-right, all slightly from above, ~30 cm from the mouse) has two IR sensors
``stereo_baseline_m`` apart along the camera's x axis, so the rig has 8 views; the left IR
sensor of each camera doubles as its depth sensor (as on a RealSense D435, whose depth is
registered to the left imager).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from armo.body_model import BodyModel
from armo.params import Params
from armo.synth.options import SynthOptions

__all__ = [
    "View",
    "Scene",
    "CAMERA_POSITIONS",
    "uv_sphere_mesh",
    "cylinder_mesh",
    "look_at",
    "rotvec_from_matrix",
    "make_views",
    "make_camera_group",
    "place_mouse_on_sphere",
    "head_post_mesh",
]

CAMERA_POSITIONS = ("front_left", "front_right", "back_left", "back_right")
"""The four camera bodies, in view order; view ``2 i`` is camera i's left IR sensor, ``2 i + 1`` its right."""

_AZIMUTHS_RAD = {"front_left": math.radians(45), "front_right": math.radians(-45),
                 "back_left": math.radians(135), "back_right": math.radians(-135)}


@dataclass(frozen=True)
class View:
    """One pinhole sensor (no distortion).

    Attributes:
        name: e.g. ``"front_left_ir_left"``.
        image_size_px: (width, height).
        matrix: (3, 3) float64 intrinsic matrix, pixels.
        rotation_camera_from_world: (3, 3) float64.
        translation_camera_from_world_m: (3,) float64, metres: ``x_cam = R x_world + t``.
    """

    name: str
    image_size_px: tuple[int, int]
    matrix: np.ndarray
    rotation_camera_from_world: np.ndarray
    translation_camera_from_world_m: np.ndarray

    @property
    def center_in_world_m(self) -> np.ndarray:
        """(3,) the optical centre, metres, world frame."""
        return -self.rotation_camera_from_world.T @ self.translation_camera_from_world_m

    def to_camera(self, points_in_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points → (..., 3) camera-frame points, metres."""
        return points_in_world @ self.rotation_camera_from_world.T + self.translation_camera_from_world_m

    def to_world(self, points_in_camera: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points → (..., 3) world points, metres."""
        return (points_in_camera - self.translation_camera_from_world_m) @ self.rotation_camera_from_world


@dataclass(frozen=True)
class Scene:
    """The static props: the treadmill and the head post, as triangle meshes in the world frame.

    Attributes:
        sphere_vertices: (N_s, 3) float64, metres; sphere_faces: (F_s, 3) int64.
        head_post_vertices: (N_h, 3) float64, metres; head_post_faces: (F_h, 3) int64.
        sphere_radius_m: the treadmill's radius (centre at the origin).
        head_post_axis_m: (2, 3) float64, the post's bottom and top centre points.
        head_post_radius_m: the post's radius.
    """

    sphere_vertices: np.ndarray
    sphere_faces: np.ndarray
    head_post_vertices: np.ndarray
    head_post_faces: np.ndarray
    sphere_radius_m: float
    head_post_axis_m: np.ndarray
    head_post_radius_m: float


# ------------------------------------------------------------------------------------ meshes
def uv_sphere_mesh(radius_m: float, *, n_rings: int = 48, n_segments: int = 96,
                   center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A closed UV sphere, faces counter-clockwise seen from outside.

    Returns:
        vertices (2 + (n_rings - 1) n_segments, 3) float64, metres; faces (F, 3) int64.
    """
    polar = np.linspace(0.0, math.pi, n_rings + 1)[1:-1]
    azimuth = np.linspace(0.0, 2 * math.pi, n_segments, endpoint=False)
    p, a = np.meshgrid(polar, azimuth, indexing="ij")
    ring = np.stack([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)], axis=-1).reshape(-1, 3)
    vertices = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]]) * radius_m + np.asarray(center_m)
    top, bottom = 0, len(vertices) - 1

    def idx(r: int, s: int) -> int:
        return 1 + r * n_segments + (s % n_segments)

    faces = []
    for s in range(n_segments):
        faces.append((top, idx(0, s), idx(0, s + 1)))
        faces.append((bottom, idx(n_rings - 2, s + 1), idx(n_rings - 2, s)))
    for r in range(n_rings - 2):
        for s in range(n_segments):
            a0, a1, b0, b1 = idx(r, s), idx(r, s + 1), idx(r + 1, s), idx(r + 1, s + 1)
            faces.append((a0, b0, b1))
            faces.append((a0, b1, a1))
    return vertices, np.asarray(faces, dtype=np.int64)


def cylinder_mesh(radius_m: float, bottom_m: np.ndarray, top_m: np.ndarray, *,
                  n_segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder (capped) between two axis points, faces counter-clockwise from outside.

    Returns:
        vertices (2 n_segments + 2, 3) float64, metres; faces (4 n_segments, 3) int64.
    """
    bottom_m, top_m = np.asarray(bottom_m, float), np.asarray(top_m, float)
    axis = top_m - bottom_m
    axis = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    angles = np.linspace(0.0, 2 * math.pi, n_segments, endpoint=False)
    circle = radius_m * (np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v)
    vertices = np.concatenate([bottom_m + circle, top_m + circle, [bottom_m, top_m]])
    cb, ct = 2 * n_segments, 2 * n_segments + 1
    faces = []
    for s in range(n_segments):
        s1 = (s + 1) % n_segments
        b0, b1, t0, t1 = s, s1, n_segments + s, n_segments + s1
        faces += [(b0, b1, t1), (b0, t1, t0), (cb, b1, b0), (ct, t0, t1)]
    return vertices, np.asarray(faces, dtype=np.int64)


# ------------------------------------------------------------------------------------ cameras
def look_at(center_m: np.ndarray, target_m: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """(3, 3) rotation_camera_from_world of an OpenCV camera (x right, y down, z forward) at
    ``center_m`` looking at ``target_m`` with world ``up`` pointing up in the image."""
    z = np.asarray(target_m, float) - np.asarray(center_m, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def rotvec_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """(3,) axis-angle vector, radians, of a (3, 3) rotation matrix."""
    r = np.asarray(rotation, float)
    cos = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = math.acos(cos)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    if angle < math.pi - 1e-6:
        return angle / (2.0 * math.sin(angle)) * w
    # near π: the axis from the symmetric part
    b = (r + np.eye(3)) / 2.0
    axis = np.sqrt(np.clip(np.diag(b), 0.0, None))
    k = int(np.argmax(axis))
    axis = b[k] / axis[k]
    return angle * axis / np.linalg.norm(axis)


def make_views(rng: np.random.Generator, options: SynthOptions, target_m: np.ndarray) -> list[View]:
    """The 8 IR sensors: for each camera of :data:`CAMERA_POSITIONS`, its left then right sensor.

    Args:
        target_m: (3,) the point every camera looks at (the mouse's body centre), metres, world.
    """
    width, height = options.image_size_px
    views = []
    for position in CAMERA_POSITIONS:
        azimuth = _AZIMUTHS_RAD[position] + rng.uniform(-1, 1) * options.camera_azimuth_jitter_rad
        elevation = rng.uniform(*options.camera_elevation_range_rad)
        distance = rng.uniform(*options.camera_distance_range_m)
        direction = np.array([math.cos(elevation) * math.cos(azimuth),
                              math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
        body_center = target_m + distance * direction
        rotation = look_at(body_center, target_m)
        focal = rng.uniform(*options.focal_length_range_px)
        for side, offset in (("left", -0.5), ("right", 0.5)):
            cx = (width - 1) / 2.0 + rng.uniform(-1, 1) * options.principal_point_jitter_px
            cy = (height - 1) / 2.0 + rng.uniform(-1, 1) * options.principal_point_jitter_px
            matrix = np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]])
            center = body_center + offset * options.stereo_baseline_m * rotation[0]
            views.append(View(f"{position}_ir_{side}", (int(width), int(height)), matrix, rotation,
                              -rotation @ center))
    return views


def make_camera_group(views: list[View]):  # -> armo.CameraGroup
    """The views as an ``armo.CameraGroup`` (zero distortion)."""
    from armo.cameras import Camera, CameraGroup

    cameras = [
        Camera(v.name, v.image_size_px, v.matrix, np.zeros(5), rotvec_from_matrix(v.rotation_camera_from_world),
               v.translation_camera_from_world_m)
        for v in views
    ]
    return CameraGroup(cameras)


# ------------------------------------------------------------------------------------ placing the mouse
def place_mouse_on_sphere(model: BodyModel, shape: Params, sphere_radius_m: float) -> np.ndarray:
    """(3,) root translation γ that puts the mouse (rest pose, this shape) on top of the sphere.

    The paws' midpoint goes above the sphere's top (x = y = 0) and the mouse is lowered until
    its lowest point touches the sphere (the paws, for the default mouse).

    Args:
        shape: a one-frame :class:`Params` (rest rotations; its translation is ignored).
    """
    rest = shape.replace(translations=np.zeros((1, 3)))
    posed = model.pose(rest, joints=False)
    vertices, keypoints = posed.vertices[0], posed.keypoints[0]
    names = model.keypoint_names
    paws = [names.index(n) for n in ("left_forepaw", "right_forepaw", "left_hindpaw", "right_hindpaw") if n in names]
    center_xy = keypoints[paws, :2].mean(axis=0) if paws else vertices[:, :2].mean(axis=0)
    shifted = vertices.copy()
    shifted[:, :2] -= center_xy

    def gap(z: float) -> float:
        p = shifted + np.array([0.0, 0.0, z])
        return float(np.min(np.linalg.norm(p, axis=1)) - sphere_radius_m)

    lo, hi = 0.0, 2.0 * sphere_radius_m + 1.0
    for _ in range(80):  # bisection: gap increases with z above the sphere's top
        mid = 0.5 * (lo + hi)
        if gap(mid) > 0:
            hi = mid
        else:
            lo = mid
    return np.array([-center_xy[0], -center_xy[1], hi])


def head_post_mesh(model: BodyModel, shape_placed: Params, options: SynthOptions) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The head post: a vertical cylinder standing on the skull above the head joint.

    Args:
        shape_placed: one frame of rest pose with the placing translation.

    Returns:
        vertices (V, 3) metres, faces (F, 3) int64, axis (2, 3) bottom and top centre, metres.
    """
    posed = model.pose(shape_placed, keypoints=False)
    vertices, joints = posed.vertices[0], posed.joints[0]
    head = joints[model.joint_index("head")] if "head" in model.joint_names else vertices.mean(axis=0)
    near = np.linalg.norm(vertices[:, :2] - head[:2], axis=1) < max(options.head_post_radius_m, 0.0015)
    skull_top = vertices[near, 2].max() if near.any() else head[2]
    bottom = np.array([head[0], head[1], skull_top - 0.5e-3])
    top = bottom + np.array([0.0, 0.0, options.head_post_length_m])
    v, f = cylinder_mesh(options.head_post_radius_m, bottom, top)
    if options.lick_tube:
        tube_v, tube_f = lick_tube_mesh(model, shape_placed, options)
        v, f = np.concatenate([v, tube_v]), np.concatenate([f, tube_f + len(v)])
    return v, f, np.stack([bottom, top])


def lick_tube_mesh(model: BodyModel, shape_placed: Params, options: SynthOptions) -> tuple[np.ndarray, np.ndarray]:
    """A lick tube: a cylinder whose open end sits 3 mm in front of and 2 mm below the nose,
    reaching forward and down at 30° (vertices (V, 3) metres, faces (F, 3))."""
    posed = model.pose(shape_placed, vertices=False)
    names = [k.name for k in model.keypoints]
    nose = posed.keypoints[0][names.index("nose")] if "nose" in names else posed.joints[0][-1]
    tip = nose + np.array([0.003, 0.0, -0.002])
    direction = np.array([math.cos(math.radians(30)), 0.0, -math.sin(math.radians(30))])
    return cylinder_mesh(options.lick_tube_radius_m, tip, tip + options.lick_tube_length_m * direction)
