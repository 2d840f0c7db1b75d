"""The child process that runs librealsense on a recording (see :mod:`.playback_process`).

librealsense trusts a recording's contents: a damaged ``.bag`` or ``.db3`` can make it read out
of bounds (a segmentation fault) or spin forever, in ``load_device`` or in its playback thread.
This process takes that risk instead of the caller's interpreter. It is started as
``python -P _playback_worker.py describe|play PATH`` and imports pyrealsense2 and the standard
library only (no armo, no NumPy), so it starts in about 0.1 s.

It writes messages to stdout, each a JSON header and a binary payload, both prefixed by their
4-byte little-endian length (``_send``):

- ``{"kind": "description", "description": ..., "duration_s": ...}``: :func:`describe` of the file;
- ``{"kind": "frame", "stream_kind", "index", "frame_number", "timestamp_ms", "domain", "format",
  "shape"}`` with the pixels as payload, in file order (non-real-time playback: it waits for the
  reader, so no frame is dropped);
- ``{"kind": "end"}`` after the last frame, or ``{"kind": "error", "message": ...}`` when
  librealsense raises.

:func:`describe` also serves live devices (``armo.realsense.describe_device``), so a device and
its recording are described by the same code.
"""

from __future__ import annotations

import json
import os
import queue
import struct
import sys
from typing import Any, Optional

#: Stream kinds read from a recording (motion and pose streams are skipped).
VIDEO_KINDS = ("depth", "infrared", "color")
#: Frames decoded ahead of the reader; librealsense's playback waits when the queue is full.
QUEUE_FRAMES = 32
#: Names the folder the parent imported pyrealsense2 from, for a child that cannot find it.
PYREALSENSE2_FOLDER_VARIABLE = "ARMO_PYREALSENSE2_FOLDER"


def enum_name(value: Any) -> str:
    """``"depth"`` for ``rs.stream.depth``."""
    return str(value).rsplit(".", 1)[-1]


def stream_name(kind: str, index: int) -> str:
    """armo's name of a stream: ``"depth"``, ``"color"``, ``"infrared_1"``, ``"infrared_2"``...

    Infrared streams always carry their index (librealsense numbers the left imager 1 and the
    right 2); other kinds carry it only when it is not 0.
    """
    if kind == "infrared" or index != 0:
        return f"{kind}_{index}"
    return kind


def describe(rs: Any, device: Any, *, width: Optional[int] = None, height: Optional[int] = None, fps: Optional[int] = None) -> dict:
    """What ``device`` says about itself, as JSON-able values (``recording.describe_device`` turns
    them into a ``DeviceDescription``): serial, name, depth scale, and per video stream its
    profile and intrinsics; extrinsics for every ordered pair of streams the device relates, as
    librealsense stores them (rotation column-major, 9 floats; translation in metres).

    A recording has one profile per stream; a connected device offers many, so ``width``,
    ``height`` and ``fps`` pick the ones to describe (the first match per stream wins).
    """
    info = rs.camera_info
    serial = device.get_info(info.serial_number) if device.supports(info.serial_number) else ""
    device_name = device.get_info(info.name) if device.supports(info.name) else ""
    depth_scale: Optional[float] = None
    streams: dict[str, list] = {}
    intrinsics: dict[str, list] = {}
    profiles: dict[str, Any] = {}
    filtered = (width, height, fps) != (None, None, None)
    for sensor in device.query_sensors():
        if sensor.is_depth_sensor() and depth_scale is None:
            depth_scale = float(sensor.as_depth_sensor().get_depth_scale())
        for profile in sensor.get_stream_profiles():
            kind = enum_name(profile.stream_type())
            if kind not in VIDEO_KINDS or not profile.is_video_stream_profile():
                continue
            video = profile.as_video_stream_profile()
            if filtered and (
                (width is not None and video.width() != width)
                or (height is not None and video.height() != height)
                or (fps is not None and profile.fps() != fps)
            ):
                continue
            name = stream_name(kind, profile.stream_index())
            if name in streams and filtered:
                continue
            intr = video.get_intrinsics()
            streams[name] = [kind, profile.stream_index(), video.width(), video.height(), profile.fps(), enum_name(profile.format())]
            intrinsics[name] = [
                intr.width, intr.height, float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy),
                enum_name(intr.model), [float(c) for c in intr.coeffs],
            ]
            profiles[name] = profile
    extrinsics = []
    for a, profile_a in profiles.items():
        for b, profile_b in profiles.items():
            try:
                e = profile_a.get_extrinsics_to(profile_b)
            except RuntimeError:
                continue  # the device does not relate these two streams
            extrinsics.append([a, b, [float(v) for v in e.rotation], [float(v) for v in e.translation]])
    return {
        "serial": serial,
        "device_name": device_name,
        "depth_scale": depth_scale,
        "streams": streams,
        "intrinsics": intrinsics,
        "extrinsics": extrinsics,
    }


def _send(header: dict, payload: bytes = b"") -> None:
    out = sys.stdout.buffer
    text = json.dumps(header).encode("utf-8")
    out.write(struct.pack("<I", len(text)) + text + struct.pack("<I", len(payload)))
    out.write(payload)
    out.flush()


def _load(rs: Any, path: str) -> tuple[Any, Any]:
    context = rs.context()
    device = context.load_device(path)
    device.as_playback().set_real_time(False)
    return device, context


def _play(rs: Any, path: str) -> None:
    """Sends every video frame of the file, in file order, then ``end``."""
    device, _context = _load(rs, path)
    frames: "queue.Queue[Optional[dict]]" = queue.Queue(maxsize=QUEUE_FRAMES)
    started = False

    def on_status(status: Any) -> None:
        if status == rs.playback_status.stopped and started:
            frames.put(None)

    def on_frame(frame: Any) -> None:
        profile = frame.get_profile()
        kind = enum_name(profile.stream_type())
        if kind not in VIDEO_KINDS:
            return
        pixels = memoryview(frame.get_data())
        frames.put({
            "kind": "frame",
            "stream_kind": kind,
            "index": profile.stream_index(),
            "frame_number": int(frame.get_frame_number()),
            "timestamp_ms": float(frame.get_timestamp()),
            "domain": enum_name(frame.get_frame_timestamp_domain()),
            "format": pixels.format.lstrip("@="),
            "shape": list(pixels.shape),
            "pixels": pixels.tobytes(),
        })

    device.as_playback().set_status_changed_callback(on_status)
    sensors = []
    for sensor in device.query_sensors():
        profiles = [p for p in sensor.get_stream_profiles() if enum_name(p.stream_type()) in VIDEO_KINDS]
        if profiles:
            sensor.open(profiles)
            sensors.append(sensor)
    started = True
    for sensor in sensors:
        sensor.start(on_frame)
    while True:
        item = frames.get()
        if item is None:
            while True:  # frames delivered on another thread just before the end
                try:
                    item = frames.get(timeout=0.02)
                except queue.Empty:
                    break
                if item is not None:
                    _send(item, item.pop("pixels"))
            break
        _send(item, item.pop("pixels"))
    _send({"kind": "end"})
    for sensor in sensors:
        for step in (sensor.stop, sensor.close):
            try:
                step()
            except RuntimeError:
                pass


def main(argv: list[str]) -> int:
    mode, path = argv
    try:
        try:
            import pyrealsense2 as rs
        except ImportError:
            sys.path.append(os.environ.get(PYREALSENSE2_FOLDER_VARIABLE, ""))
            import pyrealsense2 as rs

        if mode == "describe":
            device, _context = _load(rs, path)
            duration_s = device.as_playback().get_duration().total_seconds()
            _send({"kind": "description", "description": describe(rs, device), "duration_s": duration_s})
        else:
            _play(rs, path)
    except (RuntimeError, ImportError) as error:
        _send({"kind": "error", "message": f"{type(error).__name__}: {error}" if isinstance(error, ImportError) else str(error)})
    return 0


if __name__ == "__main__":
    status = main(sys.argv[1:])
    sys.stdout.flush()
    os._exit(status)  # skip librealsense's teardown: its destructors have nothing left to do for us
