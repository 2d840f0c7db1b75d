"""Detection over whole videos and recordings (``armo-fit detect``), batch by batch, resumable."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator, Optional

import numpy as np

from armo.detection.detection_files import DetectionWriter
from armo.errors import DetectorInputError

if TYPE_CHECKING:
    from armo.detection.detector import Detector
    from armo.overlays.sources import FrameSource

__all__ = ["detect_source", "DetectedSource"]


class DetectedSource:
    """What :func:`detect_source` did: the files, frames detected now and frames found done."""

    def __init__(self, csv_path: Path, masks_path: Optional[Path], detected: int, skipped: int) -> None:
        self.csv_path, self.masks_path, self.detected, self.skipped = csv_path, masks_path, detected, skipped

    def __repr__(self) -> str:
        return f"DetectedSource({str(self.csv_path)!r}: {self.detected} frames detected, {self.skipped} already done)"


def _batches(source: "FrameSource", after: Optional[int], size: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    numbers: list[int] = []
    images: list[np.ndarray] = []
    for number, image in source:
        if after is not None and number <= after:
            continue
        image = np.asarray(image)
        if image.dtype != np.uint8:
            raise DetectorInputError(f"{source.name}: frame {number} is {image.dtype}, not 8-bit images "
                                     f"(a depth stream? detect on infrared_1, infrared_2 or color)")
        if images and image.shape != images[0].shape:
            yield np.asarray(numbers), np.stack(images)
            numbers, images = [], []
        numbers.append(number)
        images.append(image)
        if len(images) == size:
            yield np.asarray(numbers), np.stack(images)
            numbers, images = [], []
    if images:
        yield np.asarray(numbers), np.stack(images)


def detect_source(detector: "Detector", source: "FrameSource", folder: Path, stem: str, *, masks: bool = True,
                  overwrite: bool = False, progress: Optional[Callable[[int], None]] = None) -> DetectedSource:
    """Detects every frame of ``source`` into ``folder/<stem>.csv`` (and ``<stem>_masks.h5``),
    continuing after the frames those files already hold (docs/detector.md)."""
    masks = masks and detector.contract.has_segmentation
    scorer = f"armo_{detector.contract.name}"
    writer = DetectionWriter(folder, stem, scorer=scorer, keypoint_names=detector.keypoint_names,
                             model=detector.contract.name, masks=masks, overwrite=overwrite)
    done = writer.frame_numbers_done
    detected = 0
    try:
        if progress is not None and len(done):
            progress(len(done))
        for numbers, images in _batches(source, int(done[-1]) if len(done) else None, detector.batch_size):
            found = detector.detect(images)
            writer.append(numbers, found.keypoints, found.masks if masks else None)
            detected += len(numbers)
            if progress is not None:
                progress(len(numbers))
    finally:
        writer.close()
    return DetectedSource(writer.csv_path, writer.masks_path if masks else None, detected, len(done))
