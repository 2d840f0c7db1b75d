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
