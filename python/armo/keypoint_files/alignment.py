"""Aligning the cameras' keypoint tables by video frame number.

``align_cameras(tables, how=...)`` stacks C tables into (T, C, K, 3):

- ``how="exact"`` (default): every table must have the same frame numbers (after ``offsets``);
  otherwise the error gives each file's frame count and first frame that differs from the
  first file's.
- ``how="intersection"``: the frames every table has.
- ``how="union"``: the frames any table has; a camera lacking a frame has NaN points with
  confidence 0 there.

``offsets`` (one integer per camera, default 0) is added to that camera's frame numbers first:
camera c's frame f is common frame ``f + offsets[c]`` (e.g. videos started at different times).
Frame rates must agree (relative 1e-6) among the tables that record one, whatever ``how``;
``ignore_fps=True`` skips that check. Tables must have the same body parts (any order; the
first table's order is used).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple, Optional, Sequence

import numpy as np

from armo.errors import KeypointFileError
from armo.keypoint_files.keypoint_map import KeypointMap, map_keypoints
from armo.keypoint_files.table import KeypointTable

if TYPE_CHECKING:
    from armo.body_model import BodyModel

__all__ = ["AlignedKeypoints", "CameraKeypoints", "align_cameras", "camera_keypoints", "ALIGNMENTS"]

ALIGNMENTS = ("exact", "intersection", "union")


class AlignedKeypoints(NamedTuple):
    """``frame_indices`` (T,) int64, ``keypoints`` (T, C, K, 3), ``names`` (K,), ``fps`` or None."""

    frame_indices: np.ndarray
    keypoints: np.ndarray
    names: tuple[str, ...]
    fps: Optional[float]


class CameraKeypoints(NamedTuple):
    """Ready for :func:`armo.fit`: ``model`` (with the map's new keypoints), ``keypoints``
    (T, C, K, 3) in ``model.keypoint_names`` order, ``names``, ``frame_indices`` (T,), ``fps``."""

    model: "BodyModel"
    keypoints: np.ndarray
    names: tuple[str, ...]
    frame_indices: np.ndarray
    fps: Optional[float]


def align_cameras(
    tables: Sequence[KeypointTable],
    *,
    how: str = "exact",
    offsets: Optional[Sequence[int]] = None,
    ignore_fps: bool = False,
) -> AlignedKeypoints:
    """Stacks the cameras' tables by frame number (see the module's documentation)."""
    tables = list(tables)
    if not tables:
        raise KeypointFileError("align_cameras needs at least one keypoint table")
    if how not in ALIGNMENTS:
        raise KeypointFileError(f"how={how!r}: alignments are {list(ALIGNMENTS)}")
    offsets = checked_offsets(offsets, len(tables))
    names = tables[0].names
    for t in tables[1:]:
        if set(t.names) != set(names):
            raise KeypointFileError(
                f"{t.source} has body parts {list(t.names)} but {tables[0].source} has {list(names)}; "
                f"cameras' files must name the same body parts (or map each onto the model first)"
            )
    tables = [t if t.names == names else t.select(names) for t in tables]
    fps = common_fps(tables, ignore_fps)
    frames = [t.frame_indices + int(o) for t, o in zip(tables, offsets)]
    common = common_frames(frames, [t.source for t in tables], how)
    out = np.full((len(common), len(tables), len(names), 3), np.nan)
    out[..., 2] = 0.0
    for c, (t, f) in enumerate(zip(tables, frames)):
        rows = np.searchsorted(common, f)
        inside = (rows < len(common)) & (common[np.minimum(rows, len(common) - 1)] == f)
        out[rows[inside], c] = t.keypoints[inside]
    return AlignedKeypoints(common, out, tuple(names), fps)


def checked_offsets(offsets: Optional[Sequence[int]], n_tables: int) -> list[int]:
    """``offsets`` (None: zeros) as one integer per table, or a KeypointFileError."""
    offsets = [0] * n_tables if offsets is None else list(offsets)
    if len(offsets) != n_tables or not all(isinstance(o, (int, np.integer)) and not isinstance(o, bool) for o in offsets):
        raise KeypointFileError(f"offsets must be one integer per table ({n_tables}), got {offsets!r}")
    return [int(o) for o in offsets]


def common_frames(frames: Sequence[np.ndarray], sources: Sequence[str], how: str) -> np.ndarray:
    """The common frame numbers of the cameras' (offset) frame numbers under ``how`` (see the
    module's documentation); raises KeypointFileError where ``exact`` frames differ or an
    intersection is empty."""
    if how == "exact":
        reference = frames[0]
        problems = []
        for source, f in zip(sources, frames):
            if f.shape == reference.shape and np.array_equal(f, reference):
                continue
            n = min(len(f), len(reference))
            differ = np.nonzero(f[:n] != reference[:n])[0]
            if differ.size:
                i = int(differ[0])
                first = f"first difference at row {i}: frame {int(f[i])} vs {int(reference[i])}"
            else:
                first = f"the same frames up to row {n}"
            problems.append(f"{source}: {len(f)} frames ({first})")
        if problems:
            raise KeypointFileError(
                f"the cameras' files have different frames; {sources[0]} has {len(reference)} "
                f"frames {_span(reference)}, but " + "; ".join(problems)
                + ". Say how to align them: how='intersection' or 'union', and/or offsets=[...]"
            )
        common = reference
    elif how == "intersection":
        common = frames[0]
        for f in frames[1:]:
            common = np.intersect1d(common, f)
        if common.size == 0:
            raise KeypointFileError(
                "the cameras' files share no frame: " + "; ".join(f"{s} {_span(f)}" for s, f in zip(sources, frames))
            )
    else:
        common = frames[0]
        for f in frames[1:]:
            common = np.union1d(common, f)
    return np.asarray(common, dtype=np.int64)


def camera_keypoints(
    tables: Sequence[KeypointTable],
    model: "BodyModel",
    keypoint_map: Optional[KeypointMap] = None,
    *,
    how: str = "exact",
    offsets: Optional[Sequence[int]] = None,
    ignore_fps: bool = False,
) -> CameraKeypoints:
    """Maps every camera's table onto ``model`` (one map for all) and aligns them: what
    :func:`armo.fit` takes as ``keypoints`` (with the returned ``model``)."""
    tables = list(tables)
    if not tables:
        raise KeypointFileError("camera_keypoints needs at least one keypoint table")
    mapped = [map_keypoints(t, model, keypoint_map) for t in tables]
    on_model = [
        KeypointTable(
            keypoints=m.keypoints,
            names=m.names,
            frame_indices=m.frame_indices,
            fps=t.fps,
            source=t.source,
            format=t.format,
            individual=t.individual,
        )
        for t, m in zip(tables, mapped)
    ]
    aligned = align_cameras(on_model, how=how, offsets=offsets, ignore_fps=ignore_fps)
    return CameraKeypoints(mapped[0].model, aligned.keypoints, aligned.names, aligned.frame_indices, aligned.fps)


def common_fps(tables: Sequence[KeypointTable], ignore: bool) -> Optional[float]:
    known = [(t.source, t.fps) for t in tables if t.fps is not None]
    if not known:
        return None
    reference = known[0][1]
    if not ignore:
        disagree = [(s, f) for s, f in known if abs(f - reference) > 1e-6 * reference]
        if disagree:
            listed = "; ".join(f"{s}: {f:g} fps" for s, f in known)
            raise KeypointFileError(
                f"the cameras' files have different frame rates ({listed}); frame numbers would not "
                f"be simultaneous. Resample them, or pass ignore_fps=True if the rates are wrong"
            )
    return reference


def _span(frames: np.ndarray) -> str:
    if len(frames) == 0:
        return "(none)"
    return f"({int(frames[0])}..{int(frames[-1])})"
