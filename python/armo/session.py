"""A session: the files of one recording and how to fit them (``session.toml``): :class:`Session`.

``armo-fit fit SESSION.toml`` is ``armo.Session.load(path).fit()``; notebooks and the command line
share this one path. The file (paths relative to it; docs/session-file.md)::

    calibration = "calibration.toml"      # Anipose TOML, OpenCV YAML/XML, Label3D .mat, recording
    output = "results.h5"                 # the results store (default results.h5)
    fps = 60.0                            # when the keypoint files do not say

    [model]
    path = "my_rig.glb"                   # default: the built-in mouse
    keypoint_map = "keypoint_map.toml"    # the tool's body parts → the model's keypoints

    [keypoints]
    individual = "mouse1"                 # multi-animal files: the track (name or index)
    align = "exact"                       # exact | intersection | union (frames across cameras)
    ignore_fps = false
    [keypoints.files]                     # calibration camera name → that camera's detections
    cam0 = "cam0DLC_resnet50.h5"
    [keypoints.offsets]                   # optional frame shift per camera
    cam1 = 2

    [point_clouds]
    file = "clouds.h5"                    # from `armo-fit pointcloud` (frames matched by number)

    [fit]                                 # any armo.FitOptions setting
    batch_size = 300
"""

from __future__ import annotations

import hashlib
import os
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Optional, Sequence, Union

import numpy as np

from armo.errors import ArmoError

if TYPE_CHECKING:
    from armo.body_model import BodyModel
    from armo.cameras import CameraGroup
    from armo.fitting import FitOptions
    from armo.results.results import Results
    from armo.keypoint_files.aligned_file import AlignedKeypointFile
    from armo.results.stored_fit import FitProgress

__all__ = ["Session", "SessionError", "SessionInputs", "frames_between"]

PathLike = Union[str, "os.PathLike[str]"]


class SessionError(ArmoError, ValueError):
    """A session file that is wrong: an unknown key, a wrong type, a missing file (the message
    names the key and the file)."""


_TOP_KEYS = {"calibration", "output", "fps", "model", "keypoints", "point_clouds", "fit"}
_SECTION_KEYS = {
    "model": {"path", "rig", "keypoint_map"},
    "keypoints": {"files", "individual", "align", "ignore_fps", "offsets"},
    "point_clouds": {"file"},
}


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def parse_frame_range(text: Optional[str]) -> Optional[tuple[Optional[int], Optional[int]]]:
    """``"START:STOP"`` (recording frame numbers, either may be empty) → ``(start, stop)``, as the
    commands' ``--frames`` takes it; None → None.

    Raises:
        ValueError: not of that form, or STOP ≤ START.
    """
    if text is None:
        return None
    parts = text.split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        start, stop = (int(p) if p.strip() else None for p in parts)
    except ValueError:
        raise ValueError(f"--frames must be START:STOP (recording frame numbers, either may be empty), got {text!r}") from None
    if start is not None and stop is not None and stop <= start:
        raise ValueError(f"--frames {text}: STOP must be greater than START")
    return start, stop


def frames_between(frame_indices: np.ndarray, start: Optional[int], stop: Optional[int]) -> np.ndarray:
    """(T,) bool: recording frame numbers ``start <= f < stop`` (None: unbounded), as ``--frames``."""
    frame_indices = np.asarray(frame_indices)
    keep = np.ones(len(frame_indices), dtype=bool)
    if start is not None:
        keep &= frame_indices >= start
    if stop is not None:
        keep &= frame_indices < stop
    return keep


class _Checker:
    """Reads typed values of a session table, naming the key and the file in every error."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, message: str) -> SessionError:
        return SessionError(f"{self.path}: {key}: {message}")

    def keys(self, table: Mapping[str, Any], allowed: set[str], where: str) -> None:
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise self.fail(where or "(top level)", f"unknown key(s) {unknown}; known: {sorted(allowed)}")

    def typed(self, value: Any, key: str, types: Any, what: str) -> Any:
        if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
            raise self.fail(key, f"expected {what}, got {value!r}")
        if not isinstance(value, types):
            raise self.fail(key, f"expected {what}, got {type(value).__name__} {value!r}")
        return value

    def file(self, value: Any, key: str) -> Path:
        self.typed(value, key, str, "a path (string)")
        path = (self.path.parent / value).resolve()
        if not path.exists():
            raise self.fail(key, f"{value!r} does not exist (looked for {path})")
        return path


@dataclass(frozen=True)
class SessionInputs:
    """A session's inputs, read and checked.

    Attributes:
        model: the body model (with the keypoint map's new keypoints).
        cameras: the cameras that have keypoint files, in the order of ``[keypoints.files]``.
        keypoint_file: the aligned keypoints of every camera on disk (read range by range).
        rows: the positions in ``keypoint_file`` of the session's frames (all, or ``--frames``).
        frame_indices: (T,) int64 recording frame numbers.
        fps: frames per second (None when unknown).
        clouds: the cloud file's reader, or None.
        cloud_positions: (T,) positions of the session's frames in the cloud file, or None.
    """

    model: "BodyModel"
    cameras: "CameraGroup"
    keypoint_file: "AlignedKeypointFile"
    rows: range
    frame_indices: np.ndarray
    fps: Optional[float]
    clouds: Any
    cloud_positions: Optional[np.ndarray]

    def keypoints(self, start: int = 0, stop: Optional[int] = None) -> np.ndarray:
        """(n, C, K, 3) x px, y px, confidence of the session's frames ``start:stop``, in the
        model's keypoint order (read from disk)."""
        stop = len(self.rows) if stop is None else stop
        return self.keypoint_file.read(self.rows.start + start, self.rows.start + stop)

    def close(self) -> None:
        """Closes the cloud file and removes the aligned keypoint file."""
        self.keypoint_file.close()
        if self.clouds is not None:
            self.clouds.close()


class _FileObservations:
    """Observations of a session: keypoints and clouds read range by range from files."""

    def __init__(self, inputs: SessionInputs, hashes: Mapping[str, str]) -> None:
        self._inputs = inputs
        self._hashes = dict(hashes)
        self.n_frames = len(inputs.rows)
        self.n_cameras = len(inputs.cameras)

    def keypoints(self, start: int, stop: int) -> np.ndarray:
        return self._inputs.keypoints(start, stop)

    def clouds(self, positions: Sequence[int]) -> list[np.ndarray]:
        positions = [int(t) for t in positions]
        if self._inputs.clouds is None or self._inputs.cloud_positions is None:
            return [np.zeros((0, 3)) for _ in positions]
        return self._inputs.clouds.read_frames(self._inputs.cloud_positions[positions])

    def fingerprint(self) -> str:
        # The aligned keypoints (hashed while they were written) and which of their rows are fitted.
        rows = self._inputs.rows
        h = hashlib.sha256(f"{self._inputs.keypoint_file.sha256}:{rows.start}:{rows.stop}".encode())
        if self._inputs.cloud_positions is not None:
            h.update(self._inputs.cloud_positions.tobytes() + self._hashes.get("clouds", "").encode())
        return h.hexdigest()


@dataclass(frozen=True)
class Session:
    """A session file, validated (see the module docs for its keys).

    Attributes:
        path: the session file. calibration: the calibration file. output: the results store.
        keypoint_files: calibration camera name → keypoint file.
        options: the :class:`armo.FitOptions` of ``[fit]``.
    """

    path: Path
    calibration: Path
    output: Path
    fps: Optional[float]
    model_path: Optional[Path]
    model_rig: Optional[str]
    keypoint_map: Optional[Path]
    keypoint_files: Mapping[str, Path]
    individual: Union[str, int, None]
    align: str
    ignore_fps: bool
    offsets: Mapping[str, int]
    cloud_file: Optional[Path]
    options: "FitOptions"

    @classmethod
    def load(cls, path: PathLike) -> "Session":
        """Reads and validates ``session.toml``.

        Raises:
            SessionError: unknown keys, wrong types, missing files (naming the key and the file).
        """
        from armo.fitting import FitOptions

        path = Path(path).resolve()
        if not path.is_file():
            raise SessionError(f"no session file at {path}")
        try:
            table = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise SessionError(f"{path} is not valid TOML: {error}") from error
        check = _Checker(path)
        check.keys(table, _TOP_KEYS, "")
        for section, allowed in _SECTION_KEYS.items():
            check.typed(table.get(section, {}), section, dict, "a table")
            check.keys(table.get(section, {}), allowed, section)
        if "calibration" not in table:
            raise check.fail("calibration", "missing: name the calibration file")
        calibration = check.file(table["calibration"], "calibration")
        output = (path.parent / check.typed(table.get("output", "results.h5"), "output", str, "a path (string)")).resolve()
        fps = table.get("fps")
        if fps is not None:
            fps = float(check.typed(fps, "fps", (int, float), "frames per second (a number)"))
            if not (np.isfinite(fps) and fps > 0):
                raise check.fail("fps", f"must be a positive number, got {fps}")
        model = table.get("model", {})
        model_path = check.file(model["path"], "model.path") if "path" in model else None
        model_rig = None
        if "rig" in model:
            from armo.body_model import BodyModel

            model_rig = check.typed(model["rig"], "model.rig", str, f"a built-in rig name, one of {list(BodyModel.BUILTIN_RIGS)}")
            if model_rig not in BodyModel.BUILTIN_RIGS:
                raise check.fail("model.rig", f"is {model_rig!r}; the built-in rigs are {list(BodyModel.BUILTIN_RIGS)}")
            if model_path is not None:
                raise check.fail("model.rig", "and model.path are both given; give one")
        keymap = check.file(model["keypoint_map"], "model.keypoint_map") if "keypoint_map" in model else None
        kp = table.get("keypoints", {})
        files = check.typed(kp.get("files"), "keypoints.files", dict, "a table of camera name = keypoint file")
        if not files:
            raise check.fail("keypoints.files", "names no keypoint file; give one per camera (camera name = path)")
        keypoint_files = {str(name): check.file(value, f"keypoints.files.{name}") for name, value in files.items()}
        individual = kp.get("individual")
        if individual is not None:
            check.typed(individual, "keypoints.individual", (str, int), "a track name or index")
        align = check.typed(kp.get("align", "exact"), "keypoints.align", str, "exact, intersection or union")
        if align not in ("exact", "intersection", "union"):
            raise check.fail("keypoints.align", f"must be exact, intersection or union, got {align!r}")
        ignore_fps = check.typed(kp.get("ignore_fps", False), "keypoints.ignore_fps", bool, "true or false")
        offsets = check.typed(kp.get("offsets", {}), "keypoints.offsets", dict, "a table of camera name = frames")
        for name, value in offsets.items():
            check.typed(value, f"keypoints.offsets.{name}", int, "an integer number of frames")
            if name not in keypoint_files:
                raise check.fail(f"keypoints.offsets.{name}", f"is not a camera of keypoints.files ({sorted(keypoint_files)})")
        clouds = table.get("point_clouds", {})
        cloud_file = check.file(clouds["file"], "point_clouds.file") if "file" in clouds else None
        fit = check.typed(table.get("fit", {}), "fit", dict, "a table of armo.FitOptions settings")
        known = {f.name for f in fields(FitOptions)}
        check.keys(fit, known, "fit")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in fit.items()}
        for name, value in values.items():
            default = getattr(FitOptions(), name)
            if default is not None and not isinstance(value, type(default)) and not (isinstance(default, float) and isinstance(value, int)):
                raise check.fail(f"fit.{name}", f"expected {type(default).__name__} like the default {default!r}, got {value!r}")
        try:
            options = FitOptions(**values)
        except (TypeError, ValueError) as error:
            raise check.fail("fit", str(error)) from error
        return cls(
            path=path, calibration=calibration, output=output, fps=fps, model_path=model_path, model_rig=model_rig, keypoint_map=keymap,
            keypoint_files=keypoint_files, individual=individual, align=align, ignore_fps=ignore_fps,
            offsets={str(k): int(v) for k, v in offsets.items()}, cloud_file=cloud_file, options=options,
        )

    # ------------------------------------------------------------------ inputs
    def load_inputs(
        self,
        *,
        frames: Optional[tuple[Optional[int], Optional[int]]] = None,
        keypoint_file: Optional[PathLike] = None,
    ) -> SessionInputs:
        """Reads the model and the calibration, aligns the keypoint files (mapped onto the
        model) into an aligned keypoint file on disk, one camera's file at a time and in pieces
        of rows where the format allows (:mod:`armo.keypoint_files.pieces`), and opens the
        cloud file; ``frames=(start, stop)`` keeps recording frames ``start <= f < stop``.

        Args:
            keypoint_file: where the aligned keypoints go (default: beside the results store,
                ``<output>.keypoints.h5``); :meth:`SessionInputs.close` removes it.
        """
        import armo
        from armo.keypoint_files import KeypointMap
        from armo.keypoint_files.aligned_file import AlignedKeypointFile

        model = armo.BodyModel.builtin(self.model_rig) if self.model_rig else armo.BodyModel.load(self.model_path)
        group = armo.CameraGroup.load(self.calibration)
        missing = [name for name in self.keypoint_files if name not in group.names]
        if missing:
            raise SessionError(
                f"{self.path}: keypoints.files names camera(s) {missing} that the calibration {self.calibration} "
                f"does not have; its cameras are {list(group.names)}"
            )
        cameras = armo.CameraGroup([group[name] for name in self.keypoint_files], metadata=group.metadata)
        keymap = KeypointMap.load(self.keypoint_map) if self.keypoint_map else None
        offsets = [self.offsets.get(name, 0) for name in self.keypoint_files] if self.offsets else None
        where = Path(keypoint_file) if keypoint_file is not None else self.output.with_name(self.output.name + ".keypoints.h5")
        where.parent.mkdir(parents=True, exist_ok=True)
        aligned = AlignedKeypointFile.build(where, list(self.keypoint_files.values()), model, keymap, individual=self.individual,
                                            how=self.align, offsets=offsets, ignore_fps=self.ignore_fps)
        try:
            frame_indices = aligned.frame_indices
            rows = range(len(frame_indices))
            if frames is not None:
                start, stop = frames
                keep = np.flatnonzero(frames_between(frame_indices, start, stop))
                if not keep.size:
                    raise SessionError(
                        f"--frames {start}:{stop} holds none of the session's frames "
                        f"({frame_indices[0]}..{frame_indices[-1]})"
                    )
                rows = range(int(keep[0]), int(keep[-1]) + 1)  # contiguous: frame numbers are sorted
                frame_indices = frame_indices[keep]
            fps = self.fps if self.fps is not None else aligned.fps
            clouds, positions = None, None
            if self.cloud_file is not None:
                from armo.point_clouds.cloud_file import CloudFile

                clouds = CloudFile(self.cloud_file)
                positions = np.asarray(clouds.frame_positions(frame_indices), dtype=np.int64)
        except BaseException:
            aligned.close()
            raise
        return SessionInputs(aligned.model, cameras, aligned, rows, frame_indices, fps, clouds, positions)

    def input_hashes(self) -> dict[str, str]:
        """SHA-256 of every input file (recorded in the store, and fingerprinted for resuming)."""
        hashes = {"calibration": _sha256(self.calibration)}
        hashes.update({f"keypoints.{name}": _sha256(p) for name, p in self.keypoint_files.items()})
        if self.model_path:
            hashes["model"] = _sha256(self.model_path)
        if self.model_rig:
            hashes["model"] = f"builtin:{self.model_rig}"
        if self.keypoint_map:
            hashes["keypoint_map"] = _sha256(self.keypoint_map)
        if self.cloud_file:
            hashes["clouds"] = _sha256(self.cloud_file)
        return hashes

    # ------------------------------------------------------------------ fitting
    def fit(
        self,
        *,
        frames: Optional[tuple[Optional[int], Optional[int]]] = None,
        output: Optional[PathLike] = None,
        overwrite: bool = False,
        n_threads: Optional[int] = None,
        progress: Optional["FitProgress"] = None,
        client: Optional[Any] = None,
        retries: int = 2,
    ) -> "Results":
        """Fits the session into its results store (resuming one left by an interrupted run).

        Args:
            frames: ``(start, stop)`` recording frame numbers to fit (None: all).
            output: the results store (default: the session's ``output``).
            overwrite: start afresh even where a store of other inputs exists.
            n_threads: worker threads (default: the session's ``fit.n_threads``, else one per core).
            progress: called as ``progress(stage, done, total, **info)``.
            client: a ``distributed.Client``: pose batches run on its Dask cluster
                (docs/cluster.md); the store is written here, as in a local run.
            retries: times a failed batch task is retried on the cluster.
        """
        from armo.results.stored_fit import fit_to_store

        from armo.results.store import ResultsStoreError

        output = Path(output or self.output)
        working = output.with_name(output.name + ".keypoints.h5")
        try:
            inputs = self.load_inputs(frames=frames, keypoint_file=working)
        except OSError as error:
            raise ResultsStoreError(
                f"cannot create the results store {output}: its working copy of the keypoints {working} cannot be written: {error}"
            ) from error
        hashes = self.input_hashes()
        options = self.options if n_threads is None else self.options.replace(n_threads=n_threads)
        # A keypoint map means a lab's own keypoints: placed from the data unless the session says not.
        options = options.for_model(inputs.model, mapped_keypoints=self.keypoint_map is not None)
        try:
            return fit_to_store(
                inputs.model, inputs.cameras, _FileObservations(inputs, hashes), output,
                options=options, frame_indices=inputs.frame_indices, fps=inputs.fps,
                inputs={f"file_sha256.{k}": v for k, v in hashes.items()},
                metadata={"session": str(self.path)}, overwrite=overwrite, progress=progress,
                client=client, retries=retries,
            )
        finally:
            inputs.close()
