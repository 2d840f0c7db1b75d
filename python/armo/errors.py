"""Exceptions raised by armo. Every error on user input is an :class:`ArmoError`."""

from __future__ import annotations

__all__ = [
    "ArmoError",
    "ModelFileError",
    "ModelNotFoundError",
    "InvalidModelError",
    "ShapeError",
    "InvalidValueError",
    "FitDivergedError",
    "CalibrationFileError",
    "CalibrationFileNotFoundError",
    "CalibrationError",
    "MissingDependencyError",
    "UnitWarning",
    "FitConvergenceWarning",
    "KeypointFileError",
    "KeypointFileNotFoundError",
    "KeypointMapError",
    "CloudFileError",
    "CloudFileNotFoundError",
    "DetectorModelError",
    "DetectorInputError",
]


class ArmoError(Exception):
    """Base class of armo's errors: the message says what was wrong, where, and what would be right."""


class ModelFileError(ArmoError):
    """A model file is not valid glTF, or lacks what armo needs (skin, positions, weights...)."""


class ModelNotFoundError(ModelFileError, FileNotFoundError):
    """A model file does not exist."""


class InvalidModelError(ArmoError):
    """A body model is inconsistent: its tree, weights, keypoints or bounds."""


class ShapeError(ArmoError, ValueError):
    """Arrays whose shapes do not agree with each other or with the model."""


class InvalidValueError(ArmoError, ValueError):
    """A value that is NaN, infinite or outside its allowed range."""


class FitDivergedError(ArmoError):
    """A fit whose loss stopped being finite; no result is returned. Lower the learning rates."""


class CalibrationFileError(ArmoError, ValueError):
    """A calibration file that cannot be read: bad syntax, a missing or malformed field (the
    message names the file and the field)."""


class CalibrationFileNotFoundError(CalibrationFileError, FileNotFoundError):
    """A calibration file (or an image folder or video given to calibrate) does not exist."""


class CalibrationError(ArmoError):
    """Calibrating a rig failed: too few board detections, cameras that share no view."""


class MissingDependencyError(ArmoError, ImportError):
    """An optional package a feature needs is not installed (the message says how to install it)."""


class CancelledError(ArmoError):
    """A long job stopped because its progress callback raised (or Ctrl-C was pressed)."""


class KeypointFileError(ArmoError, ValueError):
    """A 2D keypoint file (DeepLabCut, SLEAP, Lightning Pose, NWB, NumPy) that cannot be read, or
    files of several cameras that do not align; the message names the file and what was wrong."""


class KeypointFileNotFoundError(KeypointFileError, FileNotFoundError):
    """A keypoint file does not exist."""


class KeypointMapError(ArmoError, ValueError):
    """A keypoint map (tool's body-part names to the model's keypoints) that is malformed or does
    not fit the file or the model; the message lists the valid names."""


class CloudFileError(ArmoError, ValueError):
    """A point-cloud file (``armo.point_clouds.cloud_file``) that cannot be written or read: bad
    clouds or frame indices given to the writer, a file that is not an armo cloud file, is
    inconsistent or cut short, or frames a session needs that it lacks; the message names the file."""


class CloudFileNotFoundError(CloudFileError, FileNotFoundError):
    """A point-cloud file does not exist."""


class DetectorModelError(ArmoError, ValueError):
    """A keypoint and segmentation model (ONNX) that cannot be loaded or breaks the contract of
    docs/detector.md (inputs, outputs, metadata, keypoint names); the message names the model and
    what is wrong."""


class DetectorInputError(ArmoError, ValueError):
    """Images or detection files given to the detector that it cannot use (dtype, shape, sizes,
    a detections folder that does not match the run); the message says what was expected."""


class FitConvergenceWarning(UserWarning):
    """A fit that deserves a second look: a phase that ran to its iteration cap before its loss
    settled, bone scales or rotations at their bounds (:mod:`armo.convergence`); the message
    names the phase and setting, or the bone group, and the frames."""


class UnitWarning(UserWarning):
    """An input whose magnitudes suggest another unit than the one armo expects (metres), e.g.
    clouds in millimetres; the message says what was expected."""
