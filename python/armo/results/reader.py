"""Reading a results store back: :func:`load_results` (layout: docs/results-store.md)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from armo.results.results import Results
from armo.results.store import FORMAT_VERSION, HISTORY_COLUMNS, ResultsStoreError, read_keypoint_offsets

__all__ = ["load_results"]


def _ranges(positions: np.ndarray) -> list[tuple[int, int]]:
    """Sorted unique positions as runs ``[start, stop)``, so HDF5 reads slices, not point lists."""
    if positions.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(positions) != 1) + 1
    starts = np.concatenate([[0], breaks])
    stops = np.concatenate([breaks, [positions.size]])
    return [(int(positions[a]), int(positions[b - 1]) + 1) for a, b in zip(starts, stops)]


def _reader(path: Path, group: str) -> Any:
    import h5py

    def read(name: str, positions: np.ndarray) -> np.ndarray:
        with h5py.File(path, "r", locking=False) as f:
            dataset = f[f"{group}/{name}" if group else name]
            parts = [dataset[a:b] for a, b in _ranges(positions)]
            if not parts:
                return np.zeros((0,) + dataset.shape[1:], dtype=np.float64)
            return np.concatenate(parts).astype(np.float64, copy=False)

    return read


def _history(f: Any) -> tuple[Any, ...]:
    """The stored loss histories, columns read by the names in ``history_columns`` (a store
    written before ``gradient_norm`` has 7 columns: its gradient norms read as NaN)."""
    from armo.fitting import LossHistory

    columns = tuple(json.loads(f.attrs["history_columns"])) if "history_columns" in f.attrs else HISTORY_COLUMNS
    out = []
    for stage, data, lengths in (("shape", "shape/history", "shape/history_lengths"), ("pose", "pose/history", "pose/history_lengths")):
        values, counts = f[data][...], f[lengths][...]
        named = columns[: values.shape[-1]]
        # Stores from before the verdict have no stalled frames' masks: positions unknown (None).
        masks = f[f"{stage}/history_stalled"][...] if f"{stage}/history_stalled" in f else None

        def positions(where: Any) -> Optional[np.ndarray]:
            return None if masks is None else np.flatnonzero(masks[where]).astype(np.int64)

        if stage == "shape":
            for i, n in enumerate(counts):
                if n:
                    out.append(LossHistory.from_columns("shape", i // 2, i % 2 + 1, values[i, :n], named, positions(i)))
        else:
            for b in range(counts.shape[0]):
                for p in range(2):
                    n = counts[b, p]
                    if n:
                        out.append(LossHistory.from_columns("pose", b, p + 1, values[b, p, :n], named, positions((b, p))))
    return tuple(out)


def _stage_seconds(f: Any) -> dict[str, float]:
    """Wall-clock seconds of a stored fit: initialisation, shape stage, the committed pose
    batches summed and the longest one (batches may have run in parallel or elsewhere)."""
    shape = np.asarray(f["shape/seconds"][...], dtype=np.float64)
    pose = np.asarray(f["pose/seconds"][...], dtype=np.float64)
    done = pose[np.asarray(f["pose/committed"][...], dtype=bool) & np.isfinite(pose)]
    seconds = {"initialisation": float(shape[0]), "shape": float(shape[1])}
    if done.size:
        seconds.update({"pose batches, summed": float(done.sum()), "longest pose batch": float(done.max())})
    return {name: value for name, value in seconds.items() if np.isfinite(value)}


def load_results(path: Union[str, "os.PathLike[str]"]) -> Results:
    """Opens a results store; per-frame values are read when asked for, range by range.

    A store of an unfinished run reads too, even while a fit writes it: ``results.frames_done``
    says which frames are final (only those are to be used).

    Raises:
        FileNotFoundError: no file at ``path``.
        ResultsStoreError: the file is not an armo results store (or of a newer version).
    """
    import h5py

    from armo.body_model import BodyModel
    from armo.cameras import CameraGroup

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no results store at {path}")
    try:
        f = h5py.File(path, "r", locking=False)
    except OSError as error:
        raise ResultsStoreError(f"{path} is not a readable HDF5 file: {error}") from error
    with f:
        version = int(f.attrs.get("armo_results_version", -1))
        if version < 1:
            raise ResultsStoreError(f"{path} is not an armo results store (no armo_results_version attribute)")
        if version > FORMAT_VERSION:
            raise ResultsStoreError(f"{path} is a results store of version {version}; this armo reads up to {FORMAT_VERSION}; upgrade armo")
        try:
            model = BodyModel.from_bytes(bytes(f["model/glb"][()]), str(path))
            offsets = read_keypoint_offsets(f)
            if offsets is not None:
                model = model.with_keypoint_offsets(offsets)  # the keypoints as the shape stage placed them
            cameras = CameraGroup.from_dict(json.loads(bytes(f["calibration/json"][()]).decode()))
            options = json.loads(bytes(f["options/json"][()]).decode())
            options.setdefault("solver", "adam")  # stores written before FitOptions.solver ran Adam
            options.setdefault("shape_solver", "adam")  # and before shape_solver, in the shape stage
            options.setdefault("bone_scale_prior_weight", 0.0)  # and before the bone-scale prior
            fps = float(f.attrs["fps"])
            metadata = dict(json.loads(f.attrs.get("metadata", "{}")))
            metadata.update(
                software_version=str(f.attrs["software_version"]),
                created_utc=str(f.attrs["created_utc"]),
                inputs=bytes(f["inputs/description"][()]).decode(),
            )
            frame_terms = tuple(json.loads(f.attrs["frame_terms"]))
            shape_frames = tuple(int(x) for x in f["shape/frames"][...] if x >= 0)
            results = Results(
                model=model,
                cameras=cameras,
                fps=None if np.isnan(fps) else fps,
                frame_indices=f["frames/frame_indices"][...],
                bone_scales=f["shape/bone_scales"][...],
                scale=float(f["shape/scale"][()]),
                frame_terms=frame_terms,
                history=_history(f),
                shape_frames=shape_frames,
                options=options,
                metadata=metadata,
                frames_done=f["frames/done"][...].astype(bool),
                _read=_reader(path, "frames"),
                _keypoints_2d=_reader(path, "inputs") if "inputs/keypoints_2d" in f else None,
                stage_seconds=_stage_seconds(f),
            )
        except KeyError as error:
            raise ResultsStoreError(f"{path} lacks part of the results-store layout ({error}); it may be damaged") from error
    return results
