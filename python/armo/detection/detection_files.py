"""The files ``armo-fit detect`` writes, growing frame by frame and continued after a stop.

- ``<stem>.csv``: a DeepLabCut predictions table (scorer / bodyparts / coords headers; index =
  frame number; x, y, likelihood per keypoint), which :func:`armo.read_keypoints` reads.
- ``<stem>_masks.h5``: ``masks`` (T, H, W) uint8 class labels (gzip, one frame per chunk),
  ``frame_numbers`` (T,) int64; attributes ``classes``, ``model``.

Rows are appended and flushed per batch, so a stopped run loses at most the batch in flight.
On reopening, the frames both files hold are kept (a torn last CSV line or a CSV row whose mask
was never written is cut off) and detection continues after the last of them.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from armo.detection.contract import CLASSES
from armo.errors import DetectorInputError

__all__ = ["DetectionWriter", "detection_paths"]

HEADER_ROWS = 3


def detection_paths(folder: Path, stem: str) -> tuple[Path, Path]:
    return folder / f"{stem}.csv", folder / f"{stem}_masks.h5"


def _header(scorer: str, names: Sequence[str]) -> list[list[str]]:
    return [["scorer"] + [scorer] * (3 * len(names)),
            ["bodyparts"] + [n for n in names for _ in range(3)],
            ["coords"] + ["x", "y", "likelihood"] * len(names)]


class DetectionWriter:
    """Appends detections of one source to its CSV (and masks file); see the module docs."""

    def __init__(self, folder: Path, stem: str, *, scorer: str, keypoint_names: Sequence[str], model: str,
                 masks: bool, overwrite: bool = False) -> None:
        import h5py

        self.csv_path, self.masks_path = detection_paths(folder, stem)
        self._names = list(keypoint_names)
        self._header = _header(scorer, self._names)
        self._model = model
        folder.mkdir(parents=True, exist_ok=True)
        if overwrite:
            for path in (self.csv_path, self.masks_path):
                path.unlink(missing_ok=True)
        csv_frames = self._open_csv()
        self._h5: Optional[Any] = None
        mask_frames: Optional[np.ndarray] = None
        if masks:
            self._h5 = h5py.File(self.masks_path, "a")
            mask_frames = self._open_masks()
        done = csv_frames if mask_frames is None else csv_frames[:min(len(csv_frames), len(mask_frames))]
        if mask_frames is not None and not np.array_equal(mask_frames[:len(done)], done):
            self.close()
            raise DetectorInputError(f"{self.csv_path} and {self.masks_path} hold different frames; "
                                     f"run again with --overwrite to start afresh")
        self._truncate(len(done))
        self.frame_numbers_done = done

    # ------------------------------------------------------------------------------------------
    def _open_csv(self) -> np.ndarray:
        if not self.csv_path.exists() or self.csv_path.stat().st_size == 0:
            with open(self.csv_path, "w", newline="") as f:
                csv.writer(f).writerows(self._header)
            self._row_offsets = [self.csv_path.stat().st_size]
            return np.zeros(0, np.int64)
        with open(self.csv_path, "rb") as f:
            data = f.read()
        lines = data.split(b"\n")
        complete = lines[:-1]  # the text after the last newline is a torn line (or empty)
        header = [row for row in csv.reader(io.StringIO(b"\n".join(complete[:HEADER_ROWS]).decode()))]
        if header != self._header:
            raise DetectorInputError(f"{self.csv_path} exists with other headers (another model or keypoints); "
                                     f"run again with --overwrite to replace it, or choose another --output")
        offsets, position, frames = [], 0, []
        for i, line in enumerate(complete):
            position += len(line) + 1
            if i + 1 < HEADER_ROWS:
                continue
            if i + 1 > HEADER_ROWS:
                try:
                    frames.append(int(line.split(b",", 1)[0]))
                except ValueError:
                    break
            offsets.append(position)
        self._row_offsets = offsets  # byte offset of the end of the header and of each row
        return np.asarray(frames, np.int64)

    def _open_masks(self) -> np.ndarray:
        assert self._h5 is not None
        if "masks" not in self._h5:
            return np.zeros(0, np.int64)
        if "frame_numbers" not in self._h5 or self._h5.attrs.get("model") != self._model:
            raise DetectorInputError(f"{self.masks_path} exists but was not written by this model's run; "
                                     f"run again with --overwrite to replace it")
        count = min(len(self._h5["masks"]), len(self._h5["frame_numbers"]))
        return np.asarray(self._h5["frame_numbers"][:count], np.int64)

    def _truncate(self, count: int) -> None:
        with open(self.csv_path, "r+b") as f:
            f.truncate(self._row_offsets[count])
        del self._row_offsets[count + 1:]
        if self._h5 is not None and "masks" in self._h5:
            for name in ("masks", "frame_numbers"):
                self._h5[name].resize(count, axis=0)

    # ------------------------------------------------------------------------------------------
    def append(self, frame_numbers: np.ndarray, keypoints: np.ndarray, masks: Optional[np.ndarray]) -> None:
        """Writes a batch: (n,) frame numbers, (n, K, 3) keypoints, (n, H, W) masks."""
        if self._h5 is not None:
            assert masks is not None
            if "masks" not in self._h5:
                h, w = masks.shape[1:]
                self._h5.create_dataset("masks", shape=(0, h, w), maxshape=(None, h, w), dtype=np.uint8,
                                        chunks=(1, h, w), compression="gzip", compression_opts=4, shuffle=True)
                self._h5.create_dataset("frame_numbers", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(4096,))
                self._h5.attrs["classes"] = list(CLASSES)
                self._h5.attrs["model"] = self._model
            stored = self._h5["masks"]
            if stored.shape[1:] != masks.shape[1:]:
                raise DetectorInputError(f"{self.masks_path}: images of {masks.shape[2]}x{masks.shape[1]} px after "
                                         f"{stored.shape[2]}x{stored.shape[1]} px ones; one source has one image size")
            start = len(stored)
            for name, values in (("masks", masks), ("frame_numbers", frame_numbers)):
                self._h5[name].resize(start + len(values), axis=0)
                self._h5[name][start:] = values
            self._h5.flush()
        rows = io.StringIO()
        writer = csv.writer(rows, lineterminator="\n")
        for number, points in zip(frame_numbers, keypoints):
            writer.writerow([int(number)] + ["" if not np.isfinite(v) else f"{v:.4f}" for v in points.reshape(-1)])
        # the CSV follows the masks: a row is only ever written for a frame whose mask is stored
        with open(self.csv_path, "a", newline="") as f:
            f.write(rows.getvalue())
            f.flush()
            os.fsync(f.fileno())

    def close(self) -> None:
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None
