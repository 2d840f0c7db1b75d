"""Intel RealSense cameras: playback of recordings, frame matching across cameras, and recording.

``import armo.realsense`` does not import pyrealsense2; opening a recording or a device does, and
a missing package or system library (libusb) raises :class:`RealSenseUnavailableError` with the
command that installs it.

- :class:`Recording`: a ``.bag`` or ``.db3`` file: streams, intrinsics, extrinsics, depth scale,
  :meth:`Recording.camera_group`, and its frame sets in order.
- :func:`match_frames`: frame sets of several cameras matched by timestamp, drops reported.
- :func:`connected_device_description`: a connected device's streams, intrinsics, depth scale
  and sensor-to-sensor extrinsics (``.camera_group()``), as :meth:`Recording.camera_group` for a file.
- :func:`record`: record connected D435 cameras, one file per serial number (``armo-fit record``).
"""

from armo.realsense.errors import (
    ClockMismatchError,
    NoDeviceError,
    RealSenseUnavailableError,
    RecordingFileError,
    RecordingNotFoundError,
    StreamNotFoundError,
)
from armo.realsense.record import DeviceSettings, list_devices, plan_recording, record, recording_suffix
from armo.realsense.recording import (
    DeviceDescription,
    Extrinsics,
    Frame,
    Frameset,
    Intrinsics,
    Recording,
    StreamInfo,
    connected_device_description,
    describe_device,
    stream_name,
)
from armo.realsense.sync import DroppedFrame, FrameMatcher, MatchedFrames, match_frames

__all__ = [
    "Recording",
    "DeviceDescription",
    "connected_device_description",
    "describe_device",
    "Frameset",
    "Frame",
    "StreamInfo",
    "Intrinsics",
    "Extrinsics",
    "stream_name",
    "FrameMatcher",
    "MatchedFrames",
    "DroppedFrame",
    "match_frames",
    "DeviceSettings",
    "list_devices",
    "plan_recording",
    "record",
    "recording_suffix",
    "RealSenseUnavailableError",
    "RecordingFileError",
    "RecordingNotFoundError",
    "StreamNotFoundError",
    "NoDeviceError",
    "ClockMismatchError",
]
