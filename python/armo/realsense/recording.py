"""Playback of RealSense recordings (``.bag``, written by librealsense ≤ 2.57, or ``.db3``, ≥ 2.58).

A :class:`Recording` reads what the file holds about the device (serial number, streams,
intrinsics, extrinsics, depth scale) when it is opened, and decodes frames only while it is
iterated. Frames are delivered by librealsense's playback in non-real-time mode
(``set_real_time(False)``): playback waits for armo instead of dropping frames, so every frame of
the file is seen exactly once, in file order. Frames of one capture (same timestamp) are grouped
into a :class:`Frameset`; armo does not use librealsense's syncer, which may repeat or skip frames.

librealsense reads the file in a child process (:mod:`.playback_process`): a damaged recording
that would crash it or make it spin raises :class:`RecordingFileError` instead; ``.bag`` indexes
are checked before it sees them (:mod:`.bag_check`).

Units and frames:

- ``Frameset.timestamp_s`` is librealsense's frame timestamp in seconds (it reports milliseconds),
  in the domain given by ``timestamp_domain`` (``"global_time"``, ``"hardware_clock"`` or
  ``"system_time"``).
- ``Frameset.depth_m``: (H, W) float64, metres, ``raw * depth_scale``; 0 where the sensor has no depth.
- ``Recording.extrinsics[(a, b)]`` maps points from stream ``a``'s frame to stream ``b``'s:
  ``p_b = rotation @ p_a + translation_m`` (metres). librealsense stores these (and intrinsics and
  the depth scale) as float32; armo returns those float32 values widened to float64, unrounded.
"""

from __future__ import annotations

import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Optional, Union

import numpy as np

from armo.realsense._import import import_pyrealsense2, pyrealsense2_version
from armo.realsense._playback_worker import describe, stream_name
from armo.realsense.bag_check import BAG_MAGIC, check_bag
from armo.realsense.errors import RecordingFileError, RecordingNotFoundError, StreamNotFoundError
from armo.realsense.playback_process import PlaybackProcess

__all__ = ["Recording", "Frameset", "Frame", "StreamInfo", "Intrinsics", "Extrinsics", "stream_name"]

#: Pixel formats a frame may arrive in (``memoryview`` format codes) and their NumPy types.
_PIXEL_TYPES = {"B": np.uint8, "H": np.uint16, "b": np.int8, "h": np.int16, "I": np.uint32, "i": np.int32, "f": np.float32}


@dataclass(frozen=True)
class StreamInfo:
    """One video stream of a recording: ``width`` × ``height`` pixels at ``fps`` frames per second."""

    name: str
    kind: str
    index: int
    width: int
    height: int
    fps: int
    format: str


@dataclass(frozen=True)
class Intrinsics:
    """A stream's pinhole intrinsics as librealsense stores them (pixels).

    ``model`` is librealsense's distortion model (``"brown_conrady"``, ``"inverse_brown_conrady"``,
    ``"modified_brown_conrady"``, ``"none"``...) and ``coeffs`` its five coefficients; for
    ``brown_conrady`` they are OpenCV's ``k1, k2, p1, p2, k3``.
    """

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str
    coeffs: tuple[float, ...]

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 ``[[fx, 0, ppx], [0, fy, ppy], [0, 0, 1]]``, pixels."""
        return np.array([[self.fx, 0.0, self.ppx], [0.0, self.fy, self.ppy], [0.0, 0.0, 1.0]])

    @property
    def distortion(self) -> np.ndarray:
        """(5,) float64 OpenCV ``k1, k2, p1, p2, k3``, for :class:`armo.Camera`.

        Raises :class:`RecordingFileError` for a model OpenCV's cannot express (an inverse or
        modified Brown–Conrady model with non-zero coefficients).
        """
        coeffs = np.array(self.coeffs, dtype=np.float64)
        if self.model in ("brown_conrady", "none") or not np.any(coeffs):
            return coeffs if self.model == "brown_conrady" else np.zeros(5)
        raise RecordingFileError(
            f"distortion model {self.model!r} with coefficients {list(self.coeffs)} has no OpenCV equivalent; "
            "armo.Camera needs brown_conrady (OpenCV's k1, k2, p1, p2, k3) or zero coefficients"
        )


@dataclass(frozen=True)
class Extrinsics:
    """A rigid transform between two streams' frames: ``p_to = rotation @ p_from + translation_m``.

    Attributes:
        rotation: (3, 3) float64 rotation matrix.
        translation_m: (3,) float64, metres.
    """

    rotation: np.ndarray
    translation_m: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) points in the ``from`` frame → (..., 3) in the ``to`` frame, metres."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation_m


@dataclass(frozen=True)
class Frame:
    """One image of one stream. ``data``: (H, W) uint16 raw depth units, or (H, W) uint8 infrared."""

    stream: str
    frame_number: int
    timestamp_s: float
    timestamp_domain: str
    data: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class Frameset:
    """The frames of one capture of one device (the streams that share a timestamp).

    A stream whose frame was dropped is absent from ``frames``; asking for it raises
    :class:`StreamNotFoundError`.
    """

    frames: Mapping[str, Frame]
    depth_scale: Optional[float] = None

    @property
    def _first(self) -> Frame:
        return self.frames["depth"] if "depth" in self.frames else next(iter(self.frames.values()))

    @property
    def frame_number(self) -> int:
        """The depth frame's number (the first stream's when depth is absent)."""
        return self._first.frame_number

    @property
    def timestamp_s(self) -> float:
        """Seconds, in :attr:`timestamp_domain`."""
        return self._first.timestamp_s

    @property
    def timestamp_domain(self) -> str:
        """``"global_time"``, ``"hardware_clock"`` or ``"system_time"``."""
        return self._first.timestamp_domain

    @property
    def streams(self) -> tuple[str, ...]:
        """Names of the streams present in this frame set."""
        return tuple(self.frames)

    def __contains__(self, stream: object) -> bool:
        return stream in self.frames

    def __getitem__(self, stream: str) -> np.ndarray:
        """The image of ``stream``, as recorded (depth in raw units)."""
        try:
            return self.frames[stream].data
        except KeyError:
            raise StreamNotFoundError(
                f"frame {self.frame_number} at {self.timestamp_s:.6f} s has no {stream!r} frame "
                f"(dropped or not recorded); it holds {list(self.frames)}"
            ) from None

    @property
    def depth_raw(self) -> np.ndarray:
        """(H, W) uint16 depth in the sensor's units (see :attr:`Recording.depth_scale`)."""
        return self["depth"]

    @property
    def depth_m(self) -> np.ndarray:
        """(H, W) float64 depth, metres; 0 where the sensor measured nothing."""
        raw = self.depth_raw
        if self.depth_scale is None:
            raise RecordingFileError("the recording has no depth scale; use depth_raw")
        return raw.astype(np.float64) * self.depth_scale

    def infrared(self, index: int = 1) -> np.ndarray:
        """(H, W) uint8 image of infrared imager ``index`` (1: left, 2: right)."""
        return self[stream_name("infrared", int(index))]


#: The first bytes of a SQLite database, which a ``.db3`` recording is.
_SQLITE_MAGIC = b"SQLite format 3\x00"


def _check_db3(path: Path) -> None:
    """librealsense spins forever on a topic name that is not UTF-8, which SQLite reports at once
    (as it does a file that is not a database); :class:`RecordingFileError` if it does."""
    try:
        connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            connection.execute("SELECT name, type FROM topics").fetchall()
        finally:
            connection.close()
    except sqlite3.Error as error:
        raise RecordingFileError(f"{str(path)!r}: not a readable .db3 recording (SQLite: {error})") from None


def _db3_frame_counts(path: Path) -> Optional[dict[str, int]]:
    """Images per stream of a ``.db3`` recording, counted from its message index without decoding."""
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as connection:
            rows = connection.execute(
                "SELECT t.name, COUNT(m.id) FROM topics t JOIN messages m ON m.topic_id = t.id "
                "WHERE t.name LIKE '/device_0/sensor_%/%/image/data%' GROUP BY t.name"
            ).fetchall()
    except sqlite3.Error:
        return None
    counts: dict[str, int] = {}
    for topic, count in rows:
        # /device_0/sensor_0/Infrared_1/image/data/compressed
        label = topic.split("/")[3]
        kind, _, index = label.rpartition("_")
        if not (index.isascii() and index.isdigit()):
            continue
        counts[stream_name(kind.lower(), int(index))] = int(count)
    return counts


@dataclass(frozen=True)
class DeviceDescription:
    """What a RealSense device (live or played back) says about itself and its streams.

    Attributes:
        serial, device_name: from the device's camera info ("" when absent).
        depth_scale: metres per depth unit, or None without a depth sensor.
        streams, intrinsics: by stream name ("depth", "infrared_1", ...).
        extrinsics: ``(from, to)`` → transform with ``p_to = rotation @ p_from + translation_m``.
    """

    serial: str
    device_name: str
    depth_scale: Optional[float]
    streams: Mapping[str, StreamInfo]
    intrinsics: Mapping[str, Intrinsics]
    extrinsics: Mapping[tuple[str, str], Extrinsics]

    def camera_group(self, *, where: str = "the device") -> Any:
        """The infrared imagers as an :class:`armo.CameraGroup`; world = the depth sensor's frame.

        Cameras are named ``"<serial>_infrared_<index>"``.
        """
        from armo.cameras import Camera, CameraGroup, _rotvec_from_rotation

        cameras = []
        for name, info in self.streams.items():
            if info.kind != "infrared":
                continue
            transform = self.extrinsics.get(("depth", name))
            if transform is None:
                raise RecordingFileError(f"{where}: no extrinsics from 'depth' to {name!r}; streams {list(self.streams)}")
            camera_name = f"{self.serial}_{name}" if self.serial else name
            intr = self.intrinsics[name]
            cameras.append(
                Camera(
                    name=camera_name,
                    image_size_px=(intr.width, intr.height),
                    matrix=intr.matrix,
                    distortion=intr.distortion,
                    rotvec_camera_from_world=_rotvec_from_rotation(transform.rotation, camera_name),
                    translation_camera_from_world_m=transform.translation_m,
                )
            )
        if not cameras:
            raise RecordingFileError(f"{where} has no infrared stream; streams {list(self.streams)}")
        return CameraGroup(cameras, metadata={"serial": self.serial, "world": "depth sensor frame"})


def describe_device(
    rs: Any, device: Any, *, width: Optional[int] = None, height: Optional[int] = None, fps: Optional[int] = None
) -> DeviceDescription:
    """Streams, intrinsics, depth scale and sensor-to-sensor extrinsics of a ``rs.device``.

    A recording has one profile per stream; a connected device offers many, so ``width``,
    ``height`` and ``fps`` pick the ones to describe (the first match per stream wins).
    """
    return _description(describe(rs, device, width=width, height=height, fps=fps))


def _description(plain: dict) -> DeviceDescription:
    """A :class:`DeviceDescription` from :func:`._playback_worker.describe`'s plain values."""
    streams = {name: StreamInfo(name, *values) for name, values in plain["streams"].items()}
    intrinsics = {
        name: Intrinsics(width, height, fx, fy, ppx, ppy, model, tuple(coeffs))
        for name, (width, height, fx, fy, ppx, ppy, model, coeffs) in plain["intrinsics"].items()
    }
    extrinsics = {
        # librealsense stores the rotation column-major
        (a, b): Extrinsics(np.array(rotation, dtype=np.float64).reshape(3, 3).T, np.array(translation, dtype=np.float64))
        for a, b, rotation, translation in plain["extrinsics"]
    }
    return DeviceDescription(plain["serial"], plain["device_name"], plain["depth_scale"], streams, intrinsics, extrinsics)


def connected_device_description(serial: Optional[str] = None, *, width: int = 640, height: int = 480, fps: int = 60) -> DeviceDescription:
    """The :class:`DeviceDescription` of a connected device (the first one, or ``serial``),
    for its streams at ``width`` × ``height`` and ``fps``; ``.camera_group()`` gives its IR
    imagers as an :class:`armo.CameraGroup`.

    Raises:
        NoDeviceError: no (matching) device is connected.
    """
    from armo.realsense.errors import NoDeviceError

    rs = import_pyrealsense2()
    for device in rs.context().query_devices():
        if serial is None or device.get_info(rs.camera_info.serial_number) == serial:
            return describe_device(rs, device, width=width, height=height, fps=fps)
    raise NoDeviceError("no RealSense device found" + (f" with serial {serial}" if serial else "") + "; connect a D435 by USB 3")


class Recording:
    """A RealSense recording opened for playback.

    Attributes:
        path: the file.
        serial: the device's serial number ('' if the file does not say).
        device_name: e.g. ``"Intel RealSense D435"`` ('' if the file does not say).
        streams: stream name → :class:`StreamInfo`, for the depth, infrared and color streams.
        intrinsics: stream name → :class:`Intrinsics`.
        extrinsics: ``(from, to)`` → :class:`Extrinsics`, for every ordered pair of streams.
        depth_scale: metres per depth unit (``None`` without a depth sensor).
        frame_counts: stream name → frames in the file, where the file's index tells it without
            decoding (``.db3``); ``None`` otherwise (``.bag``).

    Iterating yields :class:`Frameset` objects in file order; each ``for`` starts from the
    beginning. Use it as a context manager or call :meth:`close`.

    Example::

        with armo.realsense.Recording("1234567890.db3") as recording:
            cameras = recording.camera_group()
            for frames in recording:
                depth = frames.depth_m          # (H, W) float64, metres
                left = frames.infrared(1)        # (H, W) uint8
    """

    def __init__(self, path: Union[str, Path]) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise RecordingNotFoundError(f"RealSense recording {str(self.path)!r} does not exist")
        import_pyrealsense2()  # here, for its message when the package or libusb is missing
        with open(self.path, "rb") as file:
            head = file.read(16)
        if self.path.suffix.lower() == ".bag" or head.startswith(BAG_MAGIC[:7]):
            check_bag(self.path)  # rosbag trusts the file's index: see bag_check
        elif head.startswith(_SQLITE_MAGIC):
            _check_db3(self.path)
        with PlaybackProcess(self.path, "describe") as process:  # librealsense may crash: see playback_process
            header, _ = process.next()
        _raise_if_error(self.path, header)
        self.duration_s = float(header["duration_s"])
        description = _description(header["description"])
        if not description.streams:
            raise RecordingFileError(f"RealSense recording {str(self.path)!r} holds no depth, infrared or color stream")
        self.serial = description.serial
        self.device_name = description.device_name
        self.depth_scale: Optional[float] = description.depth_scale
        self.streams: Mapping[str, StreamInfo] = description.streams
        self.intrinsics: Mapping[str, Intrinsics] = description.intrinsics
        self.extrinsics: Mapping[tuple[str, str], Extrinsics] = description.extrinsics
        self._description = description
        self.frame_counts = _db3_frame_counts(self.path) if self.path.suffix == ".db3" else None
        self._closed = False
        self._active: Optional[_Pass] = None

    def __len__(self) -> int:
        """Frames of the stream with the most frames; only for files that index them (``.db3``)."""
        if not self.frame_counts:
            raise TypeError(f"{str(self.path)!r}: the frame count of a {self.path.suffix} recording is not known without reading it")
        return max(self.frame_counts.values())

    @property
    def period_s(self) -> float:
        """Seconds between frames at the recording's highest frame rate."""
        return 1.0 / max(info.fps for info in self.streams.values())

    def camera_group(self) -> Any:
        """The infrared imagers as an :class:`armo.CameraGroup`; world = this device's depth frame.

        Cameras are named ``"<serial>_infrared_<index>"``. Needs the depth stream and the
        depth-to-infrared extrinsics in the file.
        """
        return self._description.camera_group(where=repr(str(self.path)))

    def __iter__(self) -> Iterator[Frameset]:
        if self._closed:
            raise RecordingFileError(f"RealSense recording {str(self.path)!r} is closed")
        if self._active is not None:
            self._active.stop()
        playback = _Pass(self)
        self._active = playback
        try:
            yield from playback.framesets()
        finally:
            playback.stop()
            if self._active is playback:
                self._active = None

    def close(self) -> None:
        """Stops any playback in progress; the metadata stays readable."""
        if self._active is not None:
            self._active.stop()
            self._active = None
        self._closed = True

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Recording({str(self.path)!r}, serial={self.serial!r}, streams={list(self.streams)})"


def _raise_if_error(path: Path, header: dict) -> None:
    """A :class:`RecordingFileError` for the child's ``error`` message (librealsense refused the file)."""
    if header.get("kind") == "error":
        raise RecordingFileError(
            f"{str(path)!r} is not a RealSense recording librealsense {pyrealsense2_version()} can read "
            f"(.bag or .db3): {header.get('message')}"
        )


class _Pass:
    """One playback of the file from its start, in a child process (:class:`PlaybackProcess`)."""

    def __init__(self, recording: Recording) -> None:
        self._recording = recording
        self._process = PlaybackProcess(recording.path, "play")

    def _frame(self, header: dict, pixels: bytes) -> Frame:
        shape = tuple(int(n) for n in header["shape"])
        dtype = _PIXEL_TYPES.get(header["format"])
        if dtype is None or int(np.prod(shape)) * np.dtype(dtype).itemsize != len(pixels):
            raise RecordingFileError(
                f"{str(self._recording.path)!r}: a {header['stream_kind']} frame of format {header['format']!r}, "
                f"shape {shape} and {len(pixels)} bytes cannot be read"
            )
        return Frame(
            stream=stream_name(header["stream_kind"], int(header["index"])),
            frame_number=int(header["frame_number"]),
            timestamp_s=float(header["timestamp_ms"]) / 1000.0,
            timestamp_domain=str(header["domain"]),
            data=np.frombuffer(pixels, dtype=dtype).reshape(shape),  # read-only: the bytes are immutable
        )

    def framesets(self) -> Iterator[Frameset]:
        scale = self._recording.depth_scale
        group: dict[str, Frame] = {}
        while True:
            header, pixels = self._process.next()
            _raise_if_error(self._recording.path, header)
            if header.get("kind") != "frame":
                break
            group = yield from self._add(group, self._frame(header, pixels), scale)
        if group:
            yield Frameset(group, scale)

    @staticmethod
    def _add(group: dict[str, Frame], item: Frame, scale: Optional[float]) -> Iterator[Frameset]:
        if group:
            first = next(iter(group.values()))
            if item.stream in group or item.timestamp_s != first.timestamp_s or item.timestamp_domain != first.timestamp_domain:
                yield Frameset(group, scale)
                group = {}
        group[item.stream] = item
        return group  # type: ignore[return-value]

    def stop(self) -> None:
        self._process.close()
