"""SLEAP files, read with sleap-io: labels/predictions (``.slp``) and analysis HDF5 (``.h5``).

sleap-io parses both formats (the ``.slp`` tables of frames, instances and points; the analysis
file's axis orders, stored in its ``dims`` attributes or SLEAP's legacy transposed layout); this
module turns its ``Labels`` into one animal's array:

- animals are SLEAP tracks, chosen by track name or index; a file without tracks is one animal
  when no frame holds more than one instance (else it is an error: assign tracks in SLEAP);
- in a frame, a user-labelled instance wins over a predicted one of the same track (as SLEAP's
  own analysis export does); user points have confidence 1, predicted points their score;
  invisible or absent nodes are NaN with confidence 0;
- frames: for ``.slp``, the frames of the video that hold a labelled frame (sorted); for an
  analysis file, every frame along its frame axis (0..T-1);
- fps: the video's, when the file records it (``backend_metadata['fps']``).

A ``.slp`` with several videos (cameras) needs ``video=`` (index or file name).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Union

import numpy as np

from armo.errors import KeypointFileError
from armo.keypoint_files._common import Individual, choose_individual, require
from armo.keypoint_files.table import KeypointTable

__all__ = ["read_sleap_slp", "read_sleap_analysis"]

VideoChoice = Union[int, str, None]


def read_sleap_slp(path: Path, individual: Individual, video: VideoChoice = None) -> KeypointTable:
    sio = require("sleap_io", "SLEAP .slp files")
    try:
        labels = sio.load_slp(str(path), open_videos=False)
    except Exception as error:  # sleap-io/h5py raise KeyError, OSError, ValueError...
        raise KeypointFileError(f"{path}: not a readable SLEAP .slp file ({type(error).__name__}: {error})") from error
    chosen_video = _choose_video(path, labels, video)
    frames = sorted({int(lf.frame_idx) for lf in labels.labeled_frames if lf.video is chosen_video})
    return _table(path, labels, chosen_video, np.asarray(frames, dtype=np.int64), individual, "sleap-slp")


def read_sleap_analysis(path: Path, individual: Individual, video: VideoChoice = None) -> KeypointTable:
    sio = require("sleap_io", "SLEAP analysis files")
    h5py = require("h5py", "SLEAP analysis files")
    if video not in (None, 0):
        raise KeypointFileError(f"{path}: an analysis file holds one video; video={video!r} cannot be chosen")
    try:
        with h5py.File(path, "r") as f:
            tracks = f["tracks"]
            if "dims" in tracks.attrs:
                dims = list(json.loads(tracks.attrs["dims"]))
            elif f.attrs.get("transpose", True):
                dims = ["track", "xy", "node", "frame"]  # SLEAP's (MATLAB) layout
            else:
                dims = ["frame", "node", "xy", "track"]
            n_frames = int(tracks.shape[dims.index("frame")])
        labels = sio.load_analysis_h5(str(path))
    except KeypointFileError:
        raise
    except Exception as error:
        raise KeypointFileError(
            f"{path}: not a readable SLEAP analysis file ({type(error).__name__}: {error})"
        ) from error
    return _table(path, labels, labels.videos[0], np.arange(n_frames, dtype=np.int64), individual, "sleap-analysis")


def _choose_video(path: Path, labels, video: VideoChoice):
    videos = list(labels.videos)
    used = [v for v in videos if any(lf.video is v for lf in labels.labeled_frames)]
    names = [str(v.filename) for v in videos]
    if not videos:
        raise KeypointFileError(f"{path}: the file holds no video")
    if video is None:
        if len(used) <= 1:
            return used[0] if used else videos[0]
        raise KeypointFileError(
            f"{path}: labelled frames of {len(used)} videos ({[str(v.filename) for v in used]}); "
            f"choose one with video=<index or file name>"
        )
    if isinstance(video, (int, np.integer)) and not isinstance(video, bool):
        if 0 <= int(video) < len(videos):
            return videos[int(video)]
        raise KeypointFileError(f"{path}: video index {video} out of range; the file has videos {names}")
    if isinstance(video, str):
        for v, name in zip(videos, names):
            if name == video or Path(name).name == video:
                return v
    raise KeypointFileError(f"{path}: no video {video!r}; the file has videos {names}")


def _table(path: Path, labels, video, frames: np.ndarray, individual: Individual, format_name: str) -> KeypointTable:
    sio = require("sleap_io", "SLEAP files")
    skeletons = list(labels.skeletons)
    if len(skeletons) != 1:
        raise KeypointFileError(
            f"{path}: {len(skeletons)} skeletons ({[s.name for s in skeletons]}); armo reads files with one"
        )
    skeleton = skeletons[0]
    names = tuple(node.name for node in skeleton.nodes)
    frames_of_video = [lf for lf in labels.labeled_frames if lf.video is video]
    tracks = list(labels.tracks)
    if tracks:
        track_names = [t.name if t.name else f"track_{i}" for i, t in enumerate(tracks)]
        if len(set(track_names)) != len(track_names):
            track_names = [f"{i}:{n}" for i, n in enumerate(track_names)]
        chosen_index = choose_individual(path, track_names, individual, kind="tracks")
        chosen_track = tracks[chosen_index]
        chosen_name: Optional[str] = track_names[chosen_index]
    else:
        crowded = [int(lf.frame_idx) for lf in frames_of_video if len(lf.instances) > 1]
        if crowded:
            raise KeypointFileError(
                f"{path}: frames hold several instances (e.g. frame {crowded[0]}) but the file has no "
                f"tracks; assign tracks in SLEAP (or export one animal)"
            )
        if individual not in (None, 0, -1):
            raise KeypointFileError(
                f"{path}: the file has no tracks (one animal); individual={individual!r} cannot be chosen"
            )
        chosen_track = None
        chosen_name = None
    row_of = {int(f): i for i, f in enumerate(frames)}
    keypoints = np.full((len(frames), len(names), 3), np.nan)
    keypoints[..., 2] = 0.0
    for lf in frames_of_video:
        row = row_of.get(int(lf.frame_idx))
        if row is None:
            continue
        mine = [inst for inst in lf.instances if chosen_track is None or inst.track is chosen_track]
        if not mine:
            continue
        user = [inst for inst in mine if not isinstance(inst, sio.PredictedInstance)]
        inst = (user or mine)[-1]
        if inst.skeleton is not skeleton and [n.name for n in inst.skeleton.nodes] != list(names):
            raise KeypointFileError(f"{path}: frame {lf.frame_idx} has an instance of another skeleton")
        if isinstance(inst, sio.PredictedInstance):
            keypoints[row] = inst.numpy(scores=True)
        else:
            keypoints[row, :, :2] = inst.numpy()
            keypoints[row, :, 2] = 1.0
    fps = None
    try:
        fps = video.backend_metadata.get("fps") if video is not None else None
        fps = float(fps) if fps else None
    except (AttributeError, TypeError, ValueError):
        fps = None
    return KeypointTable(
        keypoints=keypoints,
        names=names,
        frame_indices=frames,
        fps=fps,
        source=str(path),
        format=format_name,
        individual=chosen_name,
    )
