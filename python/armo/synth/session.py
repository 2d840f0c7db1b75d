"""A whole synthetic recording: rig, truth, detections and point clouds (``make_session``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Optional, Sequence, Union

import numpy as np

from armo.body_model import BodyModel
from armo.cameras import CameraGroup
from armo.params import Params
from armo.synth import depth as _depth
from armo.synth import detections as _detections
from armo.synth import infrared as _infrared
from armo.synth import motion as _motion
from armo.synth import rig as _rig
from armo.synth.options import SynthOptions

__all__ = ["SyntheticSession", "make_session", "DEPTH_VIEWS"]

DEPTH_VIEWS = (0, 2, 4, 6)
"""Views whose sensor is also a depth sensor (each camera's left IR sensor)."""

# independent random streams, one per concern (and per frame where frames are generated one by one)
_STREAM_RIG, _STREAM_SHAPE, _STREAM_MOTION, _STREAM_DETECTIONS, _STREAM_DEPTH, _STREAM_IMAGES = range(6)


def _rng(seed: int, stream: int, frame: Optional[int] = None) -> np.random.Generator:
    key = [int(seed), stream] if frame is None else [int(seed), stream, int(frame)]
    return np.random.default_rng(key)


@dataclass(frozen=True, eq=False)
class SyntheticSession:
    """A synthetic recording of a head-fixed mouse on a spherical treadmill, with its truth.

    Attributes:
        model: the body model that generated it.
        cameras: ``armo.CameraGroup`` of the C = 8 IR sensors (see :attr:`views` for the order).
        views: the same sensors as :class:`armo.synth.rig.View` (intrinsics and extrinsics).
        scene: the treadmill and head post meshes (world frame).
        keypoints: (T, C, K, 3) float64, detections: x px, y px, confidence in [0, 1];
            missing ones are (NaN, NaN, 0).
        detection_kinds: (T, C, K) int8, index into ``armo.synth.DETECTION_KINDS`` (visible,
            hidden and reported, hidden and missing, out of view, dropout, outliers).
        points: T arrays (P_t, 3) float64, metres, world frame: the merged depth point clouds.
        point_labels: T arrays (P_t,) int8: the object each point came from (``armo.synth.MOUSE``,
            or ``SPHERE`` / ``HEAD_POST`` for stray points).
        truth: the generating :class:`armo.Params` (T frames).
        truth_joints: (T, J, 3) float64, metres, world frame.
        truth_keypoints: (T, K, 3) float64, metres, world frame (``model.pose(truth).keypoints``).
        behaviour: (T,) int64, index into ``armo.synth.BEHAVIOURS`` (run, pause, groom).
        stride_frequency_hz: (T,) float64, the gait generator's stride frequency.
        fps: frames per second.
        seed: the seed that made it.
        options: the :class:`SynthOptions` used.
        images: (T, C, H, W) uint8 infrared frames (``make_session(images=True)``), else None.
        masks: (T, C, H, W) uint8 true classes (0 background, 1 mouse, 2 treadmill, 3 occluder), else None.
    """

    model: BodyModel
    cameras: "CameraGroup"
    views: tuple[_rig.View, ...]
    scene: _rig.Scene
    keypoints: np.ndarray
    detection_kinds: np.ndarray
    points: tuple[np.ndarray, ...]
    point_labels: tuple[np.ndarray, ...]
    truth: Params
    truth_joints: np.ndarray
    truth_keypoints: np.ndarray
    behaviour: np.ndarray
    stride_frequency_hz: np.ndarray
    fps: float
    seed: int
    options: SynthOptions
    images: Optional[np.ndarray] = None
    masks: Optional[np.ndarray] = None

    @property
    def n_frames(self) -> int:
        """T."""
        return self.truth.n_frames

    @property
    def depth_views(self) -> tuple[int, ...]:
        """Indices of the views that are depth sensors (each camera's left IR sensor)."""
        return DEPTH_VIEWS

    def projected_keypoints(self) -> tuple[np.ndarray, np.ndarray]:
        """The true keypoints in every view, as a detector should find them in ``images``:
        pixels (T, C, K, 2) float64 and visible (T, C, K) bool (in the image and not hidden
        behind a nearer surface; dropouts and outliers of ``keypoints`` do not count)."""
        pixels, _ = _project(self.views, self.truth_keypoints)
        hidden = np.isin(self.detection_kinds, (_detections.HIDDEN_REPORTED, _detections.HIDDEN_MISSING,
                                                _detections.OUT_OF_VIEW))
        return np.moveaxis(pixels, 0, 1), ~hidden

    def truth_vertices(self, frames: Union[int, slice, Sequence[int], np.ndarray]) -> np.ndarray:
        """The true mesh of some frames, posed on demand.

        Args:
            frames: a frame index, a slice or a sequence of indices.

        Returns:
            (len(frames), N, 3) float64, metres, world frame ((N, 3) for a single index).
        """
        index = np.arange(self.n_frames)[frames]
        single = np.ndim(index) == 0
        index = np.atleast_1d(index)
        params = Params(self.truth.bone_scales, self.truth.rotvecs[index], self.truth.translations[index],
                        self.truth.scale)
        vertices = self.model.pose(params, joints=False, keypoints=False).vertices
        return vertices[0] if single else vertices

    def render(self, frame: int, view: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The true scene of ``frame`` seen by ``view``: depth (H, W) metres (+inf empty),
        triangle id (H, W) and object id (H, W) (``armo.synth.MOUSE``, ``SPHERE``, ``HEAD_POST``, -1)."""
        vertices, faces, objects = _scene_mesh(self.truth_vertices(frame), self.model.faces, self.scene)
        v = self.views[view]
        return _depth.rasterize(v.to_camera(vertices), faces, objects, v.matrix, v.image_size_px)

    def __repr__(self) -> str:
        n_points = int(np.mean([len(p) for p in self.points])) if self.points else 0
        return (f"SyntheticSession(T={self.n_frames}, C={len(self.views)}, K={self.model.n_keypoints}, "
                f"fps={self.fps}, seed={self.seed}, ~{n_points} points/frame)")


def _scene_mesh(mouse_vertices: np.ndarray, mouse_faces: np.ndarray, scene: _rig.Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mouse + sphere + head post as one triangle soup with per-face object ids."""
    n_mouse, n_sphere = len(mouse_vertices), len(scene.sphere_vertices)
    vertices = np.concatenate([mouse_vertices, scene.sphere_vertices, scene.head_post_vertices])
    faces = np.concatenate([mouse_faces, scene.sphere_faces + n_mouse, scene.head_post_faces + n_mouse + n_sphere])
    objects = np.concatenate([
        np.full(len(mouse_faces), _depth.MOUSE),
        np.full(len(scene.sphere_faces), _depth.SPHERE),
        np.full(len(scene.head_post_faces), _depth.HEAD_POST),
    ]).astype(np.int64)
    return vertices, faces, objects


def _project(views: Sequence[_rig.View], points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection (no distortion) of (..., 3) world points into every view:
    pixels (C, ..., 2) (NaN behind the camera) and camera-frame depth (C, ...)."""
    pixels, depths = [], []
    for v in views:
        p = v.to_camera(points_m)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (p[..., :2] / z[..., None]) @ v.matrix[:2, :2].T + v.matrix[:2, 2]
        uv[z <= 1e-6] = np.nan
        pixels.append(uv)
        depths.append(z)
    return np.stack(pixels), np.stack(depths)


def make_session(
    n_frames: int = 300,
    seed: int = 0,
    *,
    model: Optional[BodyModel] = None,
    options: Optional[SynthOptions] = None,
    images: bool = False,
    **option_values: Any,
) -> SyntheticSession:
    """Generates a synthetic session; the same seed and options give an identical session.

    Args:
        n_frames: T.
        seed: a non-negative integer.
        model: the body model (default: ``armo.BodyModel.load()``, the default mouse).
        options: a :class:`SynthOptions`; keyword arguments (``noise_px=0.0``, ...) override its
            fields.
        images: also render every view's infrared frame (``session.images`` (T, C, H, W) uint8)
            and true class masks (``session.masks``, classes of ``armo.detection.CLASSES``), from
            the same renders (:mod:`armo.synth.infrared`; 2 × 0.3 MB per view and frame at 640×480).

    Returns:
        a frozen :class:`SyntheticSession`.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    if int(seed) < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed}")
    seed = int(seed)
    options = options or SynthOptions()
    if option_values:
        unknown = set(option_values) - {f.name for f in dataclasses.fields(SynthOptions)}
        if unknown:
            raise TypeError(f"make_session: unknown option(s) {sorted(unknown)}; see armo.synth.SynthOptions")
        options = dataclasses.replace(options, **option_values)
    model = model if model is not None else BodyModel.load()

    # shape and placement on the treadmill
    bone_scales, scale = _motion.random_shape(_rng(seed, _STREAM_SHAPE), model, options)
    shape = Params(bone_scales, np.zeros((1, model.n_joints, 3)), np.zeros((1, 3)), scale)
    placed_at = _rig.place_mouse_on_sphere(model, shape, options.sphere_radius_m)
    placed = shape.replace(translations=placed_at[None])
    sphere_v, sphere_f = _rig.uv_sphere_mesh(options.sphere_radius_m)
    post_v, post_f, post_axis = _rig.head_post_mesh(model, placed, options)
    scene = _rig.Scene(sphere_v, sphere_f, post_v, post_f, options.sphere_radius_m, post_axis,
                       options.head_post_radius_m)

    # cameras look at the body (pelvis to head, not the tail)
    joints_rest = model.pose(placed, vertices=False, keypoints=False).joints[0]
    body = [j for j, n in enumerate(model.joint_names) if not n.startswith("tail")]
    target = joints_rest[body].mean(axis=0)
    views = tuple(_rig.make_views(_rng(seed, _STREAM_RIG), options, target))
    cameras = _rig.make_camera_group(list(views))

    # motion
    motion = _motion.make_motion(_rng(seed, _STREAM_MOTION), model, n_frames, options)
    truth = Params(bone_scales, motion.rotvecs, placed_at + motion.root_offsets_m, scale)
    posed = model.pose(truth, vertices=False)
    truth_joints, truth_keypoints = posed.joints, posed.keypoints

    # detections and clouds, frame by frame (vertices posed a chunk at a time)
    n_views, n_keypoints = len(views), model.n_keypoints
    partners = _detections.left_right_partners(model.keypoint_names)
    sizes = [v.image_size_px for v in views]
    keypoints = np.empty((n_frames, n_views, n_keypoints, 3))
    kinds = np.empty((n_frames, n_views, n_keypoints), dtype=np.int8)
    points, labels = [], []
    if images:
        image_rng = _rng(seed, _STREAM_IMAGES)
        dots = [_infrared.DotPattern(image_rng, *v.image_size_px, options.dot_spacing_px) for v in views]
        fur = image_rng.uniform(0.8, 1.2, len(model.faces))
        frames_ir = np.empty((n_frames, n_views, sizes[0][1], sizes[0][0]), np.uint8)
        frames_mask = np.empty_like(frames_ir)
    for start in range(0, n_frames, options.frame_chunk):
        stop = min(n_frames, start + options.frame_chunk)
        chunk = model.pose(truth.frames(start, stop), joints=False, keypoints=False).vertices
        pixels, depths = _project(views, truth_keypoints[start:stop])  # (C, t, K, 2), (C, t, K)
        for i, t in enumerate(range(start, stop)):
            vertices, faces, objects = _scene_mesh(chunk[i], model.faces, scene)
            renders = [_depth.rasterize(v.to_camera(vertices), faces, objects, v.matrix, v.image_size_px) for v in views]
            keypoints[t], kinds[t] = _detections.detect_frame(
                _rng(seed, _STREAM_DETECTIONS, t), pixels[:, i], depths[:, i], [r[0] for r in renders],
                sizes, partners, options)
            p, lab = _depth.cloud_from_renders(
                _rng(seed, _STREAM_DEPTH, t), [views[c] for c in DEPTH_VIEWS],
                [(renders[c][0], renders[c][2]) for c in DEPTH_VIEWS], options)
            points.append(p)
            labels.append(lab)
            if images:
                frame_rng = _rng(seed, _STREAM_IMAGES, t)
                for c, (view, (depth_m, triangle_id, object_id)) in enumerate(zip(views, renders)):
                    gain = float(np.exp(frame_rng.normal(0.0, options.exposure_spread)))
                    frames_ir[t, c] = _infrared.render_infrared(
                        frame_rng, view.matrix, depth_m, triangle_id, object_id, view.to_camera(vertices), faces,
                        _infrared.surface_points_in_world(view, depth_m), fur, dots[c], gain)
                    frames_mask[t, c] = _infrared.class_mask(object_id)

    rendered = (frames_ir, frames_mask) if images else ()
    for a in (keypoints, kinds, truth_joints, truth_keypoints, motion.behaviour, motion.stride_frequency_hz, *points, *labels,
              *rendered):
        a.setflags(write=False)
    return SyntheticSession(
        model=model, cameras=cameras, views=views, scene=scene, keypoints=keypoints, detection_kinds=kinds,
        points=tuple(points), point_labels=tuple(labels), truth=truth, truth_joints=truth_joints,
        truth_keypoints=truth_keypoints, behaviour=motion.behaviour, stride_frequency_hz=motion.stride_frequency_hz,
        fps=options.fps, seed=seed, options=options,
        images=frames_ir if images else None, masks=frames_mask if images else None,
    )
