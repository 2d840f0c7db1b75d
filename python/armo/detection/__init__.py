"""Keypoints and segmentation masks from images: ONNX models on onnxruntime (docs/detector.md).

- :class:`Detector`: loads a model honouring the contract, ``detect(images)`` → :class:`Detections`.
- :func:`detect_source`: a whole video or recording into detection files, resumable.
- :data:`CLASSES`: the segmentation classes, in logit order.
"""

from armo.detection.contract import CLASSES, ModelContract
from armo.detection.detector import Detections, Detector
from armo.detection.over_sources import detect_source

__all__ = ["CLASSES", "Detections", "Detector", "ModelContract", "detect_source"]
