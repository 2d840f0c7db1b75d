"""Where an image sits in the network input, and the way back (docs/detector.md).

Pixel centres are at integer coordinates (OpenCV's convention) in the image, the network input
and the output grids. An image of W × H pixels resized to W' × H' has per-axis scales
r_x = W'/W, r_y = H'/H, and resizing maps centres as x_in = (x + 0.5)·r_x − 0.5. A grid of
stride s over the input has cell u centred on x_in = (u + 0.5)·s − 0.5. Together:

    u = (x + 0.5)·r_x / s − 0.5,        x = (u + 0.5)·s / r_x − 0.5,

one affine map per axis, used both to put keypoints back into image pixels and to resample the
segmentation logits straight onto the image's pixel grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Placement", "placement"]


@dataclass(frozen=True)
class Placement:
    """An image of ``image_size`` (W, H) resized to ``resized_size`` inside ``input_size`` (W, H),
    at the top-left corner; the rest of the input is 0."""

    image_size: tuple[int, int]
    resized_size: tuple[int, int]
    input_size: tuple[int, int]

    @property
    def scale_xy(self) -> tuple[float, float]:
        return (self.resized_size[0] / self.image_size[0], self.resized_size[1] / self.image_size[1])

    def grid_stride_xy(self, grid_width: int, grid_height: int) -> tuple[float, float]:
        return (self.input_size[0] / grid_width, self.input_size[1] / grid_height)

    def grid_to_image(self, uv: np.ndarray, grid_width: int, grid_height: int) -> np.ndarray:
        """(..., 2) grid cell coordinates (u, v) → image pixels (x, y)."""
        (rx, ry), (sx, sy) = self.scale_xy, self.grid_stride_xy(grid_width, grid_height)
        factor = np.array([sx / rx, sy / ry])
        return (uv + 0.5) * factor - 0.5

    def image_to_grid_affine(self, grid_width: int, grid_height: int) -> np.ndarray:
        """The 2 × 3 matrix M with (u, v) = M · (x, y, 1), for ``cv2.warpAffine(WARP_INVERSE_MAP)``."""
        (rx, ry), (sx, sy) = self.scale_xy, self.grid_stride_xy(grid_width, grid_height)
        ax, ay = rx / sx, ry / sy
        return np.array([[ax, 0.0, 0.5 * ax - 0.5], [0.0, ay, 0.5 * ay - 0.5]])


def placement(image_width: int, image_height: int, *, input_width: int | None, input_height: int | None,
              size_multiple: int) -> Placement:
    """A fixed input: the largest aspect-keeping resize that fits (a letterbox). A dynamic input:
    the image as it is, padded right and bottom to a multiple of ``size_multiple``."""
    if input_width is None or input_height is None:
        padded = (math.ceil(image_width / size_multiple) * size_multiple,
                  math.ceil(image_height / size_multiple) * size_multiple)
        return Placement((image_width, image_height), (image_width, image_height), padded)
    ratio = min(input_width / image_width, input_height / image_height)
    resized = (min(input_width, max(1, round(image_width * ratio))), min(input_height, max(1, round(image_height * ratio))))
    return Placement((image_width, image_height), resized, (input_width, input_height))
