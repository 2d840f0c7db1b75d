"""Training detectors: labelled images (renders, DeepLabCut projects, COCO files), random crops,
the default network, training, measuring and ONNX export.

:mod:`.samples` and :mod:`.crops` need only NumPy and OpenCV; :mod:`.network` and :mod:`.train`
need PyTorch (``pip install "armo[train]"``), imported when used.
"""

from armo.detection.training.crops import CropSettings, heatmap_targets, random_crops
from armo.detection.training.samples import (LabelledImages, coco_keypoints, deeplabcut_labelled_frames,
                                             left_right_pairs, rendered_images)

__all__ = ["CropSettings", "LabelledImages", "coco_keypoints", "deeplabcut_labelled_frames", "heatmap_targets",
           "left_right_pairs", "random_crops", "rendered_images"]
