"""Joint positions and joint angles per frame as one CSV table (:func:`to_csv`).

Layout (see docs/exports.md)::

    # armo joint table: ... (comment lines starting with '#', naming units and frames)
    frame,time_s,final,pelvis_x_m,pelvis_y_m,pelvis_z_m,...,pelvis_rx_rad,pelvis_ry_rad,pelvis_rz_rad,pelvis_angle_deg,...
    0,0,1,0.0123...,...

Floats are written with 17 significant digits, so they read back bit for bit.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Optional

import numpy as np

from armo.exports._common import CHUNK_FRAMES, ExportError, PathLike, atomic_path, chunks, frame_positions, resolve_fps

if TYPE_CHECKING:
    from armo.results.results import Frames, Results

__all__ = ["to_csv", "csv_columns"]


def csv_columns(joint_names: tuple[str, ...], *, with_time: bool) -> list[str]:
    """The column names of :func:`to_csv`'s table."""
    columns = ["frame"] + (["time_s"] if with_time else []) + ["final"]
    columns += [f"{name}_{axis}_m" for name in joint_names for axis in "xyz"]
    columns += [f"{name}_{part}" for name in joint_names for part in ("rx_rad", "ry_rad", "rz_rad", "angle_deg")]
    return columns


def to_csv(
    results: "Results",
    path: PathLike,
    *,
    frames: "Frames" = None,
    fps: Optional[float] = None,
    chunk_frames: int = CHUNK_FRAMES,
) -> str:
    """Writes joint positions and joint angles of every frame to one CSV file.

    Columns: ``frame`` (recording frame number), ``time_s`` (``frame / fps``, only when the
    frame rate is known), ``final`` (1 when the frame's fit is final, 0 for an unfinished fit),
    then per joint its world position ``<joint>_x_m, _y_m, _z_m`` (metres), then per joint its
    rotation relative to the rest rotation, in the parent's frame, as an axis-angle vector
    ``<joint>_rx_rad, _ry_rad, _rz_rad`` (radians) and its angle ``<joint>_angle_deg``
    (degrees, ``‖θ‖``). Comment lines starting with ``#`` come first; read with
    ``pandas.read_csv(path, comment="#")``.

    Args:
        results: the fitted results.
        path: the ``.csv`` file (parent folders are created; an existing file is replaced only
            once the new one is complete).
        frames: positions ``0..T-1`` to write (default all).
        fps: frames per second, when the results do not hold it (for ``time_s``).
        chunk_frames: frames read from the results at a time.

    Returns:
        the path written.
    """
    fps = resolve_fps(results, fps, "CSV", required=False)
    positions = frame_positions(results, frames)
    names = tuple(results.joint_names)
    columns = csv_columns(names, with_time=fps is not None)
    for name in columns:
        if "," in name or '"' in name:
            raise ExportError(f"joint name {name!r} cannot be a CSV column name (it holds ',' or '\"')")
    header = [
        "# armo joint table: one row per frame; positions in metres in the world frame (the cameras' calibration frame)",
        "# <joint>_x_m/_y_m/_z_m: joint position, metres; <joint>_rx_rad/_ry_rad/_rz_rad: axis-angle rotation of the joint "
        "relative to its rest rotation, in its parent's frame, radians; <joint>_angle_deg: its angle |theta|, degrees",
        "# frame: frame number in the recording; "
        + ("time_s: frame / fps, seconds " + f"(fps = {fps!r}); " if fps is not None else "")
        + "final: 1 where the frame's fit is final",
        f"# bone scales (alpha, per joint): {' '.join(repr(float(a)) for a in results.bone_scales)}; scale (sigma): {float(results.scale)!r}",
    ]
    frame_numbers = np.asarray(results.frame_indices)
    done = np.asarray(results.frames_done, dtype=bool)
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as out:
            out.write("\n".join(header) + "\n")
            out.write(",".join(columns) + "\n")
            for piece in chunks(positions, chunk_frames):
                joints = results.joints(piece)
                rotvecs = results.rotvecs(piece)
                angles = np.degrees(np.linalg.norm(rotvecs, axis=-1))
                n = len(piece)
                floats = np.concatenate(
                    [joints.reshape(n, -1), np.concatenate([rotvecs, angles[..., None]], axis=-1).reshape(n, -1)], axis=1
                )
                leading = [frame_numbers[piece].astype(np.int64).astype(str)]
                if fps is not None:
                    leading.append(np.array([repr(float(f) / fps) for f in frame_numbers[piece]]))
                leading.append(done[piece].astype(np.int64).astype(str))
                body = np.char.mod("%.17g", floats)
                rows = np.concatenate([np.stack(leading, axis=1), body], axis=1)
                out.write("\n".join(",".join(row) for row in rows) + "\n")
    return os.fspath(path)
