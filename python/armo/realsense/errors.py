"""Errors of :mod:`armo.realsense`; every one is an :class:`armo.ArmoError`."""

from __future__ import annotations

from armo.errors import ArmoError

__all__ = [
    "RealSenseUnavailableError",
    "RecordingFileError",
    "RecordingNotFoundError",
    "StreamNotFoundError",
    "NoDeviceError",
    "ClockMismatchError",
]


class RealSenseUnavailableError(ArmoError, ImportError):
    """pyrealsense2, or the system library it loads (libusb), is missing; the message says how to install it."""


class RecordingFileError(ArmoError, ValueError):
    """A file that is not a RealSense recording (``.bag`` or ``.db3``) or lacks what armo needs."""


class RecordingNotFoundError(RecordingFileError, FileNotFoundError):
    """A recording file does not exist."""


class StreamNotFoundError(ArmoError, KeyError):
    """A stream (``"depth"``, ``"infrared_1"``...) that a recording or a frame set does not hold."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class NoDeviceError(ArmoError):
    """No RealSense device is connected (or none that matches the request)."""


class ClockMismatchError(ArmoError, ValueError):
    """Recordings whose timestamps come from unrelated clocks and cannot be matched by time."""
