"""Genuine RealSense recordings for tests, written by librealsense's own recorder.

A ``software_device`` stands in for a D435's stereo module (depth z16, infrared 1 and 2 y8) and
``rs.recorder`` writes what it streams, so the files are what librealsense itself produces: a
``.db3`` with pyrealsense2 ≥ 2.58, a ``.bag`` with ≤ 2.57. Every value is known: pixels follow
:func:`depth_pattern` and :func:`infrared_pattern`, frame ``i`` has number ``FIRST_FRAME_NUMBER + i``
and timestamp ``start_ms + i * 1000 / fps``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np

WIDTH, HEIGHT = 64, 48
FPS = 60
DEPTH_UNITS = 1e-4
FIRST_FRAME_NUMBER = 100
SERIAL = "123456789012"


def depth_pattern(i: int) -> np.ndarray:
    """(H, W) uint16 raw depth of frame ``i``: 2000 + 10 i + 3 x + y units."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    return (2000 + 10 * i + 3 * x + y).astype(np.uint16)


def infrared_pattern(i: int, index: int) -> np.ndarray:
    """(H, W) uint8 image of imager ``index`` in frame ``i``."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    return ((x * index + 2 * y + 5 * i + 40 * index) % 256).astype(np.uint8)


def rotation_about_y(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class RecordingSpec:
    """What a written recording holds; ``dropped`` maps a stream to the frame indices left out."""

    n_frames: int = 30
    start_ms: float = 5000.0
    fps: int = FPS
    serial: str = SERIAL
    domain: str = "global_time"
    dropped: Mapping[str, frozenset[int]] = field(default_factory=dict)
    #: depth_from_infrared_2 (p_depth = R p_ir2 + t); infrared_1 coincides with depth, as on a D435
    rotation_depth_from_infrared_2: np.ndarray = field(default_factory=lambda: rotation_about_y(0.1))
    translation_depth_from_infrared_2_m: tuple[float, float, float] = (-0.05, 0.001, 0.002)

    def intrinsics(self, stream: str) -> dict:
        k = {"depth": 0, "infrared_1": 1, "infrared_2": 2}[stream]
        return {
            "fx": 60.0 + k, "fy": 61.5 + k, "ppx": 31.5 - k, "ppy": 23.25 + k,
            "coeffs": [0.125, -0.25, 0.0, 0.0, 0.0] if k == 2 else [0.0] * 5,
        }

    def timestamp_ms(self, i: int) -> float:
        return self.start_ms + i * 1000.0 / self.fps

    def frames_of(self, stream: str) -> list[int]:
        return [i for i in range(self.n_frames) if i not in self.dropped.get(stream, frozenset())]


def software_device(spec: RecordingSpec = RecordingSpec()):
    """A live ``rs.software_device`` with ``spec``'s streams and extrinsics: ``(device, sensor, profiles)``."""
    import pyrealsense2 as rs

    device = rs.software_device()
    device.register_info(rs.camera_info.serial_number, spec.serial)
    device.register_info(rs.camera_info.name, "Intel RealSense D435")
    sensor = device.add_sensor("Stereo Module")

    def add(kind, index, uid, fmt, bpp, name):
        intr = rs.intrinsics()
        intr.width, intr.height = WIDTH, HEIGHT
        values = spec.intrinsics(name)
        intr.fx, intr.fy, intr.ppx, intr.ppy = values["fx"], values["fy"], values["ppx"], values["ppy"]
        intr.model = rs.distortion.brown_conrady
        intr.coeffs = values["coeffs"]
        stream = rs.video_stream()
        stream.type, stream.index, stream.uid = kind, index, uid
        stream.width, stream.height, stream.fps, stream.bpp, stream.fmt = WIDTH, HEIGHT, spec.fps, bpp, fmt
        stream.intrinsics = intr
        return sensor.add_video_stream(stream)

    profiles = {
        "depth": add(rs.stream.depth, 0, 0, rs.format.z16, 2, "depth"),
        "infrared_1": add(rs.stream.infrared, 1, 1, rs.format.y8, 1, "infrared_1"),
        "infrared_2": add(rs.stream.infrared, 2, 2, rs.format.y8, 1, "infrared_2"),
    }
    sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)
    identity = rs.extrinsics()
    identity.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    identity.translation = [0.0, 0.0, 0.0]
    profiles["infrared_1"].register_extrinsics_to(profiles["depth"], identity)
    to_depth = rs.extrinsics()
    to_depth.rotation = [float(v) for v in np.asarray(spec.rotation_depth_from_infrared_2).flatten(order="F")]  # column-major
    to_depth.translation = list(spec.translation_depth_from_infrared_2_m)
    profiles["infrared_2"].register_extrinsics_to(profiles["depth"], to_depth)
    return device, sensor, profiles


def write_recording(path: Path, spec: RecordingSpec = RecordingSpec(), *,
                    infrared: Callable[[int, int], np.ndarray] = infrared_pattern) -> Path:
    """Writes ``spec`` as a recording at ``path`` (``.db3`` or ``.bag``, as the library demands);
    ``infrared(i, index)`` makes imager ``index``'s (H, W) uint8 image of frame ``i``."""
    import pyrealsense2 as rs

    device, sensor, profiles = software_device(spec)
    recorder = rs.recorder(str(path), device)
    sensor.open(list(profiles.values()))
    sensor.start(lambda frame: None)
    domain = getattr(rs.timestamp_domain, spec.domain)
    for i in range(spec.n_frames):
        for name, profile in profiles.items():
            if i in spec.dropped.get(name, frozenset()):
                continue
            pixels = depth_pattern(i) if name == "depth" else infrared(i, int(name[-1]))
            frame = rs.software_video_frame()
            frame.pixels = pixels
            frame.bpp = pixels.itemsize
            frame.stride = WIDTH * pixels.itemsize
            frame.timestamp = spec.timestamp_ms(i)
            frame.domain = domain
            frame.frame_number = FIRST_FRAME_NUMBER + i
            frame.profile = profile.as_video_stream_profile()
            frame.depth_units = DEPTH_UNITS
            sensor.on_video_frame(frame)
    sensor.stop()
    sensor.close()
    del recorder  # closes the file
    return path


def recording_suffix() -> str:
    """The suffix the installed recorder writes: ``.db3`` from librealsense 2.58, ``.bag`` before."""
    from importlib.metadata import version

    major, minor = (int(p) for p in version("pyrealsense2").split(".")[:2])
    return ".db3" if (major, minor) >= (2, 58) else ".bag"


def drop(streams: Iterable[str], frames: Iterable[int]) -> dict[str, frozenset[int]]:
    frames = frozenset(frames)
    return {s: frames for s in streams}
