"""Overlays of fitted results, frame by frame: :func:`overlay_frame`, :func:`overlay_frames`.

Frames are matched by recording frame number: a source's frame ``n`` is drawn with the fitted
frame whose ``results.frame_indices`` entry is ``n``; source frames without a fit are skipped,
and fitted frames the source lacks are an error (:class:`OverlayInputError`), reported before
any work when the source knows its frame numbers, else when it ends. Poses are computed a chunk
of frames at a time, so memory does not grow with the length of the video.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Callable, Iterator, Optional, Sequence, Union

import numpy as np

from armo.overlays.errors import OverlayInputError
from armo.overlays.options import OverlayOptions
from armo.overlays.render import OverlayRenderer

if TYPE_CHECKING:
    from armo.results import Results
    from armo.overlays.sources import FrameSource

__all__ = ["overlay_frame", "overlay_frames", "camera_index", "select_frames", "FrameSelection", "Progress"]

#: Which fitted frames: all (None), a tuple ``(start, stop)`` of recording frame numbers
#: ``start <= f < stop`` (either may be None), or a list or array of recording frame numbers.
FrameSelection = Union[None, tuple[Optional[int], Optional[int]], Sequence[int], np.ndarray]
#: ``progress(stage, done, total)``, called after each frame.
Progress = Callable[[str, int, int], Any]
#: Frames posed at a time.
_CHUNK_FRAMES = 32


def camera_index(results: "Results", camera: Union[str, int]) -> int:
    """The index in ``results.cameras`` of a camera given by name or index.

    Raises:
        OverlayInputError: no such camera (the message lists the results' cameras).
    """
    names = results.cameras.names
    if isinstance(camera, (int, np.integer)) and not isinstance(camera, bool):
        if not -len(names) <= int(camera) < len(names):
            raise OverlayInputError(f"camera index {camera} is outside the results' {len(names)} cameras {list(names)}")
        return int(camera) % len(names)
    if camera not in names:
        raise OverlayInputError(f"the results have no camera {camera!r}; their cameras are {list(names)}")
    return names.index(camera)


def select_frames(results: "Results", frames: FrameSelection) -> np.ndarray:
    """Positions (in ``0..T−1``, increasing) of the fitted frames ``frames`` selects.

    Raises:
        OverlayInputError: a frame number the results do not hold, or a range with no fitted frame.
    """
    numbers = np.asarray(results.frame_indices, dtype=np.int64)
    span = f"fitted frames {numbers[0]}..{numbers[-1]}" if len(numbers) else "no fitted frames"
    if frames is None:
        return np.arange(len(numbers))
    if isinstance(frames, tuple):
        if len(frames) != 2:
            raise OverlayInputError(f"a tuple of frames is a range (start, stop), got {frames!r}; pass a list of frame numbers")
        start, stop = frames
        keep = np.ones(len(numbers), dtype=bool)
        if start is not None:
            keep &= numbers >= int(start)
        if stop is not None:
            keep &= numbers < int(stop)
        if not keep.any():
            raise OverlayInputError(f"no fitted frame in {'' if start is None else start}:{'' if stop is None else stop} ({span})")
        return np.flatnonzero(keep)
    wanted = np.asarray(list(frames) if not isinstance(frames, np.ndarray) else frames, dtype=np.int64).reshape(-1)
    position_of = {int(n): i for i, n in enumerate(numbers)}
    missing = [int(n) for n in wanted if int(n) not in position_of]
    if missing:
        raise OverlayInputError(f"frame(s) {missing[:10]}{' ...' if len(missing) > 10 else ''} are not in the results ({span})")
    return np.unique([position_of[int(n)] for n in wanted])


class _ChunkedPoses:
    """Vertices, keypoints and detections of fitted positions, posed ``_CHUNK_FRAMES`` at a time."""

    def __init__(self, results: "Results", positions: np.ndarray, camera: int) -> None:
        self.results, self.positions, self.camera = results, positions, camera
        self._start: Optional[int] = None
        self._data: tuple[np.ndarray, np.ndarray, Optional[np.ndarray]] = (np.empty(0), np.empty(0), None)

    def at(self, i: int) -> tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """(N, 3) vertices, (K, 3) keypoints (metres, world) and (K, 3) detections (or None) of
        ``positions[i]``."""
        if self._start is None or not self._start <= i < self._start + _CHUNK_FRAMES:
            self._start = i
            chunk = self.positions[i:i + _CHUNK_FRAMES]
            detections = self.results.keypoints_2d(chunk)[:, self.camera] if self.results.has_keypoints_2d else None
            self._data = (self.results.vertices(chunk), self.results.keypoints(chunk), detections)
        j = i - self._start
        vertices, keypoints, detections = self._data
        return vertices[j], keypoints[j], None if detections is None else detections[j]


def overlay_frame(
    results: "Results",
    camera: Union[str, int],
    image: np.ndarray,
    frame_number: int,
    *,
    renderer: Optional[OverlayRenderer] = None,
    options: Optional[OverlayOptions] = None,
    **option_values: Any,
) -> np.ndarray:
    """The fitted mesh and keypoints of one frame drawn over one camera's image.

    Args:
        results: fitted results (:func:`armo.load_results` or :meth:`armo.Results.from_fit`).
        camera: the camera's name or index in ``results.cameras``.
        image: that camera's image of the frame: (H, W) grey uint8 / uint16 / float or
            (H, W, 3) uint8 RGB, its size the camera's.
        frame_number: the recording frame number (an entry of ``results.frame_indices``).
        renderer: a renderer for this camera to reuse (its options win).
        options, option_values: :class:`OverlayOptions` (``style="wireframe"``, ``alpha=0.8``...).

    Returns:
        (H, W, 3) uint8 RGB.

    Raises:
        OverlayInputError: an unknown camera or frame, an image of the wrong size.
    """
    c = camera_index(results, camera)
    position = int(select_frames(results, [frame_number])[0])
    renderer = renderer or OverlayRenderer(results.cameras[c], results.model.faces, options, **option_values)
    vertices, keypoints, detections = _ChunkedPoses(results, np.array([position]), c).at(0)
    return renderer.render(image, vertices, keypoints_in_world=keypoints, detections_px=detections,
                           where=f"camera {results.cameras.names[c]!r}, frame {frame_number}")


def overlay_frames(
    results: "Results",
    camera: Union[str, int],
    source: "FrameSource",
    *,
    frames: FrameSelection = None,
    progress: Optional[Progress] = None,
    options: Optional[OverlayOptions] = None,
    **option_values: Any,
) -> Iterator[tuple[int, np.ndarray]]:
    """Overlays of the fitted frames of one camera, as ``(frame_number, (H, W, 3) uint8 RGB)``.

    Args:
        source: the camera's images (:mod:`armo.overlays.sources`).
        frames: which fitted frames (see :data:`FrameSelection`; default all).
        progress: ``progress("overlay", done, total)`` after each frame.

    Raises:
        OverlayInputError: an unknown camera, frames the source lacks (the message names the
            source, what it holds and the first missing frame), images of the wrong size.
    """
    c = camera_index(results, camera)
    positions = select_frames(results, frames)
    numbers = np.asarray(results.frame_indices, dtype=np.int64)[positions]
    known = source.frame_numbers
    if known is not None:
        _check_missing(source, numbers, np.asarray(known, dtype=np.int64))
    return _overlay_frames(results, c, source, positions, numbers, progress,
                           OverlayRenderer(results.cameras[c], results.model.faces, options, **option_values))


def _overlay_frames(results: "Results", c: int, source: "FrameSource", positions: np.ndarray, numbers: np.ndarray,
                    progress: Optional[Progress], renderer: OverlayRenderer) -> Iterator[tuple[int, np.ndarray]]:
    index_of = {int(n): i for i, n in enumerate(numbers)}
    poses = _ChunkedPoses(results, positions, c)
    name = results.cameras.names[c]
    drawn = np.zeros(len(numbers), dtype=bool)
    first_seen, last_seen, n_seen, done = None, None, 0, 0
    for number, image in source:
        number = int(number)
        first_seen = number if first_seen is None else first_seen
        last_seen, n_seen = number, n_seen + 1
        i = index_of.get(number)
        if i is None or drawn[i]:
            continue
        vertices, keypoints, detections = poses.at(i)
        yield number, renderer.render(image, vertices, keypoints_in_world=keypoints, detections_px=detections,
                                      where=f"{source.name}, frame {number} (camera {name!r})")
        drawn[i] = True
        done += 1
        if progress is not None:
            progress("overlay", done, len(numbers))
        if done == len(numbers):
            return
    held = f"frames {first_seen}..{last_seen} ({n_seen} frames)" if n_seen else "no frames"
    _report_missing(source, "delivered", held, numbers, numbers[~drawn])


def _check_missing(source: "FrameSource", wanted: np.ndarray, known: np.ndarray) -> None:
    """Fails when frame numbers a source holds (known without decoding) lack wanted ones."""
    held = f"frames {known.min()}..{known.max()} ({known.size} frames)" if known.size else "no frames"
    _report_missing(source, "holds", held, wanted, np.setdiff1d(wanted, known))


def _report_missing(source: "FrameSource", verb: str, held: str, wanted: np.ndarray, missing: np.ndarray) -> None:
    if missing.size == 0:
        return
    raise OverlayInputError(
        f"{source.name} {verb} {held}, but {missing.size} of the {wanted.size} requested fitted frames are not among "
        f"them, the first being frame {missing[0]}; is the video shorter than the fit? (choose frames with --frames)"
    )
