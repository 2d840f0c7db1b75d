"""Fitted 3D keypoints and joints (and the 2D inputs) as an NWB file with ndx-pose (:func:`to_nwb`).

Layout (ndx-pose 0.4; see docs/exports.md)::

    /general/devices/<camera>            CalibratedCamera (intrinsics, world-to-camera R, t, distortion)
    /general/subject                     Subject (species Mus musculus, ...)
    /processing/behavior/Skeletons       Skeleton "armo_keypoints" (nodes = keypoint names),
                                         Skeleton "armo_joints" (nodes = joints, edges = parent-child)
    /processing/behavior/armo_keypoints_3d   MultiCameraPoseEstimation: one PoseEstimationSeries per
                                             keypoint, (T, 3) metres, world frame; with include_2d,
                                             one PoseEstimation per camera: (T, 2) px + confidence
    /processing/behavior/armo_joints_3d      MultiCameraPoseEstimation: one PoseEstimationSeries per joint

Datasets are allocated empty (chunked, gzip) by pynwb, then filled frame chunk by frame chunk with h5py,
so a long session is read once and never held in memory whole.
"""

from __future__ import annotations

import datetime
import os
import uuid
import warnings
from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence

import numpy as np

from armo.exports._common import (
    CHUNK_FRAMES,
    INSTALL_HINT,
    ExportError,
    MissingDependencyError,
    PathLike,
    atomic_path,
    check_increasing,
    frame_positions,
    require,
    resolve_fps,
)

if TYPE_CHECKING:
    from armo.results.results import Frames, Results

__all__ = ["to_nwb", "KEYPOINTS_NAME", "JOINTS_NAME", "PROCESSING_MODULE", "KEYPOINT_SKELETON", "JOINT_SKELETON"]

PROCESSING_MODULE = "behavior"
KEYPOINTS_NAME = "armo_keypoints_3d"
JOINTS_NAME = "armo_joints_3d"
KEYPOINT_SKELETON = "armo_keypoints"
JOINT_SKELETON = "armo_joints"

WORLD_FRAME = (
    "armo's world frame, that of the camera calibration: (0, 0, 0) is the calibration's world origin, "
    "axes as in the calibration; metres"
)


def _session_start(results: "Results", value: Optional[datetime.datetime]) -> datetime.datetime:
    if value is None:
        text = results.metadata.get("session_start_time") if results.metadata else None
        if text:
            try:
                value = datetime.datetime.fromisoformat(str(text))
            except ValueError:
                value = None
    if value is None:
        warnings.warn(
            "to_nwb: no session_start_time given (nor in the results' metadata); using the current time. "
            "Pass session_start_time=<datetime of the recording's frame 0, with a time zone>.",
            stacklevel=3,
        )
        return datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
    if value.tzinfo is None:
        value = value.astimezone()  # local time zone, as pynwb would
    return value


def to_nwb(
    results: "Results",
    path: PathLike,
    *,
    include_2d: bool = False,
    include_joints: bool = True,
    frames: "Frames" = None,
    fps: Optional[float] = None,
    session_description: str = "3D pose of a mouse fitted by armo (articulated mesh) to multi-camera keypoints and depth",
    identifier: Optional[str] = None,
    session_start_time: Optional[datetime.datetime] = None,
    time_offset_s: float = 0.0,
    subject_id: str = "mouse",
    species: str = "Mus musculus",
    sex: str = "U",
    age: Optional[str] = None,
    subject: Optional[Mapping[str, Any]] = None,
    experimenter: Optional[Sequence[str]] = None,
    lab: Optional[str] = None,
    institution: Optional[str] = None,
    nwbfile: Optional[Mapping[str, Any]] = None,
    chunk_frames: int = CHUNK_FRAMES,
) -> str:
    """Writes the fitted 3D keypoints and joints (and the 2D inputs) as an NWB file (ndx-pose).

    Every series is a ``PoseEstimationSeries`` named after its keypoint or joint: (T, 3)
    float64 metres in the world frame (``unit="meters"``), or for the 2D inputs (T, 2) pixels with
    their confidence. Times are ``time_offset_s + frame / fps`` seconds from
    ``session_start_time`` (``rate`` and ``starting_time`` where the frames are consecutive,
    ``timestamps`` otherwise). Read it back with ``pynwb.NWBHDF5IO(path).read()``, or into
    movement with ``movement.io.load_poses.from_nwb_file(path,
    pose_estimation_key="armo_keypoints_3d")``.

    Args:
        results: the fitted results.
        path: the ``.nwb`` file (parent folders are created; an existing file is replaced only
            once the new one is complete).
        include_2d: also store the 2D keypoint inputs, one ``PoseEstimation`` per camera (the
            results must hold them).
        include_joints: also store the joints (``armo_joints_3d``).
        frames: positions ``0..T-1`` to write, increasing (default all).
        fps: frames per second, when the results do not hold it.
        session_description, identifier (default a new UUID), session_start_time (datetime of
            the recording's frame 0 minus ``time_offset_s``; a naive one is taken as local time),
            experimenter, lab, institution: the NWBFile's fields; ``nwbfile``: more of them.
        subject_id, species, sex ("M", "F", "U" or "O"), age (ISO 8601 duration, e.g. "P90D"):
            the Subject; ``subject``: more of its fields (e.g. ``{"strain": "C57BL/6J"}``).
        chunk_frames: frames read and written at a time.

    Returns:
        the path written.

    Raises:
        MissingDependencyError: pynwb or ndx-pose is not installed.
        ExportError: no frame rate known, frames out of order, 2D inputs asked for but absent.
    """
    pynwb = require("pynwb", "NWB")
    ndx_pose = require("ndx_pose", "NWB")
    if not hasattr(ndx_pose, "MultiCameraPoseEstimation") or not hasattr(ndx_pose, "CalibratedCamera"):
        raise MissingDependencyError(
            f"exporting NWB needs ndx-pose 0.4 or later (MultiCameraPoseEstimation, CalibratedCamera); "
            f"ndx-pose {getattr(ndx_pose, '__version__', '?')} is installed: {INSTALL_HINT} or pip install -U ndx-pose"
        )
    from hdmf.backends.hdf5.h5_utils import H5DataIO

    import armo

    fps = resolve_fps(results, fps, "NWB", required=True)
    assert fps is not None
    positions = frame_positions(results, frames)
    if len(positions) == 0:
        raise ExportError("exporting NWB needs at least one frame")
    frame_numbers = check_increasing(results, positions, "NWB")
    if include_2d and not results.has_keypoints_2d:
        raise ExportError("include_2d=True, but these results do not hold the 2D keypoint inputs")

    consecutive = bool(np.all(np.diff(frame_numbers) == 1))
    times: dict[str, Any] = (
        {"rate": fps, "starting_time": float(time_offset_s + frame_numbers[0] / fps)}
        if consecutive
        else {"timestamps": time_offset_s + frame_numbers / fps}
    )

    # datasets are allocated empty and filled afterwards, frame chunk by frame chunk, through h5py
    n_frames = len(positions)
    chunk = max(1, min(int(chunk_frames), n_frames))

    def empty(width: tuple[int, ...]) -> Any:
        return H5DataIO(
            shape=(n_frames, *width), dtype=np.float64, chunks=(chunk, *width), compression="gzip", compression_opts=4, shuffle=True
        )

    subject_fields: dict[str, Any] = {
        "description": "the mouse whose pose armo fitted",
        "subject_id": subject_id,
        "species": species,
        "sex": sex,
        **({"age": age} if age else {}),
        **dict(subject or {}),
    }
    subject_object = pynwb.file.Subject(**subject_fields)
    file_fields: dict[str, Any] = {
        "session_description": session_description,
        "identifier": identifier or str(uuid.uuid4()),
        "session_start_time": _session_start(results, session_start_time),
        "subject": subject_object,
        "source_script": f"armo {armo.__version__} (armo.exports.to_nwb)",
        "source_script_file_name": "armo/exports/nwb.py",
        "keywords": ["pose estimation", "3D pose", "mouse", "armo"],
    }
    for key, value in (("experimenter", experimenter), ("lab", lab), ("institution", institution)):
        if value is not None:
            file_fields[key] = list(value) if key == "experimenter" and not isinstance(value, str) else value
    file_fields.update(dict(nwbfile or {}))
    out = pynwb.NWBFile(**file_fields)

    cameras = []
    for camera in results.cameras:
        device = ndx_pose.CalibratedCamera(
            name=camera.name,
            description=(
                f"camera {camera.name}, {camera.image_size_px[0]} x {camera.image_size_px[1]} px; OpenCV model: "
                "p_camera = R p_world + t (metres), distortion k1, k2, p1, p2, k3, k4, k5, k6"
            ),
            intrinsic_matrix=np.asarray(camera.matrix, dtype=np.float64),
            rotation_matrix=np.asarray(camera.rotation_camera_from_world, dtype=np.float64),
            translation_vector=np.asarray(camera.translation_camera_from_world_m, dtype=np.float64),
            distortion_coefficients=np.asarray(camera.distortion, dtype=np.float64),
        )
        out.add_device(device)
        cameras.append(device)

    keypoint_names = list(results.keypoint_names)
    joint_names = list(results.joint_names)
    parents = np.asarray(results.model.parents)
    keypoint_skeleton = ndx_pose.Skeleton(name=KEYPOINT_SKELETON, nodes=keypoint_names, subject=subject_object)
    # ndx-pose stores edges as uint8 node indices: a tree of more than 256 joints goes without them
    edges = np.array([(p, j) for j, p in enumerate(parents) if p >= 0], dtype=np.int64).reshape(-1, 2)
    joint_skeleton = ndx_pose.Skeleton(
        name=JOINT_SKELETON,
        nodes=joint_names,
        **({"edges": edges.astype(np.uint8)} if len(joint_names) <= 256 else {}),
        subject=subject_object,
    )
    skeletons = [keypoint_skeleton] + ([joint_skeleton] if include_joints else [])

    def series_3d(name: str, kind: str) -> Any:
        return ndx_pose.PoseEstimationSeries(
            name=name,
            description=f"fitted 3D position of the {kind} {name!r} of armo's body model",
            data=empty((3,)),
            unit="meters",
            reference_frame=WORLD_FRAME,
            **times,
        )

    per_camera = []
    if include_2d:
        clash = sorted(set(results.cameras.names) & set(keypoint_names))
        if clash:
            raise ExportError(f"camera names {clash} are also keypoint names; NWB needs distinct names")
        for c, (camera, device) in enumerate(zip(results.cameras, cameras)):
            series = [
                ndx_pose.PoseEstimationSeries(
                    name=name,
                    description=f"2D detection of the keypoint {name!r} in camera {camera.name}, an input of armo's fit",
                    data=empty((2,)),
                    confidence=empty(()),
                    confidence_definition="the 2D detector's confidence in [0, 1]; 0 (and NaN positions) where missing",
                    unit="pixels",
                    reference_frame=(
                        f"pixel coordinates in the image of camera {camera.name} as given to armo "
                        "(OpenCV's convention: from the top-left of the image, x to the right, y down)"
                    ),
                    **times,
                )
                for name in keypoint_names
            ]
            per_camera.append(
                ndx_pose.PoseEstimation(
                    name=camera.name,
                    description=f"2D keypoint detections of camera {camera.name} given to armo as input",
                    pose_estimation_series=series,
                    device=device,
                    skeleton=keypoint_skeleton,
                )
            )

    version = armo.__version__
    keypoints_3d = ndx_pose.MultiCameraPoseEstimation(
        name=KEYPOINTS_NAME,
        description=(
            "3D keypoints of armo's articulated mouse mesh fitted to multi-camera 2D keypoints (and depth clouds), "
            f"metres, world frame; bone scales {np.round(results.bone_scales, 6).tolist()}, scale {results.scale:.6g}"
        ),
        pose_estimation_series=[series_3d(name, "keypoint") for name in keypoint_names],
        pose_estimations=per_camera or None,
        source_software="armo",
        source_software_version=version,
        skeleton=keypoint_skeleton,
    )
    containers = [keypoints_3d]
    if include_joints:
        containers.append(
            ndx_pose.MultiCameraPoseEstimation(
                name=JOINTS_NAME,
                description="3D joint positions of armo's fitted body model (its kinematic tree), metres, world frame",
                pose_estimation_series=[series_3d(name, "joint") for name in joint_names],
                source_software="armo",
                source_software_version=version,
                skeleton=joint_skeleton,
            )
        )
    behavior = out.create_processing_module(
        name=PROCESSING_MODULE, description="3D pose of the mouse fitted by armo (and the 2D keypoints it was fitted to)"
    )
    behavior.add(ndx_pose.Skeletons(skeletons=skeletons))
    for container in containers:
        behavior.add(container)

    with atomic_path(path) as tmp:
        with pynwb.NWBHDF5IO(os.fspath(tmp), mode="w") as io:
            io.write(out)
        _fill(tmp, results, positions, chunk, include_2d=include_2d, include_joints=include_joints)
    return os.fspath(path)


def _fill(path: Any, results: "Results", positions: np.ndarray, chunk: int, *, include_2d: bool, include_joints: bool) -> None:
    """Writes the series' data into the file's empty datasets, reading each frame chunk once."""
    import h5py

    base = f"/processing/{PROCESSING_MODULE}"
    keypoint_names = list(results.keypoint_names)
    with h5py.File(path, "r+") as f:
        keypoint_sets = [f[f"{base}/{KEYPOINTS_NAME}/{name}/data"] for name in keypoint_names]
        joint_sets = [f[f"{base}/{JOINTS_NAME}/{name}/data"] for name in results.joint_names] if include_joints else []
        camera_sets = (
            [
                [(f[f"{base}/{KEYPOINTS_NAME}/{camera}/{name}/data"], f[f"{base}/{KEYPOINTS_NAME}/{camera}/{name}/confidence"])
                 for name in keypoint_names]
                for camera in results.cameras.names
            ]
            if include_2d
            else []
        )
        for start in range(0, len(positions), chunk):
            piece = positions[start : start + chunk]
            rows = slice(start, start + len(piece))
            keypoints = results.keypoints(piece)
            for k, dataset in enumerate(keypoint_sets):
                dataset[rows] = keypoints[:, k]
            if joint_sets:
                joints = results.joints(piece)
                for j, dataset in enumerate(joint_sets):
                    dataset[rows] = joints[:, j]
            if camera_sets:
                detections = results.keypoints_2d(piece)
                for c, sets in enumerate(camera_sets):
                    for k, (xy, confidence) in enumerate(sets):
                        xy[rows] = detections[:, c, k, :2]
                        confidence[rows] = detections[:, c, k, 2]
