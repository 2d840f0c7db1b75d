"""Frame sources: one camera's images with their recording frame numbers, for the overlays.

A source is iterated for ``(frame_number, image)`` pairs in increasing frame order; the
overlays match them to the fitted frames by frame number (``Results.frame_indices``) and skip
frames the results do not hold. Every source says what it is (``name``, for messages), its
frame rate when it knows it (``fps``) and, when it knows them without decoding, its frame
numbers (``frame_numbers``, so that missing frames are reported before any work).

- :class:`ArraySource`: a (T, H, W) or (T, H, W, 3) array.
- :class:`VideoSource`: a video file decoded by PyAV; frame numbers count decoded frames from 0
  (as DeepLabCut, SLEAP and the session's keypoint files count them).
- :class:`RecordingSource`: one stream of a RealSense recording (``infrared_1`` by default);
  frame numbers count the file's captures from 0 (as ``armo-fit pointcloud`` numbers a single
  recording's frames), or are librealsense's own frame numbers.
- :class:`SyntheticSource`: the scene of an :mod:`armo.synth` session rendered as a grey,
  depth-shaded image, a cheap stand-in camera image (a session made with ``images=True`` has
  infrared frames: give those as an :class:`ArraySource`).
- :func:`open_source`: the source of a path (a recording by its suffix, else a video).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, Optional, Protocol, Union

import numpy as np

from armo.overlays.errors import OverlayInputError, OverlaySourceNotFoundError

if TYPE_CHECKING:
    from armo.realsense import Recording
    from armo.synth import SyntheticSession

__all__ = ["FrameSource", "ArraySource", "VideoSource", "RecordingSource", "SyntheticSource", "open_source",
           "RECORDING_SUFFIXES"]

#: Suffixes :func:`open_source` reads as RealSense recordings.
RECORDING_SUFFIXES = (".bag", ".db3")
#: Streams of a recording a :class:`RecordingSource` can show.
RECORDING_STREAMS = ("infrared_1", "infrared_2", "color", "depth")

PathLike = Union[str, "os.PathLike[str]"]


class FrameSource(Protocol):
    """What the overlays need of a source of one camera's images."""

    #: what the source is, for messages ("video 'cam0.mp4'").
    name: str

    @property
    def fps(self) -> Optional[float]:
        """Frames per second, when the source knows it."""

    @property
    def frame_numbers(self) -> Optional[np.ndarray]:
        """(T,) int64 frame numbers the source holds, when known without decoding; else None."""

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        """``(frame_number, image)`` in increasing frame order; images (H, W) or (H, W, 3)."""


class ArraySource:
    """Images held in memory: ``images[i]`` is frame ``frame_numbers[i]``.

    Args:
        images: (T, H, W) grey or (T, H, W, 3) uint8 RGB (or a sequence of such images).
        frame_numbers: (T,) increasing int frame numbers (default ``first_frame_number + i``).
        fps: frames per second, if known.
    """

    def __init__(self, images: Any, *, frame_numbers: Optional[Any] = None, first_frame_number: int = 0,
                 fps: Optional[float] = None, name: str = "image array") -> None:
        self.images = images
        count = len(images)
        numbers = (np.arange(count, dtype=np.int64) + int(first_frame_number) if frame_numbers is None
                   else np.asarray(frame_numbers, dtype=np.int64))
        if numbers.shape != (count,):
            raise OverlayInputError(f"{name}: {numbers.shape[0] if numbers.ndim else 0} frame numbers for {count} images")
        if count > 1 and np.any(np.diff(numbers) <= 0):
            raise OverlayInputError(f"{name}: frame numbers must increase")
        self._numbers = numbers
        self._fps = fps
        self.name = name

    @property
    def fps(self) -> Optional[float]:
        return self._fps

    @property
    def frame_numbers(self) -> np.ndarray:
        return self._numbers

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        for number, image in zip(self._numbers, self.images):
            yield int(number), np.asarray(image)


class VideoSource:
    """A video file, decoded frame by frame with PyAV; frame ``i`` is the ``i``-th decoded frame.

    Args:
        path: the video (any container and codec FFmpeg reads).
        grey: deliver (H, W) uint8 grey images instead of (H, W, 3) RGB (infrared videos).

    Raises:
        OverlaySourceNotFoundError: the file does not exist.
        OverlayInputError: it holds no video stream FFmpeg can decode.
    """

    def __init__(self, path: PathLike, *, grey: bool = False) -> None:
        self.path = Path(path)
        self.name = f"video {str(self.path)!r}"
        self.grey = bool(grey)
        if not self.path.is_file():
            raise OverlaySourceNotFoundError(f"{self.name} does not exist")
        with self._open() as container:
            stream = container.streams.video[0]
            self._fps = float(stream.average_rate) if stream.average_rate else None
            self._count = int(stream.frames) if stream.frames else None
            self.width_px, self.height_px = int(stream.codec_context.width), int(stream.codec_context.height)

    def _open(self) -> Any:
        from armo.errors import MissingDependencyError
        from armo.optional import require

        av = require("av", "reading videos for overlays", MissingDependencyError, install="pip install av")
        try:
            container = av.open(str(self.path))
        except av.error.FFmpegError as error:
            raise OverlayInputError(f"{self.name} cannot be read as a video: {error}") from None
        if not container.streams.video:
            container.close()
            raise OverlayInputError(f"{self.name} holds no video stream")
        return container

    @property
    def fps(self) -> Optional[float]:
        """The stream's average frame rate."""
        return self._fps

    @property
    def frame_numbers(self) -> Optional[np.ndarray]:
        """0..n−1 when the container states its frame count n, else None."""
        return None if self._count is None else np.arange(self._count, dtype=np.int64)

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        import av

        with self._open() as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            try:
                for number, frame in enumerate(container.decode(stream)):
                    yield number, frame.to_ndarray(format="gray" if self.grey else "rgb24")
            except av.error.FFmpegError as error:
                raise OverlayInputError(f"{self.name}: decoding failed: {error}") from None


class RecordingSource:
    """One stream of a RealSense recording (``.bag`` or ``.db3``), frame set by frame set.

    Args:
        recording: an open :class:`armo.realsense.Recording` (left open) or its path (opened
            and closed here).
        stream: ``"infrared_1"`` (the left imager, the calibration camera of a D435),
            ``"infrared_2"``, ``"color"`` or ``"depth"`` (raw units, shown as grey).
        frame_numbers: ``"capture"``: the position of the frame set in the file, from 0 (a
            capture whose frame of ``stream`` was dropped keeps its number and is skipped);
            ``"device"``: librealsense's frame number of the stream's frame.
        first_frame_number: added to capture numbers (a recording that started after the
            session's first capture).
    """

    def __init__(self, recording: Union["Recording", PathLike], *, stream: str = "infrared_1",
                 frame_numbers: str = "capture", first_frame_number: int = 0) -> None:
        from armo.realsense import Recording

        if isinstance(recording, Recording):
            self._recording, self._owned = recording, False
        else:
            path = Path(recording)
            if not path.is_file():
                raise OverlaySourceNotFoundError(f"RealSense recording {str(path)!r} does not exist")
            self._recording, self._owned = Recording(path), True
        self.name = f"RealSense recording {str(self._recording.path)!r} ({stream})"
        if frame_numbers not in ("capture", "device"):
            raise OverlayInputError(f"frame_numbers must be 'capture' or 'device', got {frame_numbers!r}")
        if stream not in self._recording.streams:
            raise OverlayInputError(
                f"RealSense recording {str(self._recording.path)!r} has no {stream!r} stream; "
                f"it holds {sorted(self._recording.streams)}"
            )
        self.stream = stream
        self.numbering = frame_numbers
        self.first_frame_number = int(first_frame_number)
        self._format = self._recording.streams[stream].format

    @property
    def fps(self) -> float:
        """The stream's frame rate, as recorded."""
        return float(self._recording.streams[self.stream].fps)

    @property
    def frame_numbers(self) -> None:
        """Unknown until played back (drops are only seen then)."""
        return None

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        for position, frameset in enumerate(self._recording):
            if self.stream not in frameset:
                continue  # this capture's frame was dropped
            number = (frameset.frames[self.stream].frame_number if self.numbering == "device"
                      else self.first_frame_number + position)
            yield number, _recording_image(frameset[self.stream], self._format)

    def close(self) -> None:
        """Closes the recording if this source opened it."""
        if self._owned:
            self._recording.close()

    def __enter__(self) -> "RecordingSource":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _recording_image(data: np.ndarray, pixel_format: str) -> np.ndarray:
    """A recorded frame as an image: grey and depth as they are, colour as (H, W, 3) RGB."""
    if pixel_format in ("rgb8", "rgba8"):
        return data[..., :3]
    if pixel_format in ("bgr8", "bgra8"):
        return data[..., 2::-1]
    if pixel_format in ("yuyv", "uyvy"):
        import cv2

        code = cv2.COLOR_YUV2RGB_YUYV if pixel_format == "yuyv" else cv2.COLOR_YUV2RGB_UYVY
        return cv2.cvtColor(np.ascontiguousarray(data).reshape(data.shape[0], -1, 2), code)
    return data


class SyntheticSource:
    """Stand-in camera images of an :mod:`armo.synth` session, frames ``0..T−1``.

    Rendered on demand, without the infrared model (``make_session(images=True)`` holds those
    frames; ``ArraySource(session.images[:, view])`` shows them): each frame is the session's
    true scene (the mouse at its true pose, the treadmill sphere, the head post) rendered by the core's
    rasterizer for ``camera`` (:meth:`armo.synth.SyntheticSession.render`) and shown as grey by
    depth: the nearest surface bright, the farthest dark, empty pixels black. The depth range is
    the first frame's, kept for every frame (no flicker).

    Args:
        session: the synthetic session.
        camera: a camera's index or name in ``session.cameras``.
    """

    def __init__(self, session: "SyntheticSession", camera: Union[int, str] = 0) -> None:
        self.session = session
        names = session.cameras.names
        if isinstance(camera, str):
            if camera not in names:
                raise OverlayInputError(f"the synthetic session has no camera {camera!r}; cameras: {list(names)}")
            camera = names.index(camera)
        if not 0 <= int(camera) < len(names):
            raise OverlayInputError(f"camera index {camera} is outside the synthetic session's {len(names)} cameras")
        self.view = int(camera)
        self.name = f"synthetic session camera {names[self.view]!r}"
        self._range_m: Optional[tuple[float, float]] = None

    @property
    def fps(self) -> float:
        return float(self.session.fps)

    @property
    def frame_numbers(self) -> np.ndarray:
        return np.arange(self.session.n_frames, dtype=np.int64)

    def image(self, frame: int) -> np.ndarray:
        """(H, W) uint8 grey depth-shaded image of ``frame``."""
        depth_m, _, _ = self.session.render(int(frame), self.view)
        finite = np.isfinite(depth_m)
        if self._range_m is None:
            near, far = (float(np.min(depth_m[finite])), float(np.max(depth_m[finite]))) if finite.any() else (0.0, 1.0)
            self._range_m = (near, max(far, near + 1e-3))
        near, far = self._range_m
        grey = np.zeros(depth_m.shape, dtype=np.float64)
        grey[finite] = 40.0 + 215.0 * np.clip((far - depth_m[finite]) / (far - near), 0.0, 1.0)
        return np.rint(grey).astype(np.uint8)

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        for frame in range(self.session.n_frames):
            yield frame, self.image(frame)


def open_source(path: PathLike, *, stream: str = "infrared_1", grey: bool = False) -> FrameSource:
    """The source of a file: a RealSense recording (``.bag``, ``.db3``; ``stream`` picks the
    stream), a NumPy array (``.npy``, (T, H, W[, 3])) or a video (anything else, decoded by PyAV)."""
    path = Path(path)
    if not path.exists():
        raise OverlaySourceNotFoundError(f"video or recording {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    if suffix in RECORDING_SUFFIXES:
        return RecordingSource(path, stream=stream)
    if suffix == ".npy":
        return ArraySource(np.load(path, mmap_mode="r"), name=f"array file {str(path)!r}")
    return VideoSource(path, grey=grey)
