"""Fitted 3D keypoints or joints as a ``movement`` poses dataset (:func:`to_movement`), and as
a netCDF file of it (:func:`to_movement_netcdf`).

The dataset is made by ``movement.io.load_poses.from_numpy``, so its layout is movement's own
(movement 0.15: ``position`` (time, space, keypoints, individuals), ``confidence`` (time,
keypoints, individuals)).
"""

from __future__ import annotations

import importlib.util
import os
from typing import TYPE_CHECKING, Literal, Optional

import numpy as np

from armo.exports._common import ExportError, PathLike, atomic_path, frame_positions, require, resolve_fps

if TYPE_CHECKING:
    import xarray

    from armo.results.results import Frames, Results

__all__ = ["to_movement", "to_movement_netcdf"]

What = Literal["keypoints", "joints"]


def to_movement(
    results: "Results",
    *,
    what: What = "keypoints",
    frames: "Frames" = None,
    fps: Optional[float] = None,
    individual: str = "mouse",
) -> "xarray.Dataset":
    """The fitted 3D ``keypoints`` (the model's keypoint set) or ``joints`` as a movement dataset.

    ``position`` is in metres in the world frame; ``space`` is ``x, y, z``; the ``keypoints``
    coordinate holds keypoint (or joint) names and ``individuals`` one name, ``individual``.
    ``time`` is in seconds of the recording (``frame / fps``; frame numbers when no frame rate is
    known), with the recording frame numbers as the extra coordinate ``frame`` along ``time``.
    ``confidence`` is 1 for frames whose fit is final and 0 for the others (an unfinished fit).

    Raises:
        MissingDependencyError: movement is not installed.
    """
    if what not in ("keypoints", "joints"):
        raise ExportError(f'what must be "keypoints" or "joints", got {what!r}')
    load_poses = require("movement.io.load_poses", "a movement dataset")
    fps = resolve_fps(results, fps, "a movement dataset", required=False)
    positions = frame_positions(results, frames)
    values = results.keypoints(positions) if what == "keypoints" else results.joints(positions)
    names = list(results.keypoint_names if what == "keypoints" else results.joint_names)
    position = np.ascontiguousarray(np.transpose(values, (0, 2, 1))[..., None])  # (T, 3, K, 1)
    done = np.asarray(results.frames_done, dtype=bool)[positions]
    confidence = np.broadcast_to(done.astype(np.float64)[:, None, None], (len(positions), len(names), 1)).copy()
    ds = load_poses.from_numpy(
        position_array=position,
        confidence_array=confidence,
        individual_names=[individual],
        keypoint_names=names,
        fps=fps,
        source_software="armo",
    )
    frame_numbers = np.asarray(results.frame_indices, dtype=np.int64)[positions]
    time = frame_numbers / fps if fps is not None else frame_numbers
    ds = ds.assign_coords(time=time, frame=("time", frame_numbers))
    ds.attrs.update(
        {
            "armo_content": f"fitted 3D {what}",
            "space_unit": "metres",
            "reference_frame": "armo world frame: the cameras' calibration frame (metres)",
        }
    )
    ds["position"].attrs["units"] = "m"
    return ds


def _netcdf_engine() -> str:
    for module, engine in (("h5netcdf", "h5netcdf"), ("netCDF4", "netcdf4"), ("scipy", "scipy")):
        if importlib.util.find_spec(module) is not None:
            return engine
    raise ExportError("writing netCDF needs netCDF4, h5netcdf or scipy; install one (pip install h5netcdf)")


def to_movement_netcdf(
    results: "Results",
    path: PathLike,
    *,
    what: What = "keypoints",
    frames: "Frames" = None,
    fps: Optional[float] = None,
    individual: str = "mouse",
    engine: Optional[str] = None,
) -> str:
    """Writes :func:`to_movement`'s dataset as a netCDF file (``.nc``), the way movement saves
    datasets; read it with ``xarray.open_dataset(path)``.

    ``engine``: xarray's netCDF engine (default h5netcdf, else netcdf4, else scipy: netCDF3).
    """
    ds = to_movement(results, what=what, frames=frames, fps=fps, individual=individual)
    # netCDF attributes cannot be None
    ds.attrs = {key: value for key, value in ds.attrs.items() if value is not None}
    engine = engine or _netcdf_engine()
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine=engine)
    return os.fspath(path)
