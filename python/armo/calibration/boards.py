"""Calibration boards (chessboard, ChArUco) and their detection in images (``cv2``, ``cv2.aruco``).

A board's points live in the board frame, metres: x along the columns, y along the rows, z = 0.
A detection is ``(ids, pixels)``: ``ids`` (P,) int indices into :meth:`object_points_m` and
``pixels`` (P, 2) float64, 0-based pixel coordinates (OpenCV's).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Union

import numpy as np

from armo.errors import InvalidValueError

__all__ = ["Chessboard", "CharucoBoard", "Board", "Detection", "subpixel_half_window_px"]

#: ``(ids (P,) int64, pixels (P, 2) float64)``
Detection = tuple[np.ndarray, np.ndarray]


def _gray(image: np.ndarray) -> np.ndarray:
    import cv2

    image = np.asarray(image)
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image


#: Half-window of the corner refinement as a fraction of the smallest square side seen, and its
#: bounds (pixels). A window reaching the neighbouring corners drags the refined corner towards
#: them: on the real 640×480 pairs of OpenCV's samples (squares of 19–37 px) a fixed 23×23
#: window moved corners by up to 7.7 px from findChessboardCornersSB's, this one by at most 1.6.
_WINDOW_FRACTION, _MIN_HALF_WINDOW_PX, _MAX_HALF_WINDOW_PX = 0.3, 3, 11


def subpixel_half_window_px(corners_px: np.ndarray, inner_corners: tuple[int, int]) -> int:
    """Half-size of ``cv2.cornerSubPix``'s window for these detected corners ((P, 2), row by row):
    0.3 of the smallest distance between neighbouring corners, within 3..11 px."""
    columns, rows = inner_corners
    grid = np.asarray(corners_px, dtype=np.float64).reshape(rows, columns, 2)
    along_rows = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    along_columns = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    square_px = float(min(along_rows.min(), along_columns.min()))
    return int(np.clip(round(_WINDOW_FRACTION * square_px), _MIN_HALF_WINDOW_PX, _MAX_HALF_WINDOW_PX))


@dataclass(frozen=True)
class Chessboard:
    """A chessboard of ``inner_corners = (columns, rows)`` inner corners, squares of ``square_size_m``.

    Example: OpenCV's sample boards are ``Chessboard((9, 6), 0.030)``.
    """

    inner_corners: tuple[int, int]
    square_size_m: float

    def __post_init__(self) -> None:
        columns, rows = self.inner_corners
        if columns < 2 or rows < 2 or not self.square_size_m > 0:
            raise InvalidValueError(f"chessboard needs ≥ 2×2 inner corners and a positive square size, got {self.inner_corners}, {self.square_size_m}")

    @property
    def n_points(self) -> int:
        return self.inner_corners[0] * self.inner_corners[1]

    def object_points_m(self) -> np.ndarray:
        """(P, 3) float64 corners, metres, board frame, in OpenCV's detection order (row by row)."""
        columns, rows = self.inner_corners
        grid = np.mgrid[0:columns, 0:rows].T.reshape(-1, 2).astype(np.float64)
        return np.concatenate([grid * self.square_size_m, np.zeros((grid.shape[0], 1))], axis=1)

    def detect(self, image: np.ndarray) -> Optional[Detection]:
        """The inner corners (findChessboardCorners, refined by cornerSubPix), or ``None``."""
        import cv2

        gray = _gray(image)
        found, corners = cv2.findChessboardCorners(
            gray, tuple(self.inner_corners), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        )
        if not found:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
        half = subpixel_half_window_px(corners.reshape(-1, 2), self.inner_corners)
        corners = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), criteria)
        return np.arange(self.n_points, dtype=np.int64), corners.reshape(-1, 2).astype(np.float64)


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board: ``squares = (columns, rows)`` squares of ``square_size_m``, ArUco markers of
    ``marker_size_m`` from ``dictionary`` (a ``cv2.aruco`` name such as ``"DICT_4X4_50"``)."""

    squares: tuple[int, int]
    square_size_m: float
    marker_size_m: float
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        import cv2

        if self.squares[0] < 2 or self.squares[1] < 2 or not 0 < self.marker_size_m < self.square_size_m:
            raise InvalidValueError(f"ChArUco board needs ≥ 2×2 squares and 0 < marker < square size, got {self}")
        if not hasattr(cv2.aruco, self.dictionary):
            raise InvalidValueError(f"unknown ArUco dictionary {self.dictionary!r}; e.g. DICT_4X4_50, DICT_5X5_100")

    def cv_board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard``."""
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(tuple(self.squares), self.square_size_m, self.marker_size_m, dictionary)

    @property
    def n_points(self) -> int:
        return (self.squares[0] - 1) * (self.squares[1] - 1)

    def object_points_m(self) -> np.ndarray:
        """(P, 3) float64 ChArUco corners, metres, board frame, indexed by ChArUco id."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)

    def generate_image(self, size_px: tuple[int, int], *, margin_px: int = 0) -> np.ndarray:
        """The board drawn as an 8-bit grey image of ``size_px = (width, height)``."""
        return self.cv_board().generateImage(tuple(size_px), marginSize=margin_px)

    def detect(self, image: np.ndarray) -> Optional[Detection]:
        """The ChArUco corners found (``cv2.aruco.CharucoDetector``), or ``None`` under 4."""
        import cv2

        detector = cv2.aruco.CharucoDetector(self.cv_board())
        corners, ids, _, _ = detector.detectBoard(_gray(image))
        if ids is None or len(ids) < 4:
            return None
        return ids.reshape(-1).astype(np.int64), corners.reshape(-1, 2).astype(np.float64)


Board = Union[Chessboard, CharucoBoard]
