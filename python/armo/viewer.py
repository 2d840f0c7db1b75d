"""A results store in the Rerun viewer (``armo-fit view``, :func:`view`): scrub through a session in 3D.

Streams, on the timelines ``frame`` (the recording's frame number) and ``time`` (seconds, when
the frame rate is known), into one Rerun recording:

- ``world/mouse/mesh``: the posed mesh (triangles logged once, vertices and normals per frame);
- ``world/mouse/skeleton`` and ``world/mouse/joints``: bones and joints;
- ``world/mouse/keypoints``: the mesh's keypoints, labelled;
- ``world/detections/triangulated``: the 2D detections triangulated, to compare with the fit;
- ``world/cloud``: the point cloud of the frame (from the session's cloud file);
- ``world/cameras/<name>``: each camera's pose and pinhole (static), with the frame's detections
  (``detected``) and the fitted keypoints projected (``fitted``) on its image plane.

Units are metres in the world (calibration) frame; the cameras follow OpenCV (x right, y down,
z forward), declared to Rerun as RDF. Frames are sent in blocks, so memory depends on the block,
not on the session. ``rerun-sdk`` is an optional extra: ``pip install "armo[viewer]"``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Optional, Union

import numpy as np

from armo.colours import keypoint_colours_rgb

if TYPE_CHECKING:
    from armo.results.clouds import CloudSource
    from armo.results.results import Frames, Results

__all__ = ["view", "ViewOptions"]

_MESH_RGB = (200, 170, 150)
_DETECTED_RGB = (230, 60, 60)
_CLOUD_RGB = (90, 150, 220)


@dataclass(frozen=True)
class ViewOptions:
    """What :func:`view` sends.

    Attributes:
        every: send every n-th of the selected frames (≥ 1).
        mesh, skeleton, keypoints, detections, cloud, cameras: which entities to send.
        max_cloud_points: at most this many points of each frame's cloud (evenly spaced).
        block_frames: frames posed and sent together (memory: a block of vertices).
    """

    every: int = 1
    mesh: bool = True
    skeleton: bool = True
    keypoints: bool = True
    detections: bool = True
    cloud: bool = True
    cameras: bool = True
    max_cloud_points: int = 5000
    block_frames: int = 64

    def __post_init__(self) -> None:
        if int(self.every) < 1:
            raise ValueError(f"every must be at least 1, got {self.every}")
        if int(self.block_frames) < 1:
            raise ValueError(f"block_frames must be at least 1, got {self.block_frames}")
        if int(self.max_cloud_points) < 0:
            raise ValueError(f"max_cloud_points must be at least 0, got {self.max_cloud_points}")


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) unit area-weighted vertex normals of one posed mesh."""
    corners = vertices[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = np.zeros_like(vertices)
    for m in range(3):
        np.add.at(normals, faces[:, m], face_normals)
    return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)


def _log_cameras(rr: Any, results: "Results") -> None:
    for camera in results.cameras:
        rotation_world_from_camera = camera.rotation_camera_from_world.T
        rr.log(
            f"world/cameras/{camera.name}",
            rr.Transform3D(translation=camera.position_m, mat3x3=rotation_world_from_camera),
            static=True,
        )
        width, height = camera.image_size_px
        rr.log(
            f"world/cameras/{camera.name}",
            rr.Pinhole(image_from_camera=camera.matrix, resolution=[width, height], camera_xyz=rr.ViewCoordinates.RDF,
                       image_plane_distance=0.05),
            static=True,
        )


def _set_time(rr: Any, frame_number: int, fps: Optional[float]) -> None:
    rr.set_time("frame", sequence=int(frame_number))
    if fps:
        rr.set_time("time", duration=float(frame_number) / float(fps))


def _finite_rows(points: np.ndarray) -> np.ndarray:
    return np.isfinite(points).all(axis=-1)


def _send_block(rr: Any, results: "Results", positions: np.ndarray, options: ViewOptions,
                read_clouds: Optional[Callable[[np.ndarray], list]]) -> None:
    model = results.model
    faces = np.asarray(model.faces)
    colours = keypoint_colours_rgb(model.n_keypoints)
    labels = list(model.keypoint_names)
    vertices = results.vertices(positions) if options.mesh else None
    joints = results.joints(positions)
    keypoints = results.keypoints(positions)
    detections = results.keypoints_2d(positions) if options.detections and results.has_keypoints_2d else None
    triangulated = results.cameras.triangulate(detections) if detections is not None else None
    projected = results.cameras.project(keypoints) if options.cameras and options.keypoints else None
    clouds = read_clouds(positions) if read_clouds is not None else None
    parents = np.asarray(model.parents)
    bones = [(j, int(p)) for j, p in enumerate(parents) if p >= 0]
    for i, position in enumerate(positions):
        _set_time(rr, results.frame_indices[position], results.fps)
        if vertices is not None:
            rr.log("world/mouse/mesh", rr.Mesh3D.from_fields(
                vertex_positions=vertices[i], vertex_normals=_vertex_normals(vertices[i], faces)))
        if options.skeleton:
            rr.log("world/mouse/joints", rr.Points3D(joints[i], radii=0.0008))
            rr.log("world/mouse/skeleton", rr.LineStrips3D([[joints[i, j], joints[i, p]] for j, p in bones], radii=0.0004))
        if options.keypoints:
            rr.log("world/mouse/keypoints", rr.Points3D(keypoints[i], radii=0.0012, colors=colours, labels=labels))
        if triangulated is not None:
            found = _finite_rows(triangulated[i])
            rr.log("world/detections/triangulated", rr.Points3D(
                triangulated[i][found], radii=0.0012, colors=[_DETECTED_RGB] * int(found.sum()),
                labels=[labels[k] for k in np.flatnonzero(found)]))
        if clouds is not None:
            cloud = np.asarray(clouds[i], dtype=np.float64).reshape(-1, 3)
            if len(cloud) > options.max_cloud_points:
                cloud = cloud[np.linspace(0, len(cloud) - 1, options.max_cloud_points).astype(np.int64)]
            rr.log("world/cloud", rr.Points3D(cloud, radii=0.0005, colors=[_CLOUD_RGB] * len(cloud)))
        if options.cameras:
            for c, camera in enumerate(results.cameras):
                if projected is not None:
                    rr.log(f"world/cameras/{camera.name}/fitted", rr.Points2D(projected[c, i], radii=3.0, colors=colours))
                if detections is not None:
                    seen = _finite_rows(detections[i, c, :, :2]) & (detections[i, c, :, 2] > 0)
                    rr.log(f"world/cameras/{camera.name}/detected", rr.Points2D(
                        detections[i, c, seen, :2], radii=2.0, colors=[_DETECTED_RGB] * int(seen.sum())))


def view(
    results: Union["Results", str, "os.PathLike[str]"],
    *,
    frames: "Frames" = None,
    save: Union[None, str, "os.PathLike[str]"] = None,
    connect: Optional[str] = None,
    spawn: bool = True,
    clouds: "CloudSource" = None,
    options: ViewOptions = ViewOptions(),
    progress: Optional[Callable[..., None]] = None,
) -> int:
    """Sends a fit to the Rerun viewer; returns the number of frames sent.

    Args:
        results: an :class:`armo.Results` or the path of a results store.
        frames: positions in the fitted range (None: every finished frame).
        save: write a ``.rrd`` recording here instead of showing it (open it later with
            ``rerun FILE.rrd``).
        connect: the gRPC address of a running viewer (``rerun+http://host:9876/proxy``).
        spawn: start a viewer when neither ``save`` nor ``connect`` is given.
        clouds: where the clouds are (see :func:`armo.results.clouds.fitted_clouds`).
        progress: ``progress(stage, done, total)`` after each block.
    """
    from armo.errors import MissingDependencyError
    from armo.optional import require
    from armo.results import load_results
    from armo.results.clouds import fitted_clouds
    from armo.results.results import frame_positions

    rr = require("rerun", "the 3D viewer", MissingDependencyError, install='pip install "armo[viewer]"')
    if not hasattr(results, "frame_indices"):
        results = load_results(results)
    positions = frame_positions(frames, results.n_frames)
    positions = positions[np.asarray(results.frames_done, dtype=bool)[positions]][:: int(options.every)]
    read_clouds = fitted_clouds(results, clouds) if options.cloud else None

    rr.init("armo", recording_id=None, spawn=False)
    if save is not None:
        rr.save(os.fspath(save))
    elif connect is not None:
        rr.connect_grpc(connect)
    elif spawn:
        rr.spawn()
    rr.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if options.mesh:
        rr.log("world/mouse/mesh", rr.Mesh3D.from_fields(
            triangle_indices=np.asarray(results.model.faces, dtype=np.uint32), albedo_factor=_MESH_RGB), static=True)
    if options.cameras:
        _log_cameras(rr, results)
    block = int(options.block_frames)
    for start in range(0, len(positions), block):
        _send_block(rr, results, positions[start : start + block], options, read_clouds)
        if progress is not None:
            progress("view", min(start + block, len(positions)), len(positions))
    rr.disconnect()
    return int(len(positions))
