"""Colours shared by every picture armo draws (reports, overlays, the viewer): one colour per
keypoint and per camera, the same everywhere, so a keypoint reads the same in every figure.

Values are matplotlib's ``tab20`` and ``tab10`` qualitative maps (written out, so that drawing
with OpenCV or Rerun does not import matplotlib).
"""

from __future__ import annotations

import numpy as np

__all__ = ["keypoint_colours_rgb", "camera_colours_rgb"]

_TAB20 = (
    "1f77b4", "aec7e8", "ff7f0e", "ffbb78", "2ca02c", "98df8a", "d62728", "ff9896", "9467bd", "c5b0d5",
    "8c564b", "c49c94", "e377c2", "f7b6d2", "7f7f7f", "c7c7c7", "bcbd22", "dbdb8d", "17becf", "9edae5",
)
_TAB10 = ("1f77b4", "ff7f0e", "2ca02c", "d62728", "9467bd", "8c564b", "e377c2", "7f7f7f", "bcbd22", "17becf")


def _rgb(hex_codes: tuple[str, ...], n: int) -> np.ndarray:
    table = np.array([[int(h[i : i + 2], 16) for i in (0, 2, 4)] for h in hex_codes], dtype=np.uint8)
    return table[np.arange(int(n)) % len(table)]


def keypoint_colours_rgb(n_keypoints: int) -> np.ndarray:
    """(K, 3) uint8 RGB, keypoint k's colour (``tab20``, repeating past 20)."""
    return _rgb(_TAB20, n_keypoints)


def camera_colours_rgb(n_cameras: int) -> np.ndarray:
    """(C, 3) uint8 RGB, camera c's colour (``tab10``, repeating past 10)."""
    return _rgb(_TAB10, n_cameras)
