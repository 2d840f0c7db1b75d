"""NWB files with ndx-pose ``PoseEstimation``, read with pynwb and ndx-pose.

Every ``PoseEstimation`` container of the file (in any processing module) is one animal/camera
to choose from with ``individual=``: its name (``module/name`` when names repeat) or its index
in the sorted names.
Each of its ``PoseEstimationSeries`` is one body part: ``data`` (T, 2) in pixels, ``confidence``
(T,) (1 where absent). Body parts come in the skeleton's node order when the container links a
skeleton naming them all, else in the order pynwb lists the series.

Frames are the series' samples: with a ``rate``, frame n is ``round(starting_time·rate) + n``
and fps is the rate; with ``timestamps``, frames are 0..T-1 and fps is 1/median(Δt) when the
timestamps are regular (within 1 %), else None. (``movement.io.load_poses.from_nwb_file`` only
reads ``behavior/PoseEstimation`` and drops the sample numbers, hence this reader.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from armo.errors import KeypointFileError
from armo.keypoint_files._common import Individual, choose_individual, require
from armo.keypoint_files.table import KeypointTable

__all__ = ["read_nwb"]

_PIXEL_UNITS = {"pixels", "pixel", "px", "pixels (px)", "image pixels"}


def read_nwb(path: Path, individual: Individual) -> KeypointTable:
    pynwb = require("pynwb", "NWB files")
    require("ndx_pose", "NWB files with ndx-pose")  # registers the PoseEstimation types
    try:
        with pynwb.NWBHDF5IO(str(path), mode="r", load_namespaces=True) as io:
            nwbfile = io.read()
            return _read_open(path, nwbfile, individual)
    except KeypointFileError:
        raise
    except Exception as error:  # hdmf/h5py raise many types for damaged or foreign files
        raise KeypointFileError(f"{path}: not a readable NWB file ({type(error).__name__}: {error})") from error


def _read_open(path: Path, nwbfile, individual: Individual) -> KeypointTable:
    estimations = [obj for obj in nwbfile.objects.values() if getattr(obj, "neurodata_type", "") == "PoseEstimation"]
    if not estimations:
        raise KeypointFileError(f"{path}: the NWB file holds no ndx-pose PoseEstimation")
    labels = [e.name for e in estimations]
    if len(set(labels)) != len(labels):
        labels = [f"{e.parent.name}/{e.name}" if e.parent is not None else e.name for e in estimations]
    order = sorted(range(len(labels)), key=lambda i: labels[i])  # pynwb's order is arbitrary
    estimations, labels = [estimations[i] for i in order], [labels[i] for i in order]
    chosen = choose_individual(path, labels, individual, kind="PoseEstimation containers")
    estimation = estimations[chosen]
    series = dict(estimation.pose_estimation_series)
    if not series:
        raise KeypointFileError(f"{path}: PoseEstimation {labels[chosen]!r} holds no PoseEstimationSeries")
    names = list(series)
    skeleton = getattr(estimation, "skeleton", None)
    if skeleton is not None:
        nodes = [str(n) for n in np.asarray(skeleton.nodes[:]).astype(str)]
        if sorted(nodes) == sorted(names):
            names = nodes
    first = series[names[0]]
    n = None
    columns = []
    for name in names:
        s = series[name]
        data = np.asarray(s.data[:], dtype=np.float64)
        if data.ndim != 2 or data.shape[1] not in (2, 3):
            raise KeypointFileError(f"{path}: series {name!r} has data of shape {data.shape}, expected (T, 2)")
        if data.shape[1] == 3:
            raise KeypointFileError(f"{path}: series {name!r} holds 3D positions; armo reads 2D keypoints")
        unit = str(getattr(s, "unit", "") or "").strip().lower()
        if unit and unit not in _PIXEL_UNITS:
            raise KeypointFileError(f"{path}: series {name!r} is in {s.unit!r}, not pixels")
        if n is None:
            n = data.shape[0]
        elif data.shape[0] != n:
            raise KeypointFileError(f"{path}: series {name!r} has {data.shape[0]} samples, {names[0]!r} has {n}")
        conf = getattr(s, "confidence", None)
        conf = np.full(n, np.nan) if conf is None else np.asarray(conf[:], dtype=np.float64).reshape(-1)
        if conf.shape != (n,):
            raise KeypointFileError(f"{path}: series {name!r} has {conf.shape} confidences for {n} samples")
        columns.append(np.column_stack([data, conf]))
    keypoints = np.stack(columns, axis=1)
    rate = getattr(first, "rate", None)
    if rate:
        start = float(getattr(first, "starting_time", 0.0) or 0.0)
        frames = int(round(start * float(rate))) + np.arange(n, dtype=np.int64)
        fps = float(rate)
    else:
        timestamps = np.asarray(first.timestamps[:], dtype=np.float64) if first.timestamps is not None else None
        frames = np.arange(n, dtype=np.int64)
        fps = None
        if timestamps is not None and len(timestamps) > 2:
            dt = np.diff(timestamps)
            median = float(np.median(dt))
            if median > 0 and np.all(np.abs(dt - median) <= 0.01 * median):
                fps = 1.0 / median
    return KeypointTable(
        keypoints=keypoints,
        names=tuple(names),
        frame_indices=frames,
        fps=fps,
        source=str(path),
        format="nwb-ndx-pose",
        individual=labels[chosen] if len(labels) > 1 else None,
    )
