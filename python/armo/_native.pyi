"""Type stub of the private native module (crates/armo-py). Users import ``armo``."""

from typing import Any, Optional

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

def project_points(
    names: list[str],
    image_sizes_px: np.ndarray,
    matrices: np.ndarray,
    distortions: np.ndarray,
    rotvecs_camera_from_world: np.ndarray,
    translations_camera_from_world_m: np.ndarray,
    points: np.ndarray,
    *,
    n_threads: Optional[int] = None,
) -> np.ndarray: ...
def triangulate(
    names: list[str],
    image_sizes_px: np.ndarray,
    matrices: np.ndarray,
    distortions: np.ndarray,
    rotvecs_camera_from_world: np.ndarray,
    translations_camera_from_world_m: np.ndarray,
    observations: np.ndarray,
    *,
    threshold_px: float,
    n_threads: Optional[int] = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...
