"""Infrared frames and true class masks of the synthetic world, from the same renders as its
depth (``make_session(..., images=True)``); the detector trains on them (issue 10 §2).

A D435's IR imager sees the scene lit by its own emitter, which sits beside it, so the image is
an active-illumination one. For a pixel whose ray d (unit, camera frame) meets a surface of
albedo ρ and unit normal n at depth z:

    I = g · V(r) · [ρ · (a + max(0, −n·d) · (z_ref / z)² · (1 + D))  (+ a specular lobe on metal)]

with g the frame's exposure gain (log-normal per frame and camera), V(r) = cos⁴ θ the
vignetting at the pixel's field angle θ, a a small ambient term, z_ref = 0.3 m (the rig's
working distance) and D the projector's dot pattern. The projector sits next to the left imager
(the depth sensor), so its dots are taken as fixed in each image, a random field of 1-px
Gaussians per view; surfaces carry them, empty space does not. Shot noise (∝ √I) and read noise
are added and the result is rounded to 8 bits.

Textures: the treadmill has large patches (a rough foam ball) in longitude and latitude; the
mouse's fur is a per-triangle albedo variation times a fine, per-frame speckle; the head post
and lick tube are bright metal with a specular highlight.

Classes of the masks (``armo.detection.CLASSES``): 0 background, 1 mouse, 2 treadmill,
3 occluder (head post, lick tube).
"""

from __future__ import annotations

import numpy as np

from armo.synth import depth as _depth

__all__ = ["IMAGE_CLASSES", "class_mask", "render_infrared", "DotPattern"]

#: object id (armo.synth.MOUSE, ...) → segmentation class
IMAGE_CLASSES = {_depth.BACKGROUND: 0, _depth.MOUSE: 1, _depth.SPHERE: 2, _depth.HEAD_POST: 3}
REFERENCE_DEPTH_M = 0.3
AMBIENT = 0.06
MOUSE_ALBEDO = 0.55
SPHERE_ALBEDO = 0.75
METAL_ALBEDO = 0.9
FULL_SCALE = 235.0  # the 8-bit level of a white surface face-on at the reference depth


def class_mask(object_id: np.ndarray) -> np.ndarray:
    """(H, W) object ids (−1 empty) → (H, W) uint8 classes."""
    mask = np.zeros(object_id.shape, np.uint8)
    for obj, cls in IMAGE_CLASSES.items():
        mask[object_id == obj] = cls
    return mask


class DotPattern:
    """A view's projector dots: about one dot per ``spacing_px²`` pixels, 1-px Gaussians."""

    def __init__(self, rng: np.random.Generator, width: int, height: int, spacing_px: float = 6.0) -> None:
        count = int(width * height / spacing_px ** 2)
        field = np.zeros((height, width))
        xs, ys = rng.uniform(0, width, count), rng.uniform(0, height, count)
        np.add.at(field, (np.minimum(ys.astype(int), height - 1), np.minimum(xs.astype(int), width - 1)),
                  rng.uniform(0.5, 1.0, count))
        # a 3-tap blur: each dot spreads over about a pixel
        kernel = np.array([0.25, 0.5, 0.25])
        field = np.apply_along_axis(lambda r: np.convolve(r, kernel, mode="same"), 1, field)
        field = np.apply_along_axis(lambda c: np.convolve(c, kernel, mode="same"), 0, field)
        self.field = 1.2 * field


def _face_normals(vertices_in_camera: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (vertices_in_camera[faces[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.where(length > 0, length, 1.0)
    # towards the camera: the rasterizer draws both sides, the side seen is the lit one
    centre = (a + b + c) / 3.0
    flip = np.sum(n * centre, axis=1) > 0
    n[flip] *= -1.0
    return n


def render_infrared(
    rng: np.random.Generator,
    matrix: np.ndarray,
    depth_m: np.ndarray,
    triangle_id: np.ndarray,
    object_id: np.ndarray,
    vertices_in_camera_m: np.ndarray,
    faces: np.ndarray,
    points_in_world_m: np.ndarray,
    fur: np.ndarray,
    dots: DotPattern,
    gain: float,
) -> np.ndarray:
    """One view's IR frame (H, W) uint8 (see the module docs).

    Args:
        matrix: the view's 3 × 3 intrinsics.
        depth_m, triangle_id, object_id: the view's render (``armo.synth.depth.rasterize``).
        vertices_in_camera_m, faces: the scene's triangle soup in this view's frame.
        points_in_world_m: (H, W, 3) each pixel's surface point, world frame (texture coordinates).
        fur: (F_mouse,) per-triangle albedo factor of the mouse's fur.
        dots: the view's projector pattern.
        gain: the frame's exposure gain.
    """
    height, width = depth_m.shape
    fx, fy, cx, cy = matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2]
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)
    ray_length = np.linalg.norm(rays, axis=-1)
    hit = triangle_id >= 0
    image = np.zeros((height, width))

    normals = _face_normals(vertices_in_camera_m, faces)[triangle_id[hit]]
    d = rays[hit] / ray_length[hit, None]
    cos_in = np.clip(-np.sum(normals * d, axis=1), 0.0, 1.0)
    z = depth_m[hit]
    albedo = np.full(len(z), MOUSE_ALBEDO)
    objects = object_id[hit]
    world = points_in_world_m[hit]

    mouse = objects == _depth.MOUSE
    albedo[mouse] *= fur[triangle_id[hit][mouse]] * rng.uniform(0.85, 1.15, int(mouse.sum()))
    sphere = objects == _depth.SPHERE
    if sphere.any():
        p = world[sphere]
        lon, lat = np.arctan2(p[:, 1], p[:, 0]), np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
        patches = np.sin(9.0 * lon + 2.0 * np.sin(7.0 * lat)) * np.sin(11.0 * lat + 1.5 * np.sin(5.0 * lon))
        albedo[sphere] = SPHERE_ALBEDO * (0.78 + 0.22 * np.tanh(3.0 * patches))
    metal = objects == _depth.HEAD_POST
    albedo[metal] = METAL_ALBEDO

    radiance = albedo * (AMBIENT + cos_in * (REFERENCE_DEPTH_M / z) ** 2 * (1.0 + dots.field[hit]))
    radiance[metal] += 1.5 * cos_in[metal] ** 40  # the emitter's highlight on polished steel
    image[hit] = radiance
    cos_field = 1.0 / ray_length
    image *= gain * cos_field ** 4 * FULL_SCALE
    image += 3.0  # the sensor's black level: empty space is not quite black
    noisy = image + rng.normal(0.0, 1.0, image.shape) * np.sqrt(0.6 * image + 2.0 ** 2)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def surface_points_in_world(view, depth_m: np.ndarray) -> np.ndarray:
    """(H, W, 3) world point of every pixel (NaN where empty)."""
    height, width = depth_m.shape
    fx, fy, cx, cy = view.matrix[0, 0], view.matrix[1, 1], view.matrix[0, 2], view.matrix[1, 2]
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    z = np.where(np.isfinite(depth_m), depth_m, np.nan)
    camera = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
    return view.to_world(camera)
