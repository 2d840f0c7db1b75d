"""The ``pointcloud`` step: RealSense recordings → one cleaned cloud per frame → a cloud file.

Which calibration camera a recording belongs to
-----------------------------------------------
A session's calibration names its cameras; each recording is given as
``{calibration camera name: recording path}`` (``--recording CAM=PATH`` on the command line).
The calibration camera is the recording's **left infrared imager** (``infrared_1``): the images a
rig is calibrated from (and keypoints detected on) are the D435's IR images, and a D435's depth
is computed in the left imager's frame. So for each recording:

- intrinsics and image size are the recording's **depth stream**'s (librealsense computed the
  depth with them; depth images are undistorted, so a depth stream with non-zero distortion
  coefficients is refused);
- the pose is the calibration camera's, composed with the recording's depth → ``infrared_1``
  extrinsics (identity on a D435): ``world_from_depth = world_from_camera · camera_from_depth``.

``registered_stream="infrared_2"`` (``--stream``) ties the calibration camera to the right imager
instead, ``"depth"`` to the depth stream itself.

Frames
------
The recordings' frame sets are matched by timestamp (:func:`armo.realsense.match_frames`). The
``k``-th matched capture is session frame ``k`` (counting from 0 at the first capture of any
camera), the frame index stored with its cloud. A capture in which a camera dropped its depth
frame gets a cloud from the other cameras; the drops are counted in the summary.

Cleaning
--------
Each frame runs :func:`armo.point_clouds.clean_cloud` on all cameras' depth with **no mask**: no
detector gives the mouse's segmentation yet (a later issue brings masks), so the crop box
(``crop_box_m``, the rig's volume around the animal) is what keeps the floor and the walls out.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence, Union

import numpy as np

from armo.cameras import Camera, CameraGroup, _rotvec_from_rotation
from armo.errors import ArmoError
from armo.point_clouds.cleaning import clean_cloud
from armo.point_clouds.cloud_file import CloudWriter

__all__ = [
    "PointCloudInputError",
    "CloudsSummary",
    "depth_camera",
    "clouds_from_recordings",
    "add_pointcloud_arguments",
    "run_pointcloud",
    "parse_crop_box",
]

PathLike = Union[str, "os.PathLike[str]"]
CropBox = tuple[Sequence[float], Sequence[float]]


class PointCloudInputError(ArmoError, ValueError):
    """Inputs of the ``pointcloud`` step that do not fit together: a camera name the calibration
    lacks (the message lists its names), a malformed ``CAM=PATH`` or crop box, frames the
    recordings do not have."""


@dataclass(frozen=True)
class CloudsSummary:
    """What :func:`clouds_from_recordings` wrote.

    Attributes:
        path: the cloud file.
        n_frames: clouds written.
        n_points: points of all clouds together.
        n_empty: clouds without a point (nothing inside the crop box, or no depth).
        drops: calibration camera name → captures without its depth frame.
        matching: :meth:`armo.realsense.FrameMatcher.summary` of the frame matching.
    """

    path: Path
    n_frames: int
    n_points: int
    n_empty: int
    drops: Mapping[str, int] = field(default_factory=dict)
    matching: str = ""

    def text(self) -> str:
        """A few lines for the terminal."""
        mean = self.n_points / self.n_frames if self.n_frames else 0.0
        lines = [f"wrote {self.path}: {self.n_frames} clouds, {self.n_points} points ({mean:.0f} per cloud), {self.n_empty} empty"]
        dropped = {name: n for name, n in self.drops.items() if n}
        if dropped:
            lines.append("captures without a camera's depth: " + ", ".join(f"{name} {n}" for name, n in dropped.items()))
        return "\n".join(lines)


def depth_camera(camera: Camera, recording: Any, *, registered_stream: str = "infrared_1") -> Camera:
    """The camera that back-projects ``recording``'s depth into the calibration's world frame.

    Args:
        camera: the calibration camera of the recording's ``registered_stream``.
        recording: an :class:`armo.realsense.Recording` (or anything with ``path``, ``streams``,
            ``intrinsics`` and ``extrinsics`` like it).
        registered_stream: the stream ``camera`` was calibrated as (``"infrared_1"``, a D435's
            left imager, in whose frame its depth lies; ``"infrared_2"``; or ``"depth"``).

    Returns:
        An :class:`armo.Camera` named like ``camera``: the depth stream's intrinsics and image
        size, pose ``world_from_camera · camera_from_depth``.

    Raises:
        armo.realsense.RecordingFileError: no depth stream, no depth → stream extrinsics, or a
            depth stream with distortion (naming the file).
    """
    from armo.realsense.errors import RecordingFileError

    where = f"RealSense recording {str(recording.path)!r}"
    if "depth" not in recording.streams:
        raise RecordingFileError(f"{where} has no depth stream; it holds {list(recording.streams)}")
    if registered_stream != "depth" and registered_stream not in recording.streams:
        raise RecordingFileError(
            f"{where} has no {registered_stream!r} stream to register its depth to; it holds {list(recording.streams)}"
        )
    intrinsics = recording.intrinsics["depth"]
    distortion = intrinsics.distortion
    if np.any(distortion):
        raise RecordingFileError(
            f"{where}: the depth stream has distortion coefficients {list(intrinsics.coeffs)} ({intrinsics.model}); "
            "armo back-projects undistorted depth only"
        )
    stream_from_depth = np.eye(4)
    if registered_stream != "depth":
        extrinsics = recording.extrinsics.get(("depth", registered_stream))
        if extrinsics is None:
            raise RecordingFileError(f"{where} holds no extrinsics from 'depth' to {registered_stream!r}")
        stream_from_depth[:3, :3] = extrinsics.rotation
        stream_from_depth[:3, 3] = extrinsics.translation_m
    depth_from_world = np.linalg.inv(stream_from_depth) @ camera.camera_from_world
    return Camera(
        name=camera.name,
        image_size_px=(intrinsics.width, intrinsics.height),
        matrix=intrinsics.matrix,
        distortion=np.zeros(5),
        rotvec_camera_from_world=_rotvec_from_rotation(depth_from_world[:3, :3], camera.name),
        translation_camera_from_world_m=depth_from_world[:3, 3],
    )


def _check_crop_box(crop_box_m: Optional[CropBox]) -> Optional[tuple[np.ndarray, np.ndarray]]:
    if crop_box_m is None:
        return None
    try:
        lo, hi = (np.asarray(corner, dtype=np.float64) for corner in crop_box_m)
    except (TypeError, ValueError):
        raise PointCloudInputError(f"crop_box_m must be (min (3,), max (3,)) in metres, got {crop_box_m!r}") from None
    if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise PointCloudInputError(f"crop_box_m must be two finite (3,) corners in metres, got {crop_box_m!r}")
    if np.any(lo > hi):
        raise PointCloudInputError(f"crop box min {lo.tolist()} exceeds its max {hi.tolist()} on some axis")
    return lo, hi


def _total(recordings: Mapping[str, Any], frames: Optional[set[int]]) -> Optional[int]:
    if frames is not None:
        return len(frames)
    counts = []
    for recording in recordings.values():
        if not recording.frame_counts:
            return None
        counts.append(recording.frame_counts.get("depth", max(recording.frame_counts.values())))
    return max(counts) if counts else None


def clouds_from_recordings(
    recordings: Mapping[str, PathLike],
    cameras: CameraGroup,
    output: PathLike,
    *,
    crop_box_m: Optional[CropBox] = None,
    max_points: Optional[int] = 5000,
    voxel_m: float = 0.002,
    frames: Optional[Iterable[int]] = None,
    registered_stream: str = "infrared_1",
    allow_unrelated_clocks: bool = False,
    progress: bool = True,
    n_threads: Optional[int] = None,
    **cleaning: Any,
) -> CloudsSummary:
    """Writes the cleaned cloud of every matched capture of ``recordings`` to the cloud file ``output``.

    Args:
        recordings: calibration camera name → RealSense recording (``.bag``/``.db3``) of that
            camera, one per depth camera (see the module's notes on how a recording maps to a
            calibration camera).
        cameras: the session's calibration; world frame and metres of the clouds.
        output: the cloud file to write (``.h5``); see :mod:`armo.point_clouds.cloud_file`.
        crop_box_m: ``(min (3,), max (3,))`` world corners of the volume around the animal,
            metres. With no segmentation masks yet, this is what removes the background.
        max_points: bound on each cloud's size (the voxel grows to meet it); None: no bound.
        voxel_m: the output voxel edge, metres.
        frames: session frame indices (matched captures, from 0) to write; None: all.
        registered_stream: the recording's stream each calibration camera is (``"infrared_1"``).
        allow_unrelated_clocks: match ``hardware_clock`` timestamps of several devices anyway.
        progress: show a tqdm progress bar on stderr.
        n_threads: threads of the cleaning steps (None: all cores).
        cleaning: more :func:`armo.point_clouds.clean_cloud` options (``outlier_k``,
            ``outlier_std_ratio``, ``outlier_max_mean_distance_m``, ``pre_voxel_m``).

    Returns:
        :class:`CloudsSummary`.

    Raises:
        PointCloudInputError: a camera name the calibration lacks, no recording, a bad crop box,
            frames the recordings do not reach.
        armo.realsense.RecordingNotFoundError, RecordingFileError: a missing or unreadable recording.
        CloudFileError: ``output`` cannot be written. On any error no file is left under ``output``.
    """
    from armo.realsense import Recording, match_frames

    if not recordings:
        raise PointCloudInputError("no recording given: pass {calibration camera name: recording path}")
    if not isinstance(cameras, CameraGroup):
        cameras = CameraGroup(list(cameras))
    unknown = [name for name in recordings if name not in cameras.names]
    if unknown:
        raise PointCloudInputError(
            f"camera {', '.join(repr(n) for n in unknown)} is not in the calibration"
            + (f" {str(cameras.metadata['source_path'])!r}" if "source_path" in cameras.metadata else "")
            + f"; its cameras are {list(cameras.names)}"
        )
    box = _check_crop_box(crop_box_m)
    wanted = None if frames is None else {int(f) for f in frames}
    if wanted is not None and any(f < 0 for f in wanted):
        raise PointCloudInputError(f"frames must be ≥ 0, got {sorted(f for f in wanted if f < 0)[:10]}")
    output = Path(output)
    for path in recordings.values():
        if Path(path).resolve() == output.resolve():
            raise PointCloudInputError(f"the output {str(output)!r} is one of the recordings")

    opened: dict[str, Any] = {}
    try:
        for name, path in recordings.items():
            opened[name] = Recording(path)
        sensors = {name: depth_camera(cameras[name], rec, registered_stream=registered_stream) for name, rec in opened.items()}
        source = "armo clouds_from_recordings: " + ", ".join(f"{name}={str(Path(p))}" for name, p in recordings.items())
        if box is not None:
            source += f"; crop box {box[0].tolist()} to {box[1].tolist()} m"
        source += f"; voxel {voxel_m} m, max_points {max_points}; no segmentation masks"
        matcher = match_frames(opened, allow_unrelated_clocks=allow_unrelated_clocks)
        last = None if wanted is None else max(wanted, default=-1)
        drops = {name: 0 for name in opened}
        n_empty = 0
        from tqdm import tqdm

        with CloudWriter(output, source=source) as writer, tqdm(
            total=_total(opened, wanted), unit="frame", desc="point clouds", disable=not progress
        ) as bar:
            for matched in matcher:
                if last is not None and matched.index > last:
                    break
                if wanted is not None and matched.index not in wanted:
                    continue
                inputs, used = [], []
                for name, frameset in matched.frames.items():
                    if frameset is None or "depth" not in frameset:
                        drops[name] += 1
                        continue
                    inputs.append((frameset.depth_m, None))
                    used.append(sensors[name])
                cloud = clean_cloud(
                    inputs, used, crop_box_m=box, voxel_m=voxel_m, max_points=max_points, n_threads=n_threads, **cleaning
                )
                n_empty += len(cloud.points) == 0
                writer.append(matched.index, cloud.points)
                bar.update(1)
            if wanted is not None and writer.n_frames < len(wanted):
                reached = matcher.n_matched
                beyond = sorted(f for f in wanted if f >= reached)
                raise PointCloudInputError(
                    f"frames {beyond[:20]}{' ...' if len(beyond) > 20 else ''} are beyond the recordings' "
                    f"{reached} matched captures (0 to {reached - 1})"
                )
            n_frames, n_points = writer.n_frames, writer.n_points
        return CloudsSummary(output, n_frames, n_points, n_empty, drops, matcher.summary())
    finally:
        for recording in opened.values():
            recording.close()


# ---------------------------------------------------------------- the command line


def parse_crop_box(text: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``"xmin,ymin,zmin,xmax,ymax,zmax"`` (metres) → ``(min, max)``."""
    try:
        values = [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError:
        values = []
    if len(values) != 6:
        raise PointCloudInputError(f"--crop-box takes six numbers xmin,ymin,zmin,xmax,ymax,zmax in metres, got {text!r}")
    box = (tuple(values[:3]), tuple(values[3:]))
    _check_crop_box(box)
    return box


def _parse_frames(text: Optional[str]) -> Optional[range]:
    if text is None:
        return None
    start, sep, stop = text.partition(":")
    try:
        if not sep:
            raise ValueError
        first = int(start) if start else 0
        end = int(stop)
    except ValueError:
        raise PointCloudInputError(f"--frames takes START:STOP (session frame indices, STOP excluded), got {text!r}") from None
    if not 0 <= first < end:
        raise PointCloudInputError(f"--frames {text!r}: need 0 ≤ START < STOP")
    return range(first, end)


def _parse_recordings(items: Sequence[str]) -> dict[str, Path]:
    recordings: dict[str, Path] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise PointCloudInputError(f"--recording takes CAM=PATH (a calibration camera name and its recording), got {item!r}")
        if name in recordings:
            raise PointCloudInputError(f"--recording names camera {name!r} twice")
        recordings[name] = Path(path)
    return recordings


def add_pointcloud_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the options of ``armo-fit pointcloud`` to ``parser`` (and sets ``run`` to :func:`run_pointcloud`)."""
    parser.description = (
        "Turn RealSense depth recordings into one cleaned point cloud per frame (world frame of the "
        "calibration, metres) and write them to a cloud file (HDF5, docs/cloud-file.md)."
    )
    parser.add_argument("--calibration", required=True, metavar="FILE",
                        help="the session's calibration (calibration.toml, or any format armo reads); its world frame "
                             "and metres are the clouds'")
    parser.add_argument("--recording", action="append", required=True, metavar="CAM=PATH",
                        help="a depth camera's recording (.bag/.db3): CAM is its name in the calibration, which is the "
                             "camera's left IR imager (its depth lies in that imager's frame); repeat per camera")
    parser.add_argument("--output", default="clouds.h5", metavar="FILE",
                        help="the cloud file to write (default: %(default)s); written whole or not at all")
    parser.add_argument("--crop-box", default=None, metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
                        help="keep only points in this world-frame box, metres (the volume around the animal; with no "
                             "segmentation masks yet it is what removes floor and walls; write --crop-box=-0.1,... when "
                             "the first value is negative; default: no crop)")
    parser.add_argument("--max-points", type=int, default=5000, metavar="N",
                        help="at most N points per cloud; the voxel grows to meet it (default: %(default)s; 0: no bound)")
    parser.add_argument("--voxel-mm", type=float, default=2.0, metavar="MM",
                        help="voxel edge of the downsampled clouds, millimetres (default: %(default)s)")
    parser.add_argument("--frames", default=None, metavar="START:STOP",
                        help="only these session frames (matched captures counted from 0, STOP excluded; default: all)")
    parser.add_argument("--stream", default="infrared_1", choices=["infrared_1", "infrared_2", "depth"],
                        help="the recording stream each calibration camera is (default: %(default)s, a D435's left IR "
                             "imager)")
    parser.add_argument("--allow-unrelated-clocks", action="store_true",
                        help="match frames of hardware_clock recordings of several devices anyway")
    parser.add_argument("--threads", type=int, default=None, help="worker threads (default: one per core)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=run_pointcloud)
    return parser


def run_pointcloud(args: argparse.Namespace) -> int:
    """``armo-fit pointcloud``: read the calibration and recordings, write the cloud file, print a summary."""
    recordings = _parse_recordings(args.recording)
    crop_box = parse_crop_box(args.crop_box) if args.crop_box else None
    if args.max_points is not None and args.max_points < 0:
        raise PointCloudInputError(f"--max-points must be ≥ 0, got {args.max_points}")
    if not args.voxel_mm > 0:
        raise PointCloudInputError(f"--voxel-mm must be positive, got {args.voxel_mm}")
    if args.threads is not None and args.threads < 1:
        raise PointCloudInputError(f"--threads must be at least 1, got {args.threads}")
    frames = _parse_frames(args.frames)
    cameras = CameraGroup.load(args.calibration)
    summary = clouds_from_recordings(
        recordings, cameras, args.output, crop_box_m=crop_box, max_points=args.max_points or None,
        voxel_m=args.voxel_mm / 1000.0, frames=frames, registered_stream=args.stream,
        allow_unrelated_clocks=args.allow_unrelated_clocks, progress=not args.no_progress, n_threads=args.threads,
    )
    print(summary.text())
    return 0
