"""Errors of the overlays: inputs that do not fit together, sources that cannot be read."""

from __future__ import annotations

from armo.errors import ArmoError

__all__ = ["OverlayInputError", "OverlaySourceNotFoundError"]


class OverlayInputError(ArmoError, ValueError):
    """Overlay inputs that do not fit together: a camera the results lack (the message lists their
    cameras), an image whose size is not the camera's, a source that lacks requested frames or
    cannot be decoded, an unknown style or stream."""


class OverlaySourceNotFoundError(OverlayInputError, FileNotFoundError):
    """A video or recording given as a frame source does not exist."""
