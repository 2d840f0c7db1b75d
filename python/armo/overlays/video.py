"""MP4 videos of one camera's overlays: :func:`write_overlay_video`, :class:`Mp4Writer`.

Frames are rendered and encoded one at a time (memory does not grow with the video's length)
with PyAV: H.264 by libx264 when FFmpeg has it, else MPEG-4 part 2, pixels in yuv420p (what
every player reads; converted from RGB by OpenCV, BT.601 limited range as FFmpeg's own
conversion), so width and height are made even by a black column or row on the right or
bottom. The file is written under a temporary name and renamed when complete: an error or
Ctrl-C leaves no half video behind.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional, Union

import numpy as np

from armo.overlays.errors import OverlayInputError
from armo.overlays.frames import FrameSelection, Progress, camera_index, overlay_frames
from armo.overlays.options import OverlayOptions

if TYPE_CHECKING:
    from armo.overlays.sources import FrameSource
    from armo.results import Results

__all__ = ["Mp4Writer", "OverlayVideo", "write_overlay_video", "preferred_codec"]

PathLike = Union[str, "os.PathLike[str]"]
#: Constant rate factor of libx264 (lower: better and larger; 18-23 is visually good).
DEFAULT_CRF = 20
#: libx264's speed preset ("veryfast" encodes 640×480 at several hundred frames/s per core).
DEFAULT_PRESET = "veryfast"


def _av() -> Any:
    from armo.errors import MissingDependencyError
    from armo.optional import require

    return require("av", "writing overlay videos", MissingDependencyError, install="pip install av")


def preferred_codec() -> str:
    """``"libx264"`` when this FFmpeg build can encode with it, else ``"mpeg4"``."""
    av = _av()
    try:
        av.codec.Codec("libx264", "w")
        return "libx264"
    except (av.error.FFmpegError, ValueError):
        return "mpeg4"


class Mp4Writer:
    """Streams (H, W, 3) uint8 RGB frames into an MP4 file.

    Args:
        path: the file to write (replaced when :meth:`close` succeeds).
        width_px, height_px: the frames' size (odd sizes are padded to even).
        fps: frames per second.
        codec: ``"libx264"`` or ``"mpeg4"`` (default: :func:`preferred_codec`).
        crf, preset: libx264's quality and speed (ignored by mpeg4, which gets a high bit rate).
        n_threads: encoder threads (None: FFmpeg's choice).
    """

    def __init__(self, path: PathLike, width_px: int, height_px: int, fps: float, *, codec: Optional[str] = None,
                 crf: int = DEFAULT_CRF, preset: str = DEFAULT_PRESET, n_threads: Optional[int] = None) -> None:
        av = _av()
        if not fps > 0:
            raise OverlayInputError(f"fps must be positive, got {fps}")
        self.path = Path(path)
        self.width_px, self.height_px = int(width_px), int(height_px)
        self.codec = codec or preferred_codec()
        self.n_frames = 0
        self._partial = self.path.with_name(self.path.name + ".partial")
        self._container = av.open(str(self._partial), "w", format="mp4")
        try:
            stream = self._container.add_stream(self.codec, rate=Fraction(float(fps)).limit_denominator(1001))
            stream.width, stream.height = self.width_px + self.width_px % 2, self.height_px + self.height_px % 2
            stream.pix_fmt = "yuv420p"
            if self.codec == "libx264":
                stream.options = {"crf": str(int(crf)), "preset": preset}
            else:
                stream.bit_rate = 8_000_000
            if n_threads is not None:
                stream.codec_context.thread_count = int(n_threads)
        except Exception:
            self._container.close()
            self._partial.unlink(missing_ok=True)
            raise
        self._stream = stream
        self._frame_class = av.VideoFrame

    def write(self, rgb: np.ndarray) -> None:
        """Encodes one (H, W, 3) uint8 RGB frame of the writer's size."""
        frame = np.asarray(rgb)
        if frame.shape != (self.height_px, self.width_px, 3) or frame.dtype != np.uint8:
            raise OverlayInputError(
                f"frame {self.n_frames} of {str(self.path)!r} is {frame.shape} {frame.dtype}, expected "
                f"({self.height_px}, {self.width_px}, 3) uint8"
            )
        import cv2

        if (self._stream.width, self._stream.height) != (self.width_px, self.height_px):
            frame = np.pad(frame, ((0, self._stream.height - self.height_px), (0, self._stream.width - self.width_px), (0, 0)))
        # OpenCV's RGB → yuv420p (BT.601, limited range, as FFmpeg's) is ~7× faster than swscale's
        yuv = cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_RGB2YUV_I420)
        for packet in self._stream.encode(self._frame_class.from_ndarray(yuv, format="yuv420p")):
            self._container.mux(packet)
        self.n_frames += 1

    def close(self) -> None:
        """Flushes the encoder and moves the file into place."""
        if self._container is None:
            return
        for packet in self._stream.encode(None):
            self._container.mux(packet)
        self._container.close()
        self._container = None
        os.replace(self._partial, self.path)

    def abort(self) -> None:
        """Stops writing and removes the unfinished file."""
        if self._container is not None:
            try:
                self._container.close()
            finally:
                self._container = None
                self._partial.unlink(missing_ok=True)

    def __enter__(self) -> "Mp4Writer":
        return self

    def __exit__(self, exc_type: Any, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


@dataclass(frozen=True)
class OverlayVideo:
    """What :func:`write_overlay_video` wrote: ``n_frames`` frames of ``width_px`` × ``height_px``
    (padded to even) at ``fps``, encoded by ``codec``."""

    path: Path
    camera: str
    n_frames: int
    width_px: int
    height_px: int
    fps: float
    codec: str


def write_overlay_video(
    results: "Results",
    camera: Union[str, int],
    source: "FrameSource",
    path: PathLike,
    *,
    frames: FrameSelection = None,
    fps: Optional[float] = None,
    codec: Optional[str] = None,
    crf: int = DEFAULT_CRF,
    preset: str = DEFAULT_PRESET,
    n_threads: Optional[int] = None,
    progress: Optional[Progress] = None,
    options: Optional[OverlayOptions] = None,
    **option_values: Any,
) -> OverlayVideo:
    """Writes an MP4 of one camera's images with the fitted mesh and keypoints drawn over them.

    Args:
        results: fitted results.
        camera: the camera's name or index in ``results.cameras``.
        source: its images (:mod:`armo.overlays.sources`), matched by recording frame number.
        path: the MP4 to write.
        frames: which fitted frames (see :data:`armo.overlays.frames.FrameSelection`).
        fps: the video's frame rate (default: ``results.fps``, else the source's).
        codec, crf, preset, n_threads: see :class:`Mp4Writer`.
        progress: ``progress("overlay", done, total)`` after each frame.
        options, option_values: :class:`OverlayOptions` (``style="wireframe"``...).

    Raises:
        OverlayInputError: an unknown camera, frames the source lacks, images of the wrong size,
            no frame rate known; the file is not written.
    """
    c = camera_index(results, camera)
    rate = fps or results.fps or source.fps
    if not rate:
        raise OverlayInputError("neither the results nor the source know the frame rate; pass fps=")
    width, height = results.cameras[c].image_size_px
    rendered = overlay_frames(results, c, source, frames=frames, progress=progress, options=options, **option_values)
    with Mp4Writer(path, width, height, float(rate), codec=codec, crf=crf, preset=preset, n_threads=n_threads) as writer:
        for _, rgb in rendered:
            writer.write(rgb)
    return OverlayVideo(Path(path), results.cameras.names[c], writer.n_frames, width + width % 2, height + height % 2,
                        float(rate), writer.codec)
