"""armo: articulated mesh reconstruction of laboratory mice from multi-camera video.

The public API::

    import armo
    model = armo.BodyModel.load()             # the default mouse
    params = model.rest_params(n_frames=10)   # armo.Params
    vertices, joints, keypoints = model.pose(params)

``import armo`` stays light: heavy optional modules (plots, cameras) import their own
dependencies when used.
"""

from armo.body_model import BodyModel, KeypointDefinition, PosedModel
from armo.cameras import Camera, CameraGroup
from armo.errors import (
    ArmoError,
    FitDivergedError,
    InvalidModelError,
    InvalidValueError,
    ModelFileError,
    ModelNotFoundError,
    ShapeError,
    UnitWarning,
)
from armo.detection import Detections, Detector
from armo.fitting import FitOptions, FitResult, LossHistory, Objective, ObjectiveValue, fit
from armo.keypoint_files import KeypointTable, read_keypoints
from armo.params import Params
from armo.results import Results, load_results
from armo.session import Session

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    # `armo.report(results, folder)` without importing matplotlib at `import armo`.
    if name == "report":
        import importlib

        return importlib.import_module("armo.report")
    raise AttributeError(f"module 'armo' has no attribute {name!r}")

__all__ = [
    "Detections",
    "Detector",
    "ArmoError",
    "FitDivergedError",
    "FitOptions",
    "FitResult",
    "LossHistory",
    "Objective",
    "ObjectiveValue",
    "fit",
    "BodyModel",
    "Camera",
    "CameraGroup",
    "InvalidModelError",
    "InvalidValueError",
    "KeypointDefinition",
    "KeypointTable",
    "ModelFileError",
    "ModelNotFoundError",
    "Params",
    "PosedModel",
    "read_keypoints",
    "load_results",
    "Results",
    "Session",
    "ShapeError",
    "UnitWarning",
    "report",
]
