"""2D keypoints from other tools: DeepLabCut, SLEAP, Lightning Pose, NWB (ndx-pose), NumPy.

::

    table = armo.read_keypoints("cam0DLC_resnet50.h5")            # KeypointTable
    keymap = KeypointMap.load("keypoint_map.toml")                 # optional
    data = camera_keypoints([table0, table1], model, keymap)       # (T, C, K, 3) on the model
    armo.fit(data.model, cameras, keypoints=data.keypoints)

Readers (imported when used; ``pip install "armo[io]"``): pandas for DeepLabCut and Lightning
Pose tables, sleap-io for SLEAP, pynwb + ndx-pose for NWB, NumPy for ``.npy``/``.npz``. Only
NumPy is imported with this package.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Optional, Union

from armo.errors import KeypointFileError, KeypointFileNotFoundError, KeypointMapError
from armo.keypoint_files._common import Individual
from armo.keypoint_files.alignment import ALIGNMENTS, AlignedKeypoints, CameraKeypoints, align_cameras, camera_keypoints
from armo.keypoint_files.detect import detect_format
from armo.keypoint_files.keypoint_map import KeypointMap, KeypointTarget, MappedKeypoints, map_keypoints
from armo.keypoint_files.table import FORMATS, KeypointTable

__all__ = [
    "ALIGNMENTS",
    "AlignedKeypoints",
    "CameraKeypoints",
    "FORMATS",
    "KeypointFileError",
    "KeypointFileNotFoundError",
    "KeypointMap",
    "KeypointMapError",
    "KeypointTable",
    "KeypointTarget",
    "MappedKeypoints",
    "align_cameras",
    "camera_keypoints",
    "detect_format",
    "map_keypoints",
    "read_keypoints",
]


def read_keypoints(
    path: Union[str, "os.PathLike[str]"],
    *,
    individual: Individual = None,
    format: Optional[str] = None,
    video: Union[int, str, None] = None,
) -> KeypointTable:
    """One camera's (one animal's) 2D keypoints from a tracking tool's file.

    Args:
        path: the file; its format is recognised by content (see :mod:`.detect`), not by name.
        individual: the animal (multi-animal DeepLabCut ``individuals``, SLEAP track, NWB
            ``PoseEstimation``, ``.npz`` ``individuals``) by name or index; required when the file
            holds several, and the error lists them.
        format: one of :data:`FORMATS` to skip detection.
        video: for a SLEAP ``.slp`` holding several videos, which one (index or file name).

    Returns:
        A :class:`KeypointTable`: keypoints (T, K, 3) x px, y px, confidence (missing: NaN x, y
        and confidence 0), body-part names in the file's order, frame numbers, fps if recorded.

    Raises:
        KeypointFileNotFoundError: no such file.
        KeypointFileError: anything else wrong with the file; the message names it.
    """
    file = Path(path)
    if not file.exists():
        raise KeypointFileNotFoundError(f"keypoint file {file} does not exist")
    if file.is_dir():
        raise KeypointFileError(f"{file} is a folder, not a keypoint file")
    if format is None:
        format = detect_format(file)
    elif format not in FORMATS:
        raise KeypointFileError(f"{file}: unknown format {format!r}; known formats: {list(FORMATS)}")
    if video is not None and format != "sleap-slp":
        raise KeypointFileError(f"{file}: video= applies to SLEAP .slp files only, this is {format}")
    if format in ("deeplabcut-csv", "lightning-pose-csv"):
        from armo.keypoint_files.deeplabcut import read_deeplabcut_csv

        return read_deeplabcut_csv(file, individual, format)
    if format == "deeplabcut-h5":
        from armo.keypoint_files.deeplabcut import read_deeplabcut_h5

        return read_deeplabcut_h5(file, individual)
    if format == "sleap-slp":
        from armo.keypoint_files.sleap import read_sleap_slp

        return read_sleap_slp(file, individual, video)
    if format == "sleap-analysis":
        from armo.keypoint_files.sleap import read_sleap_analysis

        return read_sleap_analysis(file, individual)
    if format == "nwb-ndx-pose":
        from armo.keypoint_files.nwb import read_nwb

        return read_nwb(file, individual)
    from armo.keypoint_files.numpy_files import read_numpy

    return read_numpy(file, individual)
