"""``KeypointTable``: one camera's 2D keypoints as read from a tracking tool's file."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from armo.errors import KeypointFileError

__all__ = ["KeypointTable", "FORMATS"]

#: Formats :func:`armo.read_keypoints` knows, with what each one is.
FORMATS = {
    "deeplabcut-csv": "DeepLabCut table as CSV (predictions or labelled-data CollectedData_*.csv)",
    "deeplabcut-h5": "DeepLabCut table as pandas HDF5 (predictions or labelled data)",
    "lightning-pose-csv": "Lightning Pose predictions CSV (DeepLabCut layout, scorer '*_tracker')",
    "sleap-analysis": "SLEAP analysis HDF5 (.analysis.h5: tracks, node_names)",
    "sleap-slp": "SLEAP labels/predictions (.slp)",
    "nwb-ndx-pose": "NWB file with ndx-pose PoseEstimation",
    "numpy": "NumPy .npy (T, K, 2|3) or .npz (keypoints, names, frame_indices, confidence, fps)",
}


@dataclass(frozen=True)
class KeypointTable:
    """One camera's (one animal's) 2D keypoints.

    Attributes:
        keypoints: (T, K, 3) float64: x px, y px, confidence. A missing point has NaN x and y and
            confidence 0; a present point has finite x, y and a finite confidence ≥ 0 (1 where
            the file records no score, e.g. human labels).
        names: the K body-part names, in the file's order.
        frame_indices: (T,) int64 video frame numbers, strictly increasing.
        fps: frames per second where the file records it, else None.
        source: the file read.
        format: one of :data:`FORMATS`.
        individual: the animal/track read, None for single-animal files.
    """

    keypoints: np.ndarray
    names: tuple[str, ...]
    frame_indices: np.ndarray
    fps: Optional[float] = None
    source: str = ""
    format: str = ""
    individual: Optional[str] = None

    def __post_init__(self) -> None:
        kp = np.array(self.keypoints, dtype=np.float64)
        frames = np.asarray(self.frame_indices)
        where = self.source or "keypoint table"
        if kp.ndim != 3 or kp.shape[2] != 3:
            raise KeypointFileError(f"{where}: keypoints must be (T, K, 3) x, y, confidence; got shape {kp.shape}")
        names = tuple(str(n) for n in self.names)
        if len(names) != kp.shape[1]:
            raise KeypointFileError(f"{where}: {len(names)} names for {kp.shape[1]} keypoints")
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise KeypointFileError(f"{where}: body-part names repeat: {duplicated}")
        if frames.shape != (kp.shape[0],):
            raise KeypointFileError(f"{where}: {frames.shape} frame indices for {kp.shape[0]} frames")
        if frames.dtype.kind == "f":
            if not np.all(np.isfinite(frames)):
                raise KeypointFileError(f"{where}: frame indices are NaN or infinite")
            if not np.all(frames == np.round(frames)):
                raise KeypointFileError(f"{where}: frame indices are not whole numbers")
        elif frames.dtype.kind not in "iu" and frames.size:
            raise KeypointFileError(f"{where}: frame indices must be integers, got dtype {frames.dtype}")
        frames = frames.astype(np.int64)
        if frames.size and np.any(np.diff(frames) <= 0):
            ordered = np.sort(frames)
            repeated = np.unique(ordered[1:][np.diff(ordered) == 0])
            if repeated.size:
                raise KeypointFileError(f"{where}: frame indices repeat: {repeated[:10].tolist()}")
            order = np.argsort(frames, kind="stable")
            frames, kp = frames[order], kp[order]
        if np.any(frames < 0):
            raise KeypointFileError(f"{where}: negative frame indices")
        # one convention for missing points: NaN x and y, confidence 0
        missing = ~np.isfinite(kp[..., 0]) | ~np.isfinite(kp[..., 1])
        conf = kp[..., 2]
        conf[~missing & ~np.isfinite(conf)] = 1.0
        kp[missing] = (np.nan, np.nan, 0.0)
        if np.any(conf < 0):
            raise KeypointFileError(f"{where}: negative confidences")
        if self.fps is not None and not (np.isfinite(self.fps) and self.fps > 0):
            raise KeypointFileError(f"{where}: frame rate {self.fps} is not a positive number")
        kp.setflags(write=False)
        frames.setflags(write=False)
        object.__setattr__(self, "keypoints", kp)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "frame_indices", frames)
        object.__setattr__(self, "fps", None if self.fps is None else float(self.fps))

    @property
    def n_frames(self) -> int:
        """T."""
        return int(self.keypoints.shape[0])

    @property
    def n_keypoints(self) -> int:
        """K."""
        return int(self.keypoints.shape[1])

    def select(self, names: Sequence[str]) -> KeypointTable:
        """The table with only ``names``, in that order (a reorder when all are given)."""
        names = list(names)
        unknown = [n for n in names if n not in self.names]
        if unknown:
            raise KeypointFileError(f"{self.source}: no body parts {unknown}; the file has {list(self.names)}")
        index = [self.names.index(n) for n in names]
        return KeypointTable(
            keypoints=self.keypoints[:, index],
            names=tuple(names),
            frame_indices=self.frame_indices,
            fps=self.fps,
            source=self.source,
            format=self.format,
            individual=self.individual,
        )

    def __repr__(self) -> str:
        who = f", individual={self.individual!r}" if self.individual is not None else ""
        return (
            f"KeypointTable({self.format}, {self.n_frames} frames, {list(self.names)}, "
            f"fps={self.fps}{who}, source={self.source!r})"
        )
