"""Type stub of the private native module (crates/armo-py). Users import ``armo``."""

from typing import Any, Callable, Optional, Sequence

import numpy as np

__version__: str

class Model:
    @staticmethod
    def load(path: Optional[str] = None) -> Model: ...
    @staticmethod
    def from_bytes(data: bytes, name: str = "<bytes>") -> Model: ...
    def write_glb(self, path: str) -> None: ...
    def with_keypoints_json(self, json: str) -> Model: ...
    def describe(self) -> dict[str, Any]: ...
    def pose(
        self,
        bone_scales: np.ndarray,
        rotvecs: np.ndarray,
        translations: np.ndarray,
        scale: float,
        *,
        vertices: bool = True,
        joints: bool = True,
        keypoints: bool = True,
        n_threads: Optional[int] = None,
    ) -> tuple[Optional[np.ndarray], Optional[np.ndarray], Optional[np.ndarray]]: ...
    def pose_vjp(
        self,
        bone_scales: np.ndarray,
        rotvecs: np.ndarray,
        translations: np.ndarray,
        scale: float,
        *,
        d_vertices: Optional[np.ndarray] = None,
        d_joints: Optional[np.ndarray] = None,
        d_keypoints: Optional[np.ndarray] = None,
        n_threads: Optional[int] = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]: ...
    def rotvecs_from_local_rotations(self, quaternions_xyzw: np.ndarray) -> np.ndarray: ...

#: names (C,), image sizes (C, 2) px, matrices (C, 3, 3), distortions (C, 8),
#: rotvecs camera-from-world (C, 3) rad, translations camera-from-world (C, 3) m.
CameraArrays = tuple[list[str], np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

def project_points(cameras: CameraArrays, points: np.ndarray, *, n_threads: Optional[int] = None) -> np.ndarray: ...
def triangulate(
    cameras: CameraArrays,
    observations: np.ndarray,
    *,
    threshold_px: float,
    n_threads: Optional[int] = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

class Objective:
    def __init__(
        self,
        model: Model,
        cameras: CameraArrays,
        keypoints: np.ndarray,
        points: list[np.ndarray],
        weights: dict[str, float],
        *,
        n_threads: Optional[int] = None,
    ) -> None: ...
    def value_and_grad(
        self, bone_scales: np.ndarray, rotvecs: np.ndarray, translations: np.ndarray, scale: float
    ) -> tuple[float, dict[str, Any], np.ndarray, np.ndarray, float]: ...

def fit(
    model: Model,
    cameras: CameraArrays,
    keypoints: np.ndarray,
    points: list[np.ndarray],
    options: dict[str, Any],
    progress: Optional[Callable[[str, int], None]] = None,
) -> dict[str, Any]: ...
def rasterize(
    vertices_in_camera: np.ndarray,
    faces: np.ndarray,
    object_ids: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    width: int,
    height: int,
    *,
    near_m: float = 1e-3,
    cull_back_faces: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
def nearest_on_mesh(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, *, n_threads: Optional[int] = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
def knn(
    points: np.ndarray, queries: np.ndarray, k: int, *, n_threads: Optional[int] = None
) -> tuple[np.ndarray, np.ndarray]: ...
def mean_neighbour_distances(points: np.ndarray, k: int, *, n_threads: Optional[int] = None) -> np.ndarray: ...
def statistical_outlier_inliers(
    points: np.ndarray,
    *,
    k: int = 20,
    std_ratio: Optional[float] = 2.0,
    max_mean_distance_m: Optional[float] = None,
    n_threads: Optional[int] = None,
) -> np.ndarray: ...
def crop_box(points: np.ndarray, min_m: Sequence[float], max_m: Sequence[float]) -> np.ndarray: ...
def voxel_downsample(
    points: np.ndarray, voxel_m: float, *, max_points: Optional[int] = None, n_threads: Optional[int] = None
) -> tuple[np.ndarray, np.ndarray, float]: ...

# The steps of the fit, one by one (crates/armo-py/src/fit_steps.rs).
class CancelToken:
    def __init__(self) -> None: ...
    def cancel(self) -> None: ...
    @property
    def cancelled(self) -> bool: ...

def shape_frame_subset(n_frames: int, count: int, seed: int) -> list[int]: ...
def pose_batches(n_frames: int, batch_size: int, overlap: int) -> list[tuple[int, int, int, int]]: ...
def initial_frame_roots(model: Model, cameras: tuple[Any, ...], keypoints: np.ndarray, options: dict[str, Any]) -> dict[str, np.ndarray]: ...
def initial_roots(root_rotvecs: np.ndarray, scales: np.ndarray, translations: np.ndarray) -> dict[str, Any]: ...
def fit_shape(
    model: Model, cameras: tuple[Any, ...], initial: dict[str, Any], shape_keypoints: np.ndarray, shape_points: list[np.ndarray],
    options: dict[str, Any], cancel: Optional[CancelToken] = None,
) -> dict[str, Any]: ...
def fit_pose_batch(
    model: Model, cameras: tuple[Any, ...], keypoints: np.ndarray, points: list[np.ndarray], warm_start: dict[str, Any],
    options: dict[str, Any], batch: int, first_frame: int, cancel: Optional[CancelToken] = None,
) -> dict[str, Any]: ...
def pose_warm_start(
    bone_scales: np.ndarray, scale: float, mean_pose: np.ndarray, initial_root_rotvecs: np.ndarray, initial_translations: np.ndarray
) -> dict[str, Any]: ...
def join_frames(
    ranges: list[tuple[int, int, int, int]], fitted: list[Optional[tuple[np.ndarray, np.ndarray]]], start: int, end: int,
    bone_scales: np.ndarray, scale: float,
) -> tuple[np.ndarray, np.ndarray]: ...
