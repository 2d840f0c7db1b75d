"""Hand labels of DANNCE / Label3D (``*_dannce.mat``, ``*_Label3D_dannce.mat``): :func:`read_label3d_labels`.

DANNCE's label files hold, beside the cameras (``params``, read by
:func:`armo.calibration.read_label3d_mat`), ``labelData``: one struct per camera with
``data_2d`` (T, 2P) pixels, ``data_3d`` (T, 3P) millimetres (the same in every camera's
struct), ``data_frame`` (T,) video frame numbers and ``data_sampleID``; a point's columns are
``x, y`` (or ``x, y, z``) side by side, NaN where unlabelled. The point names are in the
skeleton file (``joint_names``, e.g. DANNCE's ``mouse22_skeleton.mat``).

Converted here: MATLAB's one-based pixels to armo's zero-based ones (−1, as for the cameras'
principal point), millimetres to metres, and a confidence of 1 for every labelled point.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np

from armo.errors import KeypointFileError

__all__ = ["Label3DLabels", "read_label3d_labels"]

PathLike = Union[str, "os.PathLike[str]"]


@dataclass(frozen=True)
class Label3DLabels:
    """Attributes:
        names: the P point names. frame_indices: (T,) video frame numbers.
        points_2d: (T, C, P, 3) zero-based x px, y px, confidence (1; NaN, NaN, 0 where unlabelled).
        points_3d_m: (T, P, 3) metres, world frame (NaN where unlabelled).
        source: the file read.
    """

    names: tuple[str, ...]
    frame_indices: np.ndarray
    points_2d: np.ndarray
    points_3d_m: np.ndarray
    source: str

    def tables(self) -> list:
        """One :class:`armo.KeypointTable` per camera, for :func:`armo.keypoint_files.camera_keypoints`."""
        from armo.keypoint_files.table import KeypointTable

        return [
            KeypointTable(self.points_2d[:, c], self.names, self.frame_indices, source=f"{self.source} camera {c + 1}",
                          format="label3d")
            for c in range(self.points_2d.shape[1])
        ]


def _loadmat(file: Path, variables: Sequence[str]) -> dict:
    from armo.calibration.mat5_check import load_mat5

    if not file.is_file():
        raise KeypointFileError(f"no Label3D file at {file}")
    return load_mat5(file, variables, KeypointFileError, squeeze_me=True, struct_as_record=False)


def read_label3d_labels(path: PathLike, *, skeleton: Optional[PathLike] = None, names: Optional[Sequence[str]] = None) -> Label3DLabels:
    """Reads ``labelData`` of a DANNCE / Label3D ``.mat`` file (see the module docs).

    Args:
        path: the label file.
        skeleton: the skeleton ``.mat`` whose ``joint_names`` name the points.
        names: or the names themselves (default: ``point_1`` ... when neither is given).

    Raises:
        KeypointFileError: not such a file, or labels whose sizes disagree (naming the camera).
    """
    file = Path(path)
    contents = _loadmat(file, ["labelData"])
    if "labelData" not in contents:
        raise KeypointFileError(f"{file}: no labelData (is this a DANNCE / Label3D label file?)")
    structs = np.atleast_1d(contents["labelData"])
    columns_2d = []
    frames = None
    points_3d = None
    for c, struct in enumerate(structs):
        where = f"{file}: labelData{{{c + 1}}}"
        try:
            data_2d = np.asarray(struct.data_2d, dtype=np.float64)
            data_3d = np.asarray(struct.data_3d, dtype=np.float64)
            frame = np.asarray(struct.data_frame).reshape(-1)
        except (AttributeError, TypeError, ValueError) as error:
            raise KeypointFileError(f"{where}: lacks numeric data_2d, data_3d or data_frame ({error})") from None
        data_2d = data_2d.reshape(len(frame), -1) if data_2d.size else np.zeros((len(frame), 0))
        if data_2d.shape[1] % 2 or data_3d.reshape(len(frame), -1).shape[1] != data_2d.shape[1] // 2 * 3:
            raise KeypointFileError(f"{where}: data_2d {data_2d.shape} and data_3d {data_3d.shape} do not hold the same points")
        if frames is None:
            frames, points_3d = frame, data_3d.reshape(len(frame), -1, 3)
        elif not np.array_equal(frame, frames) or data_2d.shape[1] != columns_2d[0].shape[1]:
            raise KeypointFileError(f"{where}: labels other frames or points than labelData{{1}}")
        columns_2d.append(data_2d)
    if frames is None:
        raise KeypointFileError(f"{file}: labelData holds no camera")
    n_points = points_3d.shape[1]
    if skeleton is not None:
        joint_names = _loadmat(Path(skeleton), ["joint_names"]).get("joint_names")
        if joint_names is None:
            raise KeypointFileError(f"{skeleton}: no joint_names")
        names = [str(n) for n in np.atleast_1d(joint_names)]
    names = tuple(names) if names is not None else tuple(f"point_{p + 1}" for p in range(n_points))
    if len(names) != n_points:
        raise KeypointFileError(f"{file}: {n_points} labelled points but {len(names)} names")
    xy = np.stack([d.reshape(len(frames), n_points, 2) for d in columns_2d], axis=1) - 1.0  # one-based → zero-based
    seen = np.isfinite(xy).all(axis=-1)
    points_2d = np.concatenate([np.where(seen[..., None], xy, np.nan), seen[..., None].astype(np.float64)], axis=-1)
    return Label3DLabels(names, frames.astype(np.int64), points_2d, points_3d / 1000.0, str(file))
